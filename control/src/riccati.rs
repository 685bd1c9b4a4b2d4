//! The MPC problem solved by a square-root backward Riccati recursion: the
//! same optimum as the condensed least-squares problem of paper eq. (12),
//! found stage by stage with small Householder QRs instead of one QR of the
//! stacked (N·rows)×(4N) matrix, so the cost grows with N, not N³ (the
//! horizons that keep the paper's preview time at Ts = 2 ms are then
//! affordable). The torque limits are handled by an active set whose
//! sub-problems (some inputs fixed at a bound) are solved by the same
//! recursion, so the constrained solve stays linear in N as well.
//!
//! The problem (with z₀ = x̂(k+1) given):
//!
//! min Σₜ₌₁ᴺ |W_y (zₜ − rₜ)|² + Σₜ₌₀ᴺ⁻¹ |W_u uₜ|² + |W_Δu (uₜ − uₜ₋₁)|²
//! subject to zₜ₊₁ = A zₜ + B uₜ + cₜ, u₋₁ given, lo ≤ u ≤ hi.
//!
//! With Δu weights the state is augmented by the previous input,
//! z̃ = [z; uₜ₋₁], so the recursion carries a 10×10 factor instead of 6×6. The
//! cost-to-go is kept as |Sₜ z̃ − sₜ|² (plus a constant) with Sₜ upper
//! triangular. Stage t stacks, for the free inputs u_F of the stage (an input
//! fixed at a bound moves to the right-hand side, and its W_u row, then
//! constant, is dropped):
//!
//! ```text
//! [ W_u,F              0                 | 0                       ]  head rows
//! [ S_{t+1}·(∂z̃'/∂u_F) S_{t+1}·(∂z̃'/∂z̃) | s_{t+1} − S_{t+1}·c̃ₜ   ]
//! [ W_Δu,F             [0, −W_Δu]        | −W_Δu,B u_B             ]  (with Δu)
//! [ 0                  [W_y, 0]          | W_y rₜ                  ]  (t ≥ 1)
//! ```
//!
//! (c̃ₜ includes the fixed inputs' contribution) and triangularises it, input
//! columns first: the head rows give the feedback
//! u_F = R_uu⁻¹(ρ_u − R_uz z̃ₜ), the next rows the new factor Sₜ. The row
//! order makes each reflection touch only the rows that can be nonzero: the
//! reflection of input column k mixes its own head row (W_u diagonal, the
//! other head rows are zero in that column) with the S and Δu rows; the
//! reflection of state column j mixes the remaining S and Δu rows with the
//! first j + 1 W_y rows (W_y row a is zero left of column a until the
//! reflection of column a fills it). A forward pass from z̃₀ yields the moves.
//! No normal equations are formed, and nothing allocates after
//! [`SqrtRiccati::new`]; the stage matrix is a fixed-size array (sized for
//! the largest layout), so every reflection works on a window of a length
//! known at compile time.
//!
//! The torque limits: [`SqrtRiccati::solve_box`], a primal active set whose
//! sub-problems are such recursions. Within one step A, B, cₜ and rₜ are
//! fixed, so a sub-problem whose fixed inputs differ from the last one's
//! only in stages ≤ t₀ restarts the recursion at t₀ from the stored cost-to-go
//! of stage t₀ + 1. Every stage's factor depends on A and B, which the MPC
//! re-linearises at the measured state every period (paper §4.3), so nothing
//! numerical is carried from one step to the next; only the active set of
//! the torque limits is (by the caller), and it only chooses the starting
//! point of the iteration, not its result.

// Index loops mirror the matrix formulas and index several arrays at once.
#![allow(clippy::needless_range_loop)]

use nalgebra::{Matrix6, Matrix6x4, Vector4, Vector6};

use crate::lsq::{Bound, BoxLsqReport, SolveStatus};

/// Inputs per stage.
const NU: usize = 4;
/// States of the model (pose and velocity).
const NX: usize = 6;
/// Largest augmented state (with Δu weights).
const NZ_MAX: usize = NX + NU;
/// Largest number of weighted outputs (pose and velocity).
const NY_MAX: usize = 6;
/// Rows of the stage buffer: NU head rows, NZ rows of S·[∂u ∂z], NU Δu rows,
/// NY W_y rows, then zero rows so that every reflection can use a window of
/// the same length (NZ + Δu rows) below its diagonal.
const ROWS: usize = NU + NZ_MAX + NZ_MAX + NU;
/// Columns of the stage buffer: NU input columns, the state columns from
/// column NU, the right-hand side at column NU + NZ.
const COLS: usize = NU + NZ_MAX + 1;
/// Halvings of the projected search before its last candidate, the first
/// bound met.
const MAX_PROJECTIONS: u32 = 6;

