//! Model-based predictive control in square-root form (paper §4.3, eq. 5, 6,
//! 10, 11, 12) with the drive torque limits as box constraints inside the
//! optimisation, the one-period transport delay of the synchronous bus in the
//! prediction (docs/ARCHITECTURE.md, "Time model"), and an input-disturbance estimate for offset-free
//! tracking.

use std::time::Duration;

use nalgebra::{Matrix3, Matrix3x4, Matrix6, Matrix6x4, Vector3, Vector4, Vector6};
use robot::{CoulombForm, Mechanism, StateSpace};

use crate::lsq::{Bound, ProfileQr, SolveStatus};
use crate::path::PathSample;
use crate::riccati::{RiccatiProblem, SqrtRiccati};

/// Inputs (drive torques) per step.
pub const NU: usize = 4;
/// Outputs (pose x, y, φ) per step.
pub const NY: usize = 3;

/// The ZOH discretisation of ẋ = F x + G u + d (paper eq. 5 → eq. 6) over Ts,
/// exploiting the structure `F = [[0, I], [0, F_vv]]`, `G = [[0], [G_v]]`:
/// with E = exp(F_vv Ts), Γ₁ = ∫₀^Ts exp(F_vv s) ds and Γ₂ = ∫₀^Ts Γ₁(s) ds,
///
/// A = [[I, Γ₁], [0, E]], B = [[Γ₂ G_v], [Γ₁ G_v]], e = [[Γ₂ d_v], [Γ₁ d_v]],
///
/// which is exactly the matrix exponential of the augmented matrix
/// [[F, G, d], [0, 0, 0]]·Ts (tested against it).
#[allow(non_snake_case)]
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Discrete {
    /// State transition A (6×6) of eq. (6).
    pub A: Matrix6<f64>,
    /// Input matrix B (6×4) of eq. (6).
    pub B: Matrix6x4<f64>,
    /// Affine term e (6) from d held over the period.
    pub e: Vector6<f64>,
    /// exp(F_vv Ts).
    pub E: Matrix3<f64>,
    /// Γ₁ = ∫₀^Ts exp(F_vv s) ds.
    pub Gamma1: Matrix3<f64>,
    /// Γ₂ = ∫₀^Ts Γ₁(s) ds.
    pub Gamma2: Matrix3<f64>,
}

/// Discretises the state-space form over `ts_s` seconds with a zero-order
/// hold, exactly (paper eq. 6): Taylor series of the velocity block after
/// scaling ‖F_vv Ts‖ below ½, then squaring of the triple (E, Γ₁, Γ₂).
/// With the default robot and [`CoulombForm::Affine`] ‖F_vv Ts‖ ≈ 0.05 at
/// Ts = 20 ms, so no squaring and about 8 terms. `None` for a non-finite model
/// or a non-positive period.
#[allow(non_snake_case)]
pub fn discretise(ss: &StateSpace, ts_s: f64) -> Option<Discrete> {
    if !(ts_s > 0.0 && ts_s.is_finite()) {
        return None;
    }
    let Fvv: Matrix3<f64> = ss.F.fixed_view::<3, 3>(3, 3).into_owned();
    let Gv: Matrix3x4<f64> = ss.G.fixed_view::<3, 4>(3, 0).into_owned();
    let dv: Vector3<f64> = ss.d.fixed_rows::<3>(3).into_owned();
    if !Fvv
        .iter()
        .chain(Gv.iter())
        .chain(dv.iter())
        .all(|v| v.is_finite())
    {
        return None;
    }
    let norm = Fvv.abs().row_sum().max() * ts_s;
    let mut squarings = 0u32;
    let mut h = ts_s;
    while norm * h / ts_s > 0.5 && squarings < 60 {
        h *= 0.5;
        squarings += 1;
    }
    let X = Fvv * h;
    let mut term = Matrix3::identity();
    let mut E = Matrix3::identity();
    let mut S1 = Matrix3::identity();
    let mut S2 = Matrix3::identity() * 0.5;
    for n in 1..30u32 {
        term = term * X / f64::from(n);
        let nf = f64::from(n);
        E += term;
        S1 += term / (nf + 1.0);
        S2 += term / ((nf + 1.0) * (nf + 2.0));
        if term.abs().max() < 1e-18 {
            break;
        }
    }
    let mut G1 = S1 * h;
    let mut G2 = S2 * (h * h);
    for _ in 0..squarings {
        // Doubling: E(2h) = E², Γ₁(2h) = Γ₁ + E Γ₁, Γ₂(2h) = 2Γ₂... exactly
        // Γ₂ + h Γ₁ + E Γ₂.
        let G2n = G2 + G1 * h + E * G2;
        let G1n = G1 + E * G1;
        E = E * E;
        G1 = G1n;
        G2 = G2n;
        h *= 2.0;
    }
    let mut A = Matrix6::identity();
    A.fixed_view_mut::<3, 3>(0, 3).copy_from(&G1);
    A.fixed_view_mut::<3, 3>(3, 3).copy_from(&E);
    let mut B = Matrix6x4::zeros();
    B.fixed_view_mut::<3, 4>(0, 0).copy_from(&(G2 * Gv));
    B.fixed_view_mut::<3, 4>(3, 0).copy_from(&(G1 * Gv));
    let mut e = Vector6::zeros();
    e.fixed_rows_mut::<3>(0).copy_from(&(G2 * dv));
    e.fixed_rows_mut::<3>(3).copy_from(&(G1 * dv));
    let out = Discrete {
        A,
        B,
        e,
        E,
        Gamma1: G1,
        Gamma2: G2,
    };
    out.A.iter().all(|v| v.is_finite()).then_some(out)
}

