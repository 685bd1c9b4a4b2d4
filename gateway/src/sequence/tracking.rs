//! Path tracking over the bus (paper §4–5): from wherever the previous
//! phase left the robot, a move to the path start in drive coordinates, a
//! settle, then the path with each controller row of the plan in turn,
//! re-settling at the start between them.
//!
//! What it is for: the decisions of one SYNC cycle of the tracking stage. A
//! row ([`crate::config::RowConfig`]) is a control law — the square-root MPC
//! (§4.3), the decentralised PI with the reducing projection of eq. (9)
//! (§4.2), or the raw PI — with its own sample time Ts (an integer multiple
//! of the SYNC period, checked at config load) and its own horizon or gains.
//! The default rows: `mpc` (Ts = 20 ms, N = 10, the paper's), `mpc_fast`
//! (4 ms, N = 25), `pi_projected` and `pi_raw` (every SYNC, 2 ms, with the
//! nominal model's inverse dynamics along the path as torque feed-forward,
//! [`control::Feedforward::Model`]) and `pi_projected_ts20` (the paper's PI
//! at 20 ms, no feed-forward). The controllers are built once when the stage
//! is created (no allocation in the control loop). A row computes every
//! Ts / SYNC cycles from the state estimate of that SYNC: the pose by direct
//! kinematics of the calibrated leg lengths ([`CalibrationResult::length_m`])
//! with the model geometry, the velocity from the drives' velocities through
//! J ([`control::estimate_state`]). The move computed from the values of
//! period k is released so that it acts over period k+1 — the one-period
//! transport delay the MPC predicts (eq. 6 with the torque already sent) —
//! and held between (zero-order hold); at Ts = the SYNC period that is the
//! RPDO of the same SYNC, acting from the next.
//!
//! Every SYNC of a run is recorded ([`SyncRecord`]: the path at that SYNC's
//! time, the estimate, the torque sent), so that the report can evaluate
//! between control instants against the truth log.
//!
//! Fallback: while an MPC row runs, its projected PI is kept aligned to the
//! MPC's plan — its planned move for the next period, u_{k+1|k}, which
//! carries the path's feed-forward ([`control::PiController::align_to`]);
//! in a period in which the MPC's solve takes longer than
//! `fallback_budget_share`·Ts (measured with the injected [`Clock`]) or
//! returns a status that is not usable, the PI's move is sent instead and
//! the MPC is told so ([`control::Mpc::set_previous_input`]): bumpless both
//! ways, every such period counted.
//!
//! Guarantees: no I/O and no clock of its own (time comes from the injected
//! [`Clock`]; [`NoClock`] makes every solve take zero time); the estimated
//! pose leaving the workspace box plus the configured margin ends the stage
//! with [`Failure::OutOfWorkspace`]; the move and each settle have a timeout;
//! with `tracking.row_abort_error_m` set, a row whose estimated error exceeds
//! it (or whose legs exceed three quarters of the tracking speed limit) ends early and the
//! stage goes on (for tuning). The moves to the start use per-leg position
//! PIDs on the part of the leg errors a rigid motion can remove (the range
//! of J), so that four PIDs on three degrees of freedom do not wind up
//! against each other when the model geometry is not the true one.
//!
//! What it does not do: evaluate against the truth (the report does, from
//! the truth log), identify the geometry (it takes a model from outside), or
//! move φ along the path (the paths are planar).
//!
//! Measured on the realistic world with the rows (scripts/track-eval.sh
//! with GATEWAY_ARGS="--identify --rows mpc,mpc_fast,pi_projected_ts20":
//! `drive-sim up --seed S` + `gateway compare --identify --pace fast` over
//! the hub, release; true errors at every SYNC), evaluation seeds 1–5, rms /
//! max mm: `mpc` 0.138–0.222 / 0.356–0.678, `mpc_fast` 0.071–0.087 /
//! 0.212–0.398, `pi_projected_ts20` 3.32–3.83 / 8.6–10.4; `mpc` step p50
//! 27–41 µs, `mpc_fast` 60–70 µs (p99 0.44–1.04 ms on the loaded 2-core
//! machine). At rest the 20 ms MPC keeps a 13–23 µm rms limit cycle against
//! the world's stiction, the 4 ms one 1–2 µm. The PI rows with the tuned
//! gains (kp 448, ki 1280, kd 9, feed-forward; GATEWAY_ARGS="--identify
//! --rows pi_projected,pi_raw", a separate session per seed on the same
//! worlds): `pi_projected` 0.040–0.072 / 0.131–0.183 mm, energy
//! 0.063–0.078 N²m²s (the MPC rows 0.065–0.082), `pi_raw` 0.035–0.067 /
//! 0.078–0.146 mm with antagonism share 0.12–0.25. So the fairly tuned PI
//! at the SYNC rate with the model's feed-forward tracks better than both
//! MPC rows on these seeds, at no more energy. On the ideal world
//! (WORLD_ARGS=--ideal, seeds 1–3): `mpc` 0.086–0.149 / 0.300–0.371,
//! `mpc_fast` 0.031–0.076 / 0.066–0.161, `pi_projected` (seeds 1–2)
//! 0.032–0.071 / 0.136–0.162.
//!
//! Measured before the rows existed, at Ts = 20 ms for all three laws
//! (`drive-sim up --seed 11` + `gateway run --pace fast` over the socketcand
//! hub, release, nine-segment path, true errors at the control instants):
//! with the nominal model at N = 10 the MPC tracked 0.219 mm rms / 0.505 mm
//! max, the projected PI without feed-forward 2.02 / 4.50 mm; MPC solve
//! p50 / p99 47 / 183 µs, no fallback. Forced fallbacks (budget share
//! lowered to 50 µs, 35 of 544 periods) left the MPC at 0.220 / 0.505 mm;
//! 162 of 544 (32 µs) gave 0.495 / 3.18 mm. With the PI aligned to the MPC's
//! current move instead of its plan, a third of the periods forced made the
//! MPC oscillate after runs of fallbacks while braking, until the over-speed
//! check stopped the robot.

use std::sync::Arc;
use std::time::Duration;

use control::{Mpc, Path, PathSample, PiController, SolveStatus, estimate_state};
use nalgebra::{Vector3, Vector4};
use robot::Mechanism;

use super::calibration::CalibrationResult;
use super::{DRIVES, Failure, Inputs, Outputs, PhaseStatus, Settle};
use crate::config::{Config, Law, RowConfig, TrackingConfig, Units};
use crate::control::PositionPid;

/// A monotonic time source, injected so that the sequence stays clock-free:
/// the master passes a real one, tests a fake one.
pub trait Clock: std::fmt::Debug {
    /// Time since an arbitrary, fixed origin.
    fn now(&self) -> Duration;
}

/// A clock that never moves: every solve takes zero time, so the MPC falls
/// back only on a non-usable status. The default of [`super::Sequencer`].
#[derive(Debug, Clone, Copy, Default)]
pub struct NoClock;

