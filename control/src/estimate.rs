//! The state estimate from the four drives: pose by direct kinematics (least
//! squares over the four legs), velocity from the leg velocities through J
//! (least squares, by QR of J).

use nalgebra::{Vector3, Vector4, Vector6};
use robot::{DkOptions, DkStatus, Mechanism};

/// A state estimate x = [q; q̇].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StateEstimate {
    /// x = [q; q̇].
    pub x: Vector6<f64>,
    /// How the direct kinematics ended.
    pub dk_status: DkStatus,
    /// RMS of the leg-length residuals of the direct kinematics, m: how
    /// inconsistent the four lengths are with the model's geometry.
    pub residual_rms_m: f64,
}

/// Estimates the state from leg lengths and velocities with the model's
/// geometry, starting the direct kinematics from `guess` (the last estimate).
/// No heap allocation. The velocity is zero if J is rank deficient.
#[allow(non_snake_case)]
pub fn estimate_state(
    model: &Mechanism,
    leg_lengths_m: &Vector4<f64>,
    leg_velocities_m_per_s: &Vector4<f64>,
    guess: &Vector3<f64>,
) -> StateEstimate {
    let dk = model.direct_kinematics(leg_lengths_m, guess, &DkOptions::default());
    let J = model.jacobian(&dk.q);
    let qr = J.qr();
    let rhs = qr.q().transpose() * leg_velocities_m_per_s;
    let qd = qr
        .r()
        .solve_upper_triangular(&rhs)
        .filter(|v| v.iter().all(|x| x.is_finite()))
        .unwrap_or_else(Vector3::zeros);
    StateEstimate {
        x: Vector6::new(dk.q.x, dk.q.y, dk.q.z, qd.x, qd.y, qd.z),
        dk_status: dk.status,
        residual_rms_m: dk.residual_rms_m(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use robot::RobotParams;

    #[test]
    fn recovers_a_consistent_state() {
        let m = Mechanism::new(RobotParams::default()).expect("default parameters are valid");
        let q = Vector3::new(0.03, -0.02, 0.05);
        let qd = Vector3::new(0.1, -0.05, 0.2);
        let est = estimate_state(
            &m,
            &m.leg_lengths(&q),
            &m.leg_velocities(&q, &qd),
            &m.home(),
        );
        assert_eq!(est.dk_status, DkStatus::Converged);
        assert!((est.x.fixed_rows::<3>(0) - q).norm() < 1e-10);
        assert!((est.x.fixed_rows::<3>(3) - qd).norm() < 1e-10);
        assert!(est.residual_rms_m < 1e-10);
    }
}