/// Configuration of the MPC. Weights are diagonal and equal over the horizon.
#[derive(Debug, Clone, PartialEq)]
pub struct MpcConfig {
    /// Prediction (and control) horizon N, steps. Default 10 (paper §5.3).
    pub horizon: usize,
    /// Sample period Ts. Default 20 ms (paper §5.3).
    pub ts: Duration,
    /// Qy of eq. (11): weights of the pose error (x, y in 1/m², φ in 1/rad²).
    /// Default (1e8, 1e8, 1e8·0.141²): 1 N·m of torque costs as much as 0.1 mm
    /// of position error, φ weighted by the platform's circumradius.
    pub qy: [f64; 3],
    /// Weights of the velocity error against the reference velocity (ẋ, ẏ in
    /// s²/m², φ̇ in s²/rad²): the output of eq. (5) taken as the whole state,
    /// H = I. Default (1e5, 1e5, 1e5·0.141²). Without them the criterion sees
    /// the pose only at the samples, and a nearly input-free criterion cancels
    /// the zero at z = −1 of the sampled double integrator: an intersample
    /// Nyquist oscillation (measured: ±1.4 N·m alternating, invisible in the
    /// sampled pose). All zero drops those rows.
    pub qv: [f64; 3],
    /// Qu of eq. (11): weights of the torques, 1/(N·m)². Default 1 each. Equal
    /// weights make the optimum free of antagonism: the null space of the
    /// redistribution matrix moves nothing and only costs.
    pub qu: [f64; 4],
    /// Weights of the torque increments Δu (u_k − u_{k−1}; u_{−1} the torque
    /// already sent), 1/(N·m)². Default 0 (rows dropped): measured on the
    /// nine-segment path, 1 changes the tracking by < 1 µm but couples each
    /// move to the previous one, which was free of antagonism for the previous
    /// pose's A, and so raises the antagonism share (6·10⁻⁴ → 9·10⁻⁴).
    pub qdu: [f64; 4],
    /// Symmetric torque limits |u_i| ≤ limit, N·m, on every move of the
    /// horizon. Default 3 N·m (the drives' peak torque).
    pub torque_limit_nm: [f64; 4],
    /// Iteration limit of the active-set solver. Default 50.
    pub max_iterations: u32,
    /// Gain of the disturbance estimate per period (0 disables it, 1 takes the
    /// whole one-step velocity residual at once). Default 0.1.
    pub disturbance_gain: f64,
    /// Bound on each component of the disturbance estimate, m/s² and rad/s².
    /// Default 5.
    pub disturbance_limit: f64,
    /// Coulomb friction along the horizon from the reference velocities (true)
    /// or held at the current velocity (false). Default true.
    pub friction_preview: bool,
}

impl Default for MpcConfig {
    fn default() -> Self {
        let char_len = 0.1_f64.hypot(0.1);
        Self {
            horizon: 10,
            ts: Duration::from_millis(20),
            qy: [1e8, 1e8, 1e8 * char_len * char_len],
            qv: [1e5, 1e5, 1e5 * char_len * char_len],
            qu: [1.0; 4],
            qdu: [0.0; 4],
            torque_limit_nm: [3.0; 4],
            max_iterations: 50,
            disturbance_gain: 0.1,
            disturbance_limit: 5.0,
            friction_preview: true,
        }
    }
}

/// A configuration the MPC cannot be built from.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum MpcConfigError {
    /// Horizon zero or above 1000 steps.
    #[error("horizon {0} out of range 1..=1000")]
    Horizon(usize),
    /// Sample period zero.
    #[error("sample period must be positive")]
    Period,
    /// A weight is negative, non-finite, or a Qu weight is zero.
    #[error("{0}: weights must be finite, non-negative, and Qu positive")]
    Weight(&'static str),
    /// A torque limit is not positive and finite.
    #[error("torque limit {0} N·m must be positive and finite")]
    TorqueLimit(f64),
    /// Disturbance gain outside [0, 1] or its limit negative.
    #[error("disturbance gain must lie in [0, 1] and its limit be non-negative")]
    Disturbance,
}

/// The result of one MPC step.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MpcOutput {
    /// The first move u_k (receding horizon), N·m: to be sent now, acting from
    /// the next SYNC. Inside the torque limits whenever `status.is_usable()`;
    /// the previous move (held) when the status is `Failed`.
    pub torque_nm: Vector4<f64>,
    /// Solve status.
    pub status: SolveStatus,
    /// Active-set iterations: sub-problem solves after the first (0 when the
    /// unconstrained optimum, or the warm-started active set, was optimal).
    pub iterations: u32,
    /// Bounds active over the whole horizon at the solution.
    pub active_bounds: usize,
    /// The state predicted for the next SYNC (from the measured state and the
    /// torque already sent): x̂(k+1).
    pub predicted_next: Vector6<f64>,
    /// The input-disturbance estimate used, in generalised accelerations
    /// (m/s², m/s², rad/s²).
    pub disturbance: Vector3<f64>,
}

/// The square-root MPC: built once for a model and a configuration, then
/// stepped every period without heap allocation.
#[derive(Debug, Clone)]
pub struct Mpc {
    model: Mechanism,
    cfg: MpcConfig,
    ts_s: f64,
    n: usize,
    group_rows: usize,
    out_rows: usize,
    sqrt_qy: [f64; 6],
    sqrt_qu: [f64; 4],
    sqrt_qdu: [f64; 4],
    /// Leg force per motor torque, 2πη/h.
    force_per_torque: f64,
    /// The condensed system of eq. (12), allocated by the first
    /// [`Self::fill_condensed`] (the step does not use it).
    qr: ProfileQr,
    u: Vec<f64>,
    lo: Vec<f64>,
    hi: Vec<f64>,
    markov: Vec<Matrix6x4<f64>>,
    free: Vec<Vector6<f64>>,
    riccati: SqrtRiccati,
    /// The active set of the torque limits at the last solution (the inputs'
    /// layout of `u`), the start of the next step's active set when `warm`.
    bounds: Vec<Bound>,
    warm: bool,
    /// The model of the current step (set by [`Self::prepare`]).
    disc_a: Matrix6<f64>,
    disc_b: Matrix6x4<f64>,
    /// Affine terms cₜ of the predictions, t = 0..N−1.
    affine: Vec<Vector6<f64>>,
    /// Targets of z₁ … z_N: [pose; velocity] of the reference.
    targets: Vec<Vector6<f64>>,
    u_prev: Vector4<f64>,
    disturbance: Vector3<f64>,
    x_pred: Option<Vector6<f64>>,
}

