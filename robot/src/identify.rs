//! Geometric self-calibration from redundant leg measurements (paper §3.2, last
//! paragraph): with four measured legs for three degrees of freedom
//! every pose carries one redundant equation, and over many poses these
//! equations determine the real anchors and the legs' length offsets, "solved
//! for both robot dimensions and initial positions", without external
//! equipment — up to the gauge and, for the default geometry, three shape
//! directions the lengths cannot see (below).
//!
//! # What it is for
//!
//! - [`identify`]: nonlinear least squares over the loop-closure equations of
//!   paper eq. (1), f(s) = 0, written as leg residuals
//!   rₖᵢ = |pₖ + R(φₖ)bᵢ − aᵢ| + cᵢ − Lₖᵢ for sample k and leg i. Unknowns: the
//!   four base anchors aᵢ, the four platform anchors bᵢ, optionally a constant
//!   length offset cᵢ per leg (the error of the encoder calibration, measured
//!   minus true), and one pose qₖ per sample. Solved by Levenberg–Marquardt on
//!   the normal equations with the poses eliminated per sample (Schur
//!   complement: the pose blocks are 3×3, so the cost is linear in the number
//!   of samples), initialised from the nominal geometry and the nominal direct
//!   kinematics. Reports parameter standard deviations σ̂²(JᵀJ)⁻¹ with σ̂ from
//!   the residuals, the residual RMS and the identifiability of the data.
//! - [`identifiability`]: rank, condition number and singular values of the
//!   identification Jacobian for a set of poses, before any data is taken.
//! - [`excitation_poses`]: a designed set of poses in the workspace (greedy
//!   D-optimal selection with exchange passes from a grid over x, y and φ),
//!   ordered as a short tour in leg space from the home pose.
//! - The gauge ([`shape_part`], [`rigid_fit`]): leg lengths do not change when
//!   the base frame is moved (3 DOF) or the platform frame is re-chosen (3
//!   DOF), so six parameters are unobservable and fixed by convention: the base
//!   frame is the one in which the base anchors best fit their nominal
//!   positions in the least-squares sense, and likewise the platform frame for
//!   the platform anchors. For deviations δᵢ from the nominal anchors nᵢ this
//!   is exactly Σδᵢ = 0 and Σ(nᵢ − n̄) × δᵢ = 0: the stationarity conditions of
//!   the least-squares rigid fit at the identity (the second-order term
//!   Σ(Eδᵢ)·δᵢ vanishes identically, E the 90° rotation, so the linear
//!   conditions are exact, not a linearisation). The identification
//!   parameterises the deviations in the orthogonal complement of the rigid
//!   motions (five shape coordinates per anchor set), so the constraints hold
//!   to rounding on every iterate; `RobotParams::perturbed` expresses the
//!   simulator's true anchors in the same gauge.
//!
//! # What leg lengths cannot reveal (measured, default geometry)
//!
//! Beyond the gauge, three shape directions are unobservable for the default
//! "Moving Slide" geometry: their singular value over a 7×7×7 grid of the
//! whole workspace is zero to rounding at the nominal geometry (and ≈ 5·10⁻⁵
//! of the largest for a geometry 5 cm away from it). They are coupled affine
//! stretches of the base square and the platform square: each, scaled to
//! 0.5 mm RMS over the anchors, leaves the four lengths consistent to
//! 0.14–0.35 µm (a third of a count) while the pose they give shifts by
//! 0.23–0.33 mm (test `the_unobservable_modes_are_invisible_but_move_the_pose`). [`identify`] therefore fixes every direction below
//! `observability_tolerance` at nominal, like the gauge, and identifies the
//! rest (7 parameters, 11 with offsets), reporting how many it dropped
//! ([`Identifiability::unobservable`]). Measured over six seeds of the
//! default perturbation with quantised counts and 2 µm offsets: 1.6–4.5 µm RMS
//! anchor error against the observable part of the truth, but 170–360 µm RMS
//! against the whole truth (nominal: 560–880 µm); start poses over 90 % of
//! the workspace reconstructed within 0.11–0.24 mm per seed (nominal
//! 0.59–1.30 mm). Issue 10's 0.05 mm RMS against the
//! whole truth is not reachable from leg lengths alone with this geometry.
//!
//! # What it guarantees
//!
//! - Every failure to identify is a typed [`IdentifyError`] with its numbers:
//!   too few samples, a non-finite or non-positive length, a rank-deficient or
//!   ill-conditioned identification Jacobian (e.g. no φ motion: with φ constant
//!   only R bᵢ − aᵢ is observable), no convergence, or residuals too large for
//!   settled, consistent measurements. No input panics.
//! - The result satisfies the gauge constraints to rounding (tested), so the
//!   identified poses and geometry are comparable with the simulator's truth.
//! - Deterministic: the same data and options give bit-identical results.
//!
//! # What it does not do
//!
//! - No screw-lead, home-pose or dynamic parameters; no outlier rejection
//!   (samples must be taken at rest, settled); no weighting (all legs are
//!   assumed equally accurate).
//! - The identified geometry keeps the nominal `leg_offset_m` (the motor-angle
//!   origin of the model): the length offsets cᵢ are reported separately,
//!   because they are errors of the calibrated counts, not of the mechanism;
//!   subtract them from measured lengths ([`Identification::corrected_lengths_m`]).
//! - Not allocation-free (dynamic matrices): it is a phase, not a control loop.

use nalgebra::{
    Cholesky, DMatrix, DVector, Dyn, Matrix3, Matrix4x3, OMatrix, SMatrix, SVector, U3, Vector2,
    Vector3, Vector4,
};
use serde::{Deserialize, Serialize};

use crate::kinematics::{DkOptions, DkStatus, Mechanism};
use crate::params::{Dynamics, Geometry, ParamError, Pose, RobotParams};

/// Number of shape coordinates per set of four anchors: 8 coordinates minus 3
/// rigid motions.
pub const SHAPE_DOF: usize = 5;

/// One measurement: the four calibrated leg lengths at one pose at rest.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LegSample {
    /// Calibrated leg lengths (counts × metres per count + origin), m.
    pub lengths_m: [f64; 4],
}

/// Options of [`identify`].
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct IdentifyOptions {
    /// Estimate a constant length offset per leg (the encoder calibration's
    /// error). Default false: for the default geometry the offsets are nearly
    /// indistinguishable from anchor shifts along the legs (condition number
    /// 3.8·10³ instead of 3.7·10²), so estimating them costs more than the
    /// ≈ 2 µm offsets of drive-sim's calibration data do: measured over six
    /// seeds, 7–34 µm anchor error (against what lengths can reveal) with
    /// offsets, 1.6–4.5 µm without.
    pub estimate_length_offsets: bool,
    /// Iteration limit of Levenberg–Marquardt. Default 100 (a handful is usual
    /// from the nominal geometry).
    pub max_iterations: u32,
    /// Convergence when the largest change of any anchor, offset or pose
    /// coordinate (φ as arc length at the characteristic length) is below
    /// this, m. Default 1e-11 m.
    pub step_tolerance_m: f64,
    /// A singular value of the identification Jacobian below this fraction of
    /// the largest counts as zero (rank deficiency). Default 1e-9.
    pub rank_tolerance: f64,
    /// Largest accepted condition number of the identification Jacobian (poses
    /// eliminated; all parameters in m, so the number is dimensionless).
    /// Default 10⁴: the designed excitation gives 3.8·10³ with offsets and
    /// 3.7·10² without (see [`excitation_poses`]); poses without φ motion are
    /// rank-deficient.
    pub max_condition_number: f64,
    /// Largest accepted RMS residual at the solution, m. Default 1e-5 m
    /// (10 µm, eight counts): quantisation gives 0.35 µm; more means the
    /// samples were not taken at rest or the model does not fit.
    pub max_residual_rms_m: f64,
    /// Parameter directions whose singular value, over a grid of the whole
    /// workspace at the nominal geometry, is below this fraction of the
    /// largest are not identified but fixed at nominal (see the module doc).
    /// Default 1e-4: such a direction would have a standard deviation of
    /// ≥ 0.4 mm with quantised encoders.
    pub observability_tolerance: f64,
    /// When above 0: of the directions left, those whose singular value over
    /// *the data's own poses* (nominal direct kinematics) is below this
    /// fraction of the largest are fixed at nominal too — what this data
    /// cannot see, rather than a refusal of the whole set (records from a
    /// robot's normal work, which may not vary φ much). Default 0 (off).
    #[serde(default)]
    pub data_observability_tolerance: f64,
}

impl Default for IdentifyOptions {
    fn default() -> Self {
        Self {
            estimate_length_offsets: false,
            max_iterations: 100,
            step_tolerance_m: 1e-11,
            rank_tolerance: 1e-9,
            max_condition_number: 1e4,
            max_residual_rms_m: 1e-5,
            observability_tolerance: 1e-4,
            data_observability_tolerance: 0.0,
        }
    }
}