/// The first rows of one triangularised stage: [R_uu R_uz | ρ_u], by column
/// in the stage buffer's layout (R_uu in columns 0..nf, R_uz in NU..NU+nz,
/// ρ_u in column NU + nz), rows 0..nf.
#[derive(Debug, Clone, Copy)]
struct Gain {
    r: [[f64; NU]; COLS],
    /// Free inputs of the stage.
    nf: usize,
    /// The input component of each free column.
    free: [usize; NU],
    /// The fixed inputs' values (unused for free components).
    fixed: [f64; NU],
    /// Which inputs were fixed, and where, when the gain was computed.
    pattern: [Bound; NU],
}

/// The cost-to-go |Sₜ z̃ − sₜ|² after stage t, by column (upper triangle).
#[derive(Debug, Clone, Copy)]
struct CostToGo {
    s: [[f64; NZ_MAX]; NZ_MAX],
    sv: [f64; NZ_MAX],
}

impl Gain {
    const ZERO: Self = Self {
        r: [[0.0; NU]; COLS],
        nf: 0,
        free: [0; NU],
        fixed: [0.0; NU],
        pattern: [Bound::Free; NU],
    };
}

/// Workspace of the square-root Riccati solver for one horizon and weight
/// layout.
#[derive(Debug, Clone)]
pub struct SqrtRiccati {
    n: usize,
    /// Output rows of W_y (3: pose only, 6: pose and velocity).
    ny: usize,
    with_du: bool,
    gains: Vec<Gain>,
    /// Sₜ, sₜ for t = 0..N−1, as the backward pass left them.
    cost: Vec<CostToGo>,
    /// The gains and cost-to-go of stages `valid_from..N` belong to the
    /// current problem (N: none), with the fixed inputs of their `pattern`.
    valid_from: usize,
    /// States z₀ … z_N of the last forward simulation (for the gradient).
    traj: Vec<Vector6<f64>>,
    /// Sub-problem solution of the active set (reversed-time layout).
    trial: Vec<f64>,
    /// Gradient of the criterion (reversed-time layout).
    grad: Vec<f64>,
    /// The stage matrix, by column (every entry a stage reads is written by
    /// that stage first).
    stage: Box<[[f64; ROWS]; COLS]>,
    /// Candidates of the projected search (reversed-time layout).
    cand: Vec<f64>,
    /// The working set of the clipping candidate.
    cand_state: Vec<Bound>,
}

/// The data of one solve.
#[allow(non_snake_case)]
#[derive(Debug, Clone, Copy)]
pub struct RiccatiProblem<'a> {
    /// State transition of the discretised model.
    pub A: &'a Matrix6<f64>,
    /// Input matrix.
    pub B: &'a Matrix6x4<f64>,
    /// Affine terms cₜ, t = 0..N−1 (length ≥ N).
    pub c: &'a [Vector6<f64>],
    /// References rₜ for z₁ … z_N: `r[t − 1]` (length ≥ N).
    pub r: &'a [Vector6<f64>],
    /// √ of the output weights (the first `ny` are used).
    pub wy: &'a [f64; 6],
    /// √ of the input weights.
    pub wu: &'a [f64; 4],
    /// √ of the increment weights (used only when built with Δu).
    pub wdu: &'a [f64; 4],
    /// z₀ = x̂(k+1).
    pub z0: &'a Vector6<f64>,
    /// u₋₁, the input already sent.
    pub u_prev: &'a Vector4<f64>,
}

/// Which inputs are fixed, and at which value: variable j (reversed-time
/// layout, u_t at `NU·(N−1−t)..`) is fixed at `lo[j]` or `hi[j]` when its
/// state is a bound.
#[derive(Debug, Clone, Copy)]
struct Fixed<'a> {
    state: &'a [Bound],
    lo: &'a [f64],
    hi: &'a [f64],
}

/// Bounds to clip the forward pass to, and the state that records it.
#[derive(Debug)]
struct Clip<'a> {
    state: &'a mut [Bound],
    lo: &'a [f64],
    hi: &'a [f64],
}

impl Fixed<'_> {
    #[inline]
    fn value(&self, j: usize) -> Option<f64> {
        match self.state[j] {
            Bound::Free => None,
            Bound::Lower => Some(self.lo[j]),
            Bound::Upper => Some(self.hi[j]),
        }
    }
}

impl SqrtRiccati {
    /// Storage for horizon `n`, `ny` weighted outputs (3 or 6) and with or
    /// without Δu weights.
    pub fn new(n: usize, ny: usize, with_du: bool) -> Self {
        Self {
            n,
            ny: ny.min(NY_MAX),
            with_du,
            gains: vec![Gain::ZERO; n],
            cost: vec![
                CostToGo {
                    s: [[0.0; NZ_MAX]; NZ_MAX],
                    sv: [0.0; NZ_MAX],
                };
                n
            ],
            valid_from: n,
            traj: vec![Vector6::zeros(); n + 1],
            trial: vec![0.0; NU * n],
            grad: vec![0.0; NU * n],
            cand: vec![0.0; NU * n],
            cand_state: vec![Bound::Free; NU * n],
            stage: Box::new([[0.0; ROWS]; COLS]),
        }
    }

