//! Reconstruction of the homing path in physical coordinates (paper §3.2,
//! §5.2, Fig. 6): direct kinematics by least squares over the four calibrated
//! legs, from the known home pose backwards along the recorded path.
//!
//! Two estimates are produced. The *home-anchored* one (the paper's: "due to
//! known coordinates of the home robot position as initial conditions for the
//! direct transformation") is q(k) = q_home + DK(l(k)) − DK(l(k_home)): the
//! nominal model is used only for differences, so errors of the nominal
//! geometry enter in proportion to the distance from home. The *absolute*
//! one is DK(l(k)) itself, which carries the full geometric error of the
//! nominal model at every pose. Both use only CAN data and configuration.

use nalgebra::{Vector3, Vector4};
use robot::{DkOptions, DkStatus, Mechanism};

use crate::sequence::DRIVES;
use crate::sequence::calibration::CalibrationResult;

/// The reconstructed homing path.
#[derive(Debug, Clone, PartialEq)]
pub struct Reconstruction {
    /// Home-anchored pose per recorded cycle (x m, y m, φ rad).
    pub path: Vec<Vector3<f64>>,
    /// Absolute DK pose per recorded cycle.
    pub absolute_path: Vec<Vector3<f64>>,
    /// Largest RMS leg residual of the least squares along the path, m: how
    /// inconsistent the four calibrated legs are with the nominal model.
    pub max_residual_rms_m: f64,
    /// Cycles whose DK did not converge.
    pub not_converged: usize,
}

impl Reconstruction {
    /// The reconstructed start pose (first recorded cycle), home-anchored.
    pub fn start(&self) -> Option<Vector3<f64>> {
        self.path.first().copied()
    }

    /// The reconstructed start pose, absolute DK.
    pub fn absolute_start(&self) -> Option<Vector3<f64>> {
        self.absolute_path.first().copied()
    }
}

/// Reconstruct `path_counts` (raw counts per cycle) with calibration `cal`;
/// `home_counts` are the counts at the (known) home pose.
pub fn reconstruct(
    mech: &Mechanism,
    cal: &CalibrationResult,
    path_counts: &[[i32; DRIVES]],
    home_counts: &[f64; DRIVES],
) -> Reconstruction {
    let opts = DkOptions::default();
    let q_home = mech.home();
    let l_home: Vector4<f64> = cal.lengths_m(home_counts);
    let home_dk = mech.direct_kinematics(&l_home, &q_home, &opts);
    let n = path_counts.len();
    let mut path = vec![Vector3::zeros(); n];
    let mut absolute = vec![Vector3::zeros(); n];
    let mut guess = home_dk.q;
    let mut max_res: f64 = home_dk.residual_rms_m();
    let mut not_converged = 0;
    // Walk backwards from home, each solution the next guess (one assembly mode).
    for k in (0..n).rev() {
        let c = path_counts[k].map(f64::from);
        let l = cal.lengths_m(&c);
        let s = mech.direct_kinematics(&l, &guess, &opts);
        if s.status != DkStatus::Converged {
            not_converged += 1;
        }
        max_res = max_res.max(s.residual_rms_m());
        guess = s.q;
        absolute[k] = s.q;
        path[k] = q_home + (s.q - home_dk.q);
    }
    Reconstruction {
        path,
        absolute_path: absolute,
        max_residual_rms_m: max_res,
        not_converged,
    }
}