/// Identifiability of the geometry from a set of poses: the identification
/// Jacobian's parameter part with the poses projected out per sample (its
/// Gram matrix is the Schur complement S of the normal equations). The full
/// Jacobian (parameters and poses) has rank 3·samples + `rank` when every
/// pose is regular.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Identifiability {
    /// Number of parameters (10, or 14 with length offsets).
    pub parameters: usize,
    /// Numerical rank (singular values above `rank_tolerance` × the largest).
    pub rank: usize,
    /// Ratio of the largest to the smallest singular value; infinite when
    /// rank-deficient.
    pub condition_number: f64,
    /// Singular values, ascending, m/m.
    pub singular_values: Vec<f64>,
    /// Parameter directions no data can reveal for this geometry (singular
    /// value over the whole workspace below `observability_tolerance` × the
    /// largest), fixed at nominal and not counted in `parameters`. 3 for the
    /// default geometry (see the module doc).
    pub unobservable: usize,
    /// Singular values over a grid of the whole workspace for all parameters
    /// (10 or 14), ascending, m/m: the geometry's structural limit.
    pub structural_singular_values: Vec<f64>,
}

/// How the iteration ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum IdentifyStatus {
    /// The step fell below the step tolerance.
    StepTolerance,
    /// No step could reduce the cost any more at any damping: a minimum to
    /// machine precision.
    NoFurtherDescent,
}

/// The identified geometry with its uncertainty.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Identification {
    /// The nominal geometry with the identified anchors (in the gauge of the
    /// module doc); `leg_offset_m` and everything else nominal.
    pub geometry: Geometry,
    /// Identified length offset per leg, measured minus true, m (zero when not
    /// estimated).
    pub length_offsets_m: [f64; 4],
    /// Standard deviation of each base anchor coordinate, m.
    pub base_anchor_sigma_m: [[f64; 2]; 4],
    /// Standard deviation of each platform anchor coordinate, m.
    pub platform_anchor_sigma_m: [[f64; 2]; 4],
    /// Standard deviation of each length offset, m (zero when not estimated).
    pub length_offset_sigma_m: [f64; 4],
    /// The identified pose of each sample.
    pub poses: Vec<Pose>,
    /// Standard deviations of each sample's pose (x m, y m, φ rad).
    pub pose_sigma: Vec<[f64; 3]>,
    /// RMS of the leg residuals at the solution, m.
    pub residual_rms_m: f64,
    /// σ̂ = √(SSR/(4K − 3K − parameters)), the residual standard error, m.
    pub sigma_hat_m: f64,
    /// RMS of the leg residuals with the nominal geometry (poses by least
    /// squares, no offsets), m: how much the data disagreed with nominal.
    pub nominal_residual_rms_m: f64,
    /// Identifiability at the solution.
    pub identifiability: Identifiability,
    /// Levenberg–Marquardt iterations.
    pub iterations: u32,
    /// How the iteration ended.
    pub status: IdentifyStatus,
}

impl Identification {
    /// Measured leg lengths corrected by the identified offsets (Lᵢ − cᵢ):
    /// what the identified geometry's inverse kinematics predicts, m.
    pub fn corrected_lengths_m(&self, measured_m: &[f64; 4]) -> [f64; 4] {
        std::array::from_fn(|i| measured_m[i] - self.length_offsets_m[i])
    }

    /// RMS of the anchor standard deviations over all 16 coordinates, m.
    pub fn anchor_sigma_rms_m(&self) -> f64 {
        let sq: f64 = self
            .base_anchor_sigma_m
            .iter()
            .chain(self.platform_anchor_sigma_m.iter())
            .flatten()
            .map(|s| s * s)
            .sum();
        (sq / 16.0).sqrt()
    }
}

/// Why the geometry could not be identified.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum IdentifyError {
    /// The nominal geometry does not describe a mechanism.
    #[error("nominal geometry: {0}")]
    Nominal(#[from] ParamError),
    /// Fewer samples than parameters + 1 (each sample gives one redundant
    /// equation; one more is needed to estimate the noise).
    #[error("{samples} samples, at least {required} needed for {parameters} parameters")]
    TooFewSamples {
        /// Samples given.
        samples: usize,
        /// Samples needed.
        required: usize,
        /// Parameters estimated.
        parameters: usize,
    },
    /// A sample has a non-finite or non-positive length.
    #[error("sample {index}: leg lengths {lengths_m:?} m are not finite and positive")]
    BadSample {
        /// Sample index.
        index: usize,
        /// Its lengths.
        lengths_m: [f64; 4],
    },
    /// The nominal direct kinematics of a sample failed (initialisation).
    #[error("sample {index}: nominal direct kinematics failed ({status:?})")]
    DirectKinematics {
        /// Sample index.
        index: usize,
        /// How it ended.
        status: DkStatus,
    },
    /// The data cannot determine all parameters (e.g. no φ motion).
    #[error(
        "rank-deficient identification Jacobian: rank {rank} of {parameters}, smallest singular values {smallest:?} (largest {largest:e}); vary x, y and φ more"
    )]
    RankDeficient {
        /// Numerical rank.
        rank: usize,
        /// Parameters.
        parameters: usize,
        /// The smallest singular values (up to four, ascending).
        smallest: Vec<f64>,
        /// The largest singular value.
        largest: f64,
    },
    /// The data determine the parameters only poorly.
    #[error(
        "ill-conditioned identification: condition number {condition_number:.3e} above {max:.3e} (smallest singular value {smallest:e}); vary x, y and φ more"
    )]
    IllConditioned {
        /// Condition number found.
        condition_number: f64,
        /// Accepted maximum.
        max: f64,
        /// Smallest singular value.
        smallest: f64,
    },
    /// Levenberg–Marquardt did not converge.
    #[error("no convergence after {iterations} iterations (residual rms {residual_rms_m:e} m)")]
    NoConvergence {
        /// Iterations used.
        iterations: u32,
        /// RMS residual at the last iterate, m.
        residual_rms_m: f64,
    },
    /// The model does not fit the data (samples not at rest, wrong sample order
    /// of the legs, a fault).
    #[error("residual rms {residual_rms_m:e} m above {max_m:e} m: the data do not fit the model")]
    ResidualTooLarge {
        /// RMS residual at the solution, m.
        residual_rms_m: f64,
        /// Accepted maximum, m.
        max_m: f64,
    },
}

/// Identifies anchors (and optionally length offsets) from leg samples taken
/// at rest at varied poses; see the module doc for model, gauge and method.
///
/// Checks the identifiability at the initial point (nominal geometry, nominal
/// DK poses) and again at the solution.
#[allow(non_snake_case)]
pub fn identify(
    nominal: &Geometry,
    data: &[LegSample],
    opts: &IdentifyOptions,
) -> Result<Identification, IdentifyError> {
    let mut model = Model::restrict_to_observable(
        nominal,
        opts.estimate_length_offsets,
        opts.observability_tolerance,
    )?;
    let np = model.parameters();
    let required = np + 1;
    if data.len() < required {
        return Err(IdentifyError::TooFewSamples {
            samples: data.len(),
            required,
            parameters: np,
        });
    }
    for (index, s) in data.iter().enumerate() {
        if !s.lengths_m.iter().all(|l| l.is_finite() && *l > 0.0) {
            return Err(IdentifyError::BadSample {
                index,
                lengths_m: s.lengths_m,
            });
        }
    }
    // Initial poses: nominal DK from the home pose.
    let mech = Mechanism::new(RobotParams {
        geometry: nominal.clone(),
        dynamics: Dynamics::default(),
    })?;
    let home = nominal.home_pose.to_vector();
    let mut poses = Vec::with_capacity(data.len());
    let mut nominal_ssr = 0.0;
    for (index, s) in data.iter().enumerate() {
        let sol = mech.direct_kinematics(&Vector4::from(s.lengths_m), &home, &DkOptions::default());
        if sol.status != DkStatus::Converged {
            return Err(IdentifyError::DirectKinematics {
                index,
                status: sol.status,
            });
        }
        nominal_ssr += sol.residual_m.norm_squared();
        poses.push(sol.q);
    }
    let measured: Vec<Vector4<f64>> = data.iter().map(|s| Vector4::from(s.lengths_m)).collect();
    if opts.data_observability_tolerance > 0.0 {
        model.restrict_to_data(&poses, opts.data_observability_tolerance);
    }
    let np = model.parameters();
    let mut p = DVector::zeros(np);
    check_identifiability(
        &model.identifiability(&p, &poses, opts.rank_tolerance),
        opts,
    )?;

    let mut cost = model.cost(&p, &poses, &measured);
    let mut lambda = 1e-4;
    let mut iterations = 0;
    let mut status = None;
    while iterations < opts.max_iterations {
        iterations += 1;
        let normal = model.normal_equations(&p, &poses, &measured);
        let mut accepted = false;
        for _ in 0..20 {
            let Some((dp, dq)) = normal.solve(lambda) else {
                lambda *= 10.0;
                continue;
            };
            let p_new = &p + &dp;
            let poses_new: Vec<Vector3<f64>> = poses.iter().zip(&dq).map(|(q, d)| q + d).collect();
            let cost_new = model.cost(&p_new, &poses_new, &measured);
            if cost_new.is_finite() && cost_new <= cost {
                let step = dp
                    .amax()
                    .max(dq.iter().map(|d| model.pose_step_m(d)).fold(0.0, f64::max));
                p = p_new;
                poses = poses_new;
                cost = cost_new;
                lambda = (lambda * 0.1).max(1e-15);
                accepted = true;
                if step < opts.step_tolerance_m {
                    status = Some(IdentifyStatus::StepTolerance);
                }
                break;
            }
            lambda *= 10.0;
        }
        if !accepted {
            status = Some(IdentifyStatus::NoFurtherDescent);
        }
        if status.is_some() {
            break;
        }
    }
    let m = 4 * data.len();
    let residual_rms_m = (cost / m as f64).sqrt();
    let Some(status) = status else {
        return Err(IdentifyError::NoConvergence {
            iterations,
            residual_rms_m,
        });
    };
    if residual_rms_m.is_nan() || residual_rms_m > opts.max_residual_rms_m {
        return Err(IdentifyError::ResidualTooLarge {
            residual_rms_m,
            max_m: opts.max_residual_rms_m,
        });
    }
    let identifiability = model.identifiability(&p, &poses, opts.rank_tolerance);
    check_identifiability(&identifiability, opts)?;

    // Covariance σ̂²(JᵀJ)⁻¹: the parameter block is σ̂² S⁻¹ (block inversion);
    // the pose blocks are σ̂²(H_qq⁻¹ + H_qq⁻¹ H_qp S⁻¹ H_pq H_qq⁻¹).
    let dof = m - 3 * data.len() - np;
    let sigma_hat_m = (cost / dof as f64).sqrt();
    let var = sigma_hat_m * sigma_hat_m;
    let normal = model.normal_equations(&p, &poses, &measured);
    let S = normal.schur(0.0);
    let S_inv = S
        .clone()
        .cholesky()
        .map(|c| c.inverse())
        .unwrap_or_else(|| DMatrix::from_element(np, np, f64::NAN));
    let cov_p = &model.basis * (&S_inv * var) * model.basis.transpose();
    let cov_a = model.na * cov_p.view((0, 0), (SHAPE_DOF, SHAPE_DOF)) * model.na.transpose();
    let cov_b = model.nb
        * cov_p.view((SHAPE_DOF, SHAPE_DOF), (SHAPE_DOF, SHAPE_DOF))
        * model.nb.transpose();
    let anchor_sigma = |cov: &SMatrix<f64, 8, 8>| {
        std::array::from_fn(|i| {
            std::array::from_fn(|j| cov[(2 * i + j, 2 * i + j)].max(0.0).sqrt())
        })
    };
    let mut length_offset_sigma_m = [0.0; 4];
    if model.offsets {
        for (i, s) in length_offset_sigma_m.iter_mut().enumerate() {
            let k = 2 * SHAPE_DOF + i;
            *s = cov_p[(k, k)].max(0.0).sqrt();
        }
    }
    let pose_sigma = normal
        .blocks
        .iter()
        .map(|blk| match blk.hqq.cholesky() {
            Some(c) => {
                let hqq_inv = c.inverse();
                let t = &blk.hpq * hqq_inv; // np×3
                let cov = (hqq_inv + t.transpose() * &S_inv * &t) * var;
                std::array::from_fn(|j| cov[(j, j)].max(0.0).sqrt())
            }
            None => [f64::NAN; 3],
        })
        .collect();
    let (a, b, c) = model.unpack(&p);
    let mut geometry = nominal.clone();
    geometry.base_anchors_m = a.map(|v| [v.x, v.y]);
    geometry.platform_anchors_m = b.map(|v| [v.x, v.y]);
    Ok(Identification {
        geometry,
        length_offsets_m: c.into(),
        base_anchor_sigma_m: anchor_sigma(&cov_a),
        platform_anchor_sigma_m: anchor_sigma(&cov_b),
        length_offset_sigma_m,
        poses: poses.iter().map(Pose::from_vector).collect(),
        pose_sigma,
        residual_rms_m,
        sigma_hat_m,
        nominal_residual_rms_m: (nominal_ssr / m as f64).sqrt(),
        identifiability,
        iterations,
        status,
    })
}

