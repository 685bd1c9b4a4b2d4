//! Metrics of a tracking run from logged samples (the report's
//! `summary.json` fields): tracking error to the time-matched reference and
//! to the path's curve (contour error), energy, antagonism, peak torque,
//! integrator growth. The samples may be control periods or every SYNC
//! (the gateway's report uses every SYNC of the truth log).

use std::time::Duration;

use nalgebra::{Matrix3x4, Vector3, Vector4};
use robot::project_torques;

/// One logged control period.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TrackingSample {
    /// Time, s.
    pub t_s: f64,
    /// Reference pose (x, y, φ).
    pub reference: Vector3<f64>,
    /// Pose to evaluate (true pose from the truth log, or the estimate).
    pub actual: Vector3<f64>,
    /// Torques acting over this period, N·m.
    pub torque_nm: Vector4<f64>,
    /// Their null-space (antagonistic) part (I − P)u, N·m; see
    /// [`null_space_part`].
    pub null_space_nm: Vector4<f64>,
    /// Integrator states of a PI, if any, N·m.
    pub integrator_nm: Option<Vector4<f64>>,
    /// The contour error of `actual`: its distance to the path's curve
    /// ([`crate::Path::contour_distance_m`]), m; `None` if not evaluated.
    pub contour_m: Option<f64>,
}

/// Summary of a run.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TrackingMetrics {
    /// RMS of the planar position error |(x, y) − (x, y)_ref|, mm.
    pub rms_error_mm: f64,
    /// Largest planar position error, mm.
    pub max_error_mm: f64,
    /// RMS of the contour error over the samples that carry one, mm (NaN if
    /// none does).
    pub contour_rms_error_mm: f64,
    /// Largest contour error, mm (NaN if no sample carries one).
    pub contour_max_error_mm: f64,
    /// RMS of the φ error, mrad.
    pub rms_phi_error_mrad: f64,
    /// Energy measure ∫ Σ τ² dt, N²·m²·s.
    pub energy_nm2s: f64,
    /// RMS of |(I − P)u| over RMS of |u| (0 when u is zero throughout).
    pub antagonism_share: f64,
    /// Largest |τᵢ|, N·m.
    pub peak_torque_nm: f64,
    /// Largest integrator magnitude max |zᵢ|, N·m (0 without integrators).
    pub integrator_peak_nm: f64,
    /// |z| at the end minus |z| at the start, N·m (0 without integrators).
    pub integrator_growth_nm: f64,
    /// Number of samples.
    pub samples: usize,
}

impl TrackingMetrics {
    /// Computes the metrics; `ts` is the period each sample stands for.
    pub fn from_samples(samples: &[TrackingSample], ts: Duration) -> Self {
        let dt = ts.as_secs_f64();
        let n = samples.len().max(1) as f64;
        let mut sum_e2 = 0.0;
        let mut max_e: f64 = 0.0;
        let mut sum_phi2 = 0.0;
        let mut energy = 0.0;
        let mut sum_u2 = 0.0;
        let mut sum_n2 = 0.0;
        let mut peak: f64 = 0.0;
        let mut zpeak: f64 = 0.0;
        let (mut sum_c2, mut max_c, mut n_c) = (0.0, 0.0_f64, 0usize);
        for s in samples {
            if let Some(c) = s.contour_m {
                sum_c2 += c * c;
                max_c = max_c.max(c);
                n_c += 1;
            }
            let e = (s.actual.x - s.reference.x).hypot(s.actual.y - s.reference.y);
            sum_e2 += e * e;
            max_e = max_e.max(e);
            let ephi = s.actual.z - s.reference.z;
            sum_phi2 += ephi * ephi;
            let u2 = s.torque_nm.norm_squared();
            energy += u2 * dt;
            sum_u2 += u2;
            sum_n2 += s.null_space_nm.norm_squared();
            peak = peak.max(s.torque_nm.amax());
            if let Some(z) = s.integrator_nm {
                zpeak = zpeak.max(z.amax());
            }
        }
        let znorm =
            |s: Option<&TrackingSample>| s.and_then(|s| s.integrator_nm).map_or(0.0, |z| z.norm());
        Self {
            rms_error_mm: (sum_e2 / n).sqrt() * 1e3,
            max_error_mm: max_e * 1e3,
            contour_rms_error_mm: if n_c > 0 {
                (sum_c2 / n_c as f64).sqrt() * 1e3
            } else {
                f64::NAN
            },
            contour_max_error_mm: if n_c > 0 { max_c * 1e3 } else { f64::NAN },
            rms_phi_error_mrad: (sum_phi2 / n).sqrt() * 1e3,
            energy_nm2s: energy,
            antagonism_share: if sum_u2 > 0.0 {
                (sum_n2 / sum_u2).sqrt()
            } else {
                0.0
            },
            peak_torque_nm: peak,
            integrator_peak_nm: zpeak,
            integrator_growth_nm: znorm(samples.last()) - znorm(samples.first()),
            samples: samples.len(),
        }
    }
}