impl Clock for NoClock {
    fn now(&self) -> Duration {
        Duration::ZERO
    }
}

/// A controller row, by its name in `tracking.rows` (`summary.json`'s
/// `tracking.<name>`, the telemetry's `controller`). The five default rows
/// are constants; other names (e.g. `gateway tune`'s candidates) are made
/// with [`Controller::named`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Controller {
    name: &'static str,
    phase: &'static str,
}

#[allow(non_upper_case_globals)]
impl Controller {
    /// The MPC at the paper's Ts (row `mpc`).
    pub const Mpc: Controller = Controller::fixed("mpc", "tracking-mpc");
    /// The MPC at a faster rate (row `mpc_fast`).
    pub const MpcFast: Controller = Controller::fixed("mpc_fast", "tracking-mpc_fast");
    /// The projected PI at the SYNC rate with feed-forward (row `pi_projected`).
    pub const PiProjected: Controller = Controller::fixed("pi_projected", "tracking-pi_projected");
    /// The raw PI at the SYNC rate with feed-forward (row `pi_raw`).
    pub const PiRaw: Controller = Controller::fixed("pi_raw", "tracking-pi_raw");
    /// The paper-literal projected PI at 20 ms (row `pi_projected_ts20`).
    pub const PiProjectedTs20: Controller =
        Controller::fixed("pi_projected_ts20", "tracking-pi_projected_ts20");

    /// The five default rows, in the order `gateway run` and `gateway
    /// compare` run them ([`crate::config::DEFAULT_ROWS`]).
    pub const ALL: [Controller; 5] = [
        Controller::Mpc,
        Controller::MpcFast,
        Controller::PiProjected,
        Controller::PiRaw,
        Controller::PiProjectedTs20,
    ];

    const fn fixed(name: &'static str, phase: &'static str) -> Self {
        Self { name, phase }
    }

    /// The row called `name`: one of the default rows, or a new handle
    /// (whose name and phase name are allocated once and kept for the
    /// process: rows are made at set-up, not per cycle). Whether the row
    /// exists is checked when the tracking set-up is built.
    pub fn named(name: &str) -> Self {
        if let Some(c) = Self::ALL.iter().find(|c| c.name == name) {
            return *c;
        }
        let name: &'static str = Box::leak(name.to_owned().into_boxed_str());
        let phase: &'static str = Box::leak(format!("tracking-{name}").into_boxed_str());
        Self { name, phase }
    }

    /// The row's name in `summary.json` (`tracking.<name>`) and the telemetry.
    pub fn name(self) -> &'static str {
        self.name
    }

    /// The phase name while this row tracks.
    pub fn phase_name(self) -> &'static str {
        self.phase
    }

    /// Parses a command-line name: a row name (`mpc`, `mpc_fast`,
    /// `pi_projected`, `pi_raw`, `pi_projected_ts20` or another row of the
    /// configuration: lower-case letters, digits, `_`), or the short forms
    /// `pi` (= `pi_projected`), `mpc-fast`, `pi-projected`, `pi-raw`,
    /// `pi-ts20`.
    pub fn parse(s: &str) -> Option<Self> {
        let c = match s {
            "pi" | "pi-projected" => Controller::PiProjected,
            "mpc-fast" => Controller::MpcFast,
            "pi-raw" => Controller::PiRaw,
            "pi-ts20" | "pi-projected-ts20" => Controller::PiProjectedTs20,
            _ if !s.is_empty()
                && s.len() <= 64
                && s.bytes()
                    .all(|b| b.is_ascii_lowercase() || b.is_ascii_digit() || b == b'_') =>
            {
                Controller::named(s)
            }
            _ => return None,
        };
        Some(c)
    }
}

/// What the tracking stage tells the telemetry each cycle.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TrackingTelemetry {
    /// Controller name while tracking, `move` / `settle` otherwise.
    pub controller: &'static str,
    /// Path sample of the period in effect (0 outside a run).
    pub sample: usize,
    /// True when this cycle computed a new move.
    pub computed: bool,
    /// Reference pose (x, y, φ), m, m, rad.
    pub reference: [f64; 3],
    /// Estimated pose (x, y, φ), m, m, rad.
    pub estimate: [f64; 3],
    /// Time the controller took for the last move, µs (injected clock).
    pub solve_time_us: f64,
    /// The last move came from the PI fallback.
    pub fallback: bool,
}

/// One control period of a run.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PeriodRecord {
    /// The SYNC whose measurements the move was computed from.
    pub cycle: u64,
    /// Path sample index k (time k·Ts from the start of the run).
    pub sample: usize,
    /// Reference pose of sample k.
    pub reference: Vector3<f64>,
    /// The estimated pose at `cycle`.
    pub estimate: Vector3<f64>,
    /// The move computed (acts over period k+1), N·m.
    pub torque_nm: Vector4<f64>,
    /// Its antagonistic part (I − P)u with the model's redistribution matrix
    /// at the estimate (eq. 9), N·m.
    pub null_space_nm: Vector4<f64>,
    /// The PI's integrators after the step (PI runs only), N·m.
    pub integrator_nm: Option<Vector4<f64>>,
    /// Time the controller's step took, µs.
    pub solve_time_us: f64,
    /// The projected PI supplied this period's move.
    pub fallback: bool,
    /// The MPC's status (MPC runs only).
    pub status: Option<SolveStatus>,
    /// In a fallback period, the move the MPC returned (late or not usable),
    /// N·m: the bump the fallback avoided or made is `torque_nm − this`.
    pub mpc_torque_nm: Option<Vector4<f64>>,
}

/// One SYNC of a run: what the report evaluates between control instants.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SyncRecord {
    /// The SYNC.
    pub cycle: u64,
    /// The path at this SYNC's time from the start of the run (not the
    /// sample of the control period in effect).
    pub reference: PathSample,
    /// The estimated pose at this SYNC.
    pub estimate: Vector3<f64>,
    /// The torque sent in this SYNC's RPDO, N·m.
    pub torque_nm: Vector4<f64>,
    /// The torque is the row's own move: false over the first control
    /// period of a row with Ts > SYNC, while the move of the settle before
    /// it is still held (the row's first move is released at the end of its
    /// first period).
    pub own_move: bool,
}

/// One controller row's run along the path.
#[derive(Debug, Clone, PartialEq)]
pub struct TrackingRun {
    /// Which row.
    pub controller: Controller,
    /// Its law.
    pub law: Law,
    /// First SYNC of the run (sample 0).
    pub start_cycle: u64,
    /// Last SYNC of the run.
    pub end_cycle: u64,
    /// Every control period.
    pub periods: Vec<PeriodRecord>,
    /// Every SYNC.
    pub syncs: Vec<SyncRecord>,
    /// Periods in which the projected PI replaced the MPC.
    pub fallback_cycles: usize,
    /// The row's sample time.
    pub ts: Duration,
    /// The SYNC period.
    pub sync_period: Duration,
    /// The row's configuration.
    pub row: RowConfig,
    /// Ended early by `tracking.row_abort_error_m` (the reason), if it was.
    pub aborted: Option<&'static str>,
    /// The path (sampled at the SYNC period; its curve for the contour error).
    pub path: Arc<Path>,
}