/// Identifiability of `geometry`'s anchors (and length offsets, if
/// `estimate_length_offsets`) from samples at `poses`: singular values of the
/// identification Jacobian with the poses eliminated, rank with the default
/// tolerance of [`IdentifyOptions`]. Use it to judge a set of poses before
/// driving to them.
pub fn identifiability(
    geometry: &Geometry,
    poses: &[Pose],
    estimate_length_offsets: bool,
) -> Identifiability {
    let q: Vec<Vector3<f64>> = poses.iter().map(|p| p.to_vector()).collect();
    let d = IdentifyOptions::default();
    let tol = d.rank_tolerance;
    match Model::restrict_to_observable(
        geometry,
        estimate_length_offsets,
        d.observability_tolerance,
    ) {
        Ok(model) => model.identifiability(&DVector::zeros(model.parameters()), &q, tol),
        Err(_) => {
            let n = 2 * SHAPE_DOF + if estimate_length_offsets { 4 } else { 0 };
            Identifiability {
                parameters: n,
                rank: 0,
                condition_number: f64::INFINITY,
                singular_values: vec![0.0; n],
                unobservable: n,
                structural_singular_values: vec![0.0; n],
            }
        }
    }
}

/// Options of [`excitation_poses`].
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ExcitationOptions {
    /// Number of poses. Default 24 ([`identify`] needs one more sample than it
    /// identifies parameters: 8 for the default geometry, 12 with offsets;
    /// more average the noise).
    pub count: usize,
    /// Fraction of each workspace half-range used around its centre, 1.
    /// Default 0.9 (a margin for the point-to-point moves' overshoot).
    pub workspace_fraction: f64,
    /// Candidate grid points per axis (x, y, φ). Default 5 (125 candidates).
    pub grid_points_per_axis: usize,
    /// Design for the length offsets as well. Default true: the same design
    /// serves identification without offsets (condition 371, against 404 for
    /// a design without them) and with them (3.8·10³).
    pub with_length_offsets: bool,
}

impl Default for ExcitationOptions {
    fn default() -> Self {
        Self {
            count: 24,
            workspace_fraction: 0.9,
            grid_points_per_axis: 5,
            with_length_offsets: true,
        }
    }
}

/// A designed set of excitation poses inside `geometry`'s workspace, ordered
/// as a short tour starting next to the home pose.
///
/// Candidates: a regular grid over x, y and φ within `workspace_fraction` of
/// the workspace. Each sample contributes a rank-one term g gᵀ to the
/// information matrix S of the parameters (g = Aᵀw, with w the unit left null
/// vector of the sample's pose Jacobian and A its parameter Jacobian); the
/// poses are chosen greedily for the largest gain in log det S (D-optimal,
/// with a small regularisation until S is regular), then improved by exchange
/// passes (swap a chosen pose for a candidate while log det S grows). The
/// tour: nearest neighbour in leg space (largest leg change, the time a
/// point-to-point move in leg space takes) from the home pose, then 2-opt.
///
/// Measured with the default geometry and options: 24 poses, condition number
/// 371 without offsets and 3.8·10³ with (7 and 11 identified parameters;
/// test `excitation_is_well_conditioned`); the tour is 1.48 m of largest leg
/// change (2.08 m sorted by x). Returns
/// an empty vector if the geometry is invalid or `count` is zero; fewer than
/// `count` poses if the grid has fewer candidates.
pub fn excitation_poses(geometry: &Geometry, opts: &ExcitationOptions) -> Vec<Pose> {
    let Ok(model) = Model::restrict_to_observable(
        geometry,
        opts.with_length_offsets,
        IdentifyOptions::default().observability_tolerance,
    ) else {
        return Vec::new();
    };
    let np = model.parameters();
    let n = opts.grid_points_per_axis.max(2);
    let frac = opts.workspace_fraction.clamp(0.0, 1.0);
    let w = &geometry.workspace;
    let axis = |r: [f64; 2], k: usize| {
        let (c, h) = ((r[0] + r[1]) / 2.0, (r[1] - r[0]) / 2.0 * frac);
        c - h + 2.0 * h * k as f64 / (n - 1) as f64
    };
    let zero = DVector::zeros(np);
    let mut cand: Vec<(Vector3<f64>, DVector<f64>)> = Vec::new();
    for ix in 0..n {
        for iy in 0..n {
            for ip in 0..n {
                let q = Vector3::new(
                    axis(w.x_range_m, ix),
                    axis(w.y_range_m, iy),
                    axis(w.phi_range_rad, ip),
                );
                if let Some(g) = model.information_vector(&zero, &q) {
                    cand.push((q, g));
                }
            }
        }
    }
    let count = opts.count.min(cand.len());
    if count == 0 {
        return Vec::new();
    }
    let reg = 1e-6;
    let information = |chosen: &[usize]| {
        let mut s = DMatrix::identity(np, np) * reg;
        for &k in chosen {
            s += &cand[k].1 * cand[k].1.transpose();
        }
        s
    };
    // Greedy: the candidate with the largest gᵀ S⁻¹ g (matrix determinant lemma).
    let mut chosen: Vec<usize> = Vec::with_capacity(count);
    let mut s = DMatrix::identity(np, np) * reg;
    while chosen.len() < count {
        let Some(chol) = s.clone().cholesky() else {
            break;
        };
        let best = (0..cand.len())
            .filter(|k| !chosen.contains(k))
            .map(|k| (k, cand[k].1.dot(&chol.solve(&cand[k].1))))
            .fold(None, |acc: Option<(usize, f64)>, (k, v)| match acc {
                Some((_, bv)) if bv >= v => acc,
                _ => Some((k, v)),
            });
        let Some((k, _)) = best else { break };
        s += &cand[k].1 * cand[k].1.transpose();
        chosen.push(k);
    }
    // Exchange passes (Fedorov), bounded: swapping chosen gₒ for candidate
    // gₖ multiplies det S by (1 − dₒ)(1 + dₖ) + (gₒᵀS⁻¹gₖ)², dⱼ = gⱼᵀS⁻¹gⱼ
    // (the determinant lemma twice); the best swap per slot is taken.
    for _ in 0..3 {
        let mut improved = false;
        for slot in 0..chosen.len() {
            let Some(chol) = information(&chosen).cholesky() else {
                break;
            };
            let mg: Vec<DVector<f64>> = cand.iter().map(|(_, g)| chol.solve(g)).collect();
            let o = chosen[slot];
            let d_o = cand[o].1.dot(&mg[o]);
            let mut best = (o, 1.0 + 1e-9);
            for k in 0..cand.len() {
                if chosen.contains(&k) {
                    continue;
                }
                let ratio =
                    (1.0 - d_o) * (1.0 + cand[k].1.dot(&mg[k])) + cand[o].1.dot(&mg[k]).powi(2);
                if ratio > best.1 {
                    best = (k, ratio);
                }
            }
            if best.0 != o {
                chosen[slot] = best.0;
                improved = true;
            }
        }
        if !improved {
            break;
        }
    }
    let legs: Vec<Vector4<f64>> = chosen
        .iter()
        .map(|&k| model.leg_lengths(&zero, &cand[k].0))
        .collect();
    let home_legs = model.leg_lengths(&zero, &geometry.home_pose.to_vector());
    let order = short_tour(&home_legs, &legs);
    order
        .into_iter()
        .map(|i| Pose::from_vector(&cand[chosen[i]].0))
        .collect()
}