    /// Solves the unconstrained problem; the moves go to `u` in the MPC's
    /// reversed-time layout (u_t at `NU·(N−1−t)..`), length ≥ NU·N. Returns
    /// false on non-finite data or a singular input block (impossible with
    /// W_u > 0 and finite data).
    pub fn solve(&mut self, p: &RiccatiProblem<'_>, u: &mut [f64]) -> bool {
        self.valid_from = self.n;
        self.solve_fixed(p, None, false, u).is_some()
    }

    /// The minimum with the inputs that `bounds` (state, lo, hi) marks bound
    /// held at their bounds (all free for `None`), into `u`; with `clip`, the
    /// forward pass clips and marks (see [`Self::forward`]) and the result
    /// says whether it did. `None` on bad data.
    fn solve_fixed(
        &mut self,
        p: &RiccatiProblem<'_>,
        bounds: Option<(&mut [Bound], &[f64], &[f64])>,
        clip: bool,
        u: &mut [f64],
    ) -> Option<bool> {
        let n = self.n;
        if p.c.len() < n || p.r.len() < n || u.len() < NU * n {
            return None;
        }
        if let Some((state, lo, hi)) = &bounds
            && (state.len() < NU * n || lo.len() < NU * n || hi.len() < NU * n)
        {
            return None;
        }
        let fixed = bounds
            .as_ref()
            .map(|(state, lo, hi)| Fixed { state, lo, hi });
        let ok = match (self.with_du, self.ny) {
            (false, 3) => self.backward::<NX, 3>(p, fixed),
            (false, _) => self.backward::<NX, 6>(p, fixed),
            (true, 3) => self.backward::<NZ_MAX, 3>(p, fixed),
            (true, _) => self.backward::<NZ_MAX, 6>(p, fixed),
        };
        if !ok {
            return None;
        }
        let clip = bounds
            .filter(|_| clip)
            .map(|(state, lo, hi)| Clip { state, lo, hi });
        if self.with_du {
            self.forward::<NZ_MAX>(p, u, clip)
        } else {
            self.forward::<NX>(p, u, clip)
        }
    }

