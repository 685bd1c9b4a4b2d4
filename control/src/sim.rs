//! Closed-loop simulation on the robot crate's [`Plant`] for tests, reports and
//! benchmarks: the true (perturbed) mechanism against the controller's nominal
//! model, with the synchronous bus's one-period delay (the torque computed
//! from the values of SYNC k acts from SYNC k+1) and optionally the
//! encoders' quantisation.

use std::num::NonZeroU32;

use nalgebra::{Vector3, Vector4};
use robot::{
    DkOptions, Mechanism, ParamError, Plant, RobotParams, State, angle_to_counts, counts_to_angle,
};

use crate::estimate::estimate_state;
use crate::lsq::SolveStatus;
use crate::metrics::{TrackingMetrics, TrackingSample, null_space_part};
use crate::mpc::{Mpc, MpcConfig, MpcConfigError};
use crate::path::Path;
use crate::pi::{PiConfig, PiConfigError, PiController, Projection};

/// Which controller drives the simulation.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ControllerKind {
    /// The square-root MPC.
    Mpc,
    /// Decentralised PI with the reducing projection (eq. 9).
    PiProjected,
    /// Decentralised PI without projection.
    PiRaw,
}

/// Simulation set-up. The sample period is the path's; the controllers'
/// configured periods are overridden by it.
#[derive(Debug, Clone, PartialEq)]
pub struct SimConfig {
    /// Parameters of the plant (the truth).
    pub true_params: RobotParams,
    /// Parameters of the controllers' model (nominal or calibrated).
    pub model_params: RobotParams,
    /// RK4 sub-steps per period. Default 10 (2 ms at Ts = 20 ms).
    pub substeps: u32,
    /// MPC configuration.
    pub mpc: MpcConfig,
    /// PI configuration (its projection is set by the controller kind).
    pub pi: PiConfig,
    /// Quantise the leg lengths to the encoders' counts. Default true.
    pub quantise_encoders: bool,
}

impl SimConfig {
    /// The plant perturbed from nominal by `seed` with the default
    /// perturbation, the model nominal, default controllers.
    pub fn perturbed(seed: u64) -> Self {
        let nominal = RobotParams::default();
        Self {
            true_params: nominal.perturbed(seed, &robot::Perturbation::default()),
            model_params: nominal,
            substeps: 10,
            mpc: MpcConfig::default(),
            pi: PiConfig::default(),
            quantise_encoders: true,
        }
    }
}