/// The first-order least-squares rigid motion that best maps `nominal` onto
/// `actual` anchors (design drawings onto the real part): mean translation of
/// the deviations and the rotation Σ(nᵢ − n̄) × δᵢ / Σ|nᵢ − n̄|². Both are zero
/// (to rounding) for anchors in this module's gauge; the identification and
/// `RobotParams::perturbed` guarantee that.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct RigidFit {
    /// Mean deviation (x, y), m.
    pub translation_m: [f64; 2],
    /// Rotation about the nominal centroid, rad.
    pub rotation_rad: f64,
}

/// The rigid part of the deviation of `actual` from `nominal` (see
/// [`RigidFit`]). Rotation 0 if all nominal anchors coincide.
pub fn rigid_fit(nominal: &[[f64; 2]; 4], actual: &[[f64; 2]; 4]) -> RigidFit {
    let c = centroid(nominal);
    let (mut t, mut m, mut r2) = ([0.0; 2], 0.0, 0.0);
    for i in 0..4 {
        let (dx, dy) = (actual[i][0] - nominal[i][0], actual[i][1] - nominal[i][1]);
        let (nx, ny) = (nominal[i][0] - c[0], nominal[i][1] - c[1]);
        t[0] += dx / 4.0;
        t[1] += dy / 4.0;
        m += nx * dy - ny * dx;
        r2 += nx * nx + ny * ny;
    }
    RigidFit {
        translation_m: t,
        rotation_rad: if r2 > 0.0 { m / r2 } else { 0.0 },
    }
}

/// `actual` with the rigid part of its deviation from `nominal` removed: the
/// deviation projected orthogonally onto the complement of the rigid motions
/// of the nominal anchors, so that [`rigid_fit`] of the result is zero. The
/// pure shape error, expressed in the frame the nominal anchors fit best.
/// Removes only the translation if all nominal anchors coincide.
pub fn shape_part(nominal: &[[f64; 2]; 4], actual: &[[f64; 2]; 4]) -> [[f64; 2]; 4] {
    let mut d = SVector::<f64, 8>::from_fn(|k, _| actual[k / 2][k % 2] - nominal[k / 2][k % 2]);
    for u in rigid_basis(nominal) {
        d -= u * u.dot(&d);
    }
    std::array::from_fn(|i| [nominal[i][0] + d[2 * i], nominal[i][1] + d[2 * i + 1]])
}

// ---------------------------------------------------------------------------
// The model: parameters, residuals, Jacobians, normal equations.

/// Residual model over the gauge-free parameters
/// p = (z_a ∈ ℝ⁵, z_b ∈ ℝ⁵, c ∈ ℝ⁴ optional), a = a_nom + N_a z_a,
/// b = b_nom + N_b z_b, with N orthonormal bases of the shape space.
#[derive(Debug, Clone)]
struct Model {
    a_nom: SVector<f64, 8>,
    b_nom: SVector<f64, 8>,
    na: SMatrix<f64, 8, SHAPE_DOF>,
    nb: SMatrix<f64, 8, SHAPE_DOF>,
    offsets: bool,
    char_len_m: f64,
    /// Orthonormal basis (full parameters × identified parameters) of the
    /// parameter subspace that is identified; the identity until
    /// [`Model::restrict_to_observable`].
    basis: DMatrix<f64>,
    /// Singular values over the workspace grid of the full parameters,
    /// ascending (empty until restricted).
    structural_sv: Vec<f64>,
}

/// One sample's blocks of the normal equations.
#[derive(Debug, Clone)]
struct SampleBlocks {
    /// A_kᵀB_k, parameters × 3.
    hpq: OMatrix<f64, Dyn, U3>,
    /// B_kᵀB_k.
    hqq: Matrix3<f64>,
    /// B_kᵀr_k.
    gq: Vector3<f64>,
}

/// Normal equations JᵀJ, Jᵀr in block form.
#[derive(Debug, Clone)]
struct Normal {
    hpp: DMatrix<f64>,
    gp: DVector<f64>,
    blocks: Vec<SampleBlocks>,
}

impl Normal {
    /// Marquardt-damped Schur complement S = H_pp − Σ H_pq H_qq⁻¹ H_qp.
    fn schur(&self, lambda: f64) -> DMatrix<f64> {
        let mut s = damp(&self.hpp, lambda);
        for blk in &self.blocks {
            if let Some(c) = damp3(&blk.hqq, lambda).cholesky() {
                let t = &blk.hpq * c.inverse();
                s -= &t * blk.hpq.transpose();
            }
        }
        s
    }

    /// The damped Gauss–Newton step (Δp, Δqₖ) by the Schur complement.
    fn solve(&self, lambda: f64) -> Option<(DVector<f64>, Vec<Vector3<f64>>)> {
        let mut s = damp(&self.hpp, lambda);
        let mut rhs = -&self.gp;
        let mut inv = Vec::with_capacity(self.blocks.len());
        for blk in &self.blocks {
            let hinv = damp3(&blk.hqq, lambda).cholesky()?.inverse();
            let t = &blk.hpq * hinv;
            s -= &t * blk.hpq.transpose();
            rhs += &t * blk.gq;
            inv.push(hinv);
        }
        let dp = Cholesky::<f64, Dyn>::new(s)?.solve(&rhs);
        let dq = self
            .blocks
            .iter()
            .zip(&inv)
            .map(|(blk, hinv)| hinv * (-blk.gq - blk.hpq.transpose() * &dp))
            .collect();
        let finite = dp.iter().all(|v| v.is_finite());
        finite.then_some((dp, dq))
    }
}

impl Model {
    fn new(nominal: &Geometry, offsets: bool) -> Result<Self, ParamError> {
        let flat = |p: &[[f64; 2]; 4]| SVector::<f64, 8>::from_fn(|k, _| p[k / 2][k % 2]);
        for v in nominal
            .base_anchors_m
            .iter()
            .chain(nominal.platform_anchors_m.iter())
            .flatten()
        {
            if !v.is_finite() {
                return Err(ParamError::NotFinite {
                    field: "geometry anchors",
                    value: *v,
                });
            }
        }
        let na = shape_basis(&nominal.base_anchors_m).ok_or(ParamError::Inconsistent {
            field: "geometry.base_anchors_m",
            reason: "all base anchors coincide".to_owned(),
        })?;
        let nb = shape_basis(&nominal.platform_anchors_m).ok_or(ParamError::Inconsistent {
            field: "geometry.platform_anchors_m",
            reason: "all platform anchors coincide".to_owned(),
        })?;
        let full = 2 * SHAPE_DOF + if offsets { 4 } else { 0 };
        Ok(Self {
            a_nom: flat(&nominal.base_anchors_m),
            b_nom: flat(&nominal.platform_anchors_m),
            na,
            nb,
            offsets,
            char_len_m: nominal.characteristic_length_m().max(1e-3),
            basis: DMatrix::identity(full, full),
            structural_sv: Vec::new(),
        })
    }

    /// The model restricted to the parameter directions the mechanism can
    /// reveal at all: the information matrix of a 7×7×7 grid over the whole
    /// workspace at the nominal geometry (the best data possible), with the
    /// directions whose singular value is below `tolerance` × the largest
    /// dropped (fixed at nominal, like the gauge).
    fn restrict_to_observable(
        nominal: &Geometry,
        offsets: bool,
        tolerance: f64,
    ) -> Result<Self, ParamError> {
        let mut model = Self::new(nominal, offsets)?;
        let n = model.full_parameters();
        let w = &nominal.workspace;
        let at = |r: [f64; 2], k: usize| r[0] + (r[1] - r[0]) * k as f64 / 6.0;
        let zero = DVector::zeros(n);
        let mut s = DMatrix::zeros(n, n);
        for ix in 0..7 {
            for iy in 0..7 {
                for ip in 0..7 {
                    let q = Vector3::new(
                        at(w.x_range_m, ix),
                        at(w.y_range_m, iy),
                        at(w.phi_range_rad, ip),
                    );
                    if let Some(g) = model.information_vector(&zero, &q) {
                        s += &g * g.transpose();
                    }
                }
            }
        }
        let eig = s.symmetric_eigen();
        let mut order: Vec<usize> = (0..n).collect();
        order.sort_by(|&i, &j| eig.eigenvalues[j].total_cmp(&eig.eigenvalues[i]));
        let sv: Vec<f64> = order
            .iter()
            .map(|&k| eig.eigenvalues[k].max(0.0).sqrt())
            .collect();
        let largest = sv.first().copied().unwrap_or(0.0);
        let kept: Vec<usize> = order
            .iter()
            .zip(&sv)
            .filter(|(_, v)| largest > 0.0 && **v > tolerance * largest)
            .map(|(&k, _)| k)
            .collect();
        let mut basis = DMatrix::zeros(n, kept.len());
        for (c, &k) in kept.iter().enumerate() {
            basis.set_column(c, &eig.eigenvectors.column(k));
        }
        model.basis = basis;
        model.structural_sv = sv.into_iter().rev().collect();
        Ok(model)
    }