impl Mpc {
    /// Builds the controller for the model (nominal or calibrated parameters)
    /// and allocates all the step's storage, linear in N (the Riccati
    /// recursion's per-stage gains and cost-to-go, the active set). The
    /// stacked system of eq. (12), (3 + 3 + 4 + 4)·N rows (the velocity and
    /// Δu rows only with nonzero weights) and 4N columns, is allocated only
    /// by [`Self::dense_problem`].
    pub fn new(model: Mechanism, cfg: MpcConfig) -> Result<Self, MpcConfigError> {
        let n = cfg.horizon;
        if n == 0 || n > 1000 {
            return Err(MpcConfigError::Horizon(n));
        }
        if cfg.ts.is_zero() {
            return Err(MpcConfigError::Period);
        }
        let ok = |v: &f64| v.is_finite() && *v >= 0.0;
        if !cfg.qy.iter().all(ok) {
            return Err(MpcConfigError::Weight("qy"));
        }
        if !cfg.qv.iter().all(ok) {
            return Err(MpcConfigError::Weight("qv"));
        }
        if !cfg.qu.iter().all(|v| ok(v) && *v > 0.0) {
            return Err(MpcConfigError::Weight("qu"));
        }
        if !cfg.qdu.iter().all(ok) {
            return Err(MpcConfigError::Weight("qdu"));
        }
        for &l in &cfg.torque_limit_nm {
            if !(l > 0.0 && l.is_finite()) {
                return Err(MpcConfigError::TorqueLimit(l));
            }
        }
        if !(0.0..=1.0).contains(&cfg.disturbance_gain)
            || cfg.disturbance_limit.is_nan()
            || cfg.disturbance_limit < 0.0
        {
            return Err(MpcConfigError::Disturbance);
        }
        let with_du = cfg.qdu.iter().any(|v| *v > 0.0);
        let out_rows = if cfg.qv.iter().any(|v| *v > 0.0) {
            2 * NY
        } else {
            NY
        };
        let group_rows = out_rows + NU + if with_du { NU } else { 0 };
        let cols = NU * n;
        let mut lo = vec![0.0; cols];
        let mut hi = vec![0.0; cols];
        for j in 0..cols {
            hi[j] = cfg.torque_limit_nm[j % NU];
            lo[j] = -hi[j];
        }
        let d = &model.params().dynamics;
        let force_per_torque =
            std::f64::consts::TAU / model.params().geometry.screw_lead_m * d.screw_efficiency;
        Ok(Self {
            ts_s: cfg.ts.as_secs_f64(),
            n,
            group_rows,
            out_rows,
            sqrt_qy: {
                let mut w = [0.0; 6];
                for a in 0..NY {
                    w[a] = cfg.qy[a].sqrt();
                    w[NY + a] = cfg.qv[a].sqrt();
                }
                w
            },
            sqrt_qu: cfg.qu.map(f64::sqrt),
            sqrt_qdu: cfg.qdu.map(f64::sqrt),
            force_per_torque,
            qr: ProfileQr::new(0, 0),
            u: vec![0.0; cols],
            lo,
            hi,
            markov: vec![Matrix6x4::zeros(); n],
            free: vec![Vector6::zeros(); n],
            riccati: SqrtRiccati::new(n, out_rows, with_du),
            bounds: vec![Bound::Free; cols],
            warm: false,
            disc_a: Matrix6::zeros(),
            disc_b: Matrix6x4::zeros(),
            affine: vec![Vector6::zeros(); n],
            targets: vec![Vector6::zeros(); n],
            u_prev: Vector4::zeros(),
            disturbance: Vector3::zeros(),
            x_pred: None,
            model,
            cfg,
        })
    }

    /// The configuration.
    pub fn config(&self) -> &MpcConfig {
        &self.cfg
    }

    /// The controller's model.
    pub fn model(&self) -> &Mechanism {
        &self.model
    }

    /// The torque the MPC assumes was sent last (acting from now to the next
    /// SYNC): its own last move, unless set otherwise.
    pub fn previous_input(&self) -> Vector4<f64> {
        self.u_prev
    }

    /// Tells the MPC which torque was actually sent last (e.g. by the PI
    /// fallback), so that its delay prediction and Δu penalty start from it:
    /// the bumpless hand-over PI → MPC.
    pub fn set_previous_input(&mut self, u: Vector4<f64>) {
        if u.iter().all(|v| v.is_finite()) {
            self.u_prev = u;
        }
    }

    /// The input-disturbance estimate (m/s², m/s², rad/s²).
    pub fn disturbance(&self) -> Vector3<f64> {
        self.disturbance
    }

    /// Sets the disturbance estimate (e.g. carried over a re-initialisation).
    pub fn set_disturbance(&mut self, d: Vector3<f64>) {
        if d.iter().all(|v| v.is_finite()) {
            self.disturbance = d;
        }
    }

    /// Forgets the previous input, the disturbance estimate, the last
    /// prediction and the last active set of the torque limits.
    pub fn reset(&mut self) {
        self.u_prev = Vector4::zeros();
        self.disturbance = Vector3::zeros();
        self.x_pred = None;
        self.warm = false;
    }

    /// One control step at SYNC k (paper §4.3): `x` is the state estimate
    /// [q; q̇] from the drives' values of SYNC k; `reference[i]` is the path
    /// sample for time k + i (so `reference[0]` is now; the criterion uses
    /// k+2 … k+N+1, the outputs the move can still influence; a short slice is
    /// padded with its last sample).
    ///
    /// Rebuilds ẋ = F(x)x + G(x)u + d (eq. 5) at `x`, discretises it (eq. 6),
    /// predicts x(k+1) with the torque already sent (the bus's one-period
    /// delay), and minimises eq. (11) over the predictions of eq. (10) (free
    /// response with friction and the disturbance estimate) in square-root
    /// form by the square-root Riccati recursion ([`crate::riccati`]: per
    /// stage a small Householder QR, cost linear in N), which gives the same
    /// optimum as the QR of the stacked eq. (12) system (tested to 1e-9). If
    /// that optimum violates a torque limit, an active set whose sub-problems
    /// (some moves fixed at a bound) are again Riccati recursions finds the
    /// constrained optimum, the same as the bounded least squares on the
    /// condensed triangular factor (tested to 1e-9), without forming that
    /// factor. The active set starts from the last step's, shifted by one
    /// period, when that had a bound active. No heap allocation.
    #[allow(non_snake_case)]
    pub fn step(&mut self, x: &Vector6<f64>, reference: &[PathSample]) -> MpcOutput {
        let failed = MpcOutput {
            torque_nm: self.u_prev,
            status: SolveStatus::Failed,
            iterations: 0,
            active_bounds: 0,
            predicted_next: *x,
            disturbance: self.disturbance,
        };
        if !x.iter().all(|v| v.is_finite()) || reference.is_empty() {
            return failed;
        }
        self.update_disturbance(x);
        let Some(x1) = self.prepare(x, reference) else {
            return failed;
        };
        let problem = RiccatiProblem {
            A: &self.disc_a,
            B: &self.disc_b,
            c: &self.affine,
            r: &self.targets,
            wy: &self.sqrt_qy,
            wu: &self.sqrt_qu,
            wdu: &self.sqrt_qdu,
            z0: &x1,
            u_prev: &self.u_prev,
        };
        // Warm start: the last step's active set shifted by one period (its
        // bounds on u_{k+1} … u_{k+N−1} are the guess for u_k … u_{k+N−2}, the
        // last move keeps its own), when it had a bound active. It only
        // chooses where the active-set iteration starts: the solution is the
        // unique optimum of the strictly convex QP either way.
        let warm = self.warm && self.bounds.iter().any(|b| *b != Bound::Free);
        self.warm = false;
        if warm {
            for j in (NU..self.bounds.len()).rev() {
                self.bounds[j] = self.bounds[j - NU];
            }
        } else {
            self.bounds.fill(Bound::Free);
        }
        let rep = self.riccati.solve_box(
            &problem,
            &self.lo,
            &self.hi,
            &mut self.bounds,
            &mut self.u,
            self.cfg.max_iterations,
        );
        let (status, iterations, active_bounds) = (rep.status, rep.iterations, rep.active);
        if !status.is_usable() {
            return failed;
        }
        self.warm = true;
        let first = NU * (self.n - 1);
        let u0 = Vector4::from_fn(|i, _| self.u[first + i]);
        self.u_prev = u0;
        self.x_pred = Some(x1);
        MpcOutput {
            torque_nm: u0,
            status,
            iterations,
            active_bounds,
            predicted_next: x1,
            disturbance: self.disturbance,
        }
    }