/// What tracking runs and with which model.
#[derive(Debug, Clone)]
pub struct TrackingSetup {
    /// The rows, in order.
    pub controllers: Vec<Controller>,
    /// Their configurations, in the same order.
    pub rows: Vec<RowConfig>,
    /// The path, sampled at the SYNC period (each row resamples it at its Ts).
    pub path: Path,
    /// The controllers' and the estimator's model: the configuration's robot,
    /// or an identified geometry.
    pub model: robot::RobotParams,
}

#[derive(Debug, Clone, Copy, PartialEq)]
enum Step {
    /// Cosine-blended move of the pose reference from `from` to the start.
    Move {
        t_s: f64,
        duration_s: f64,
        from: Vector3<f64>,
        started: u64,
    },
    /// Holding at the start until settled.
    Settle {
        since: u64,
    },
    /// Row `run` tracking; `t` counts the run's SYNCs.
    Run {
        run: usize,
        t: u64,
    },
    Done,
}

/// The controllers of one row, built once.
#[derive(Debug)]
struct RowRuntime {
    /// SYNC cycles per control period.
    ratio: u64,
    /// The MPC's time budget (MPC rows).
    budget: Duration,
    /// The path sampled at the row's Ts.
    samples: Vec<PathSample>,
    /// The MPC (MPC rows).
    mpc: Option<Box<Mpc>>,
    /// The row's PI, or the MPC's fallback PI.
    pi: PiController,
}

/// The tracking stage.
#[derive(Debug)]
pub struct Tracking {
    cfg: TrackingConfig,
    units: Units,
    dt_s: f64,
    model: Mechanism,
    cal: CalibrationResult,
    path: Arc<Path>,
    controllers: Vec<Controller>,
    rows: Vec<RowRuntime>,
    pids: [PositionPid; DRIVES],
    step: Step,
    settle: Settle,
    guess: Vector3<f64>,
    /// The torque currently sent (held between releases).
    held: Vector4<f64>,
    /// The move computed this period, released at the end of the period.
    pending: Vector4<f64>,
    runs: Vec<TrackingRun>,
    telemetry: TrackingTelemetry,
}

/// A set-up the tracking stage cannot be built from.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum TrackingError {
    /// Bad model parameters.
    #[error("model: {0}")]
    Params(#[from] robot::ParamError),
    /// A row's MPC cannot be built.
    #[error("tracking.rows.{row}: {error}")]
    Mpc {
        /// The row.
        row: &'static str,
        /// Why.
        error: control::MpcConfigError,
    },
    /// A row's PI cannot be built.
    #[error("tracking.rows.{row}: {error}")]
    Pi {
        /// The row.
        row: &'static str,
        /// Why.
        error: control::PiConfigError,
    },
    /// The path cannot be built.
    #[error("path: {0}")]
    Path(#[from] control::PathError),
    /// No row of that name in the configuration.
    #[error("tracking.rows.{0}: no such row in the configuration")]
    UnknownRow(String),
    /// A sample of the path leaves the workspace or a leg's stroke.
    #[error(
        "the path leaves the robot's reach at t = {t_s:.3} s, pose ({x_m:.4} m, {y_m:.4} m, {phi_rad:.4} rad): {why}"
    )]
    Unreachable {
        /// Time of the first such sample from the path's start, s.
        t_s: f64,
        /// Its pose.
        x_m: f64,
        /// Its pose.
        y_m: f64,
        /// Its pose.
        phi_rad: f64,
        /// Which limit (workspace axis or leg stroke).
        why: String,
    },
    /// A row's Ts is not a positive multiple of the SYNC period (refused at
    /// config load; here for configurations built in code).
    #[error(
        "tracking.rows.{row}.sample_period_us: {ts:?} is not a positive multiple of the SYNC period {sync:?}"
    )]
    SampleTime {
        /// The row.
        row: &'static str,
        /// Its Ts.
        ts: Duration,
        /// The SYNC period.
        sync: Duration,
    },
}

impl TrackingSetup {
    /// The rows `controllers` on the path `gcode` (millimetres; `None`: the
    /// shipped nine-segment path), sampled at the SYNC period with the
    /// configured profile, with the configuration's robot as the model.
    pub fn new(
        cfg: &Config,
        controllers: &[Controller],
        gcode: Option<&str>,
    ) -> Result<Self, TrackingError> {
        let ts = cfg.bus.sync_period();
        let path = match gcode {
            Some(text) => control::Path::from_gcode(text, &cfg.tracking.profile_limits(), ts)?,
            None => control::Path::nine_segment(ts)?,
        };
        let rows = controllers
            .iter()
            .map(|c| {
                cfg.tracking
                    .row(c.name())
                    .cloned()
                    .ok_or_else(|| TrackingError::UnknownRow(c.name().to_owned()))
            })
            .collect::<Result<Vec<_>, _>>()?;
        let setup = Self {
            controllers: controllers.to_vec(),
            rows,
            path,
            model: cfg.robot.clone(),
        };
        setup.check_reach()?;
        Ok(setup)
    }

    /// Every sample of the path inside the workspace (robot.geometry.
    /// workspace) and, by the inverse kinematics (paper eq. 1) of the
    /// model, every leg inside its stroke: checked before bring-up, so that
    /// a path the robot cannot follow is refused before anything moves
    /// rather than stopped by the workspace check during tracking.
    pub fn check_reach(&self) -> Result<(), TrackingError> {
        let mech = Mechanism::new(self.model.clone())?;
        let g = &self.model.geometry;
        let w = &g.workspace;
        for p in self.path.samples() {
            let q = p.q;
            let axis = [
                ("x", q.x, w.x_range_m),
                ("y", q.y, w.y_range_m),
                ("phi", q.z, w.phi_range_rad),
            ]
            .into_iter()
            .find(|(_, v, r)| !(r[0]..=r[1]).contains(v));
            let why = if let Some((name, v, r)) = axis {
                Some(format!(
                    "{name} = {v:.4} outside the workspace [{}, {}]",
                    r[0], r[1]
                ))
            } else {
                let l = mech.leg_lengths(&q);
                (0..DRIVES)
                    .find(|&i| !(g.stroke_min_m[i]..=g.stroke_max_m[i]).contains(&l[i]))
                    .map(|i| {
                        format!(
                            "leg {} length {:.4} m outside its stroke [{}, {}] m",
                            i + 1,
                            l[i],
                            g.stroke_min_m[i],
                            g.stroke_max_m[i]
                        )
                    })
            };
            if let Some(why) = why {
                return Err(TrackingError::Unreachable {
                    t_s: p.t_s,
                    x_m: q.x,
                    y_m: q.y,
                    phi_rad: q.z,
                    why,
                });
            }
        }
        Ok(())
    }