    /// Keeps, of the directions identified, only those the poses observe:
    /// singular value of the identification Jacobian over `poses` above
    /// `tolerance` × the largest; the others stay at nominal like the
    /// structural ones (and count as unobservable in the report).
    fn restrict_to_data(&mut self, poses: &[Vector3<f64>], tolerance: f64) {
        let np = self.parameters();
        let p = DVector::zeros(np);
        let mut s = DMatrix::zeros(np, np);
        for q in poses {
            if let Some(g) = self.information_vector(&p, q) {
                s += &g * g.transpose();
            }
        }
        let eig = s.symmetric_eigen();
        let sv = |k: usize| eig.eigenvalues[k].max(0.0).sqrt();
        let largest = (0..np).map(sv).fold(0.0, f64::max);
        let kept: Vec<usize> = (0..np)
            .filter(|&k| largest > 0.0 && sv(k) > tolerance * largest)
            .collect();
        let mut v = DMatrix::zeros(np, kept.len());
        for (c, &k) in kept.iter().enumerate() {
            v.set_column(c, &eig.eigenvectors.column(k));
        }
        self.basis = &self.basis * v;
    }

    /// Parameters of the full model (10, or 14 with offsets).
    fn full_parameters(&self) -> usize {
        2 * SHAPE_DOF + if self.offsets { 4 } else { 0 }
    }

    /// Parameters identified (the columns of the basis).
    fn parameters(&self) -> usize {
        self.basis.ncols()
    }

    fn unpack(&self, p: &DVector<f64>) -> ([Vector2<f64>; 4], [Vector2<f64>; 4], Vector4<f64>) {
        let p = &self.basis * p;
        let za = SVector::<f64, SHAPE_DOF>::from_fn(|k, _| p[k]);
        let zb = SVector::<f64, SHAPE_DOF>::from_fn(|k, _| p[SHAPE_DOF + k]);
        let a = self.a_nom + self.na * za;
        let b = self.b_nom + self.nb * zb;
        let c = if self.offsets {
            Vector4::from_fn(|i, _| p[2 * SHAPE_DOF + i])
        } else {
            Vector4::zeros()
        };
        (
            std::array::from_fn(|i| Vector2::new(a[2 * i], a[2 * i + 1])),
            std::array::from_fn(|i| Vector2::new(b[2 * i], b[2 * i + 1])),
            c,
        )
    }

    /// Inverse kinematics with the offsets: |p + R b − a| + c.
    fn leg_lengths(&self, p: &DVector<f64>, q: &Vector3<f64>) -> Vector4<f64> {
        let (a, b, c) = self.unpack(p);
        let (cs, sn) = (q.z.cos(), q.z.sin());
        Vector4::from_fn(|i, _| {
            let rb = Vector2::new(cs * b[i].x - sn * b[i].y, sn * b[i].x + cs * b[i].y);
            (Vector2::new(q.x, q.y) + rb - a[i]).norm() + c[i]
        })
    }

    fn cost(&self, p: &DVector<f64>, poses: &[Vector3<f64>], measured: &[Vector4<f64>]) -> f64 {
        poses
            .iter()
            .zip(measured)
            .map(|(q, l)| (self.leg_lengths(p, q) - l).norm_squared())
            .sum()
    }

    /// Jacobians of one sample's residuals: A (4 × parameters) and B (4 × 3).
    #[allow(non_snake_case)]
    fn jacobians(&self, p: &DVector<f64>, q: &Vector3<f64>) -> (DMatrix<f64>, Matrix4x3<f64>) {
        let (a, b, _) = self.unpack(p);
        let (cs, sn) = (q.z.cos(), q.z.sin());
        let mut A = DMatrix::zeros(4, self.full_parameters());
        let mut B = Matrix4x3::zeros();
        for i in 0..4 {
            let rb = Vector2::new(cs * b[i].x - sn * b[i].y, sn * b[i].x + cs * b[i].y);
            let d = Vector2::new(q.x, q.y) + rb - a[i];
            let u = d / d.norm();
            // ∂l/∂b = Rᵀu (the platform anchor is rotated into the base frame).
            let rtu = Vector2::new(cs * u.x + sn * u.y, -sn * u.x + cs * u.y);
            for k in 0..SHAPE_DOF {
                A[(i, k)] = -(u.x * self.na[(2 * i, k)] + u.y * self.na[(2 * i + 1, k)]);
                A[(i, SHAPE_DOF + k)] =
                    rtu.x * self.nb[(2 * i, k)] + rtu.y * self.nb[(2 * i + 1, k)];
            }
            if self.offsets {
                A[(i, 2 * SHAPE_DOF + i)] = 1.0;
            }
            B[(i, 0)] = u.x;
            B[(i, 1)] = u.y;
            B[(i, 2)] = rb.x * u.y - rb.y * u.x;
        }
        (A * &self.basis, B)
    }

    fn normal_equations(
        &self,
        p: &DVector<f64>,
        poses: &[Vector3<f64>],
        measured: &[Vector4<f64>],
    ) -> Normal {
        let np = self.parameters();
        let mut hpp = DMatrix::zeros(np, np);
        let mut gp = DVector::zeros(np);
        let mut blocks = Vec::with_capacity(poses.len());
        for (q, l) in poses.iter().zip(measured) {
            let r = self.leg_lengths(p, q) - l;
            let (a, b) = self.jacobians(p, q);
            hpp += a.transpose() * &a;
            gp += a.transpose() * r;
            blocks.push(SampleBlocks {
                hpq: a.transpose() * b,
                hqq: b.transpose() * b,
                gq: b.transpose() * r,
            });
        }
        Normal { hpp, gp, blocks }
    }

    /// g = Aᵀw, w the unit left null vector of B (the sample's one redundant
    /// direction): the sample's contribution g gᵀ to S. `None` at a singular
    /// pose.
    #[allow(non_snake_case)]
    fn information_vector(&self, p: &DVector<f64>, q: &Vector3<f64>) -> Option<DVector<f64>> {
        let (A, B) = self.jacobians(p, q);
        // wᵢ = (−1)ⁱ det(B without row i): orthogonal to every column of B.
        let w = Vector4::from_fn(|i, _| {
            let rows: Vec<usize> = (0..4).filter(|&r| r != i).collect();
            let m = Matrix3::from_fn(|r, c| B[(rows[r], c)]);
            if i % 2 == 0 {
                m.determinant()
            } else {
                -m.determinant()
            }
        });
        let n = w.norm();
        if !(n.is_finite() && n > 1e-12) {
            return None;
        }
        let w = w / n;
        Some(A.transpose() * DVector::from_column_slice(w.as_slice()))
    }

    fn identifiability(
        &self,
        p: &DVector<f64>,
        poses: &[Vector3<f64>],
        rank_tolerance: f64,
    ) -> Identifiability {
        let np = self.parameters();
        let mut s = DMatrix::zeros(np, np);
        for q in poses {
            if let Some(g) = self.information_vector(p, q) {
                s += &g * g.transpose();
            }
        }
        let mut sv: Vec<f64> = s
            .symmetric_eigen()
            .eigenvalues
            .iter()
            .map(|e| e.max(0.0).sqrt())
            .collect();
        sv.sort_by(f64::total_cmp);
        let largest = sv.last().copied().unwrap_or(0.0);
        let rank = sv
            .iter()
            .filter(|v| largest > 0.0 && **v > rank_tolerance * largest)
            .count();
        let smallest = sv.first().copied().unwrap_or(0.0);
        let condition_number = if np > 0 && rank == np && smallest > 0.0 {
            largest / smallest
        } else {
            f64::INFINITY
        };
        Identifiability {
            parameters: np,
            rank,
            condition_number,
            singular_values: sv,
            unobservable: self.full_parameters() - np,
            structural_singular_values: self.structural_sv.clone(),
        }
    }

    /// Size of a pose step, m (φ as arc length at the characteristic length).
    fn pose_step_m(&self, d: &Vector3<f64>) -> f64 {
        d.x.abs().max(d.y.abs()).max((d.z * self.char_len_m).abs())
    }
}

fn check_identifiability(
    id: &Identifiability,
    opts: &IdentifyOptions,
) -> Result<(), IdentifyError> {
    let largest = id.singular_values.last().copied().unwrap_or(0.0);
    if id.rank < id.parameters || id.parameters == 0 {
        return Err(IdentifyError::RankDeficient {
            rank: id.rank,
            parameters: id.parameters,
            smallest: id.singular_values.iter().take(4).copied().collect(),
            largest,
        });
    }
    if id.condition_number.is_nan() || id.condition_number > opts.max_condition_number {
        return Err(IdentifyError::IllConditioned {
            condition_number: id.condition_number,
            max: opts.max_condition_number,
            smallest: id.singular_values.first().copied().unwrap_or(0.0),
        });
    }
    Ok(())
}