    /// The disturbance estimate from the one-step velocity residual of the
    /// last prediction.
    fn update_disturbance(&mut self, x: &Vector6<f64>) {
        if let Some(pred) = self.x_pred
            && self.cfg.disturbance_gain > 0.0
        {
            let r: Vector3<f64> = x.fixed_rows::<3>(3) - pred.fixed_rows::<3>(3);
            let lim = self.cfg.disturbance_limit;
            self.disturbance += r * (self.cfg.disturbance_gain / self.ts_s);
            self.disturbance = self.disturbance.map(|v| v.clamp(-lim, lim));
        }
    }

    /// The whole optimal input sequence of the last step, u_k … u_{k+N−1}
    /// (4 values per step, in time order), N·m, into `out` (length ≥ 4N).
    pub fn input_sequence(&self, out: &mut [f64]) {
        let n = self.n;
        for t in 0..n.min(out.len() / NU) {
            let src = NU * (n - 1 - t);
            out[NU * t..NU * t + NU].copy_from_slice(&self.u[src..src + NU]);
        }
    }

    /// The QP that [`Self::step`] would solve now for `x` and `reference`, as a
    /// dense least-squares problem |M u − b|² with its bounds, u in time order
    /// (columns 4t..4t+3 for u_{k+t}); for a reference solver in tests and
    /// benchmarks. Uses the current disturbance estimate (without the update
    /// `step` makes first). Allocates; leaves the controller unchanged.
    pub fn dense_problem(
        &self,
        x: &Vector6<f64>,
        reference: &[PathSample],
    ) -> Option<DenseProblem> {
        let mut copy = self.clone();
        let x1 = copy.prepare(x, reference)?;
        copy.fill_condensed(&x1);
        let (m, ncol, n) = (copy.qr.rows(), copy.qr.cols(), copy.n);
        let mut mat = vec![0.0; m * ncol];
        for t in 0..n {
            for i in 0..NU {
                let src = NU * (n - 1 - t) + i;
                let dst = NU * t + i;
                mat[dst * m..dst * m + m].copy_from_slice(&copy.qr.a[src * m..src * m + m]);
            }
        }
        Some(DenseProblem {
            rows: m,
            cols: ncol,
            m: mat,
            b: copy.qr.b,
            lo: copy.lo,
            hi: copy.hi,
        })
    }

    /// Builds the model at `x` (eq. 5), discretises it (eq. 6), and predicts
    /// x̂(k+1) with the torque already sent (returned); stores A, B, the
    /// affine terms cₜ of the predictions (friction and disturbance) and the
    /// targets [pose; velocity] of z₁ … z_N (`reference[1 + t]` for z_t).
    #[allow(non_snake_case)]
    fn prepare(&mut self, x: &Vector6<f64>, reference: &[PathSample]) -> Option<Vector6<f64>> {
        let ts = self.ts_s;
        let ss = self.model.state_space(x, CoulombForm::Affine)?;
        let disc = discretise(&ss, ts)?;
        let (A, B) = (&disc.A, &disc.B);
        let Gv: Matrix3x4<f64> = ss.G.fixed_view::<3, 4>(3, 0).into_owned();
        let dv_now: Vector3<f64> = ss.d.fixed_rows::<3>(3).into_owned();
        let affine = |w: &Vector3<f64>| -> Vector6<f64> {
            let mut e = Vector6::zeros();
            e.fixed_rows_mut::<3>(0).copy_from(&(disc.Gamma2 * w));
            e.fixed_rows_mut::<3>(3).copy_from(&(disc.Gamma1 * w));
            e
        };
        // Coulomb friction: from the reference velocity (mean of the period's
        // end points) with J and M frozen at x, or at the measured velocity.
        // The reference avoids the chatter the measured velocity causes at
        // rest, where tanh(l̇/v_s) flips with every small velocity.
        let q = x.fixed_rows::<3>(0).into_owned();
        let J = self.model.jacobian(&q);
        let dyn_p = &self.model.params().dynamics;
        let vs = dyn_p.coulomb_smoothing_m_per_s;
        let fc = Vector4::from(dyn_p.coulomb_friction_n);
        let last = reference.len() - 1;
        let sample = |i: usize| &reference[i.min(last)];
        let k = self.force_per_torque;
        let preview = self.cfg.friction_preview;
        let coulomb = |i: usize| -> Vector3<f64> {
            if preview {
                let v_mid = (sample(i).qd + sample(i + 1).qd) * 0.5;
                let ld = J * v_mid;
                let f = Vector4::from_fn(|l, _| fc[l] * (ld[l] / vs).tanh());
                -(Gv * f) / k
            } else {
                dv_now
            }
        };
        // Delay: x̂(k+1) from x(k) and the torque already on its way.
        let x1 = A * x + B * self.u_prev + affine(&(coulomb(0) + self.disturbance));
        if !x1.iter().all(|v| v.is_finite()) {
            return None;
        }
        for t in 0..self.n {
            self.affine[t] = affine(&(coulomb(t + 1) + self.disturbance));
            let s = sample(t + 2);
            self.targets[t] = Vector6::new(s.q.x, s.q.y, s.q.z, s.qd.x, s.qd.y, s.qd.z);
        }
        self.disc_a = *A;
        self.disc_b = *B;
        Some(x1)
    }