    /// The same with an identified geometry as the model (e.g. from
    /// `robot::identify`), keeping the configuration's dynamics.
    pub fn with_geometry(mut self, geometry: robot::Geometry) -> Result<Self, TrackingError> {
        let params = robot::RobotParams {
            geometry,
            dynamics: self.model.dynamics.clone(),
        };
        params.validate()?;
        self.model = params;
        self.check_reach()?;
        Ok(self)
    }
}

impl Tracking {
    /// The stage, with the controllers built once. `last_torque` is what the
    /// previous phase sent (the holds' integrators start there, bumpless).
    pub fn new(
        cfg: &TrackingConfig,
        torque_limit_nm: f64,
        units: Units,
        sync_period: Duration,
        cal: CalibrationResult,
        setup: &TrackingSetup,
        last_torque: [f64; DRIVES],
    ) -> Result<Self, TrackingError> {
        let model = Mechanism::new(setup.model.clone())?;
        let sync_us = u32::try_from(sync_period.as_micros()).unwrap_or(0);
        let path = Arc::new(setup.path.clone());
        let mut rows = Vec::with_capacity(setup.rows.len());
        let mut runs = Vec::with_capacity(setup.rows.len());
        for (c, row) in setup.controllers.iter().zip(&setup.rows) {
            let ts = row.sample_period();
            let ratio = row.cycles_per_period(sync_us);
            if ratio == 0 {
                return Err(TrackingError::SampleTime {
                    row: c.name(),
                    ts,
                    sync: sync_period,
                });
            }
            let samples = path.resampled(ts)?.samples().to_vec();
            let (mpc, pi_cfg) = match row.law {
                Law::Mpc => {
                    let m = Mpc::new(model.clone(), cfg.mpc_config(row, torque_limit_nm)).map_err(
                        |error| TrackingError::Mpc {
                            row: c.name(),
                            error,
                        },
                    )?;
                    (
                        Some(Box::new(m)),
                        cfg.fallback_pi_config(ts, torque_limit_nm),
                    )
                }
                Law::PiProjected | Law::PiRaw => (None, row.pi_config(torque_limit_nm)),
            };
            let pi =
                PiController::new(model.clone(), pi_cfg).map_err(|error| TrackingError::Pi {
                    row: c.name(),
                    error,
                })?;
            let n = samples.len();
            let syncs = n * ratio as usize + 1;
            rows.push(RowRuntime {
                ratio: u64::from(ratio),
                budget: ts.mul_f64(cfg.fallback_budget_share),
                samples,
                mpc,
                pi,
            });
            runs.push(TrackingRun {
                controller: *c,
                law: row.law,
                start_cycle: 0,
                end_cycle: 0,
                periods: Vec::with_capacity(n),
                syncs: Vec::with_capacity(syncs),
                fallback_cycles: 0,
                ts,
                sync_period,
                row: row.clone(),
                aborted: None,
                path: Arc::clone(&path),
            });
        }
        let guess = model.home();
        Ok(Self {
            cfg: cfg.clone(),
            units,
            dt_s: sync_period.as_secs_f64(),
            cal,
            path,
            controllers: setup.controllers.clone(),
            rows,
            pids: last_torque.map(|t| PositionPid::new(cfg.hold, t)),
            step: Step::Move {
                t_s: 0.0,
                duration_s: 0.0,
                from: guess,
                started: u64::MAX,
            },
            settle: Settle::default(),
            guess,
            held: Vector4::from(last_torque),
            pending: Vector4::from(last_torque),
            runs,
            telemetry: TrackingTelemetry {
                controller: "move",
                sample: 0,
                computed: false,
                reference: [0.0; 3],
                estimate: [0.0; 3],
                solve_time_us: 0.0,
                fallback: false,
            },
            model,
        })
    }

