//! Decentralised PI per drive on the leg-length error with the reducing
//! projection of paper eq. (9) (paper §4.2), and its raw (unprojected) variant
//! that shows the integrator wind-up the projection prevents; optionally
//! with the torque feed-forward of an industrial cascade ([`Feedforward`]).

use std::time::Duration;

use nalgebra::{Matrix4, Vector3, Vector4};
use robot::{Mechanism, projection_matrix};

use crate::path::PathSample;

/// Whether the outputs (and the integrators) are projected.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Projection {
    /// u_red = Aᵀ(AAᵀ)⁻¹A u (eq. 9) on the output, and the integrator state
    /// projected the same way, so that it cannot accumulate the unreachable
    /// (null-space) part of the leg errors.
    Reduced,
    /// No projection: the conventional decentralised PI. With inconsistent
    /// geometry its integrators grow in the null space of A (antagonism).
    Raw,
}

/// The feed-forward added to the PI's output.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Feedforward {
    /// None: the paper's PI (§4.2), feedback only.
    #[default]
    None,
    /// The model's inverse dynamics along the path ([`inverse_dynamics_torques`]):
    /// acceleration feed-forward M(q)q̈ and velocity feed-forward (the
    /// velocity-product term and the viscous and smooth Coulomb friction of
    /// the model at the reference leg velocities), as generalised forces,
    /// reduced to leg torques with the least-norm redistribution of eq. (9)
    /// (the one the projection and the MPC use): no antagonism of its own.
    Model,
}

/// Gains and limits, the same for all four drives.
#[derive(Debug, Clone, PartialEq)]
pub struct PiConfig {
    /// Proportional gain, N·m per m of leg error. Default 30.
    pub kp_nm_per_m: f64,
    /// Integral gain, N·m per m·s. Default 20.
    pub ki_nm_per_m_s: f64,
    /// Velocity-error gain, N·m per m/s. Default 1.0. A pure PI (0) on a leg
    /// with little viscous friction is unstable: the closed loop
    /// m s³ + c s² + Kp s + Ki needs c·Kp > m·Ki (Routh); this term is the
    /// drive's velocity loop.
    pub kd_nm_s_per_m: f64,
    /// Sample period. Default 20 ms.
    pub ts: Duration,
    /// Output limit per drive, N·m; the whole vector is scaled down uniformly
    /// when a component exceeds it (direction kept). Default 3.
    pub torque_limit_nm: f64,
    /// Bound on each integrator, N·m. Default 3.
    pub integrator_limit_nm: f64,
    /// Projected (default) or raw.
    pub projection: Projection,
    /// Feed-forward from the path (default none).
    pub feedforward: Feedforward,
}

impl Default for PiConfig {
    fn default() -> Self {
        Self {
            kp_nm_per_m: 30.0,
            ki_nm_per_m_s: 20.0,
            kd_nm_s_per_m: 1.0,
            ts: Duration::from_millis(20),
            torque_limit_nm: 3.0,
            integrator_limit_nm: 3.0,
            projection: Projection::Reduced,
            feedforward: Feedforward::None,
        }
    }
}

/// The motor torques that move the model exactly along the reference
/// (inverse dynamics: paper eq. 2–3 solved for the input):
/// the generalised forces Q = M(q)q̈ + Jᵀ(M_m J̇ q̇ + c_v l̇ + F_c tanh(l̇/v_s)),
/// l̇ = J q̇, at the reference q, q̇, q̈, reduced to the least-norm torques
/// u = Aᵀ(AAᵀ)⁻¹Q with A = Jᵀk (eq. 7–9), so that A u = Q and u has no
/// null-space (antagonistic) part. `None` at a singular pose or if the model
/// gives no finite answer. No heap allocation.
#[allow(non_snake_case)]
pub fn inverse_dynamics_torques(model: &Mechanism, s: &PathSample) -> Option<Vector4<f64>> {
    let J = model.jacobian(&s.q);
    let Jd = model.jacobian_dot(&s.q, &s.qd);
    let ld = J * s.qd;
    let leg = model.reflected_inertia_kg().component_mul(&(Jd * s.qd)) + model.friction_forces(&ld);
    let Q = model.mass_matrix(&s.q) * s.qdd + J.transpose() * leg;
    let A = model.redistribution_matrix(&s.q);
    let w = (A * A.transpose()).cholesky()?.solve(&Q);
    let u = A.transpose() * w;
    u.iter().all(|v| v.is_finite()).then_some(u)
}