    /// The backward recursion for augmented state size NZ (6, or 10 with Δu)
    /// and NY weighted outputs; the stage gains go to `self.gains`.
    ///
    /// Stage t depends on the stages after it (through S_{t+1}, s_{t+1}) and
    /// on its own fixed inputs only, and A, B, cₜ, rₜ are the same for every
    /// sub-problem of one step. So when an active-set iteration changes the
    /// fixed inputs of stages ≤ t₀ only, the recursion restarts at t₀ from
    /// the stored S_{t₀+1}, s_{t₀+1}: the stages after t₀ would be recomputed
    /// from identical data to identical results. (Across steps nothing is
    /// reused: A and B change with the state.)
    fn backward<const NZ: usize, const NY: usize>(
        &mut self,
        p: &RiccatiProblem<'_>,
        fixed: Option<Fixed<'_>>,
    ) -> bool {
        let n = self.n;
        let du = NZ - NX; // Δu rows: 0 or NU
        let dense_end = NU + NZ + du; // end of the S and Δu rows
        let rhs = NU + NZ;
        let pattern = |t: usize| {
            let j = NU * (n - 1 - t);
            match fixed {
                Some(f) => [f.state[j], f.state[j + 1], f.state[j + 2], f.state[j + 3]],
                None => [Bound::Free; NU],
            }
        };
        // The last stage to recompute.
        let mut start = self.valid_from.checked_sub(1);
        for t in (self.valid_from..n).rev() {
            if self.gains[t].pattern != pattern(t) {
                start = Some(t);
                break;
            }
        }
        let Some(start) = start else {
            return true;
        };
        // S_{t+1} by column (upper triangle used), and s_{t+1}: the terminal
        // cost-to-go |W_y (z_N − r_N)|², or the stored one.
        let mut s = [[0.0; NZ_MAX]; NZ_MAX];
        let mut sv = [0.0; NZ_MAX];
        if start + 1 < n {
            s = self.cost[start + 1].s;
            sv = self.cost[start + 1].sv;
        } else {
            for a in 0..NY {
                s[a][a] = p.wy[a];
                sv[a] = p.wy[a] * p.r[n - 1][a];
            }
        }
        // Until the recursion is through, no stage is valid.
        self.valid_from = n;
        let st = &mut *self.stage;
        // Rows a stage can touch: the head, S and Δu rows and the window of
        // the last state column.
        let used = NU + NZ + NZ + du;
        // Columns of A that are unit vectors (the pose columns of
        // [[I, Γ₁], [0, E]]): S·A there is a column of S, exactly.
        let mut unit = [None; NX];
        for (jz, u) in unit.iter_mut().enumerate() {
            let col = p.A.column(jz);
            let ones = col.iter().position(|v| *v != 0.0);
            if let Some(q) = ones
                && col[q] == 1.0
                && col.iter().skip(q + 1).all(|v| *v == 0.0)
            {
                *u = Some(q);
            }
        }
        for t in (0..=start).rev() {
            let gain = &mut self.gains[t];
            gain.pattern = pattern(t);
            // Free and fixed inputs of this stage.
            let mut nf = 0;
            let mut is_fixed = [false; NU];
            for i in 0..NU {
                let j = NU * (n - 1 - t) + i;
                match fixed.and_then(|f| f.value(j)) {
                    Some(v) => {
                        is_fixed[i] = true;
                        gain.fixed[i] = v;
                    }
                    None => {
                        gain.free[nf] = i;
                        nf += 1;
                    }
                }
            }
            gain.nf = nf;
            // S·∂z̃'/∂u for every component: ∂z̃'/∂u = [B; I (with Δu)]. S is
            // stored with exact zeros below its diagonal, so the products run
            // over whole columns (constant lengths, no branches).
            let mut sb = [[0.0; NZ_MAX]; NU];
            for (i, sbi) in sb.iter_mut().enumerate() {
                for q in 0..NX {
                    let bq = p.B[(q, i)];
                    for a in 0..NZ {
                        sbi[a] += s[q][a] * bq;
                    }
                }
                if du > 0 {
                    let q = NX + i;
                    for a in 0..NZ {
                        sbi[a] += s[q][a];
                    }
                }
            }
            // Input columns (free components only).
            for k in 0..nf {
                let i = gain.free[k];
                let col = &mut st[k];
                col[..NU].fill(0.0);
                col[k] = p.wu[i];
                col[NU..NU + NZ].copy_from_slice(&sb[i][..NZ]);
                if du > 0 {
                    col[NU + NZ..dense_end].fill(0.0);
                    col[NU + NZ + i] = p.wdu[i];
                }
            }
            // State columns: S·∂z̃'/∂z̃ = S·[[A, 0], [0, 0]], the Δu rows'
            // −W_Δu on u₋, the W_y rows (t ≥ 1; z₀ is given).
            let with_y = t >= 1;
            for jz in 0..NZ {
                let col = &mut st[NU + jz];
                col[..used].fill(0.0);
                if jz < NX
                    && let Some(q) = unit[jz]
                {
                    col[NU..NU + q + 1].copy_from_slice(&s[q][..=q]);
                    if with_y && jz < NY {
                        col[dense_end + jz] = p.wy[jz];
                    }
                } else if jz < NX {
                    for q in 0..NX {
                        let aq = p.A[(q, jz)];
                        for a in 0..NZ {
                            col[NU + a] += s[q][a] * aq;
                        }
                    }
                    if with_y && jz < NY {
                        col[dense_end + jz] = p.wy[jz];
                    }
                } else {
                    let i = jz - NX;
                    col[NU + NZ + i] = -p.wdu[i];
                }
            }
            // Right-hand side: s − S c̃ with the fixed inputs moved over.
            {
                let col = &mut st[rhs];
                col[..used].fill(0.0);
                col[NU..NU + NZ].copy_from_slice(&sv[..NZ]);
                let c = &p.c[t];
                for q in 0..NX {
                    let cq = c[q];
                    for a in 0..NZ {
                        col[NU + a] -= s[q][a] * cq;
                    }
                }
                for i in 0..NU {
                    if is_fixed[i] {
                        let v = gain.fixed[i];
                        for a in 0..NZ {
                            col[NU + a] -= sb[i][a] * v;
                        }
                        if du > 0 {
                            col[NU + NZ + i] = -p.wdu[i] * v;
                        }
                    }
                }
                if with_y {
                    let r = &p.r[t - 1];
                    for a in 0..NY {
                        col[dense_end + a] = p.wy[a] * r[a];
                    }
                }
            }
            // Input columns: head row k with the S and Δu rows.
            for k in 0..nf {
                if !reflect::<NZ>(st, k, k, NU, k + 1..nf, NU..rhs + 1) {
                    return false;
                }
            }
            // State columns: the remaining S and Δu rows with the W_y rows
            // filled so far (the window of the same length reaches at least
            // as far; the rows beyond are zero in this column).
            for jz in 0..NZ {
                let c = NU + jz;
                if !reflect::<NZ>(st, c, c, c + 1, 0..0, c + 1..rhs + 1) {
                    return false;
                }
            }
            // Keep [R_uu R_uz | ρ_u] of this stage.
            for c in (0..nf).chain(NU..rhs + 1) {
                gain.r[c][..nf].copy_from_slice(&st[c][..nf]);
            }
            // The new factor S_t and s_t: rows and columns NU..NU+NZ.
            for q in 0..NZ {
                s[q][..=q].copy_from_slice(&st[NU + q][NU..NU + q + 1]);
            }
            sv[..NZ].copy_from_slice(&st[rhs][NU..NU + NZ]);
            let cost = &mut self.cost[t];
            for q in 0..NZ {
                cost.s[q][..=q].copy_from_slice(&s[q][..=q]);
            }
            cost.sv[..NZ].copy_from_slice(&sv[..NZ]);
        }
        self.valid_from = 0;
        true
    }