    /// The predictions (eq. 10) and the stacked square-root system (eq. 12)
    /// in `self.qr`, from what [`Self::prepare`] stored and x̂(k+1) = `x1`:
    /// columns in reversed time (block r is u_{k+N−1−r}), row group r = [Qy^½
    /// rows of the pose ŷ(k+1+N−r); Qv^½ rows of its velocity; Qu^½ rows of
    /// input u_{k+N−1−r}; Qdu^½ rows of its increment], so that the matrix
    /// has a staircase profile: column block r is zero below group r, and the
    /// QR skips those rows (about half the flops of the dense QR). Allocates
    /// the system on first use.
    #[allow(non_snake_case)]
    fn fill_condensed(&mut self, x1: &Vector6<f64>) {
        let A = self.disc_a;
        let n = self.n;
        let (rows, cols) = (self.group_rows * n, NU * n);
        if self.qr.cols() != cols {
            self.qr = ProfileQr::new(rows, cols);
            // Column block r (input u_{N−1−r}) is nonzero only in row groups
            // 0..=r.
            let g = self.group_rows;
            let profile: Vec<usize> = (0..cols).map(|j| g * (j / NU + 1) - 1).collect();
            self.qr.set_profile(&profile);
        }
        // Markov parameters A^l B, l = 0..N−1 (C = I: pose and velocity).
        let mut P = self.disc_b;
        for l in 0..n {
            self.markov[l] = P;
            P = A * P;
        }
        let mut s = *x1;
        for i in 0..n {
            s = A * s + self.affine[i];
            self.free[i] = s;
        }
        let g = self.group_rows;
        let ny = self.out_rows;
        let with_du = g > ny + NU;
        self.qr.clear();
        for r in 0..n {
            let t = n - 1 - r;
            let j = n - r; // output ŷ(k+1+j)
            let row0 = g * r;
            let w = &self.targets[j - 1];
            let f = &self.free[j - 1];
            for a in 0..ny {
                let sq = self.sqrt_qy[a];
                let row = row0 + a;
                for tp in 0..j {
                    let H = &self.markov[j - 1 - tp];
                    let cb = NU * (n - 1 - tp);
                    for i in 0..NU {
                        self.qr.set(row, cb + i, sq * H[(a, i)]);
                    }
                }
                self.qr.b[row] = sq * (w[a] - f[a]);
            }
            for i in 0..NU {
                self.qr.set(row0 + ny + i, NU * r + i, self.sqrt_qu[i]);
            }
            if with_du {
                for i in 0..NU {
                    let row = row0 + ny + NU + i;
                    let sq = self.sqrt_qdu[i];
                    self.qr.set(row, NU * r + i, sq);
                    if t >= 1 {
                        self.qr.set(row, NU * (r + 1) + i, -sq);
                    } else {
                        self.qr.b[row] = sq * self.u_prev[i];
                    }
                }
            }
        }
    }
}

/// A dense least-squares problem |M u − b|² with box bounds, column-major M.
#[derive(Debug, Clone, PartialEq)]
pub struct DenseProblem {
    /// Rows of M.
    pub rows: usize,
    /// Columns of M (variables).
    pub cols: usize,
    /// M, column-major.
    pub m: Vec<f64>,
    /// b.
    pub b: Vec<f64>,
    /// Lower bounds.
    pub lo: Vec<f64>,
    /// Upper bounds.
    pub hi: Vec<f64>,
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{DMatrix, DVector, SMatrix};
    use robot::RobotParams;

    fn model() -> Mechanism {
        Mechanism::new(RobotParams::default()).expect("default parameters are valid")
    }

    fn state(q: [f64; 3], qd: [f64; 3]) -> Vector6<f64> {
        Vector6::new(q[0], q[1], q[2], qd[0], qd[1], qd[2])
    }

    /// The discretisation against expm of the augmented matrix
    /// [[F, G, d], [0, 0, 0]]·Ts (11×11).
    #[allow(non_snake_case)]
    fn check_against_expm(ss: &StateSpace, ts: f64) {
        let d = discretise(ss, ts).expect("finite model");
        let mut M = SMatrix::<f64, 11, 11>::zeros();
        M.fixed_view_mut::<6, 6>(0, 0).copy_from(&ss.F);
        M.fixed_view_mut::<6, 4>(0, 6).copy_from(&ss.G);
        M.fixed_view_mut::<6, 1>(0, 10).copy_from(&ss.d);
        let E = (M * ts).exp();
        let A = E.fixed_view::<6, 6>(0, 0).into_owned();
        let B = E.fixed_view::<6, 4>(0, 6).into_owned();
        let e = E.fixed_view::<6, 1>(0, 10).into_owned();
        assert!((A - d.A).norm() < 1e-12 * (1.0 + A.norm()), "A {}", A - d.A);
        assert!((B - d.B).norm() < 1e-12 * (1.0 + B.norm()), "B {}", B - d.B);
        assert!((e - d.e).norm() < 1e-12 * (1.0 + e.norm()), "e {}", e - d.e);
    }

    #[test]
    fn discretisation_is_the_exact_zero_order_hold() {
        let m = model();
        for x in [
            state([0.0; 3], [0.0; 3]),
            state([0.05, -0.03, 0.1], [0.1, -0.2, 0.5]),
            state([-0.1, 0.1, -0.15], [0.001, 0.0, -0.002]),
        ] {
            for form in [CoulombForm::Affine, CoulombForm::Secant] {
                let ss = m.state_space(&x, form).expect("in the workspace");
                // Secant at rest is stiff (‖F Ts‖ ≈ 7): exercises the squaring.
                for ts in [0.002, 0.02, 0.1] {
                    check_against_expm(&ss, ts);
                }
            }
        }
        assert!(
            discretise(
                &m.state_space(&state([0.0; 3], [0.0; 3]), CoulombForm::Affine)
                    .expect("home"),
                0.0
            )
            .is_none()
        );
    }

    fn reference_line(n: usize, v: f64) -> Vec<PathSample> {
        (0..n)
            .map(|k| {
                let t = k as f64 * 0.02;
                PathSample {
                    t_s: t,
                    q: Vector3::new(v * t, 0.5 * v * t, 0.0),
                    qd: Vector3::new(v, 0.5 * v, 0.0),
                    qdd: Vector3::zeros(),
                    speed_m_per_s: v * 1.25_f64.sqrt(),
                    path_accel_m_per_s2: 0.0,
                    segment: 1,
                }
            })
            .collect()
    }

    fn dense(p: &DenseProblem) -> (DMatrix<f64>, DVector<f64>) {
        (
            DMatrix::from_column_slice(p.rows, p.cols, &p.m),
            DVector::from_column_slice(&p.b),
        )
    }