/// A gain or limit that is negative or not finite.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("PI {0} must be finite and non-negative (limits and period positive)")]
pub struct PiConfigError(pub &'static str);

/// The result of one PI step.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PiOutput {
    /// Torques to send, N·m.
    pub torque_nm: Vector4<f64>,
    /// Integrator states after the step, N·m.
    pub integrator_nm: Vector4<f64>,
    /// The feed-forward part of the output (before projection and
    /// saturation), N·m; zero without feed-forward.
    pub feedforward_nm: Vector4<f64>,
    /// Leg-length errors l_ref − l, m.
    pub leg_error_m: Vector4<f64>,
    /// The output was scaled down to the torque limit (integration held).
    pub saturated: bool,
    /// The projection was requested but A was rank deficient (singular pose):
    /// the raw output was used this step.
    pub projection_failed: bool,
}

/// One PI per drive (paper §4.2).
#[derive(Debug, Clone)]
pub struct PiController {
    model: Mechanism,
    cfg: PiConfig,
    ts_s: f64,
    integrator: Vector4<f64>,
}

impl PiController {
    /// A controller for the model (nominal or calibrated: the reference leg
    /// lengths come from its inverse kinematics), integrators at zero.
    pub fn new(model: Mechanism, cfg: PiConfig) -> Result<Self, PiConfigError> {
        let nonneg = |v: f64| v.is_finite() && v >= 0.0;
        if !nonneg(cfg.kp_nm_per_m) {
            return Err(PiConfigError("kp"));
        }
        if !nonneg(cfg.ki_nm_per_m_s) {
            return Err(PiConfigError("ki"));
        }
        if !nonneg(cfg.kd_nm_s_per_m) {
            return Err(PiConfigError("kd"));
        }
        if !(cfg.torque_limit_nm > 0.0 && cfg.torque_limit_nm.is_finite()) {
            return Err(PiConfigError("torque limit"));
        }
        if !nonneg(cfg.integrator_limit_nm) {
            return Err(PiConfigError("integrator limit"));
        }
        if cfg.ts.is_zero() {
            return Err(PiConfigError("period"));
        }
        Ok(Self {
            ts_s: cfg.ts.as_secs_f64(),
            model,
            cfg,
            integrator: Vector4::zeros(),
        })
    }

    /// The configuration.
    pub fn config(&self) -> &PiConfig {
        &self.cfg
    }

    /// The integrator states, N·m.
    pub fn integrator(&self) -> Vector4<f64> {
        self.integrator
    }

    /// Sets the integrator states (clamped to the limit; ignored if not finite).
    pub fn set_integrator(&mut self, z: Vector4<f64>) {
        if z.iter().all(|v| v.is_finite()) {
            let lim = self.cfg.integrator_limit_nm;
            self.integrator = z.map(|v| v.clamp(-lim, lim));
        }
    }

    /// Integrators to zero.
    pub fn reset(&mut self) {
        self.integrator = Vector4::zeros();
    }