    /// The forward pass from z̃₀ with the gains of [`Self::backward`]: the
    /// moves into `u` (reversed-time layout), the states into `self.traj`.
    /// With `clip`, a free input beyond its bound is clipped there, marked
    /// bound in the state, and the states propagate with the clipped move
    /// (the later stages' feedback then sees the lag, so a saturated phase of
    /// many periods is found in one pass). Returns whether anything was
    /// clipped, `None` on non-finite data or a singular R_uu.
    fn forward<const NZ: usize>(
        &mut self,
        p: &RiccatiProblem<'_>,
        u: &mut [f64],
        mut clip: Option<Clip<'_>>,
    ) -> Option<bool> {
        let n = self.n;
        let rhs = NU + NZ;
        let mut z = [0.0; NZ_MAX];
        z[..NX].copy_from_slice(p.z0.as_slice());
        if NZ > NX {
            z[NX..NZ].copy_from_slice(p.u_prev.as_slice());
        }
        self.traj[0] = *p.z0;
        let mut clipped = false;
        for t in 0..n {
            let g = &self.gains[t];
            let nf = g.nf;
            let dst = NU * (n - 1 - t);
            // ρ_u − R_uz z̃
            let mut v = [0.0; NU];
            for (k, vk) in v.iter_mut().enumerate().take(nf) {
                let mut acc = g.r[rhs][k];
                for q in 0..NZ {
                    acc -= g.r[NU + q][k] * z[q];
                }
                *vk = acc;
            }
            // Back substitution with the upper triangle of R_uu.
            for k in (0..nf).rev() {
                let d = g.r[k][k];
                if d == 0.0 || !d.is_finite() {
                    return None;
                }
                let mut x = v[k] / d;
                if let Some(c) = clip.as_mut() {
                    let j = dst + g.free[k];
                    if x > c.hi[j] {
                        x = c.hi[j];
                        c.state[j] = Bound::Upper;
                        clipped = true;
                    } else if x < c.lo[j] {
                        x = c.lo[j];
                        c.state[j] = Bound::Lower;
                        clipped = true;
                    }
                }
                v[k] = x;
                for i in 0..k {
                    v[i] -= g.r[k][i] * x;
                }
            }
            let mut ut = g.fixed;
            for k in 0..nf {
                ut[g.free[k]] = v[k];
            }
            if !ut.iter().all(|x| x.is_finite()) {
                return None;
            }
            let ut = Vector4::from(ut);
            let zt = Vector6::from_column_slice(&z[..NX]);
            let next = p.A * zt + p.B * ut + p.c[t];
            z[..NX].copy_from_slice(next.as_slice());
            if NZ > NX {
                z[NX..NZ].copy_from_slice(ut.as_slice());
            }
            self.traj[t + 1] = next;
            u[dst..dst + NU].copy_from_slice(ut.as_slice());
        }
        Some(clipped)
    }

    /// Simulates the states z₁ … z_N for the input sequence `u`
    /// (reversed-time layout) into `self.traj` and returns ½ × the criterion.
    fn simulate(&mut self, p: &RiccatiProblem<'_>, u: &[f64]) -> f64 {
        let n = self.n;
        let at = |t: usize| {
            let j = NU * (n - 1 - t);
            Vector4::new(u[j], u[j + 1], u[j + 2], u[j + 3])
        };
        let wy = Vector6::from_fn(|a, _| if a < self.ny { p.wy[a] } else { 0.0 });
        let wu = Vector4::from_column_slice(p.wu);
        let wdu = Vector4::from_column_slice(p.wdu);
        let mut z = *p.z0;
        self.traj[0] = z;
        let mut before = *p.u_prev;
        let mut cost = 0.0;
        for t in 0..n {
            let ut = at(t);
            z = p.A * z + p.B * ut + p.c[t];
            self.traj[t + 1] = z;
            cost += (z - p.r[t]).component_mul(&wy).norm_squared()
                + ut.component_mul(&wu).norm_squared();
            if self.with_du {
                cost += (ut - before).component_mul(&wdu).norm_squared();
            }
            before = ut;
        }
        0.5 * cost
    }