    #[test]
    fn unconstrained_step_equals_the_normal_equations() {
        for cfg in [
            MpcConfig::default(),
            MpcConfig {
                qdu: [0.5; 4],
                qv: [0.0; 3],
                horizon: 7,
                ..MpcConfig::default()
            },
        ] {
            let mut mpc = Mpc::new(model(), cfg).expect("valid configuration");
            mpc.set_previous_input(Vector4::new(0.01, -0.02, 0.03, 0.0));
            let x = state([0.01, 0.0, 0.002], [0.05, 0.01, 0.0]);
            let reference = reference_line(30, 0.1);
            let problem = mpc.dense_problem(&x, &reference).expect("finite");
            let out = mpc.step(&x, &reference);
            assert_eq!(out.status, SolveStatus::Solved);
            let (m, b) = dense(&problem);
            let u_ne = (m.transpose() * &m)
                .cholesky()
                .expect("positive definite: Qu > 0")
                .solve(&(m.transpose() * &b));
            let mut u = vec![0.0; problem.cols];
            mpc.input_sequence(&mut u);
            let diff = (DVector::from_vec(u) - &u_ne).norm();
            assert!(diff < 1e-9 * (1.0 + u_ne.norm()), "{diff}");
            let first = DVector::from_column_slice(out.torque_nm.as_slice());
            assert!((first - u_ne.rows(0, 4)).norm() < 1e-9 * (1.0 + u_ne.norm()));
        }
    }

    /// The square-root Riccati recursion of the step against the condensed
    /// square-root QR of eq. (12) (the step's solver before the recursion;
    /// still what [`Mpc::dense_problem`] builds) on the same data: states on
    /// and off the path, with and without velocity and Δu rows, horizons 1 to
    /// 100.
    #[test]
    fn riccati_step_equals_the_condensed_qr() {
        let configs = [
            MpcConfig::default(),
            MpcConfig {
                qdu: [0.5, 1.0, 2.0, 0.7],
                ..MpcConfig::default()
            },
            MpcConfig {
                qv: [0.0; 3],
                ..MpcConfig::default()
            },
            MpcConfig {
                qv: [0.0; 3],
                qdu: [0.5; 4],
                horizon: 7,
                ..MpcConfig::default()
            },
            MpcConfig {
                horizon: 1,
                ..MpcConfig::default()
            },
            MpcConfig {
                horizon: 100,
                ts: Duration::from_millis(2),
                ..MpcConfig::default()
            },
        ];
        let states = [
            state([0.0; 3], [0.0; 3]),
            state([0.01, 0.0, 0.002], [0.05, 0.01, 0.0]),
            state([-0.08, 0.06, -0.1], [-0.02, 0.03, 0.1]),
        ];
        let reference = reference_line(150, 0.1);
        for cfg in configs {
            for x in &states {
                // Limits out of reach: the unconstrained optimum is compared.
                let cfg = MpcConfig {
                    torque_limit_nm: [1e3; 4],
                    ..cfg.clone()
                };
                let mut mpc = Mpc::new(model(), cfg.clone()).expect("valid configuration");
                mpc.set_previous_input(Vector4::new(0.01, -0.02, 0.03, 0.0));
                mpc.set_disturbance(Vector3::new(0.01, -0.02, 0.005));
                let x1 = mpc.prepare(x, &reference).expect("finite");
                mpc.fill_condensed(&x1);
                assert!(mpc.qr.factor());
                let mut u_qr = vec![0.0; mpc.qr.cols()];
                assert!(mpc.qr.solve(&mut u_qr));
                let out = mpc.step(x, &reference);
                assert_eq!(out.status, SolveStatus::Solved, "{cfg:?}");
                let scale = 1.0 + u_qr.iter().fold(0.0_f64, |a, v| a.max(v.abs()));
                let diff = mpc
                    .u
                    .iter()
                    .zip(&u_qr)
                    .fold(0.0_f64, |a, (p, q)| a.max((p - q).abs()));
                assert!(
                    diff <= 1e-9 * scale,
                    "N = {}: max difference {diff} (scale {scale})",
                    cfg.horizon
                );
                assert_eq!(out.predicted_next, x1);
            }
        }
    }

    /// A demanding reference (a step of 5 mm) with tight limits makes the
    /// torque limits active over several moves.
    fn constrained() -> (Mpc, Vector6<f64>, Vec<PathSample>) {
        let cfg = MpcConfig {
            torque_limit_nm: [0.2, 0.25, 0.2, 0.3],
            ..MpcConfig::default()
        };
        let mpc = Mpc::new(model(), cfg).expect("valid configuration");
        let x = state([0.0; 3], [0.0; 3]);
        let mut reference = reference_line(30, 0.0);
        for s in reference.iter_mut().skip(1) {
            s.q = Vector3::new(0.005, -0.003, 0.01);
        }
        (mpc, x, reference)
    }

    #[test]
    fn constrained_step_satisfies_limits_and_kkt() {
        let (mut mpc, x, reference) = constrained();
        let problem = mpc.dense_problem(&x, &reference).expect("finite");
        let out = mpc.step(&x, &reference);
        assert_eq!(out.status, SolveStatus::Limited);
        assert!(out.active_bounds > 0);
        let mut u = vec![0.0; problem.cols];
        mpc.input_sequence(&mut u);
        let (m, b) = dense(&problem);
        let uv = DVector::from_vec(u.clone());
        let g = m.transpose() * (&m * &uv - &b);
        let scale = 1e-8 * (1.0 + m.norm() * b.norm());
        let mut active = 0;
        for i in 0..u.len() {
            assert!(u[i] >= problem.lo[i] - 1e-12 && u[i] <= problem.hi[i] + 1e-12);
            if (u[i] - problem.hi[i]).abs() < 1e-12 {
                active += 1;
                assert!(g[i] <= scale, "upper {i}: {}", g[i]);
            } else if (u[i] - problem.lo[i]).abs() < 1e-12 {
                active += 1;
                assert!(g[i] >= -scale, "lower {i}: {}", g[i]);
            } else {
                assert!(g[i].abs() <= scale, "free {i}: {}", g[i]);
            }
        }
        assert_eq!(active, out.active_bounds);
        // The unconstrained optimum clipped is not the constrained optimum.
        let u_unc = (m.transpose() * &m)
            .cholesky()
            .expect("positive definite")
            .solve(&(m.transpose() * &b));
        let clipped =
            DVector::from_fn(u.len(), |i, _| u_unc[i].clamp(problem.lo[i], problem.hi[i]));
        let cost = |v: &DVector<f64>| (&m * v - &b).norm_squared();
        assert!(cost(&uv) < cost(&clipped));
    }