    /// One step at SYNC k: `q_now` is the estimated pose (for the
    /// redistribution matrix A of the projection), `leg_lengths_m` and
    /// `leg_velocities_m_per_s` the drives' values, `reference` the path sample
    /// for now. u = u_ff + Kp e + Kd ė + z, z ← z + Ki Ts e, with e = l_ref − l
    /// from the model's inverse kinematics of the reference pose and u_ff the
    /// configured [`Feedforward`]; projected by
    /// eq. (9) in the [`Projection::Reduced`] variant; conditional integration
    /// as anti-windup. No heap allocation.
    #[allow(non_snake_case)]
    pub fn step(
        &mut self,
        q_now: &Vector3<f64>,
        leg_lengths_m: &Vector4<f64>,
        leg_velocities_m_per_s: &Vector4<f64>,
        reference: &PathSample,
    ) -> PiOutput {
        let (e, ed) = self.errors(leg_lengths_m, leg_velocities_m_per_s, reference);
        let ff = self.feedforward(reference);
        let c = &self.cfg;
        let mut z = self.integrator + e * (c.ki_nm_per_m_s * self.ts_s);
        let mut u = ff + e * c.kp_nm_per_m + ed * c.kd_nm_s_per_m + z;
        let mut projection_failed = false;
        if c.projection == Projection::Reduced {
            match self.projector(q_now) {
                Some(P) => {
                    u = P * u;
                    z = P * z;
                }
                None => projection_failed = true,
            }
        }
        let lim = c.integrator_limit_nm;
        z = z.map(|v| v.clamp(-lim, lim));
        let peak = u.amax();
        let saturated = peak > c.torque_limit_nm;
        if saturated {
            u *= c.torque_limit_nm / peak;
        }
        if !u.iter().all(|v| v.is_finite()) {
            u = Vector4::zeros();
        } else if !saturated || z.norm() < self.integrator.norm() {
            self.integrator = z;
        }
        PiOutput {
            torque_nm: u,
            integrator_nm: self.integrator,
            feedforward_nm: ff,
            leg_error_m: e,
            saturated,
            projection_failed,
        }
    }

    /// Bumpless hand-over to the PI (e.g. as the MPC's fallback): sets the
    /// integrators so that a step with the same measurements and reference
    /// would output `u_last` (before the integration of this step's error),
    /// projected in the reduced variant.
    #[allow(non_snake_case)]
    pub fn align_to(
        &mut self,
        u_last: &Vector4<f64>,
        q_now: &Vector3<f64>,
        leg_lengths_m: &Vector4<f64>,
        leg_velocities_m_per_s: &Vector4<f64>,
        reference: &PathSample,
    ) {
        let (e, ed) = self.errors(leg_lengths_m, leg_velocities_m_per_s, reference);
        let ff = self.feedforward(reference);
        let c = &self.cfg;
        let mut z = u_last
            - ff
            - e * c.kp_nm_per_m
            - ed * c.kd_nm_s_per_m
            - e * (c.ki_nm_per_m_s * self.ts_s);
        if c.projection == Projection::Reduced
            && let Some(P) = self.projector(q_now)
        {
            z = P * z;
        }
        self.set_integrator(z);
    }

    fn errors(
        &self,
        l: &Vector4<f64>,
        ld: &Vector4<f64>,
        reference: &PathSample,
    ) -> (Vector4<f64>, Vector4<f64>) {
        let l_ref = self.model.leg_lengths(&reference.q);
        let ld_ref = self.model.leg_velocities(&reference.q, &reference.qd);
        let e = (l_ref - l).map(|v| if v.is_finite() { v } else { 0.0 });
        let ed = (ld_ref - ld).map(|v| if v.is_finite() { v } else { 0.0 });
        (e, ed)
    }

    /// The feed-forward torques for `reference` (zero without feed-forward
    /// or where the model gives none).
    pub fn feedforward(&self, reference: &PathSample) -> Vector4<f64> {
        match self.cfg.feedforward {
            Feedforward::None => Vector4::zeros(),
            Feedforward::Model => {
                inverse_dynamics_torques(&self.model, reference).unwrap_or_else(Vector4::zeros)
            }
        }
    }