    /// The gradient of ½ × the criterion at the input sequence `u`
    /// (reversed-time layout) into `self.grad`, and that criterion: a forward
    /// simulation and the adjoint (costate) recursion
    /// pₜ = Q_y (zₜ − rₜ) + Aᵀ pₜ₊₁, p_N = Q_y (z_N − r_N),
    /// ∂/∂uₜ = Q_u uₜ + Bᵀ pₜ₊₁ + Q_Δu (uₜ − uₜ₋₁) − Q_Δu (uₜ₊₁ − uₜ).
    /// The same quantity as Rᵀ(R u − c) of the condensed factor (eq. 12),
    /// used only for the signs of the bounds' multipliers.
    fn gradient(&mut self, p: &RiccatiProblem<'_>, u: &[f64]) -> f64 {
        let n = self.n;
        let cost = self.simulate(p, u);
        let at = |t: usize| {
            let j = NU * (n - 1 - t);
            Vector4::new(u[j], u[j + 1], u[j + 2], u[j + 3])
        };
        let qy = Vector6::from_fn(|a, _| if a < self.ny { p.wy[a] * p.wy[a] } else { 0.0 });
        let qu = Vector4::from_fn(|i, _| p.wu[i] * p.wu[i]);
        let qdu = Vector4::from_fn(|i, _| p.wdu[i] * p.wdu[i]);
        let mut costate = Vector6::zeros();
        let mut next_u = Vector4::zeros();
        for t in (0..n).rev() {
            // p_{t+1} from z_{t+1} (reference r[t]) and p_{t+2}.
            let e = (self.traj[t + 1] - p.r[t]).component_mul(&qy);
            costate = e + p.A.tr_mul(&costate);
            let ut = at(t);
            let mut g = ut.component_mul(&qu) + p.B.tr_mul(&costate);
            if self.with_du {
                let before = if t >= 1 { at(t - 1) } else { *p.u_prev };
                g += (ut - before).component_mul(&qdu);
                if t + 1 < n {
                    g -= (next_u - ut).component_mul(&qdu);
                }
            }
            next_u = ut;
            let j = NU * (n - 1 - t);
            self.grad[j..j + NU].copy_from_slice(g.as_slice());
        }
        cost
    }

    /// The criterion with the box lo ≤ u ≤ hi (reversed-time layout, like
    /// `u`). `state` holds the starting active set on entry (all free for a
    /// cold start, or the previous step's active set shifted by one period)
    /// and the final one on exit; `u` receives the solution.
    ///
    /// A primal active set whose sub-problems (the bound inputs fixed) are
    /// Riccati recursions, started from the starting set's sub-problem with a
    /// clipping forward pass (a free input beyond a bound is clipped there and
    /// bound, and the later stages see the lagging state: a saturated phase of
    /// many periods is bound at once). From a feasible point, each iteration
    /// solves the sub-problem of the working set; if its optimum is inside
    /// the box, it is the next point, and every bound input whose multiplier
    /// has the wrong sign there is freed (none: the KKT point, the end);
    /// otherwise the next point is the first of these that lowers the
    /// criterion: the clipping forward pass with the sub-problem's gains,
    /// the optimum clipped to the box on the way at α = 1, ½, ¼, … (binding
    /// what was clipped), else the point where the way first meets a bound
    /// (binding it). The criterion never increases, strictly decreases after
    /// each freeing, and every step that does not reach a sub-problem optimum
    /// binds at least one more input, so no working set repeats (for
    /// non-degenerate problems). Freeing all wrong multipliers at once and
    /// binding all clipped inputs at once change many bounds per iteration,
    /// which a step in the reference needs at N = 50 and which a wrong warm
    /// start needs undone; [`crate::lsq::BoxLsq`] does the one-at-a-time
    /// version of the same method on the condensed factor.
    ///
    /// The report's iterations count the sub-problem solves after the first
    /// (0 when the unconstrained optimum is inside the box on a cold start),
    /// against `max_iterations`; at the limit the returned point is feasible
    /// (`IterationLimit`) and no worse than the start.
    pub fn solve_box(
        &mut self,
        p: &RiccatiProblem<'_>,
        lo: &[f64],
        hi: &[f64],
        state: &mut [Bound],
        u: &mut [f64],
        max_iterations: u32,
    ) -> BoxLsqReport {
        let nv = NU * self.n;
        let fail = BoxLsqReport {
            status: SolveStatus::Failed,
            iterations: 0,
            active: 0,
        };
        if lo.len() < nv || hi.len() < nv || state.len() < nv || u.len() < nv {
            return fail;
        }
        for j in 0..nv {
            if lo[j].is_nan() || hi[j].is_nan() || lo[j] > hi[j] {
                return fail;
            }
        }
        // A new problem: nothing of the last one's recursion is valid.
        self.valid_from = self.n;
        let mut trial = std::mem::take(&mut self.trial);
        let report = self.box_iterations(p, lo, hi, state, u, &mut trial, max_iterations);
        self.trial = trial;
        report
    }

    /// The multiplier tolerance, relative to the gradient of the criterion at
    /// u = 0 (the scale of Rᵀc of the condensed factor, cf. the tolerance of
    /// [`crate::lsq::BoxLsq`]).
    fn kkt_tolerance(&mut self, p: &RiccatiProblem<'_>, zero: &mut [f64]) -> f64 {
        zero.fill(0.0);
        self.gradient(p, zero);
        let g0 = self.grad.iter().fold(0.0_f64, |a, g| a.max(g.abs()));
        1e-11 * (1.0 + g0)
    }