    #[test]
    #[allow(non_snake_case)]
    fn constrained_step_agrees_with_clarabel() {
        use clarabel::algebra::CscMatrix;
        use clarabel::solver::{
            DefaultSettingsBuilder, DefaultSolver, IPSolver, NonnegativeConeT, SolverStatus,
        };
        let (mut mpc, x, reference) = constrained();
        let p = mpc.dense_problem(&x, &reference).expect("finite");
        let _ = mpc.step(&x, &reference);
        let mut u = vec![0.0; p.cols];
        mpc.input_sequence(&mut u);
        let (m, b) = dense(&p);
        let h = m.transpose() * &m;
        let q = -(m.transpose() * &b);
        let n = p.cols;
        // P: upper triangle of MᵀM, column by column.
        let (mut colptr, mut rowval, mut nzval) = (vec![0], Vec::new(), Vec::new());
        for j in 0..n {
            for i in 0..=j {
                rowval.push(i);
                nzval.push(h[(i, j)]);
            }
            colptr.push(rowval.len());
        }
        let P = CscMatrix::new(n, n, colptr, rowval, nzval);
        // [I; −I] u ≤ [hi; −lo].
        let (mut colptr, mut rowval, mut nzval) = (vec![0], Vec::new(), Vec::new());
        for j in 0..n {
            rowval.extend([j, n + j]);
            nzval.extend([1.0, -1.0]);
            colptr.push(rowval.len());
        }
        let A = CscMatrix::new(2 * n, n, colptr, rowval, nzval);
        let bc: Vec<f64> =
            p.hi.iter()
                .copied()
                .chain(p.lo.iter().map(|v| -v))
                .collect();
        let settings = DefaultSettingsBuilder::default()
            .verbose(false)
            .build()
            .expect("valid settings");
        let mut solver = DefaultSolver::new(
            &P,
            q.as_slice(),
            &A,
            &bc,
            &[NonnegativeConeT(2 * n)],
            settings,
        )
        .expect("valid problem");
        solver.solve();
        assert_eq!(solver.solution.status, SolverStatus::Solved);
        let ref_u = DVector::from_vec(solver.solution.x.clone());
        let ours = DVector::from_vec(u);
        let diff = (&ours - &ref_u).amax();
        assert!(diff < 1e-5 * (1.0 + ref_u.amax()), "max difference {diff}");
        let cost = |v: &DVector<f64>| (&m * v - &b).norm_squared();
        assert!(cost(&ours) <= cost(&ref_u) * (1.0 + 1e-9) + 1e-12);
    }

    /// The constrained optimum as the step computed it before the Riccati
    /// active set: the condensed square-root QR of eq. (12), then the bounded
    /// least squares on its triangle from the clipped unconstrained optimum,
    /// here run to convergence. For the state `mpc` would step at `x` now;
    /// leaves `mpc` unchanged. The moves in the layout of `Mpc::u`.
    fn condensed_solution(
        mpc: &Mpc,
        x: &Vector6<f64>,
        reference: &[PathSample],
    ) -> (Vec<f64>, crate::lsq::BoxLsqReport) {
        let mut c = mpc.clone();
        c.update_disturbance(x);
        let x1 = c.prepare(x, reference).expect("finite");
        c.fill_condensed(&x1);
        assert!(c.qr.factor());
        let cols = c.qr.cols();
        let mut bl = crate::lsq::BoxLsq::new(cols);
        c.qr.triangle(&mut bl.r, &mut bl.c);
        let mut u = vec![0.0; cols];
        assert!(c.qr.solve(&mut u));
        let rep = bl.solve(&c.lo, &c.hi, &mut u, 100_000);
        assert!(
            matches!(rep.status, SolveStatus::Solved | SolveStatus::Limited),
            "{rep:?}"
        );
        (u, rep)
    }

    fn assert_same_moves(ours: &[f64], reference: &[f64], what: &str) {
        let scale = 1.0 + reference.iter().fold(0.0_f64, |a, v| a.max(v.abs()));
        let diff = ours
            .iter()
            .zip(reference)
            .fold(0.0_f64, |a, (p, q)| a.max((p - q).abs()));
        assert!(
            diff <= 1e-9 * scale,
            "{what}: max difference {diff} (scale {scale})"
        );
    }

    fn step_reference(n: usize) -> Vec<PathSample> {
        let mut reference = reference_line(n, 0.0);
        for s in reference.iter_mut().skip(1) {
            s.q = Vector3::new(0.005, -0.003, 0.01);
        }
        reference
    }

    /// Tight limits, and an iteration limit the old solver never reaches
    /// here (without velocity rows it needs 52 iterations at rest).
    fn tight(cfg: MpcConfig) -> MpcConfig {
        MpcConfig {
            torque_limit_nm: [0.2, 0.25, 0.2, 0.3],
            max_iterations: 1000,
            ..cfg
        }
    }

    /// The step (Riccati recursion, active set on Riccati sub-problems) against
    /// the condensed QR with the bounded least squares on its factor: the same
    /// moves to 1e-9, constrained (N = 10 and N = 50 at Ts = 2 ms, with and
    /// without velocity and Δu rows, at rest and near it) and unconstrained.
    #[test]
    fn constrained_step_equals_the_condensed_box_solve() {
        let fast = MpcConfig {
            horizon: 50,
            ts: Duration::from_millis(2),
            ..MpcConfig::default()
        };
        let configs = [
            tight(MpcConfig::default()),
            tight(MpcConfig {
                qdu: [0.5, 1.0, 2.0, 0.7],
                ..MpcConfig::default()
            }),
            tight(MpcConfig {
                qv: [0.0; 3],
                ..MpcConfig::default()
            }),
            tight(fast.clone()),
            tight(MpcConfig {
                qdu: [0.5; 4],
                ..fast.clone()
            }),
            MpcConfig {
                torque_limit_nm: [0.02; 4],
                qdu: [1.0; 4],
                max_iterations: 1000,
                ..MpcConfig::default()
            },
            // Default limits: the unconstrained optimum.
            MpcConfig::default(),
            fast,
        ];
        let states = [
            state([0.0; 3], [0.0; 3]),
            state([1e-4, -2e-4, 1e-4], [2e-3, -1e-3, 0.0]),
            state([-2e-4, 1e-4, -2e-4], [-1e-3, 2e-3, 1e-3]),
        ];
        let (mut limited, mut solved) = (0, 0);
        for cfg in configs {
            let reference = step_reference(cfg.horizon + 3);
            for x in &states {
                let mut mpc = Mpc::new(model(), cfg.clone()).expect("valid configuration");
                mpc.set_previous_input(Vector4::new(0.01, -0.02, 0.03, 0.0));
                let (u_old, rep) = condensed_solution(&mpc, x, &reference);
                let out = mpc.step(x, &reference);
                assert_eq!(out.status, rep.status, "{cfg:?}");
                assert_eq!(out.active_bounds, rep.active, "{cfg:?}");
                assert_same_moves(&mpc.u, &u_old, &format!("N = {}", cfg.horizon));
                match out.status {
                    SolveStatus::Limited => limited += 1,
                    _ => solved += 1,
                }
            }
        }
        assert!(
            limited >= 15 && solved >= 3,
            "{limited} limited, {solved} solved"
        );
    }