/// A set-up the simulation cannot run.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SimError {
    /// Bad robot parameters.
    #[error("parameters: {0}")]
    Params(#[from] ParamError),
    /// Bad MPC configuration.
    #[error("MPC: {0}")]
    Mpc(#[from] MpcConfigError),
    /// Bad PI configuration.
    #[error("PI: {0}")]
    Pi(#[from] PiConfigError),
    /// Zero sub-steps or an empty path.
    #[error("zero sub-steps or empty path")]
    Setup,
}

/// Per-status counts of the MPC steps.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct StatusCounts {
    /// Unconstrained optimum feasible.
    pub solved: usize,
    /// Torque limits active.
    pub limited: usize,
    /// Iteration limit (feasible move applied).
    pub iteration_limit: usize,
    /// Failed (previous move held).
    pub failed: usize,
}

/// The outcome of a simulated run.
#[derive(Debug, Clone, PartialEq)]
pub struct SimResult {
    /// Per period: the true pose against the reference, torques, antagonism
    /// with the true redistribution matrix at the true pose.
    pub truth: Vec<TrackingSample>,
    /// Per period: the controller's estimate against the reference.
    pub believed: Vec<TrackingSample>,
    /// Metrics of `truth`.
    pub truth_metrics: TrackingMetrics,
    /// Metrics of `believed` (what the controller can see and correct).
    pub believed_metrics: TrackingMetrics,
    /// MPC statuses (all zero for the PI).
    pub statuses: StatusCounts,
    /// Periods that ended with a leg outside its stroke.
    pub stroke_faults: usize,
    /// Periods in which the plant integration diverged.
    pub diverged: usize,
}

/// Runs `kind` along `path` from rest at the path's start.
///
/// The plant starts where the model's geometry would put the start pose: the
/// true mechanism's least-squares pose for the nominal leg lengths of the
/// start pose. Each period k: the drives' values (quantised) are turned into
/// the state estimate, the controller computes u_k, the plant advances one
/// period with u_{k−1} (the torque sent in the previous period), then u_k
/// becomes the torque on the bus.
pub fn simulate(kind: ControllerKind, path: &Path, cfg: &SimConfig) -> Result<SimResult, SimError> {
    let ts = path.ts();
    let truth_m = Mechanism::new(cfg.true_params.clone())?;
    let model = Mechanism::new(cfg.model_params.clone())?;
    let substeps = NonZeroU32::new(cfg.substeps).ok_or(SimError::Setup)?;
    let samples = path.samples();
    let first = samples.first().ok_or(SimError::Setup)?;
    let mut mpc = match kind {
        ControllerKind::Mpc => Some(Mpc::new(
            model.clone(),
            MpcConfig {
                ts,
                ..cfg.mpc.clone()
            },
        )?),
        _ => None,
    };
    let mut pi = match kind {
        ControllerKind::Mpc => None,
        _ => Some(PiController::new(
            model.clone(),
            PiConfig {
                ts,
                projection: if kind == ControllerKind::PiRaw {
                    Projection::Raw
                } else {
                    Projection::Reduced
                },
                ..cfg.pi.clone()
            },
        )?),
    };
    let start = truth_m
        .direct_kinematics(
            &model.leg_lengths(&first.q),
            &first.q,
            &DkOptions::default(),
        )
        .q;
    let mut plant = Plant::new(truth_m.clone(), State::at_rest(start), substeps);
    let cpr = cfg.true_params.dynamics.encoder_counts_per_rev;
    let mut guess = first.q;
    let mut u_bus = Vector4::zeros();
    let mut truth = Vec::with_capacity(samples.len());
    let mut believed = Vec::with_capacity(samples.len());
    let mut statuses = StatusCounts::default();
    let (mut stroke_faults, mut diverged) = (0, 0);
    for (k, reference) in samples.iter().enumerate() {
        let out = plant.outputs();
        let lengths = if cfg.quantise_encoders {
            let theta = out
                .motor_angles_rad
                .map(|a| counts_to_angle(angle_to_counts(a, cpr), cpr));
            truth_m.leg_lengths_from_motor_angles(&theta)
        } else {
            out.leg_lengths_m
        };
        let est = estimate_state(&model, &lengths, &out.leg_velocities_m_per_s, &guess);
        let q_est: Vector3<f64> = est.x.fixed_rows::<3>(0).into_owned();
        guess = q_est;
        let (u_new, integrator) = if let Some(mpc) = mpc.as_mut() {
            let o = mpc.step(&est.x, &samples[k..]);
            match o.status {
                SolveStatus::Solved => statuses.solved += 1,
                SolveStatus::Limited => statuses.limited += 1,
                SolveStatus::IterationLimit => statuses.iteration_limit += 1,
                SolveStatus::Failed => statuses.failed += 1,
            }
            (o.torque_nm, None)
        } else if let Some(pi) = pi.as_mut() {
            let o = pi.step(&q_est, &lengths, &out.leg_velocities_m_per_s, reference);
            (o.torque_nm, Some(o.integrator_nm))
        } else {
            (Vector4::zeros(), None)
        };
        let q_true = plant.state().q;
        let null_true = null_space_part(&truth_m.redistribution_matrix(&q_true), &u_bus);
        let null_model = null_space_part(&model.redistribution_matrix(&q_est), &u_bus);
        truth.push(TrackingSample {
            t_s: reference.t_s,
            reference: reference.q,
            actual: q_true,
            torque_nm: u_bus,
            null_space_nm: null_true,
            integrator_nm: integrator,
            contour_m: None,
        });
        believed.push(TrackingSample {
            actual: q_est,
            null_space_nm: null_model,
            ..truth[truth.len() - 1]
        });
        let report = plant.step(&u_bus, ts);
        if report.stroke.iter().any(Option::is_some) {
            stroke_faults += 1;
        }
        if report.diverged {
            diverged += 1;
        }
        u_bus = u_new;
    }
    Ok(SimResult {
        truth_metrics: TrackingMetrics::from_samples(&truth, ts),
        believed_metrics: TrackingMetrics::from_samples(&believed, ts),
        truth,
        believed,
        statuses,
        stroke_faults,
        diverged,
    })
}