    /// Phase name for telemetry.
    pub fn phase_name(&self) -> &'static str {
        match self.step {
            Step::Move { .. } => "tracking-move",
            Step::Settle { .. } => "tracking-settle",
            Step::Run { run, .. } => self.controllers[run].phase_name(),
            Step::Done => "tracking-done",
        }
    }

    /// The runs so far (complete once [`Tracking::step`] returned Done).
    pub fn runs(&self) -> &[TrackingRun] {
        &self.runs
    }

    /// How many runs have ended (they end in order: the first this many of
    /// [`Tracking::runs`]).
    pub fn ended(&self) -> usize {
        let current = match self.step {
            Step::Run { run, .. } => Some(run),
            _ => None,
        };
        self.runs
            .iter()
            .enumerate()
            .take_while(|(i, r)| !r.periods.is_empty() && Some(*i) != current)
            .count()
    }

    /// Takes the runs out (at the end of the stage).
    pub fn take_runs(&mut self) -> Vec<TrackingRun> {
        std::mem::take(&mut self.runs)
    }

    /// The path start pose.
    fn start_pose(&self) -> Vector3<f64> {
        self.path
            .samples()
            .first()
            .map_or(Vector3::zeros(), |s| s.q)
    }

    /// Ends run `run` at `cycle` and starts the move back to the path start.
    fn end_run(&mut self, run: usize, cycle: u64, q: &Vector3<f64>) {
        self.runs[run].end_cycle = cycle;
        let held = self.held;
        self.pids = std::array::from_fn(|i| PositionPid::new(self.cfg.hold, held[i]));
        self.step = Step::Move {
            t_s: 0.0,
            duration_s: 0.0,
            from: *q,
            started: u64::MAX,
        };
    }

    /// One SYNC cycle.
    pub fn step(&mut self, inp: &Inputs, out: &mut Outputs, clock: &dyn Clock) -> PhaseStatus {
        let mpc_m = self.units.m_per_count;
        let counts = inp.drives.map(|d| f64::from(d.position_counts));
        let l = self.cal.lengths_m(&counts);
        let ld = Vector4::from_fn(|i, _| f64::from(inp.drives[i].velocity_counts_per_s) * mpc_m);
        let est = estimate_state(&self.model, &l, &ld, &self.guess);
        let q: Vector3<f64> = est.x.fixed_rows::<3>(0).into_owned();
        if !est.x.iter().all(|v| v.is_finite()) {
            return PhaseStatus::Failed(Failure::OutOfWorkspace {
                axis: "estimate (not finite)",
                value_um: 0,
            });
        }
        self.guess = q;
        if let Some(f) = self.workspace_check(&q) {
            return PhaseStatus::Failed(f);
        }
        self.telemetry.estimate = [q.x, q.y, q.z];
        self.telemetry.computed = false;
        let start = self.start_pose();
        match self.step {
            Step::Move {
                mut t_s,
                mut duration_s,
                mut from,
                mut started,
            } => {
                if started == u64::MAX {
                    // First cycle of the move: from the estimate, at the move speed.
                    from = q;
                    started = inp.cycle;
                    let d = (start - from).xy().norm();
                    let dphi = (start.z - from.z).abs()
                        * self.model.params().geometry.characteristic_length_m();
                    duration_s = (1.5 * d.max(dphi) / self.cfg.move_speed_m_per_s).max(0.1);
                    t_s = 0.0;
                }
                t_s += self.dt_s;
                let u = (t_s / duration_s).min(1.0);
                let pi = std::f64::consts::PI;
                let w = 0.5 - 0.5 * (pi * u).cos();
                let wd = if u < 1.0 {
                    0.5 * pi * (pi * u).sin() / duration_s
                } else {
                    0.0
                };
                let q_ref = from + (start - from) * w;
                let qd_ref = (start - from) * wd;
                self.hold(&q, &l, &ld, &q_ref, &qd_ref, out);
                self.telemetry.controller = "move";
                self.telemetry.reference = [q_ref.x, q_ref.y, q_ref.z];
                self.step = if u >= 1.0 {
                    self.settle.reset();
                    Step::Settle { since: inp.cycle }
                } else {
                    Step::Move {
                        t_s,
                        duration_s,
                        from,
                        started,
                    }
                };
                if (inp.cycle.saturating_sub(started)) as f64 * self.dt_s
                    > self.cfg.timeout_s + duration_s
                {
                    return PhaseStatus::Failed(Failure::Timeout {
                        phase: "tracking-move",
                    });
                }
            }
            Step::Settle { since } => {
                self.hold(&q, &l, &ld, &start, &Vector3::zeros(), out);
                self.telemetry.controller = "settle";
                self.telemetry.reference = [start.x, start.y, start.z];
                let cycles = (self.cfg.settle_s / self.dt_s).ceil() as u64;
                let still = self.settle.update(
                    inp,
                    self.cfg.settle_speed_m_per_s / mpc_m,
                    cycles,
                    self.dt_s,
                );
                let close = (q - start).xy().norm() <= self.cfg.settle_tolerance_m;
                if still && close {
                    let run = self.runs.iter().position(|r| r.periods.is_empty());
                    match run {
                        Some(run) => {
                            self.begin_run(run, inp.cycle, &q, &l, &ld);
                            self.step = Step::Run { run, t: 0 };
                            // This cycle is the run's first: compute at once.
                            return self.step(inp, out, clock);
                        }
                        None => {
                            self.step = Step::Done;
                            return PhaseStatus::Done;
                        }
                    }
                }
                if (inp.cycle - since) as f64 * self.dt_s > self.cfg.timeout_s {
                    return PhaseStatus::Failed(Failure::Timeout {
                        phase: "tracking-settle",
                    });
                }
            }
            Step::Run { run, t } => {
                let ratio = self.rows[run].ratio;
                let n = self.rows[run].samples.len();
                let k = (t / ratio) as usize;
                if t % ratio == 0 && k >= n {
                    // Past the last sample: the run is over; back to the start.
                    self.end_run(run, inp.cycle, &q);
                    return self.step(inp, out, clock);
                }
                let fine = self.path.samples();
                let now = fine[(t as usize).min(fine.len() - 1)];
                if let Some(why) = self.abort_reason(&q, &now.q, &ld) {
                    self.runs[run].aborted = Some(why);
                    self.end_run(run, inp.cycle, &q);
                    return self.step(inp, out, clock);
                }
                if t % ratio == 0 {
                    self.control(run, k, inp.cycle, &q, &est.x, &l, &ld, clock);
                }
                if (t + 1) % ratio == 0 {
                    self.held = self.pending;
                }
                let reference = self.rows[run].samples[k.min(n - 1)].q;
                let l_ref = self.model.leg_lengths(&reference);
                let integrator = self.rows[run].pi.integrator();
                for i in 0..DRIVES {
                    out.torque_nm[i] = self.held[i];
                    out.reference_counts[i] = l_ref[i] / mpc_m - self.cal.drives[i].offset_counts;
                    out.integrator_nm[i] = integrator[i];
                }
                let r = &mut self.runs[run];
                if r.syncs.len() < r.syncs.capacity() {
                    r.syncs.push(SyncRecord {
                        cycle: inp.cycle,
                        reference: now,
                        estimate: q,
                        torque_nm: self.held,
                        own_move: t + 1 >= ratio,
                    });
                }
                self.telemetry.controller = self.controllers[run].name();
                self.telemetry.sample = k;
                self.telemetry.reference = [reference.x, reference.y, reference.z];
                self.step = Step::Run { run, t: t + 1 };
            }
            Step::Done => {
                out.torque_nm = self.held.into();
                out.tracking = Some(self.telemetry);
                return PhaseStatus::Done;
            }
        }
        out.tracking = Some(self.telemetry);
        PhaseStatus::Running
    }

    /// Why the row should end now (`tracking.row_abort_error_m` set only):
    /// the estimated planar error above it, or a leg faster than 3/4 of the
    /// tracking speed limit.
    fn abort_reason(
        &self,
        q: &Vector3<f64>,
        reference: &Vector3<f64>,
        ld: &Vector4<f64>,
    ) -> Option<&'static str> {
        let limit = self.cfg.row_abort_error_m;
        if limit <= 0.0 {
            return None;
        }
        if (q - reference).xy().norm() > limit {
            return Some("estimated error above tracking.row_abort_error_m");
        }
        if ld.amax() > 0.75 * self.cfg.speed_limit_m_per_s {
            return Some("leg speed above 3/4 of tracking.speed_limit_m_per_s");
        }
        None
    }

    /// Bumpless start of run `run`: every controller starts from the torque
    /// being sent, less its antagonistic part (which no controller inherits).
    fn begin_run(
        &mut self,
        run: usize,
        cycle: u64,
        q: &Vector3<f64>,
        l: &Vector4<f64>,
        ld: &Vector4<f64>,
    ) {
        self.runs[run].start_cycle = cycle;
        let u0 = match robot::projection_matrix(&self.model.redistribution_matrix(q)) {
            Some(p) => p * self.held,
            None => self.held,
        };
        let row = &mut self.rows[run];
        let first = row.samples[0];
        if let Some(mpc) = row.mpc.as_mut() {
            mpc.reset();
            mpc.set_previous_input(self.held);
        }
        row.pi.reset();
        row.pi.align_to(&u0, q, l, ld, &first);
        self.pending = self.held;
    }

    /// One control period of run `run` at its path sample `k`.
    #[allow(clippy::too_many_arguments)]
    fn control(
        &mut self,
        run: usize,
        k: usize,
        cycle: u64,
        q: &Vector3<f64>,
        x: &nalgebra::Vector6<f64>,
        l: &Vector4<f64>,
        ld: &Vector4<f64>,
        clock: &dyn Clock,
    ) {
        let row = &mut self.rows[run];
        let reference: PathSample = row.samples[k];
        let t0 = clock.now();
        let (mut u, status, integrator) = match row.mpc.as_mut() {
            Some(mpc) => {
                let o = mpc.step(x, &row.samples[k..]);
                (o.torque_nm, Some(o.status), None)
            }
            None => {
                let o = row.pi.step(q, l, ld, &reference);
                (o.torque_nm, None, Some(o.integrator_nm))
            }
        };
        let solve = clock.now().saturating_sub(t0);
        let mut fallback = false;
        let mut mpc_torque_nm = None;
        if let Some(mpc) = row.mpc.as_mut() {
            let usable = status.is_some_and(SolveStatus::is_usable)
                && u.iter().all(|v| v.is_finite())
                && solve <= row.budget;
            if usable {
                // Align the PI to the MPC's planned move for the next period
                // (u_{k+1|k}, which carries the path's feed-forward): should
                // the next solve be late, the PI continues the plan.
                let mut plan = [0.0; 8];
                mpc.input_sequence(&mut plan);
                let next = if mpc.config().horizon >= 2 {
                    Vector4::new(plan[4], plan[5], plan[6], plan[7])
                } else {
                    u
                };
                row.pi.align_to(&next, q, l, ld, &reference);
            } else {
                mpc_torque_nm = Some(u);
                u = row.pi.step(q, l, ld, &reference).torque_nm;
                mpc.set_previous_input(u);
                fallback = true;
            }
        }
        if !u.iter().all(|v| v.is_finite()) {
            u = Vector4::zeros();
        }
        self.pending = u;
        let null = control::metrics::null_space_part(&self.model.redistribution_matrix(q), &u);
        let solve_us = solve.as_secs_f64() * 1e6;
        let r = &mut self.runs[run];
        if fallback {
            r.fallback_cycles += 1;
        }
        r.periods.push(PeriodRecord {
            cycle,
            sample: k,
            reference: reference.q,
            estimate: *q,
            torque_nm: u,
            null_space_nm: null,
            integrator_nm: integrator,
            solve_time_us: solve_us,
            fallback,
            status,
            mpc_torque_nm,
        });
        self.telemetry.computed = true;
        self.telemetry.solve_time_us = solve_us;
        self.telemetry.fallback = fallback;
    }

    /// Per-leg position PIDs towards the pose reference, on the part of the
    /// leg errors that a rigid motion can remove: e_c = J J⁺ e (least squares
    /// through the model's J at the estimate).
    #[allow(non_snake_case)]
    fn hold(
        &mut self,
        q: &Vector3<f64>,
        l: &Vector4<f64>,
        ld: &Vector4<f64>,
        q_ref: &Vector3<f64>,
        qd_ref: &Vector3<f64>,
        out: &mut Outputs,
    ) {
        let l_ref = self.model.leg_lengths(q_ref);
        let v_ref = self.model.leg_velocities(q_ref, qd_ref);
        let e = l_ref - l;
        let J = self.model.jacobian(q);
        let qr = J.qr();
        let e_c = qr
            .r()
            .solve_upper_triangular(&(qr.q().transpose() * e))
            .map(|dq| J * dq)
            .filter(|v| v.iter().all(|x| x.is_finite()))
            .unwrap_or(e);
        let mpc_m = self.units.m_per_count;
        for i in 0..DRIVES {
            out.torque_nm[i] = self.pids[i].update(l[i] + e_c[i], v_ref[i], l[i], ld[i], self.dt_s);
            out.integrator_nm[i] = self.pids[i].integrator_nm();
            out.reference_counts[i] = l_ref[i] / mpc_m - self.cal.drives[i].offset_counts;
        }
        self.held = Vector4::from(out.torque_nm);
        self.pending = self.held;
    }

    fn workspace_check(&self, q: &Vector3<f64>) -> Option<Failure> {
        let w = &self.model.params().geometry.workspace;
        let m = self.cfg.workspace_margin_m;
        let mphi = self.cfg.workspace_margin_phi_rad;
        let out = |v: f64, r: [f64; 2], m: f64| v < r[0] - m || v > r[1] + m;
        if out(q.x, w.x_range_m, m) {
            return Some(Failure::OutOfWorkspace {
                axis: "x",
                value_um: (q.x * 1e6) as i64,
            });
        }
        if out(q.y, w.y_range_m, m) {
            return Some(Failure::OutOfWorkspace {
                axis: "y",
                value_um: (q.y * 1e6) as i64,
            });
        }
        if out(q.z, w.phi_range_rad, mphi) {
            return Some(Failure::OutOfWorkspace {
                axis: "phi",
                value_um: (q.z * 1e6) as i64,
            });
        }
        None
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::Config;
    use crate::sequence::calibration::DriveCalibration;
    use crate::sequence::testbed::World;
    use control::{TrackingMetrics, TrackingSample};
    use std::cell::Cell;
    use std::collections::HashMap;

    /// A short path: out 30 mm along +x on an arc and back, at 0.1 m/s.
    const SHORT: &str = "G21 G90 F6000\nG1 X20 Y0\nG3 X20 Y20 I0 J10\nG1 X0 Y0\n";

    fn cfg() -> Config {
        Config::load(None).expect("built-in default")
    }

    /// The exact calibration of the world's encoders (the calibration phase's
    /// job, tested elsewhere): l = (counts + offset)·h/cpr.
    fn calibration(cfg: &Config, world: &World) -> CalibrationResult {
        let mpc = cfg.units().m_per_count;
        let l = world.true_lengths();
        let mut drives = [DriveCalibration::default(); DRIVES];
        for i in 0..DRIVES {
            let c = f64::from(world.sample(0).drives[i].position_counts);
            // Half a count: the floor of the encoder.
            drives[i].offset_counts = l[i] / mpc - c - 0.5;
        }
        CalibrationResult {
            drives,
            m_per_count: mpc,
            done_cycle: 0,
        }
    }

    struct Outcome {
        tracking: Tracking,
        status: PhaseStatus,
        /// True pose per cycle.
        truth: HashMap<u64, Vector3<f64>>,
        /// Every output of the run's cycles.
        torques: Vec<[f64; DRIVES]>,
    }

    fn run(
        cfg: &Config,
        setup: &TrackingSetup,
        seed: u64,
        start: Vector3<f64>,
        clock: &dyn Clock,
        max_cycles: u64,
    ) -> Outcome {
        let mut world = World::new(cfg, seed, start);
        let cal = calibration(cfg, &world);
        let period = cfg.bus.sync_period();
        let mut t = Tracking::new(
            &cfg.tracking,
            cfg.limits.torque_limit_nm,
            cfg.units(),
            period,
            cal,
            setup,
            [0.0; DRIVES],
        )
        .expect("valid set-up");
        let mut truth = HashMap::new();
        let mut torques = Vec::new();
        let mut status = PhaseStatus::Running;
        for k in 0..max_cycles {
            let inp = world.sample(k);
            truth.insert(k, world.plant.state().q);
            let mut out = Outputs::default();
            status = t.step(&inp, &mut out, clock);
            torques.push(out.torque_nm);
            if status != PhaseStatus::Running {
                break;
            }
            world.advance(&out, period);
        }
        assert!(!world.limit_hit);
        Outcome {
            tracking: t,
            status,
            truth,
            torques,
        }
    }

    /// Metrics against the estimate (`truth` None: antagonism with the
    /// model's A at the estimate) or the truth (the true pose, and the true
    /// mechanism's A at it).
    fn metrics(
        r: &TrackingRun,
        truth: Option<(&HashMap<u64, Vector3<f64>>, &Mechanism)>,
    ) -> TrackingMetrics {
        let samples: Vec<TrackingSample> = r
            .periods
            .iter()
            .map(|p| {
                let (actual, null) = match truth {
                    None => (p.estimate, p.null_space_nm),
                    Some((t, m)) => {
                        let q = t[&p.cycle];
                        let a = m.redistribution_matrix(&q);
                        (q, control::metrics::null_space_part(&a, &p.torque_nm))
                    }
                };
                TrackingSample {
                    t_s: p.sample as f64 * r.ts.as_secs_f64(),
                    reference: p.reference,
                    actual,
                    torque_nm: p.torque_nm,
                    null_space_nm: null,
                    integrator_nm: p.integrator_nm,
                    contour_m: None,
                }
            })
            .collect();
        TrackingMetrics::from_samples(&samples, r.ts)
    }

    /// The five default rows in turn from an off-centre start on the short
    /// path: every run completes with one period per Ts-sample and one
    /// record per SYNC, the MPC tracks its estimate better than the
    /// paper-literal PI with less energy and antagonism, the raw PI is the
    /// most antagonistic, the feed-forward PI at 2 ms beats the
    /// paper-literal one.
    #[test]
    fn five_rows_track_the_path_against_the_plant() {
        let cfg = cfg();
        let setup = TrackingSetup::new(&cfg, &Controller::ALL, Some(SHORT)).expect("path");
        let seed = 3;
        let o = run(
            &cfg,
            &setup,
            seed,
            Vector3::new(0.03, -0.02, 0.01),
            &NoClock,
            200_000,
        );
        let true_m = Mechanism::new(cfg.robot.perturbed(seed, &robot::Perturbation::default()))
            .expect("perturbed");
        assert_eq!(o.status, PhaseStatus::Done);
        let mut m = Vec::new();
        for r in o.tracking.runs() {
            let n = setup.path.resampled(r.ts).expect("path").samples().len();
            assert_eq!(r.periods.len(), n, "{:?}", r.controller);
            let ratio = (r.ts.as_micros() / 2000) as usize;
            assert_eq!(r.syncs.len(), n * ratio, "{:?}", r.controller);
            assert!(r.syncs.windows(2).all(|w| w[1].cycle == w[0].cycle + 1));
            assert_eq!(r.fallback_cycles, 0);
            assert_eq!(r.aborted, None);
            let believed = metrics(r, None);
            let truth = metrics(r, Some((&o.truth, &true_m)));
            println!(
                "{:>12}: believed rms {:.4} mm max {:.4} mm; true rms {:.4} mm max {:.4} mm; \
                 energy {:.3e} N²m²s antagonism {:.4} (true A {:.4}) peak {:.3} N·m",
                r.controller.name(),
                believed.rms_error_mm,
                believed.max_error_mm,
                truth.rms_error_mm,
                truth.max_error_mm,
                believed.energy_nm2s,
                believed.antagonism_share,
                truth.antagonism_share,
                believed.peak_torque_nm
            );
            m.push((believed, truth));
        }
        let (mpc, fast, pi, raw, ts20) = (&m[0].0, &m[1].0, &m[2].0, &m[3].0, &m[4].0);
        assert!(mpc.rms_error_mm < ts20.rms_error_mm);
        assert!(mpc.rms_error_mm < 0.5, "{}", mpc.rms_error_mm);
        assert!(fast.rms_error_mm < 0.5, "{}", fast.rms_error_mm);
        assert!(mpc.energy_nm2s < ts20.energy_nm2s);
        assert!(pi.rms_error_mm < ts20.rms_error_mm);
        assert!(raw.antagonism_share > pi.antagonism_share);
        // The projected PI has none by construction (the same A); the MPC's
        // optimum is free of it up to the solver's accuracy.
        assert!(mpc.antagonism_share <= pi.antagonism_share + 1e-3);
        assert!(mpc.antagonism_share < raw.antagonism_share);
        // The true frame differs by the model's geometry error, bounded.
        assert!(m[0].1.rms_error_mm < 5.0);
        let cap = cfg.limits.torque_limit_nm;
        assert!(o.torques.iter().flatten().all(|t| t.abs() <= cap + 1e-12));
    }

    /// Every `every`-th MPC solve appears to take 15 ms (> 0.5·Ts).
    #[derive(Debug)]
    struct SlowEvery {
        every: u64,
        calls: Cell<u64>,
        t: Cell<Duration>,
    }

    impl Clock for SlowEvery {
        fn now(&self) -> Duration {
            let c = self.calls.get();
            self.calls.set(c + 1);
            let mut t = self.t.get() + Duration::from_micros(1);
            if c % 2 == 1 && (c / 2) % self.every == self.every - 1 {
                t += Duration::from_millis(15);
            }
            self.t.set(t);
            t
        }
    }

    /// Forced fallbacks (a fake clock makes every 5th solve late): each is
    /// counted, the projected PI's move continues the MPC's plan without a
    /// bump, and the tracking stays close to the MPC's own. Measured: steps
    /// at fallbacks p90 0.020 N·m against 0.021 between MPC moves, largest
    /// |PI − late MPC move| 0.018 N·m (0.080 when the PI was aligned to the
    /// MPC's current move instead of its plan), rms 0.254 mm against 0.229.
    #[test]
    fn late_solves_fall_back_to_the_projected_pi_without_a_bump() {
        let cfg = cfg();
        let setup = TrackingSetup::new(&cfg, &[Controller::Mpc], Some(SHORT)).expect("path");
        let start = Vector3::new(0.0, 0.0, 0.0);
        let clean = run(&cfg, &setup, 5, start, &NoClock, 100_000);
        let every = 5;
        let clock = SlowEvery {
            every,
            calls: Cell::new(0),
            t: Cell::new(Duration::ZERO),
        };
        let o = run(&cfg, &setup, 5, start, &clock, 100_000);
        assert_eq!(o.status, PhaseStatus::Done);
        let r = &o.tracking.runs()[0];
        let n = r.periods.len();
        assert_eq!(r.fallback_cycles, n / every as usize);
        assert_eq!(
            r.periods.iter().filter(|p| p.fallback).count(),
            r.fallback_cycles
        );
        for (i, p) in r.periods.iter().enumerate() {
            assert_eq!(p.fallback, i as u64 % every == every - 1, "period {i}");
            if p.fallback {
                assert!(p.solve_time_us > 10_000.0);
            }
        }
        // Bumpless: the torque steps into and out of a fallback period are
        // of the size of the steps between the MPC's own moves along the path.
        let steps = |fb: bool| {
            let mut v: Vec<f64> = r
                .periods
                .windows(2)
                .filter(|w| (w[0].fallback || w[1].fallback) == fb)
                .map(|w| (w[1].torque_nm - w[0].torque_nm).amax())
                .collect();
            let max = v.iter().copied().fold(0.0, f64::max);
            (
                control::metrics::percentile(&mut v, 90.0).unwrap_or(0.0),
                max,
            )
        };
        let ((p90, max), (fb_p90, fb_max)) = (steps(false), steps(true));
        let bump = r
            .periods
            .iter()
            .filter_map(|p| p.mpc_torque_nm.map(|m| (p.torque_nm - m).amax()))
            .fold(0.0, f64::max);
        println!(
            "torque steps between MPC moves p90 {p90:.4} max {max:.4} N·m; at fallbacks p90 {fb_p90:.4} \
             max {fb_max:.4} N·m; largest |PI − late MPC move| {bump:.4} N·m"
        );
        let a = metrics(&clean.tracking.runs()[0], None);
        let b = metrics(r, None);
        println!(
            "rms {:.4} mm clean, {:.4} mm with fallbacks",
            a.rms_error_mm, b.rms_error_mm
        );
        assert!(b.rms_error_mm < 2.0 * a.rms_error_mm + 0.05);
        assert!(fb_max <= 1.1 * max + 1e-3, "{fb_max} vs {max}");
        assert!(fb_p90 <= 2.0 * p90 + 0.002, "{fb_p90} vs {p90}");
        // The PI continues the MPC's plan: its move differs from the late
        // MPC move by less than the MPC's typical step.
        assert!(bump <= 2.0 * p90.max(0.005), "{bump} vs {p90}");
    }

    /// A pose estimate outside the workspace box plus the margin stops the stage.
    #[test]
    fn leaving_the_workspace_fails() {
        let cfg = cfg();
        let setup = TrackingSetup::new(&cfg, &[Controller::Mpc], Some(SHORT)).expect("path");
        let model = Mechanism::new(cfg.robot.clone()).expect("nominal");
        let mpc = cfg.units().m_per_count;
        let cal = CalibrationResult {
            drives: [DriveCalibration::default(); DRIVES],
            m_per_count: mpc,
            done_cycle: 0,
        };
        let mut t = Tracking::new(
            &cfg.tracking,
            1.0,
            cfg.units(),
            Duration::from_millis(2),
            cal,
            &setup,
            [0.0; DRIVES],
        )
        .expect("valid");
        let l = model.leg_lengths(&Vector3::new(0.0, 0.2, 0.0));
        let mut inp = Inputs::default();
        for i in 0..DRIVES {
            inp.drives[i].position_counts = (l[i] / mpc).round() as i32;
        }
        let mut out = Outputs::default();
        let st = t.step(&inp, &mut out, &NoClock);
        assert!(
            matches!(
                st,
                PhaseStatus::Failed(Failure::OutOfWorkspace { axis: "y", .. })
            ),
            "{st:?}"
        );
    }

    #[test]
    fn controller_names_parse() {
        for c in Controller::ALL {
            assert_eq!(Controller::parse(c.name()), Some(c));
        }
        assert_eq!(Controller::parse("pi"), Some(Controller::PiProjected));
        assert_eq!(Controller::parse("pi-raw"), Some(Controller::PiRaw));
        assert_eq!(
            Controller::parse("pi-ts20"),
            Some(Controller::PiProjectedTs20)
        );
        assert_eq!(Controller::parse("mpc-fast"), Some(Controller::MpcFast));
        assert_eq!(
            Controller::parse("tune_007").map(Controller::name),
            Some("tune_007")
        );
        assert_eq!(
            Controller::parse("tune_007").map(Controller::phase_name),
            Some("tracking-tune_007")
        );
        assert_eq!(Controller::parse("Bad-Name"), None);
        assert_eq!(Controller::parse(""), None);
        // A name the configuration does not have is refused at set-up.
        let e = TrackingSetup::new(&cfg(), &[Controller::named("lqr")], Some(SHORT)).unwrap_err();
        assert_eq!(
            e.to_string(),
            "tracking.rows.lqr: no such row in the configuration"
        );
    }

    /// A row whose estimated error exceeds `tracking.row_abort_error_m` ends
    /// early, is recorded as aborted, and the stage goes on with the next.
    #[test]
    fn an_unstable_row_is_aborted_and_the_next_runs() {
        let mut cfg = cfg();
        cfg.tracking.row_abort_error_m = 0.002;
        // A PI far too stiff for the 20 ms period: it oscillates.
        let mut wild = cfg.tracking.row("pi_projected_ts20").expect("row").clone();
        wild.kp_nm_per_m = Some(400.0);
        wild.kd_nm_s_per_m = Some(0.0);
        cfg.tracking.rows.insert("wild".into(), wild);
        let setup = TrackingSetup::new(
            &cfg,
            &[Controller::named("wild"), Controller::Mpc],
            Some(SHORT),
        )
        .expect("path");
        let o = run(&cfg, &setup, 4, Vector3::zeros(), &NoClock, 200_000);
        assert_eq!(o.status, PhaseStatus::Done);
        let runs = o.tracking.runs();
        // Whichever bound the growing oscillation crosses first.
        assert!(
            matches!(
                runs[0].aborted,
                Some(
                    "estimated error above tracking.row_abort_error_m"
                        | "leg speed above 3/4 of tracking.speed_limit_m_per_s"
                )
            ),
            "{:?}",
            runs[0].aborted
        );
        assert!(runs[0].end_cycle > runs[0].start_cycle);
        assert_eq!(runs[1].aborted, None);
        let n = setup
            .path
            .resampled(runs[1].ts)
            .expect("path")
            .samples()
            .len();
        assert_eq!(runs[1].periods.len(), n);
    }

    #[test]
    fn a_path_out_of_reach_is_refused_before_anything_moves() {
        let e = TrackingSetup::new(
            &cfg(),
            &[Controller::Mpc],
            Some("G21 G90 F6000\nG1 X100000 Y0\n"),
        )
        .unwrap_err()
        .to_string();
        assert!(
            e.contains("leaves the robot's reach") && e.contains("x = "),
            "{e}"
        );
        // Inside the workspace's x, y but with a leg beyond its stroke: a
        // geometry whose strokes are shorter than the path needs.
        let mut c = cfg();
        let home = c.robot.geometry.home_pose;
        let mech = Mechanism::new(c.robot.clone()).unwrap();
        let l = mech.leg_lengths(&Vector3::new(home.x_m, home.y_m, home.phi_rad));
        c.robot.geometry.stroke_min_m[0] = l[0] - 0.005;
        c.robot.geometry.stroke_max_m[0] = l[0] + 0.005;
        let e = TrackingSetup::new(&c, &[Controller::Mpc], Some(SHORT))
            .unwrap_err()
            .to_string();
        assert!(e.contains("leg 1 length") && e.contains("stroke"), "{e}");
        // The built-in path and the short one are inside.
        TrackingSetup::new(&cfg(), &Controller::ALL, None).expect("nine-segment path");
        TrackingSetup::new(&cfg(), &Controller::ALL, Some(SHORT)).expect("short path");
    }
}