fn damp(h: &DMatrix<f64>, lambda: f64) -> DMatrix<f64> {
    let mut out = h.clone();
    let floor = h.diagonal().amax() * 1e-12;
    for k in 0..h.nrows() {
        out[(k, k)] += lambda * h[(k, k)].max(floor);
    }
    out
}

fn damp3(h: &Matrix3<f64>, lambda: f64) -> Matrix3<f64> {
    let floor = h.diagonal().amax() * 1e-12;
    let mut out = *h;
    for k in 0..3 {
        out[(k, k)] += lambda * h[(k, k)].max(floor);
    }
    out
}

fn centroid(p: &[[f64; 2]; 4]) -> [f64; 2] {
    let s = p
        .iter()
        .fold([0.0, 0.0], |acc, v| [acc[0] + v[0], acc[1] + v[1]]);
    [s[0] / 4.0, s[1] / 4.0]
}

/// Orthonormal basis of the rigid motions of four points (x0, y0, … y3):
/// translation x, translation y, and (if the points do not coincide) rotation
/// about their centroid. The three are orthogonal by construction.
fn rigid_basis(nominal: &[[f64; 2]; 4]) -> Vec<SVector<f64, 8>> {
    let c = centroid(nominal);
    let tx = SVector::<f64, 8>::from_fn(|k, _| if k % 2 == 0 { 0.5 } else { 0.0 });
    let ty = SVector::<f64, 8>::from_fn(|k, _| if k % 2 == 1 { 0.5 } else { 0.0 });
    let rot = SVector::<f64, 8>::from_fn(|k, _| {
        let i = k / 2;
        if k % 2 == 0 {
            -(nominal[i][1] - c[1])
        } else {
            nominal[i][0] - c[0]
        }
    });
    let n = rot.norm();
    if n > 1e-9 && n.is_finite() {
        vec![tx, ty, rot / n]
    } else {
        vec![tx, ty]
    }
}

/// Orthonormal basis of the shape space (the complement of the rigid motions),
/// by pivoted Gram–Schmidt over the unit vectors. `None` if the anchors
/// coincide (no rotation defined).
fn shape_basis(nominal: &[[f64; 2]; 4]) -> Option<SMatrix<f64, 8, SHAPE_DOF>> {
    let mut basis = rigid_basis(nominal);
    if basis.len() != 3 {
        return None;
    }
    let mut out = SMatrix::<f64, 8, SHAPE_DOF>::zeros();
    for col in 0..SHAPE_DOF {
        // The unit vector with the largest part outside the current span: its
        // norm is at least √(1/8) since the remaining dimension is ≥ 1.
        let mut best: Option<SVector<f64, 8>> = None;
        for k in 0..8 {
            let mut v = SVector::<f64, 8>::zeros();
            v[k] = 1.0;
            for u in &basis {
                v -= u * u.dot(&v);
            }
            if best.as_ref().is_none_or(|b| v.norm() > b.norm()) {
                best = Some(v);
            }
        }
        let v = best?;
        let v = v / v.norm();
        out.set_column(col, &v);
        basis.push(v);
    }
    Some(out)
}