    /// The warm start (the last step's active set, shifted) gives the same
    /// moves as a cold start and as the condensed solve along a step response
    /// in the loop, and so does a wrong active set put in its place, whether
    /// the optimum is constrained or not; the warm start saves iterations.
    #[test]
    fn warm_start_reaches_the_optimum_from_a_wrong_active_set() {
        let wrong_sets: [fn(usize, Bound) -> Bound; 3] = [
            // Every input at its upper bound.
            |_, _| Bound::Upper,
            // The opposite bounds, and the free inputs bound.
            |j, b| match b {
                Bound::Upper => Bound::Lower,
                Bound::Lower => Bound::Upper,
                Bound::Free if j % 2 == 0 => Bound::Lower,
                Bound::Free => Bound::Free,
            },
            // Only the last move bound.
            |j, _| if j < NU { Bound::Lower } else { Bound::Free },
        ];
        for cfg in [
            tight(MpcConfig {
                horizon: 50,
                ts: Duration::from_millis(2),
                ..MpcConfig::default()
            }),
            tight(MpcConfig {
                qdu: [0.5; 4],
                horizon: 30,
                ts: Duration::from_millis(5),
                ..MpcConfig::default()
            }),
        ] {
            let reference = step_reference(cfg.horizon + 40);
            let mut mpc = Mpc::new(model(), cfg.clone()).expect("valid configuration");
            let mut x = state([0.0; 3], [0.0; 3]);
            let (mut warm_iterations, mut cold_iterations, mut limited) = (0, 0, 0);
            for k in 0..30 {
                let r = &reference[k.min(1)..];
                let (u_old, _) = condensed_solution(&mpc, &x, r);
                let mut cold = mpc.clone();
                cold.warm = false;
                let wrong: Vec<Mpc> = wrong_sets
                    .iter()
                    .map(|set| {
                        let mut m = mpc.clone();
                        for (j, b) in m.bounds.iter_mut().enumerate() {
                            *b = set(j, *b);
                        }
                        m.warm = true;
                        m
                    })
                    .collect();
                let out = mpc.step(&x, r);
                let out_cold = cold.step(&x, r);
                assert_eq!(out.status, out_cold.status, "k = {k}");
                assert_same_moves(&mpc.u, &u_old, &format!("warm, k = {k}"));
                assert_same_moves(&cold.u, &u_old, &format!("cold, k = {k}"));
                for (i, mut m) in wrong.into_iter().enumerate() {
                    let out_wrong = m.step(&x, r);
                    assert_eq!(out_wrong.status, out.status, "wrong set {i}, k = {k}");
                    assert_eq!(out_wrong.active_bounds, out.active_bounds);
                    assert_same_moves(&m.u, &u_old, &format!("wrong set {i}, k = {k}"));
                }
                if out.status == SolveStatus::Limited {
                    limited += 1;
                }
                warm_iterations += out.iterations;
                cold_iterations += out_cold.iterations;
                x = out.predicted_next;
            }
            assert!(limited >= 3, "{limited} limited steps");
            assert!(
                warm_iterations < cold_iterations,
                "warm {warm_iterations}, cold {cold_iterations}"
            );
        }
    }

    /// With no iterations allowed beyond the start the step says so, and its
    /// moves (the clipped start) are inside the limits.
    #[test]
    fn iteration_limit_returns_a_feasible_move() {
        let cfg = MpcConfig {
            max_iterations: 0,
            ..tight(MpcConfig {
                horizon: 50,
                ts: Duration::from_millis(2),
                ..MpcConfig::default()
            })
        };
        let reference = step_reference(60);
        let x = state([0.0; 3], [0.0; 3]);
        let mut mpc = Mpc::new(model(), cfg).expect("valid configuration");
        let out = mpc.step(&x, &reference);
        assert_eq!(out.status, SolveStatus::IterationLimit);
        assert_eq!(out.iterations, 0);
        for (j, u) in mpc.u.iter().enumerate() {
            assert!(*u >= mpc.lo[j] && *u <= mpc.hi[j], "{j}: {u}");
        }
    }

    #[test]
    fn failures_are_statuses() {
        let mut mpc = Mpc::new(model(), MpcConfig::default()).expect("valid configuration");
        let reference = reference_line(3, 0.0);
        let x = state([f64::NAN, 0.0, 0.0], [0.0; 3]);
        assert_eq!(mpc.step(&x, &reference).status, SolveStatus::Failed);
        assert_eq!(
            mpc.step(&state([0.0; 3], [0.0; 3]), &[]).status,
            SolveStatus::Failed
        );
        // A short reference is padded: still solves.
        let out = mpc.step(&state([0.0; 3], [0.0; 3]), &reference);
        assert_eq!(out.status, SolveStatus::Solved);
        assert!(out.torque_nm.norm() < 1e-9);
    }

    #[test]
    fn bad_configurations_are_errors() {
        let m = model();
        let bad = [
            MpcConfig {
                horizon: 0,
                ..MpcConfig::default()
            },
            MpcConfig {
                ts: Duration::ZERO,
                ..MpcConfig::default()
            },
            MpcConfig {
                qu: [0.0; 4],
                ..MpcConfig::default()
            },
            MpcConfig {
                qy: [f64::NAN, 1.0, 1.0],
                ..MpcConfig::default()
            },
            MpcConfig {
                torque_limit_nm: [1.0, 1.0, -1.0, 1.0],
                ..MpcConfig::default()
            },
            MpcConfig {
                disturbance_gain: 2.0,
                ..MpcConfig::default()
            },
        ];
        for cfg in bad {
            assert!(Mpc::new(m.clone(), cfg).is_err());
        }
    }
}