    #[allow(clippy::too_many_arguments)]
    fn box_iterations(
        &mut self,
        p: &RiccatiProblem<'_>,
        lo: &[f64],
        hi: &[f64],
        state: &mut [Bound],
        u: &mut [f64],
        trial: &mut [f64],
        max_iterations: u32,
    ) -> BoxLsqReport {
        let nv = NU * self.n;
        let fail = BoxLsqReport {
            status: SolveStatus::Failed,
            iterations: 0,
            active: 0,
        };
        let active = |state: &[Bound]| state[..nv].iter().filter(|s| **s != Bound::Free).count();
        // The start: feasible, every bound input at its bound.
        let Some(clipped) = self.solve_fixed(p, Some((&mut *state, lo, hi)), true, u) else {
            return fail;
        };
        if !clipped && active(state) == 0 {
            // The unconstrained optimum is inside the box.
            return BoxLsqReport {
                status: SolveStatus::Solved,
                iterations: 0,
                active: 0,
            };
        }
        let tol = self.kkt_tolerance(p, trial);
        // Whether u is the optimum of the working set's sub-problem, and ½ ×
        // the criterion at u (NaN: not known).
        let mut at_optimum = !clipped;
        let mut cost = f64::NAN;
        let mut iterations = 0;
        loop {
            if at_optimum {
                // Free every bound input whose multiplier has the wrong sign:
                // at the upper bound the criterion must not decrease downwards,
                // at the lower bound not upwards.
                cost = self.gradient(p, u);
                let mut changed = false;
                for j in 0..nv {
                    let wrong = match state[j] {
                        Bound::Free => false,
                        Bound::Upper => self.grad[j] > tol,
                        Bound::Lower => self.grad[j] < -tol,
                    };
                    if wrong {
                        state[j] = Bound::Free;
                        changed = true;
                    }
                }
                if !changed {
                    let active = active(state);
                    return BoxLsqReport {
                        status: if active == 0 {
                            SolveStatus::Solved
                        } else {
                            SolveStatus::Limited
                        },
                        iterations,
                        active,
                    };
                }
            }
            if iterations >= max_iterations {
                return BoxLsqReport {
                    status: SolveStatus::IterationLimit,
                    iterations,
                    active: active(state),
                };
            }
            iterations += 1;
            if self
                .solve_fixed(p, Some((&mut *state, lo, hi)), false, trial)
                .is_none()
            {
                return BoxLsqReport { iterations, ..fail };
            }
            let inside = (0..nv).all(|j| trial[j] >= lo[j] && trial[j] <= hi[j]);
            if inside {
                u[..nv].copy_from_slice(&trial[..nv]);
                at_optimum = true;
                continue;
            }
            at_optimum = false;
            if cost.is_nan() {
                cost = self.simulate(p, u);
            }
            if self.clipping_candidate(p, lo, hi, state, u, cost) {
                cost = f64::NAN;
                continue;
            }
            cost = self.projected_search(p, lo, hi, state, u, trial, cost);
        }
    }

    /// The first candidate of the search after a sub-problem whose optimum
    /// leaves the box: the forward pass with the sub-problem's gains,
    /// clipping (and binding) where it leaves the box, so that the later
    /// stages see the lagging state (it clips at least the first input in
    /// time beyond its bound). Taken, into `u` and `state`, if it lowers the
    /// criterion below `cost` (at u).
    fn clipping_candidate(
        &mut self,
        p: &RiccatiProblem<'_>,
        lo: &[f64],
        hi: &[f64],
        state: &mut [Bound],
        u: &mut [f64],
        cost: f64,
    ) -> bool {
        let nv = NU * self.n;
        let mut cand_state = std::mem::take(&mut self.cand_state);
        let mut cand = std::mem::take(&mut self.cand);
        cand_state[..nv].copy_from_slice(&state[..nv]);
        let clip = Some(Clip {
            state: &mut cand_state,
            lo,
            hi,
        });
        let passed = if self.with_du {
            self.forward::<NZ_MAX>(p, &mut cand, clip)
        } else {
            self.forward::<NX>(p, &mut cand, clip)
        };
        let better = passed.is_some() && self.simulate(p, &cand) < cost;
        if better {
            state[..nv].copy_from_slice(&cand_state[..nv]);
            u[..nv].copy_from_slice(&cand[..nv]);
        }
        self.cand_state = cand_state;
        self.cand = cand;
        better
    }