    fn projector(&self, q: &Vector3<f64>) -> Option<Matrix4<f64>> {
        projection_matrix(&self.model.redistribution_matrix(q))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;
    use robot::{RobotParams, project_torques};

    fn model() -> Mechanism {
        Mechanism::new(RobotParams::default()).expect("default parameters are valid")
    }

    fn at(q: Vector3<f64>) -> PathSample {
        PathSample {
            t_s: 0.0,
            q,
            qd: Vector3::zeros(),
            qdd: Vector3::zeros(),
            speed_m_per_s: 0.0,
            path_accel_m_per_s2: 0.0,
            segment: 0,
        }
    }

    proptest! {
        #[test]
        #[allow(non_snake_case)]
        fn projection_is_idempotent_and_keeps_the_generalised_force(
            x in -0.15..0.15_f64, y in -0.15..0.15_f64, phi in -0.17..0.17_f64,
            u in proptest::array::uniform4(-3.0..3.0_f64),
        ) {
            let m = model();
            let q = Vector3::new(x, y, phi);
            let A = m.redistribution_matrix(&q);
            let P = projection_matrix(&A).expect("full rank in the workspace");
            let u = Vector4::from(u);
            let ur = P * u;
            prop_assert!((P * ur - ur).norm() < 1e-12);
            prop_assert!((A * ur - A * u).norm() < 1e-9 * (1.0 + (A * u).norm()));
            let split = project_torques(&A, &u).expect("full rank");
            prop_assert!((split.reduced - ur).norm() < 1e-12);
        }
    }

    #[test]
    #[allow(non_snake_case)]
    fn projected_output_has_no_null_space_part_and_raw_does() {
        let m = model();
        let q = Vector3::new(0.02, -0.01, 0.01);
        // Inconsistent leg lengths: IK plus a pure null-space error.
        let A = m.redistribution_matrix(&q);
        let P = projection_matrix(&A).expect("full rank");
        let n = (Matrix4::identity() - P) * Vector4::new(1.0, -1.0, 1.0, -1.0);
        let l = m.leg_lengths(&q) - n * 1e-3;
        let reference = at(q);
        let mut reduced = PiController::new(m.clone(), PiConfig::default()).expect("valid");
        let mut raw = PiController::new(
            m.clone(),
            PiConfig {
                projection: Projection::Raw,
                ..PiConfig::default()
            },
        )
        .expect("valid");
        let mut last_raw = 0.0;
        for _ in 0..100 {
            let a = reduced.step(&q, &l, &Vector4::zeros(), &reference);
            let b = raw.step(&q, &l, &Vector4::zeros(), &reference);
            assert!(
                (A * a.torque_nm).norm() < 1e-9,
                "pure null-space error moves nothing"
            );
            assert!(a.torque_nm.norm() < 1e-12);
            assert!(a.integrator_nm.norm() < 1e-12);
            last_raw = b.integrator_nm.norm();
        }
        // The raw integrators grew by Ki·Ts·|e|·100 steps.
        let expect = 20.0 * 0.02 * (n * 1e-3).norm() * 100.0;
        assert!(
            (last_raw - expect).abs() < 1e-9 * expect,
            "{last_raw} vs {expect}"
        );
    }

    #[test]
    #[allow(non_snake_case)]
    fn align_to_is_bumpless() {
        let m = model();
        let q = Vector3::new(0.01, 0.02, 0.0);
        let l = m.leg_lengths(&q) + Vector4::new(1e-4, -2e-4, 0.5e-4, 0.0);
        let ld = Vector4::new(0.01, 0.0, -0.01, 0.0);
        let reference = at(q);
        for projection in [Projection::Reduced, Projection::Raw] {
            let mut pi = PiController::new(
                m.clone(),
                PiConfig {
                    projection,
                    ..PiConfig::default()
                },
            )
            .expect("valid");
            // An MPC move is free of antagonism: in the range of Aᵀ.
            let A = m.redistribution_matrix(&q);
            let u_last = A.transpose() * Vector3::new(1e-3, -2e-3, 1e-4);
            pi.align_to(&u_last, &q, &l, &ld, &reference);
            let out = pi.step(&q, &l, &ld, &reference);
            assert!(
                (out.torque_nm - u_last).norm() < 1e-12,
                "{projection:?}: {}",
                out.torque_nm - u_last
            );
        }
    }

    #[test]
    fn saturation_scales_and_holds_the_integrator() {
        let m = model();
        let q = Vector3::zeros();
        let l = m.leg_lengths(&q) + Vector4::new(0.5, -0.5, 0.5, -0.3);
        let mut pi = PiController::new(m, PiConfig::default()).expect("valid");
        let out = pi.step(&q, &l, &Vector4::zeros(), &at(q));
        assert!(out.saturated);
        assert!((out.torque_nm.amax() - 3.0).abs() < 1e-12);
        assert_eq!(out.integrator_nm, Vector4::zeros());
    }

    /// The feed-forward is the input that produces the reference
    /// acceleration in the model (its forward dynamics give q̈ back), and it
    /// has no null-space part (the least-norm redistribution of eq. 9).
    #[test]
    #[allow(non_snake_case)]
    fn inverse_dynamics_feedforward_reproduces_the_reference_acceleration() {
        let m = model();
        let path = crate::Path::nine_segment(Duration::from_millis(20)).expect("path");
        let mut moving = 0;
        for s in path.samples() {
            let u = inverse_dynamics_torques(&m, s).expect("regular pose");
            let qdd = m.acceleration(&s.q, &s.qd, &u).expect("model");
            assert!(
                (qdd - s.qdd).norm() < 1e-9 * (1.0 + s.qdd.norm()),
                "t {}: {qdd} vs {}",
                s.t_s,
                s.qdd
            );
            let A = m.redistribution_matrix(&s.q);
            let split = project_torques(&A, &u).expect("full rank");
            assert!(split.null_space.norm() < 1e-12 * (1.0 + u.norm()));
            if s.speed_m_per_s > 0.0 {
                moving += 1;
                assert!(u.norm() > 0.0);
            }
        }
        assert!(moving > 100);
        // At rest the feed-forward is zero.
        let u0 = inverse_dynamics_torques(&m, &at(Vector3::new(0.01, 0.0, 0.0))).expect("rest");
        assert!(u0.norm() < 1e-15);
    }

    /// Against the model itself as the plant, at 2 ms: the feed-forward
    /// alone (zero gains) follows the path open loop; with the same low
    /// feedback gains the feed-forward cuts the error several times.
    #[test]
    fn feedforward_tracks_the_model_plant() {
        let m = model();
        let ts = Duration::from_millis(2);
        let path = crate::Path::nine_segment(ts).expect("path");
        let run = |ff: Feedforward, kp: f64, kd: f64| -> f64 {
            let mut plant = robot::Plant::new(
                m.clone(),
                robot::State::at_rest(path.samples()[0].q),
                std::num::NonZeroU32::new(4).expect("4"),
            );
            let mut pi = PiController::new(
                m.clone(),
                PiConfig {
                    kp_nm_per_m: kp,
                    ki_nm_per_m_s: 0.0,
                    kd_nm_s_per_m: kd,
                    ts,
                    feedforward: ff,
                    ..PiConfig::default()
                },
            )
            .expect("valid");
            let mut worst: f64 = 0.0;
            for s in path.samples() {
                let st = plant.state();
                worst = worst.max((st.q - s.q).xy().norm());
                let l = m.leg_lengths(&st.q);
                let ld = m.leg_velocities(&st.q, &st.qd);
                let u = pi.step(&st.q, &l, &ld, s).torque_nm;
                plant.step(&u, ts);
            }
            worst * 1e3
        };
        let open = run(Feedforward::Model, 0.0, 0.0);
        let fb = run(Feedforward::None, 20.0, 1.0);
        let both = run(Feedforward::Model, 20.0, 1.0);
        println!(
            "worst error: feed-forward alone {open:.4} mm, feedback {fb:.4} mm, both {both:.4} mm"
        );
        assert!(open < 0.5, "{open}");
        assert!(both < fb / 5.0, "{both} vs {fb}");
    }
}