/// The antagonistic part (I − P)u of torques u for the redistribution matrix
/// A at the pose (paper eq. 9); zero if A is rank deficient.
#[allow(non_snake_case)]
pub fn null_space_part(A: &Matrix3x4<f64>, u: &Vector4<f64>) -> Vector4<f64> {
    project_torques(A, u).map_or(Vector4::zeros(), |s| s.null_space)
}

/// The p-th percentile (0–100, nearest rank) of `values`, sorting them in
/// place; `None` if empty or p is not in [0, 100]. NaNs sort last.
pub fn percentile(values: &mut [f64], p: f64) -> Option<f64> {
    if values.is_empty() || !(0.0..=100.0).contains(&p) {
        return None;
    }
    values.sort_by(|a, b| a.total_cmp(b));
    let rank = ((p / 100.0) * values.len() as f64).ceil() as usize;
    Some(values[rank.clamp(1, values.len()) - 1])
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample(e: f64, u: Vector4<f64>, n: Vector4<f64>) -> TrackingSample {
        TrackingSample {
            t_s: 0.0,
            reference: Vector3::zeros(),
            actual: Vector3::new(e, 0.0, 0.001),
            torque_nm: u,
            null_space_nm: n,
            integrator_nm: Some(u),
            contour_m: Some(e / 2.0),
        }
    }

    #[test]
    fn metrics_of_known_samples() {
        let u = Vector4::new(1.0, 0.0, 0.0, 0.0);
        let s = [
            sample(0.001, u, Vector4::zeros()),
            sample(0.003, u * 2.0, u * 2.0),
        ];
        let m = TrackingMetrics::from_samples(&s, Duration::from_millis(10));
        assert!((m.rms_error_mm - (5.0_f64).sqrt()).abs() < 1e-9);
        assert!((m.max_error_mm - 3.0).abs() < 1e-9);
        assert!((m.contour_rms_error_mm - (1.25_f64).sqrt()).abs() < 1e-9);
        assert!((m.contour_max_error_mm - 1.5).abs() < 1e-9);
        assert!((m.rms_phi_error_mrad - 1.0).abs() < 1e-9);
        assert!((m.energy_nm2s - 0.05).abs() < 1e-12);
        assert!((m.antagonism_share - (4.0_f64 / 5.0).sqrt()).abs() < 1e-12);
        assert_eq!(m.peak_torque_nm, 2.0);
        assert_eq!(m.integrator_growth_nm, 1.0);
    }

    #[test]
    fn percentile_nearest_rank() {
        let mut v = [5.0, 1.0, 3.0, 2.0, 4.0];
        assert_eq!(percentile(&mut v, 50.0), Some(3.0));
        assert_eq!(percentile(&mut v, 100.0), Some(5.0));
        assert_eq!(percentile(&mut v, 0.0), Some(1.0));
        assert_eq!(percentile(&mut [], 50.0), None);
    }
}