    /// The projected search towards the sub-problem's optimum `trial` from
    /// u (on its face, criterion `cost`): the points clipped to the box at
    /// α = 1, ½, ¼, … while beyond the first bound met (α_max), the first
    /// that lowers the criterion, else the point at α_max (no worse than u:
    /// the criterion decreases along the way to the face's optimum). Binds
    /// every input whose bound is met at or before the chosen α (at α_max
    /// the first bound met and its ties; at α_max = 0 the inputs at a bound
    /// that the optimum lies beyond). Returns the criterion at the new u (NaN
    /// at α_max: not evaluated).
    #[allow(clippy::too_many_arguments)]
    fn projected_search(
        &mut self,
        p: &RiccatiProblem<'_>,
        lo: &[f64],
        hi: &[f64],
        state: &mut [Bound],
        u: &mut [f64],
        trial: &[f64],
        cost: f64,
    ) -> f64 {
        let nv = NU * self.n;
        let mut alpha_max: f64 = 1.0;
        for j in 0..nv {
            if state[j] != Bound::Free {
                continue;
            }
            let d = trial[j] - u[j];
            if trial[j] > hi[j] && d > 0.0 {
                alpha_max = alpha_max.min((hi[j] - u[j]) / d);
            } else if trial[j] < lo[j] && d < 0.0 {
                alpha_max = alpha_max.min((lo[j] - u[j]) / d);
            }
        }
        let alpha_max = alpha_max.clamp(0.0, 1.0);
        let mut cand = std::mem::take(&mut self.cand);
        let mut alpha = 1.0;
        let mut tries = 0;
        let (chosen, new_cost) = loop {
            if alpha <= alpha_max || tries == MAX_PROJECTIONS {
                break (alpha_max, f64::NAN);
            }
            for j in 0..nv {
                cand[j] = (u[j] + alpha * (trial[j] - u[j])).clamp(lo[j], hi[j]);
            }
            let c = self.simulate(p, &cand);
            if c < cost {
                break (alpha, c);
            }
            alpha *= 0.5;
            tries += 1;
        };
        self.cand = cand;
        for j in 0..nv {
            if state[j] != Bound::Free {
                continue;
            }
            let d = trial[j] - u[j];
            if trial[j] > hi[j] && d > 0.0 && (hi[j] - u[j]) / d <= chosen {
                state[j] = Bound::Upper;
            } else if trial[j] < lo[j] && d < 0.0 && (lo[j] - u[j]) / d <= chosen {
                state[j] = Bound::Lower;
            }
        }
        for j in 0..nv {
            u[j] = match state[j] {
                Bound::Upper => hi[j],
                Bound::Lower => lo[j],
                Bound::Free => (u[j] + chosen * (trial[j] - u[j])).clamp(lo[j], hi[j]),
            };
        }
        new_cost
    }
}

/// One Householder reflection of the stage buffer (the reflector of
/// LAPACK's dlarfg, as in [`crate::lsq`], unnormalised): column `c0` has its
/// diagonal in row `head` and its other nonzeros in the window of rows
/// `lo..lo + L`, L = NZ + Δu rows (all rows between are zero in this column
/// and every later one, so the reflection leaves them alone; rows of the
/// window that are zero in column `c0` are left alone too); the reflection
/// maps column `c0` to its diagonal (the window keeps its old values, which
/// are never read again) and is applied to the columns `first` and `then`.
/// A column already zero in the window is left alone, whatever its
/// diagonal: a rank-deficient state block is legitimate (the cost-to-go need
/// not be definite). Returns false on non-finite data. The window has a
/// length known at compile time, so the loops unroll.
#[inline(always)]
fn reflect<const NZ: usize>(
    st: &mut [[f64; ROWS]; COLS],
    c0: usize,
    head: usize,
    lo: usize,
    first: std::ops::Range<usize>,
    then: std::ops::Range<usize>,
) -> bool {
    match NZ {
        NX => reflect_window::<{ NX }>(st, c0, head, lo, first, then),
        _ => reflect_window::<{ NZ_MAX + NU }>(st, c0, head, lo, first, then),
    }
}

#[inline(always)]
fn reflect_window<const L: usize>(
    st: &mut [[f64; ROWS]; COLS],
    c0: usize,
    head: usize,
    lo: usize,
    first: std::ops::Range<usize>,
    then: std::ops::Range<usize>,
) -> bool {
    let col = &mut st[c0];
    let alpha = col[head];
    let Some(tail) = col.get(lo..lo + L) else {
        return false;
    };
    let tail: &[f64; L] = tail.try_into().expect("window of length L");
    let sigma = dot(tail, tail);
    if !(sigma.is_finite() && alpha.is_finite()) {
        return false;
    }
    if sigma == 0.0 {
        return true;
    }
    let norm = (alpha * alpha + sigma).sqrt();
    if !norm.is_finite() {
        return false;
    }
    // H = I − γ w wᵀ with w = [α − β; tail], γ = 1/(β(β − α)): LAPACK's
    // reflector (v = w/(α − β), τ = (β − α)/β) without normalising v, one
    // division instead of two. The reflected column becomes [β; 0]; its zeros
    // are never read, so they are not written.
    let beta = if alpha >= 0.0 { -norm } else { norm };
    let w0 = alpha - beta;
    let gamma = 1.0 / (beta * -w0);
    let v: [f64; L] = *tail;
    col[head] = beta;
    for c in first.chain(then) {
        let target = &mut st[c];
        let h = target[head];
        let window: &mut [f64; L] = (&mut target[lo..lo + L])
            .try_into()
            .expect("window of length L");
        let w = gamma * (w0 * h + dot(&v, window));
        for (x, vr) in window.iter_mut().zip(&v) {
            *x -= w * vr;
        }
        target[head] = h - w * w0;
    }
    true
}

/// xᵀy with two partial sums, even and odd rows (lanes the compiler can
/// pair in SIMD registers without reassociating).
#[inline(always)]
fn dot<const L: usize>(x: &[f64; L], y: &[f64; L]) -> f64 {
    let mut s = [0.0; 2];
    for i in 0..L {
        s[i % 2] += x[i] * y[i];
    }
    s[0] + s[1]
}