/// Order `points` (leg-length vectors) as an open tour from `start`: nearest
/// neighbour under the largest leg change, then 2-opt until no reversal
/// shortens it. Returns indices into `points`.
fn short_tour(start: &Vector4<f64>, points: &[Vector4<f64>]) -> Vec<usize> {
    let dist = |a: &Vector4<f64>, b: &Vector4<f64>| (a - b).amax();
    let mut order: Vec<usize> = Vec::with_capacity(points.len());
    let mut left: Vec<usize> = (0..points.len()).collect();
    let mut at = *start;
    while !left.is_empty() {
        let (pos, _) = left
            .iter()
            .enumerate()
            .fold((0, f64::INFINITY), |acc, (pos, &k)| {
                let d = dist(&at, &points[k]);
                if d < acc.1 { (pos, d) } else { acc }
            });
        let k = left.remove(pos);
        at = points[k];
        order.push(k);
    }
    let pt = |order: &[usize], i: usize| if i == 0 { *start } else { points[order[i - 1]] };
    // 2-opt on the open path start → order[0] → … → order[n−1].
    let n = order.len();
    for _ in 0..50 {
        let mut improved = false;
        for i in 1..n {
            for j in i + 1..=n {
                // Reverse order[i−1..j): edges (pt(i−1), pt(i)) and (pt(j), pt(j+1)).
                let a = pt(&order, i - 1);
                let b = pt(&order, i);
                let c = pt(&order, j);
                let before = dist(&a, &b)
                    + if j < n {
                        dist(&c, &points[order[j]])
                    } else {
                        0.0
                    };
                let after = dist(&a, &c)
                    + if j < n {
                        dist(&b, &points[order[j]])
                    } else {
                        0.0
                    };
                if after + 1e-12 < before {
                    order[i - 1..j].reverse();
                    improved = true;
                }
            }
        }
        if !improved {
            break;
        }
    }
    order
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::params::Perturbation;

    /// Offsets of the size drive-sim's calibration data error has (σ 2 µm).
    const OFFSETS_M: [f64; 4] = [1.8e-6, -2.6e-6, 0.7e-6, -1.3e-6];
    /// Fractional origin of each drive's count grid, counts.
    const GRID_SHIFT_COUNTS: [f64; 4] = [0.31, 0.77, 0.05, 0.52];

    fn nominal() -> RobotParams {
        RobotParams::default()
    }

    fn m_per_count(p: &RobotParams) -> f64 {
        p.geometry.screw_lead_m / f64::from(p.dynamics.encoder_counts_per_rev)
    }

    /// What the gateway measures at rest after the nominal-controlled robot
    /// was sent to each of `commanded`: the true mechanism stands where its
    /// legs have the nominal lengths (least squares), the calibrated counts
    /// read the true lengths plus the calibration error, quantised (floor)
    /// on each drive's count grid. Returns the samples and the true poses.
    fn measure(truth: &RobotParams, commanded: &[Pose]) -> (Vec<LegSample>, Vec<Vector3<f64>>) {
        let nom = Mechanism::new(nominal()).expect("valid nominal");
        let tru = Mechanism::new(truth.clone()).expect("valid truth");
        let q = m_per_count(truth);
        let mut samples = Vec::new();
        let mut poses = Vec::new();
        for c in commanded {
            let qc = c.to_vector();
            let qt = tru
                .direct_kinematics(&nom.leg_lengths(&qc), &qc, &DkOptions::default())
                .q;
            let l = tru.leg_lengths(&qt);
            let lengths_m = std::array::from_fn(|i| {
                let s = GRID_SHIFT_COUNTS[i];
                (((l[i] + OFFSETS_M[i]) / q - s).floor() + s) * q
            });
            samples.push(LegSample { lengths_m });
            poses.push(qt);
        }
        (samples, poses)
    }

    fn anchor_rms_error_m(a: &Geometry, b: &Geometry) -> f64 {
        let sq: f64 = a
            .base_anchors_m
            .iter()
            .chain(a.platform_anchors_m.iter())
            .flatten()
            .zip(
                b.base_anchors_m
                    .iter()
                    .chain(b.platform_anchors_m.iter())
                    .flatten(),
            )
            .map(|(x, y)| (x - y).powi(2))
            .sum();
        (sq / 16.0).sqrt()
    }

    fn design() -> Vec<Pose> {
        excitation_poses(&nominal().geometry, &ExcitationOptions::default())
    }

    #[test]
    fn excitation_is_well_conditioned() {
        let g = nominal().geometry;
        let poses = design();
        assert_eq!(poses.len(), 24);
        for p in &poses {
            assert!(g.workspace.contains(*p), "{p:?}");
        }
        for (i, p) in poses.iter().enumerate() {
            assert!(!poses[..i].contains(p), "repeated pose {p:?}");
        }
        let phis: Vec<f64> = poses.iter().map(|p| p.phi_rad).collect();
        let spread = phis.iter().cloned().fold(f64::NEG_INFINITY, f64::max)
            - phis.iter().cloned().fold(f64::INFINITY, f64::min);
        assert!(spread > 0.2, "φ must vary: {spread}");
        let with = identifiability(&g, &poses, true);
        let without = identifiability(&g, &poses, false);
        println!(
            "excitation: {} poses, condition {:.2} with offsets (σ {:.3e}..{:.3e}), {:.2} without",
            poses.len(),
            with.condition_number,
            with.singular_values[0],
            with.singular_values[with.parameters - 1],
            without.condition_number
        );
        assert_eq!(with.rank, with.parameters);
        assert_eq!(with.parameters + with.unobservable, 14);
        assert!(with.condition_number < 1e4, "{}", with.condition_number);
        assert!(
            without.condition_number < 1e3,
            "{}",
            without.condition_number
        );
        assert_eq!(without.unobservable, 3);
        assert!(without.condition_number < with.condition_number);
        // The tour is shorter than the selection order would be at random: at
        // least not longer than visiting them sorted by x.
        let mech = Mechanism::new(nominal()).expect("valid");
        let tour_len = |ps: &[Pose]| {
            let mut at = mech.leg_lengths(&g.home_pose.to_vector());
            let mut sum = 0.0;
            for p in ps {
                let l = mech.leg_lengths(&p.to_vector());
                sum += (l - at).amax();
                at = l;
            }
            sum
        };
        let mut sorted = poses.clone();
        sorted.sort_by(|a, b| a.x_m.total_cmp(&b.x_m).then(a.y_m.total_cmp(&b.y_m)));
        println!(
            "tour {:.3} m of largest leg change, x-sorted {:.3} m",
            tour_len(&poses),
            tour_len(&sorted)
        );
        assert!(tour_len(&poses) <= tour_len(&sorted));
    }

    /// The part of the truth that leg lengths can reveal: the true shape
    /// (and offsets) projected onto the model's observable subspace.
    fn observable_part(truth: &Geometry, offsets: bool) -> Geometry {
        let n = nominal().geometry;
        let model = Model::restrict_to_observable(
            &n,
            offsets,
            IdentifyOptions::default().observability_tolerance,
        )
        .expect("valid");
        let flat = |p: &[[f64; 2]; 4]| SVector::<f64, 8>::from_fn(|k, _| p[k / 2][k % 2]);
        let za = model.na.transpose() * (flat(&truth.base_anchors_m) - model.a_nom);
        let zb = model.nb.transpose() * (flat(&truth.platform_anchors_m) - model.b_nom);
        let mut full = DVector::zeros(model.full_parameters());
        for k in 0..SHAPE_DOF {
            full[k] = za[k];
            full[SHAPE_DOF + k] = zb[k];
        }
        if offsets {
            for i in 0..4 {
                full[2 * SHAPE_DOF + i] = OFFSETS_M[i];
            }
        }
        let y = model.basis.transpose() * full;
        let (a, b, _) = model.unpack(&y);
        let mut g = n;
        g.base_anchors_m = a.map(|v| [v.x, v.y]);
        g.platform_anchors_m = b.map(|v| [v.x, v.y]);
        g
    }

    #[test]
    fn identifies_the_observable_geometry_and_offsets() {
        let poses = design();
        for offsets in [true, false] {
            let opts = IdentifyOptions {
                estimate_length_offsets: offsets,
                ..IdentifyOptions::default()
            };
            let (mut worst_obs, mut sum_total, mut sum_nominal) = (0.0_f64, 0.0, 0.0);
            for seed in 1..=6 {
                let truth = nominal().perturbed(seed, &Perturbation::default());
                let (data, true_poses) = measure(&truth, &poses);
                let id = identify(&nominal().geometry, &data, &opts).expect("identifiable");
                let visible = observable_part(&truth.geometry, offsets);
                let err_obs = anchor_rms_error_m(&id.geometry, &visible);
                let err = anchor_rms_error_m(&id.geometry, &truth.geometry);
                let before = anchor_rms_error_m(&nominal().geometry, &truth.geometry);
                let hidden = anchor_rms_error_m(&visible, &truth.geometry);
                let off_err = (0..4)
                    .map(|i| (id.length_offsets_m[i] - OFFSETS_M[i]).abs())
                    .fold(0.0, f64::max);
                let pose_err = id
                    .poses
                    .iter()
                    .zip(&true_poses)
                    .map(|(p, t)| (p.x_m - t.x).hypot(p.y_m - t.y))
                    .fold(0.0, f64::max);
                println!(
                    "offsets {offsets} seed {seed}: anchors rms error {:.1} µm against the truth (nominal {:.1} µm, unobservable part {:.1} µm), {:.2} µm against its observable part (σ rms {:.2} µm); offsets max error {:.2} µm; sample poses max error {:.1} µm; residual rms {:.3} µm (nominal {:.1} µm); condition {:.0}; {} iterations, {:?}",
                    err * 1e6,
                    before * 1e6,
                    hidden * 1e6,
                    err_obs * 1e6,
                    id.anchor_sigma_rms_m() * 1e6,
                    off_err * 1e6,
                    pose_err * 1e6,
                    id.residual_rms_m * 1e6,
                    id.nominal_residual_rms_m * 1e6,
                    id.identifiability.condition_number,
                    id.iterations,
                    id.status
                );
                worst_obs = worst_obs.max(err_obs);
                sum_total += err * err;
                sum_nominal += before * before;
                // Issue 10's 0.05 mm, for what leg lengths can reveal.
                assert!(err_obs < 5e-5, "seed {seed}: {err_obs}");
                // Never worse than nominal against the whole truth.
                assert!(err < before, "seed {seed}");
                // The gauge holds on the result and on the truth.
                for (n, a) in [
                    (
                        &nominal().geometry.base_anchors_m,
                        &id.geometry.base_anchors_m,
                    ),
                    (
                        &nominal().geometry.platform_anchors_m,
                        &id.geometry.platform_anchors_m,
                    ),
                    (
                        &nominal().geometry.base_anchors_m,
                        &truth.geometry.base_anchors_m,
                    ),
                    (
                        &nominal().geometry.platform_anchors_m,
                        &truth.geometry.platform_anchors_m,
                    ),
                ] {
                    let f = rigid_fit(n, a);
                    assert!(f.translation_m[0].abs() < 1e-15, "{f:?}");
                    assert!(f.translation_m[1].abs() < 1e-15, "{f:?}");
                    assert!(f.rotation_rad.abs() < 1e-14, "{f:?}");
                }
                if offsets {
                    let sigma = id.length_offset_sigma_m.iter().cloned().fold(0.0, f64::max);
                    assert!(off_err < 5.0 * sigma, "seed {seed}: {off_err} σ {sigma}");
                }
            }
            println!(
                "offsets {offsets}: worst error against the observable part {:.2} µm; rms over seeds against the truth {:.1} µm (nominal {:.1} µm)",
                worst_obs * 1e6,
                (sum_total / 6.0).sqrt() * 1e6,
                (sum_nominal / 6.0).sqrt() * 1e6
            );
        }
    }

    #[test]
    fn the_unobservable_modes_are_invisible_but_move_the_pose() {
        // Each dropped direction, scaled to 0.5 mm RMS over the 16 anchor
        // coordinates: the four lengths stay consistent to a fraction of a
        // count while the pose they give shifts by tenths of a millimetre.
        let g = nominal().geometry;
        let full = Model::new(&g, false).expect("valid");
        let obs = Model::restrict_to_observable(&g, false, 1e-4).expect("valid");
        assert_eq!(obs.parameters(), 7);
        let hidden = DMatrix::<f64>::identity(10, 10) - &obs.basis * obs.basis.transpose();
        let eig = hidden.symmetric_eigen();
        let nom = Mechanism::new(nominal()).expect("valid");
        let mut modes = 0;
        for k in 0..10 {
            if eig.eigenvalues[k] < 0.5 {
                continue;
            }
            modes += 1;
            let v = eig.eigenvectors.column(k).into_owned() * 2e-3;
            let (a, b, _) = full.unpack(&v);
            let mut t = nominal();
            t.geometry.base_anchors_m = a.map(|v| [v.x, v.y]);
            t.geometry.platform_anchors_m = b.map(|v| [v.x, v.y]);
            assert!((anchor_rms_error_m(&t.geometry, &g) - 5e-4).abs() < 1e-9);
            let tm = Mechanism::new(t).expect("valid");
            let (mut residual, mut shift) = (0.0_f64, 0.0_f64);
            for ix in -2..=2 {
                for iy in -2..=2 {
                    for ip in -2..=2 {
                        let q = Vector3::new(0.07 * ix as f64, 0.07 * iy as f64, 0.085 * ip as f64);
                        let s =
                            nom.direct_kinematics(&tm.leg_lengths(&q), &q, &DkOptions::default());
                        residual = residual.max(s.residual_rms_m());
                        shift = shift.max((s.q.x - q.x).hypot(s.q.y - q.y));
                    }
                }
            }
            println!(
                "dropped mode {k}: largest DK residual {:.3} µm, largest pose shift {:.1} µm",
                residual * 1e6,
                shift * 1e6
            );
            assert!(residual < 1e-6, "{residual}");
            assert!(shift > 1e-4, "{shift}");
        }
        assert_eq!(modes, 3);
    }

    #[test]
    fn reconstructs_start_poses_within_half_a_millimetre() {
        // Issue 4's bound on start poses spread over 90 % of the workspace
        // (drive-sim's initial_pose_fraction), six seeds.
        let design = design();
        let nom = Mechanism::new(nominal()).expect("valid");
        let w = nominal().geometry.workspace;
        let (mut all_id, mut all_nom) = (0.0_f64, 0.0_f64);
        for seed in 1..=6 {
            let truth = nominal().perturbed(seed, &Perturbation::default());
            let (data, _) = measure(&truth, &design);
            let id = identify(&nominal().geometry, &data, &IdentifyOptions::default())
                .expect("identifiable");
            let tru = Mechanism::new(truth.clone()).expect("valid");
            let ident = Mechanism::new(RobotParams {
                geometry: id.geometry.clone(),
                dynamics: Dynamics::default(),
            })
            .expect("valid identified geometry");
            let (mut worst_id, mut worst_nom) = (0.0_f64, 0.0_f64);
            for k in 0..40 {
                let t = k as f64 * 0.7;
                let q = Vector3::new(
                    0.9 * w.x_range_m[1] * t.sin(),
                    0.9 * w.y_range_m[1] * (1.3 * t).cos(),
                    0.9 * w.phi_range_rad[1] * (0.7 * t + 0.4).sin(),
                );
                let l = tru.leg_lengths(&q);
                let measured: [f64; 4] = std::array::from_fn(|i| l[i] + OFFSETS_M[i]);
                let home = Vector3::zeros();
                let corrected = Vector4::from(id.corrected_lengths_m(&measured));
                let qi = ident
                    .direct_kinematics(&corrected, &home, &DkOptions::default())
                    .q;
                let qn = nom
                    .direct_kinematics(&Vector4::from(measured), &home, &DkOptions::default())
                    .q;
                worst_id = worst_id.max((qi.x - q.x).hypot(qi.y - q.y));
                worst_nom = worst_nom.max((qn.x - q.x).hypot(qn.y - q.y));
            }
            println!(
                "seed {seed}: worst start pose error identified {:.1} µm, nominal {:.1} µm",
                worst_id * 1e6,
                worst_nom * 1e6
            );
            // The rest is the unobservable part of the anchors.
            assert!(worst_id < 5e-4, "seed {seed}: {worst_id}");
            assert!(worst_id < worst_nom, "seed {seed}");
            all_id = all_id.max(worst_id);
            all_nom = all_nom.max(worst_nom);
        }
        println!(
            "worst over seeds: identified {:.1} µm, nominal {:.1} µm",
            all_id * 1e6,
            all_nom * 1e6
        );
    }

    #[test]
    fn without_offsets_and_from_exact_data_it_finds_the_truth() {
        let truth = nominal().perturbed(11, &Perturbation::default());
        let tru = Mechanism::new(truth.clone()).expect("valid");
        let data: Vec<LegSample> = design()
            .iter()
            .map(|p| LegSample {
                lengths_m: tru.leg_lengths(&p.to_vector()).into(),
            })
            .collect();
        let opts = IdentifyOptions {
            estimate_length_offsets: false,
            ..IdentifyOptions::default()
        };
        let id = identify(&nominal().geometry, &data, &opts).expect("identifiable");
        let err = anchor_rms_error_m(&id.geometry, &observable_part(&truth.geometry, false));
        println!(
            "exact data: anchors rms error {err:e} m, {} iterations",
            id.iterations
        );
        // Not zero: the linear projection of the truth onto the observable
        // subspace differs from the nonlinear best fit at second order
        // ((0.3 mm)²/0.1 m ≈ 1 µm).
        assert!(err < 1e-5, "{err}");
        assert_eq!(id.identifiability.parameters, 7);
        assert_eq!(id.identifiability.unobservable, 3);
        assert_eq!(id.length_offsets_m, [0.0; 4]);
    }

    #[test]
    fn too_little_motion_is_a_typed_error() {
        let truth = nominal().perturbed(2, &Perturbation::default());
        let g = nominal().geometry;
        let opts = IdentifyOptions::default();
        // Three poses.
        let (data, _) = measure(&truth, &design()[..3]);
        match identify(&g, &data, &opts) {
            Err(IdentifyError::TooFewSamples {
                samples: 3,
                required: 8,
                parameters: 7,
            }) => {}
            other => panic!("{other:?}"),
        }
        // No φ motion: only R bᵢ − aᵢ is observable.
        let flat: Vec<Pose> = design()
            .iter()
            .map(|p| Pose { phi_rad: 0.0, ..*p })
            .collect();
        let (data, _) = measure(&truth, &flat);
        let e = identify(&g, &data, &opts).unwrap_err();
        println!("{e}");
        match e {
            IdentifyError::RankDeficient {
                rank, parameters, ..
            } => {
                assert!(rank < parameters);
            }
            IdentifyError::IllConditioned {
                condition_number, ..
            } => assert!(condition_number > 1e7),
            other => panic!("{other:?}"),
        }
        // Only φ and x motion on a line (y = 0): poorly conditioned at best.
        let line: Vec<Pose> = (0..20)
            .map(|k| Pose {
                x_m: -0.1 + 0.01 * k as f64,
                y_m: 0.0,
                phi_rad: 0.001 * k as f64,
            })
            .collect();
        let (data, _) = measure(&truth, &line);
        let e = identify(&g, &data, &opts).unwrap_err();
        println!("{e}");
        assert!(
            matches!(
                e,
                IdentifyError::RankDeficient { .. } | IdentifyError::IllConditioned { .. }
            ),
            "{e:?}"
        );
    }

    #[test]
    fn bad_data_and_no_convergence_are_typed_errors() {
        let truth = nominal().perturbed(4, &Perturbation::default());
        let g = nominal().geometry;
        let (mut data, _) = measure(&truth, &design());
        let one = IdentifyOptions {
            max_iterations: 1,
            ..IdentifyOptions::default()
        };
        assert!(matches!(
            identify(&g, &data, &one),
            Err(IdentifyError::NoConvergence { iterations: 1, .. })
        ));
        // A sample taken while moving: 0.5 mm off on one leg.
        data[5].lengths_m[2] += 5e-4;
        let e = identify(&g, &data, &IdentifyOptions::default()).unwrap_err();
        println!("{e}");
        assert!(matches!(e, IdentifyError::ResidualTooLarge { .. }), "{e:?}");
        data[5].lengths_m[2] = f64::NAN;
        assert!(matches!(
            identify(&g, &data, &IdentifyOptions::default()),
            Err(IdentifyError::BadSample { index: 5, .. })
        ));
        data[5].lengths_m[2] = -1.0;
        assert!(matches!(
            identify(&g, &data, &IdentifyOptions::default()),
            Err(IdentifyError::BadSample { index: 5, .. })
        ));
        let mut bad = g.clone();
        bad.platform_anchors_m = [[0.0, 0.0]; 4];
        assert!(matches!(
            identify(&bad, &data, &IdentifyOptions::default()),
            Err(IdentifyError::Nominal(_))
        ));
    }

    #[test]
    #[allow(non_snake_case)]
    fn residual_jacobian_matches_finite_differences() {
        let model = Model::new(&nominal().geometry, true).expect("valid");
        let np = model.parameters();
        let p = DVector::from_fn(np, |k, _| 1e-3 * ((k as f64 * 1.7).sin()));
        for q in [
            Vector3::new(0.0, 0.0, 0.0),
            Vector3::new(0.12, -0.07, 0.15),
            Vector3::new(-0.14, 0.13, -0.17),
        ] {
            let (A, B) = model.jacobians(&p, &q);
            let h = 1e-6;
            for k in 0..np {
                let mut pp = p.clone();
                let mut pm = p.clone();
                pp[k] += h;
                pm[k] -= h;
                let fd = (model.leg_lengths(&pp, &q) - model.leg_lengths(&pm, &q)) / (2.0 * h);
                for i in 0..4 {
                    assert!(
                        (A[(i, k)] - fd[i]).abs() < 1e-8,
                        "A[{i},{k}] {} vs {}",
                        A[(i, k)],
                        fd[i]
                    );
                }
            }
            for k in 0..3 {
                let mut qp = q;
                let mut qm = q;
                qp[k] += h;
                qm[k] -= h;
                let fd = (model.leg_lengths(&p, &qp) - model.leg_lengths(&p, &qm)) / (2.0 * h);
                for i in 0..4 {
                    assert!(
                        (B[(i, k)] - fd[i]).abs() < 1e-8,
                        "B[{i},{k}] {} vs {}",
                        B[(i, k)],
                        fd[i]
                    );
                }
            }
            // The information vector's w is orthogonal to the pose columns.
            let g = model.information_vector(&p, &q).expect("regular pose");
            assert_eq!(g.len(), np);
        }
        // The shape basis is orthonormal and orthogonal to the rigid motions.
        let n = model.na;
        assert!((n.transpose() * n - SMatrix::<f64, 5, 5>::identity()).amax() < 1e-14);
        for u in rigid_basis(&nominal().geometry.base_anchors_m) {
            assert!((n.transpose() * u).amax() < 1e-14);
        }
    }

    #[test]
    fn shape_part_removes_exactly_the_rigid_motion() {
        let n = nominal().geometry.base_anchors_m;
        // A pure rigid motion is removed completely …
        let (c, s) = (0.002_f64.cos(), 0.002_f64.sin());
        let moved: [[f64; 2]; 4] = std::array::from_fn(|i| {
            [
                c * n[i][0] - s * n[i][1] + 0.003,
                s * n[i][0] + c * n[i][1] - 0.001,
            ]
        });
        let f = rigid_fit(&n, &moved);
        assert!((f.rotation_rad - 0.002).abs() < 1e-5, "{f:?}");
        assert!((f.translation_m[0] - 0.003).abs() < 1e-9);
        let back = shape_part(&n, &moved);
        for i in 0..4 {
            for j in 0..2 {
                assert!((back[i][j] - n[i][j]).abs() < 2e-6, "{back:?}");
            }
        }
        // … a pure shape change is kept, and the result is idempotent.
        let shaped = [[0.501, 0.5], [-0.5, 0.5], [-0.501, -0.5], [0.5, -0.5]];
        let once = shape_part(&n, &shaped);
        assert_eq!(shape_part(&n, &once), once);
        let f = rigid_fit(&n, &once);
        assert!(f.translation_m.iter().all(|t| t.abs() < 1e-16) && f.rotation_rad.abs() < 1e-16);
    }

    #[test]
    fn the_result_round_trips_through_toml() {
        let truth = nominal().perturbed(5, &Perturbation::default());
        let (data, _) = measure(&truth, &design());
        let id = identify(&nominal().geometry, &data, &IdentifyOptions::default())
            .expect("identifiable");
        let text = toml::to_string(&id).expect("serialises");
        let back: Identification = toml::from_str(&text).expect("parses");
        assert_eq!(back, id);
        let g = toml::to_string(&id.geometry).expect("serialises");
        let back: Geometry = toml::from_str(&g).expect("parses");
        assert_eq!(back, id.geometry);
    }
}
