//! The gateway's sequence as pure code (paper §2–3):
//! simultaneous homing, encoder calibration and the backward verification, as
//! state machines fed one communication cycle's measurements and answering one
//! cycle's torques and touch-probe commands.
//!
//! What it is for: the decisions. The CANopen side ([`crate::master`]) turns
//! TPDOs into [`Inputs`] and [`Outputs`] into RPDOs; the unit tests close the
//! loop against the robot crate's plant directly, without CAN.
//!
//! Guarantees: no I/O, no clock (the cycle period is configuration, the cycle
//! number an input); every phase has a timeout; torque caps are enforced by
//! every law and once more, globally, by [`Sequencer::step`]; a fault
//! statusword, a limit switch or an over-speed ends the sequence with
//! [`Status::Failed`] and zero torque. Nothing of the simulated truth is
//! used: only counts, velocities, marks, touch-probe latches, statuswords.
//!
//! After the verification (plan `Run`) or the calibration (plans `Track`,
//! `Compare`), [`Stage::Tracking`] runs the path with each controller row in
//! turn ([`tracking`], paper §4–5: the MPC at two rates, the projected and
//! the raw PI, the paper-literal PI); the solve-time budget is measured
//! with an injected [`Clock`] ([`Sequencer::set_clock`]).
//!
//! What it does not do: talk CAN, read a clock of its own, or evaluate
//! against the truth (that is [`crate::report`]).

pub mod calibration;
pub mod homing;
pub mod identification;
pub mod online;
pub mod probe;
pub mod reconstruct;
#[cfg(test)]
pub(crate) mod testbed;
pub mod tracking;
pub mod verification;

use crate::config::{Config, Units};
use calibration::{Calibration, CalibrationResult};
use homing::{Homing, HomingResult};
use identification::{Identification, IdentificationRecord};
pub use tracking::{Clock, Controller, NoClock, SyncRecord, TrackingSetup, TrackingTelemetry};
use tracking::{Tracking, TrackingError, TrackingRun};
use verification::{Verification, VerificationResult};

pub use crate::config::DRIVES;

/// One telemetry row: what came in and what went out in one cycle.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Row {
    /// SYNC number.
    pub cycle: u64,
    /// Phase name.
    pub phase: &'static str,
    /// Measurements.
    pub inputs: Inputs,
    /// Commands.
    pub outputs: Outputs,
    /// TPDO frames of this SYNC that did not come (their last values held).
    /// The SYNC on which too many in a row stop the run has no row.
    pub tpdo_missing: u8,
}

/// One drive's measurements of one SYNC, as the TPDOs carry them.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct DriveSample {
    /// 0x6064 Position actual value, counts.
    pub position_counts: i32,
    /// 0x606C Velocity actual value, counts/s.
    pub velocity_counts_per_s: i32,
    /// 0x6041 Statusword, CiA 402.
    pub statusword: u16,
    /// 0x60FD Digital inputs: bit 0 negative limit, bit 1 positive limit, bit 2
    /// home switch (the homing mark).
    pub digital_inputs: u32,
    /// 0x60B9 Touch probe status, CiA 402.
    pub probe_status: u16,
    /// 0x60BA–0x60BD as read back (by SDO) after their stored bit was seen;
    /// `None` while unread or while the stored bit is clear.
    pub probe_values: [Option<i32>; 4],
}

impl DriveSample {
    /// Takes a TPDO2's values (statusword, digital inputs, probe status).
    pub fn take_tpdo2(&mut self, t: &protocol::process_data::Tpdo2) {
        self.statusword = t.statusword.0;
        self.digital_inputs = t.digital_inputs;
        self.probe_status = t.touch_probe_status.0;
    }

    /// The homing mark (0x60FD bit 2): `true` = "1".
    pub fn mark(&self) -> bool {
        self.digital_inputs & 0b100 != 0
    }

    /// Either limit switch (0x60FD bits 0, 1).
    pub fn limit_switch(&self) -> bool {
        self.digital_inputs & 0b11 != 0
    }

    /// Statusword bit 3, Fault (CiA 402).
    pub fn fault(&self) -> bool {
        self.statusword & 0x0008 != 0
    }
}

/// One cycle's measurements of all drives.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Inputs {
    /// The SYNC number these measurements belong to (0 = first SYNC).
    pub cycle: u64,
    /// Drives 1..=4 in leg order.
    pub drives: [DriveSample; DRIVES],
}

/// One cycle's answer: what to send in the RPDOs, plus telemetry.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Outputs {
    /// Motor torque per drive, N·m (converted to ‰ of rated torque for 0x6071).
    pub torque_nm: [f64; DRIVES],
    /// 0x60B8 Touch probe function per drive.
    pub probe_function: [u16; DRIVES],
    /// Integrator state of each drive's active law, N·m (telemetry, Fig. 7).
    pub integrator_nm: [f64; DRIVES],
    /// Position reference per drive, counts (telemetry; NaN when a drive is
    /// velocity-controlled).
    pub reference_counts: [f64; DRIVES],
    /// Tracking telemetry (reference, estimate, solve time, fallback), in the
    /// tracking stage only.
    pub tracking: Option<TrackingTelemetry>,
}

/// What the sequence is doing.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Status {
    /// Still working.
    Running,
    /// Every phase of the plan finished.
    Done,
    /// Stopped: the outputs are zero torque; the master must quick-stop.
    Failed(Failure),
}

/// Why the sequence stopped. A status, not a transport error.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum Failure {
    /// A drive reports Fault in its statusword.
    #[error("drive {drive}: statusword reports a fault")]
    DriveFault {
        /// Drive number 1..=4.
        drive: usize,
    },
    /// A limit switch is active.
    #[error("drive {drive}: limit switch hit")]
    LimitSwitch {
        /// Drive number 1..=4.
        drive: usize,
    },
    /// A leg moves faster than the speed limit.
    #[error("drive {drive}: speed {speed_counts_per_s} counts/s above the limit")]
    OverSpeed {
        /// Drive number 1..=4.
        drive: usize,
        /// The measured speed.
        speed_counts_per_s: i32,
    },
    /// A homing seeker pushing at full homing effort made no progress for
    /// `homing.stall_time_s` (a jammed leg).
    #[error("drive {drive}: stalled (jammed?): seeking at {speed_um_per_s} µm/s, no progress")]
    Stalled {
        /// Drive number 1..=4.
        drive: usize,
        /// Its leg speed in the last cycle, µm/s.
        speed_um_per_s: i64,
    },
    /// Every homing mark was found, but the robot did not come to rest
    /// within `homing.settle_timeout_s` (a leg that keeps sliding under the
    /// holds: a jammed or blocked leg, a hold fighting an obstacle).
    #[error(
        "drive {drive}: homing cannot settle: every mark found, the robot still moves {after_ms} ms \
         later (drive {drive} the fastest at {speed_um_per_s} µm/s; a jammed or blocked leg?)"
    )]
    Unsettled {
        /// The fastest leg's drive number 1..=4.
        drive: usize,
        /// Its speed in the last cycle, µm/s.
        speed_um_per_s: i64,
        /// `homing.settle_timeout_s`, ms.
        after_ms: u64,
    },
    /// The backward verification settled at the start, but the recorded
    /// start counts disagree with the encoders by more than
    /// `verification.max_inconsistency_counts` in the direction no rigid
    /// motion can change: the encoders lost or gained counts since homing.
    /// Which drive did cannot be told from four encoders: a count on any leg
    /// shows in the same one redundant direction.
    #[error(
        "verification: the start cannot be reached in counts: the encoders disagree with the \
         recorded start by {counts} counts of one drive in the direction no platform motion \
         can remove (encoder counts lost since homing?)"
    )]
    Inconsistent {
        /// The inconsistency as the count error of one drive that explains it
        /// (rounded), counts.
        counts: u32,
    },
    /// A phase did not finish within its timeout.
    #[error("{phase}: timeout")]
    Timeout {
        /// Phase name.
        phase: &'static str,
    },
    /// The tracking stage could not be built (checked in
    /// [`Sequencer::with_tracking`], so not expected at run time).
    #[error("tracking: the stage could not be built")]
    TrackingSetup,
    /// The excitation records did not identify the geometry; the reason with
    /// its numbers is in [`Results::identification_error`].
    #[error("identification: the records do not identify the geometry")]
    Identification,
    /// The estimated pose left the workspace box plus the margin.
    #[error("estimated pose outside the workspace: {axis} = {value_um} µm (µrad for phi)")]
    OutOfWorkspace {
        /// `x`, `y` or `phi`.
        axis: &'static str,
        /// The estimated value, µm or µrad.
        value_um: i64,
    },
    /// A touch-probe latch made no sense (e.g. the index pulse above the mark edge).
    #[error("drive {drive}: implausible touch-probe value in {phase}")]
    ImplausibleLatch {
        /// Drive number 1..=4.
        drive: usize,
        /// Phase name.
        phase: &'static str,
    },
}

/// Which phases to run.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Plan {
    /// Homing, then hold at home for the integrator observation (`gateway home`).
    Home,
    /// Homing and calibration (`gateway calibrate`).
    Calibrate,
    /// Homing, calibration, backward verification, then the path with the
    /// five default controller rows (`gateway run`).
    Run,
    /// Homing, calibration, then the path with one controller (`gateway track`).
    Track,
    /// Homing, calibration, then the path with the controller rows from the
    /// same calibrated state (`gateway compare`, `gateway tune`).
    Compare,
    /// Homing, calibration, then the excitation run and the geometric
    /// identification (`gateway identify`, paper §3.2).
    Identify,
}

impl Plan {
    /// The plan's name in `summary.json` (`plan`): the command's, lower case.
    pub fn name(self) -> &'static str {
        match self {
            Plan::Home => "home",
            Plan::Calibrate => "calibrate",
            Plan::Run => "run",
            Plan::Track => "track",
            Plan::Compare => "compare",
            Plan::Identify => "identify",
        }
    }

    /// Whether the plan ends with path tracking.
    pub fn tracks(self) -> bool {
        matches!(self, Plan::Run | Plan::Track | Plan::Compare)
    }
}

/// The phase being executed.
#[derive(Debug)]
pub enum Stage {
    /// Paper §2: simultaneous homing, then holding at home.
    Homing(Box<Homing>),
    /// Paper §3.2 steps 1–4.
    Calibration(Box<Calibration>),
    /// Paper §3.2: backward controlled motion to the unknown start pose.
    Verification(Box<Verification>),
    /// Paper §3.2, last paragraph: the excitation run of the identification.
    Identification(Box<Identification>),
    /// Paper §4–5: the path with each controller of the plan.
    Tracking(Box<Tracking>),
    /// Finished; holds zero torque.
    Done,
    /// Stopped.
    Failed(Failure),
}

/// Results of the phases run so far.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Results {
    /// Homing, once finished.
    pub homing: Option<HomingResult>,
    /// Calibration, once finished.
    pub calibration: Option<CalibrationResult>,
    /// Verification, once finished.
    pub verification: Option<VerificationResult>,
    /// The tracking runs (complete ones, and the one a failure interrupted).
    pub tracking: Vec<TrackingRun>,
    /// The excitation records of the identification, once it ran.
    pub identification_records: Vec<IdentificationRecord>,
    /// The identified geometry, once identified.
    pub identification: Option<robot::Identification>,
    /// Why the records did not identify the geometry, with the numbers.
    pub identification_error: Option<String>,
    /// The on-line identification (`--identify=online`), after the run.
    pub online: Option<online::OnlineOutcome>,
    /// The recorded homing motion: counts per cycle from the first cycle to
    /// the cycle homing finished (the backward verification replays it).
    pub homing_path_counts: Vec<[i32; DRIVES]>,
    /// Velocities of the same cycles, counts/s.
    pub homing_path_velocity: Vec<[i32; DRIVES]>,
    /// The failure, if any.
    pub failure: Option<Failure>,
    /// The phase the failure happened in.
    pub failed_phase: Option<&'static str>,
}

/// A sequence that cannot be set up.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SetupError {
    /// The nominal model is invalid.
    #[error("robot: {0}")]
    Params(#[from] robot::ParamError),
    /// The tracking stage cannot be built.
    #[error("tracking: {0}")]
    Tracking(#[from] TrackingError),
}

/// The whole sequence: homing → calibration → verification → tracking, per [`Plan`].
#[derive(Debug)]
pub struct Sequencer {
    plan: Plan,
    cfg: Config,
    units: Units,
    stage: Stage,
    results: Results,
    started: bool,
    setup: Option<TrackingSetup>,
    clock: Box<dyn Clock>,
    last_torque: [f64; DRIVES],
    /// The excitation poses when the plan identifies the geometry (designed
    /// once, before the bus starts).
    excitation: Option<Vec<nalgebra::Vector3<f64>>>,
    /// The on-line identification's records (`--identify=online`).
    online: Option<online::OnlineRecords>,
}

impl Sequencer {
    /// A sequencer for `plan` with configuration `cfg`; a tracking plan runs
    /// the shipped nine-segment path with the MPC (`Track`) or the five
    /// default rows (`Run`, `Compare`).
    pub fn new(plan: Plan, cfg: Config) -> Result<Self, SetupError> {
        let setup = match plan {
            Plan::Home | Plan::Calibrate | Plan::Identify => None,
            Plan::Track => Some(TrackingSetup::new(&cfg, &[Controller::Mpc], None)?),
            Plan::Run | Plan::Compare => Some(TrackingSetup::new(&cfg, &Controller::ALL, None)?),
        };
        Self::with_tracking(plan, cfg, setup)
    }

    /// A sequencer with the tracking set-up given (path, controllers, model);
    /// `setup` is ignored by plans without tracking.
    pub fn with_tracking(
        plan: Plan,
        cfg: Config,
        setup: Option<TrackingSetup>,
    ) -> Result<Self, SetupError> {
        let units = cfg.units();
        let homing = Homing::new(&cfg.homing, units, cfg.cycle_period_s(), true);
        // Pre-allocate the homing record for the whole homing timeout.
        let capacity = (cfg.homing.timeout_s / cfg.cycle_period_s())
            .ceil()
            .min(2.0e6) as usize;
        let results = Results {
            homing_path_counts: Vec::with_capacity(capacity),
            homing_path_velocity: Vec::with_capacity(capacity),
            ..Results::default()
        };
        // Validate the nominal model once here, so later phases can build it.
        robot::Mechanism::new(cfg.robot.clone())?;
        // Build the tracking stage once with a placeholder calibration, so
        // that every set-up error surfaces here and not at run time.
        if let (true, Some(s)) = (plan.tracks(), &setup) {
            Tracking::new(
                &cfg.tracking,
                cfg.limits.torque_limit_nm,
                units,
                cfg.bus.sync_period(),
                CalibrationResult::default(),
                s,
                [0.0; DRIVES],
            )?;
        }
        let mut s = Self {
            plan,
            cfg,
            units,
            stage: Stage::Homing(Box::new(homing)),
            results,
            started: false,
            setup: if plan.tracks() { setup } else { None },
            clock: Box::new(NoClock),
            last_torque: [0.0; DRIVES],
            excitation: None,
            online: None,
        };
        if plan == Plan::Identify {
            s.set_identify(true);
        }
        Ok(s)
    }

    /// Whether to run the excitation run and the identification after
    /// calibration (after verification in `Run`), and to track with the
    /// identified geometry (`--identify`). Designs the excitation poses here,
    /// before the bus starts; always on for [`Plan::Identify`], ignored by
    /// `Home` and `Calibrate`.
    pub fn set_identify(&mut self, on: bool) {
        self.excitation = (on && !matches!(self.plan, Plan::Home | Plan::Calibrate)).then(|| {
            let id = &self.cfg.identification;
            robot::excitation_poses(
                &self.cfg.robot.geometry,
                &robot::ExcitationOptions {
                    count: id.poses,
                    workspace_fraction: id.workspace_fraction,
                    ..robot::ExcitationOptions::default()
                },
            )
            .iter()
            .map(|p| p.to_vector())
            .collect()
        });
    }

    /// Whether the plan identifies the geometry.
    pub fn identifies(&self) -> bool {
        self.excitation.is_some()
    }

    /// Whether to collect the on-line identification's records from every
    /// cycle of the run ([`online`], `--identify=online`): homing,
    /// calibration, verification and tracking as they are, no excitation
    /// run. The geometry is solved after the run ([`Sequencer::finish_online`]).
    pub fn set_online(&mut self, on: bool) {
        self.online = on.then(|| {
            online::OnlineRecords::new(
                &self.cfg.identification.online,
                self.cfg.cycle_period_s(),
                self.units.m_per_count,
                robot::Mechanism::new(self.cfg.robot.clone()).ok(),
            )
        });
    }

    /// The on-line estimate was persisted to `path`.
    pub fn online_persisted(&mut self, path: &std::path::Path) {
        if let Some(o) = &mut self.results.online {
            o.persisted = Some(path.display().to_string());
        }
    }

    /// The on-line estimate could not be persisted: why.
    pub fn online_not_persisted(&mut self, why: &str) {
        if let Some(o) = &mut self.results.online {
            o.persist_error = Some(why.to_owned());
        }
    }

    /// Whether the run collects on-line records.
    pub fn online(&self) -> bool {
        self.online.is_some()
    }

    /// After the run: the on-line identification over `earlier` (records
    /// persisted by earlier runs) and this run's, checked against
    /// `previous` (see [`online::identify`]); its records and geometry go to
    /// the results like the excitation run's. `None` when the run did not
    /// collect records.
    pub fn finish_online(
        &mut self,
        previous: Option<&robot::Geometry>,
        earlier: &[IdentificationRecord],
    ) -> Option<&online::OnlineOutcome> {
        let records = self.online.as_ref()?.records().to_vec();
        let outcome = online::identify(
            &self.cfg.robot.geometry,
            previous,
            earlier,
            &records,
            &self.cfg.identification.online,
        );
        self.results.identification_records = outcome.used.clone();
        self.results.identification = outcome.identification.clone();
        self.results.identification_error = outcome.error.clone();
        self.results.online = Some(outcome);
        self.results.online.as_ref()
    }

    /// The clock the tracking stage measures the MPC's solve time with (the
    /// fallback budget); [`NoClock`] by default.
    pub fn set_clock(&mut self, clock: Box<dyn Clock>) {
        self.clock = clock;
    }

    /// The tracking set-up, if the plan tracks.
    pub fn tracking_setup(&self) -> Option<&TrackingSetup> {
        self.setup.as_ref()
    }

    /// The name of the current phase (telemetry column `phase`).
    pub fn phase_name(&self) -> &'static str {
        match &self.stage {
            Stage::Homing(h) => h.phase_name(),
            Stage::Calibration(c) => c.phase_name(),
            Stage::Verification(v) => v.phase_name(),
            Stage::Identification(i) => i.phase_name(),
            Stage::Tracking(t) => t.phase_name(),
            Stage::Done => "done",
            Stage::Failed(_) => "failed",
        }
    }

    /// The results so far.
    pub fn results(&self) -> &Results {
        &self.results
    }

    /// The configuration it runs with.
    pub fn config(&self) -> &Config {
        &self.cfg
    }

    /// The plan.
    pub fn plan(&self) -> Plan {
        self.plan
    }

    /// One cycle: measurements in, commands out.
    pub fn step(&mut self, inp: &Inputs, out: &mut Outputs) -> Status {
        *out = Outputs {
            reference_counts: [f64::NAN; DRIVES],
            ..Outputs::default()
        };
        if let Stage::Failed(f) = self.stage {
            return Status::Failed(f);
        }
        if let Some(f) = self.safety(inp) {
            return self.fail(f, out);
        }
        self.started = true;
        if let Some(o) = &mut self.online {
            o.observe(inp);
        }
        let status = match &mut self.stage {
            Stage::Homing(h) => {
                if h.is_recording() {
                    self.results
                        .homing_path_counts
                        .push(inp.drives.map(|d| d.position_counts));
                    self.results
                        .homing_path_velocity
                        .push(inp.drives.map(|d| d.velocity_counts_per_s));
                }
                match h.step(inp, out) {
                    PhaseStatus::Running => Status::Running,
                    PhaseStatus::Failed(f) => return self.fail(f, out),
                    PhaseStatus::Done => {
                        self.results.homing = Some(h.result());
                        let holds = h.holds();
                        self.next_after_homing(holds)
                    }
                }
            }
            Stage::Calibration(c) => match c.step(inp, out) {
                PhaseStatus::Running => Status::Running,
                PhaseStatus::Failed(f) => return self.fail(f, out),
                PhaseStatus::Done => {
                    let r = c.result();
                    if let Some(o) = &mut self.online {
                        o.calibrated(&r);
                    }
                    self.results.calibration = Some(r.clone());
                    if matches!(self.plan, Plan::Track | Plan::Compare | Plan::Identify) {
                        self.last_torque = out.torque_nm;
                        let integrators = c.integrators();
                        if self.excitation.is_some() {
                            return self.enter_identification(inp, integrators);
                        }
                        return self.enter_tracking(out);
                    }
                    if self.plan == Plan::Run {
                        let home = self
                            .results
                            .homing
                            .as_ref()
                            .map(|h| h.home_counts)
                            .unwrap_or_default();
                        // The leg Jacobian at the start pose (the nominal
                        // model at the calibrated start lengths), for the
                        // consistent part of the final errors.
                        let projector = self.results.homing_path_counts.first().and_then(|start| {
                            let model = robot::Mechanism::new(self.cfg.robot.clone()).ok()?;
                            let l = r.lengths_m(&start.map(f64::from));
                            let q = model
                                .direct_kinematics(&l, &model.home(), &robot::DkOptions::default())
                                .q;
                            identification::projector(&model.jacobian(&q))
                        });
                        let v = Verification::new(
                            &self.cfg.verification,
                            self.units,
                            self.cfg.cycle_period_s(),
                            inp.drives.map(|d| f64::from(d.position_counts)),
                            home,
                            &self.results.homing_path_counts,
                            &self.results.homing_path_velocity,
                            c.integrators(),
                            projector,
                        );
                        self.stage = Stage::Verification(Box::new(v));
                        Status::Running
                    } else {
                        self.stage = Stage::Done;
                        Status::Done
                    }
                }
            },
            Stage::Verification(v) => match v.step(inp, out) {
                PhaseStatus::Running => Status::Running,
                PhaseStatus::Failed(f) => return self.fail(f, out),
                PhaseStatus::Done => {
                    self.results.verification = Some(v.result());
                    if self.excitation.is_some() {
                        self.last_torque = out.torque_nm;
                        return self.enter_identification(inp, [0.0; DRIVES]);
                    }
                    if self.setup.is_some() {
                        self.last_torque = out.torque_nm;
                        return self.enter_tracking(out);
                    }
                    self.stage = Stage::Done;
                    Status::Done
                }
            },
            Stage::Identification(i) => match i.step(inp, out) {
                PhaseStatus::Running => Status::Running,
                PhaseStatus::Failed(f) => {
                    self.results.identification_records = i.records().to_vec();
                    return self.fail(f, out);
                }
                PhaseStatus::Done => {
                    self.results.identification_records = i.records().to_vec();
                    self.last_torque = out.torque_nm;
                    return self.finish_identification(out);
                }
            },
            Stage::Tracking(t) => match t.step(inp, out, self.clock.as_ref()) {
                PhaseStatus::Running => {
                    // Keep the ended rows in the results as they end, so
                    // that a stop from outside the sequence (a bus alarm, a
                    // signal: the master reports `results()` as they are)
                    // keeps them.
                    let ended = t.ended();
                    if ended > self.results.tracking.len() {
                        self.results.tracking = t.runs()[..ended].to_vec();
                    }
                    Status::Running
                }
                PhaseStatus::Failed(f) => {
                    self.results.tracking = t.take_runs();
                    return self.fail(f, out);
                }
                PhaseStatus::Done => {
                    self.results.tracking = t.take_runs();
                    self.stage = Stage::Done;
                    Status::Done
                }
            },
            Stage::Done => Status::Done,
            Stage::Failed(f) => Status::Failed(*f),
        };
        // The global torque limit, whatever the phase computed.
        let cap = self.cfg.limits.torque_limit_nm;
        for t in out.torque_nm.iter_mut() {
            *t = if t.is_finite() {
                t.clamp(-cap, cap)
            } else {
                0.0
            };
        }
        status
    }

    /// Builds the tracking stage (controllers built once, here).
    fn enter_tracking(&mut self, out: &mut Outputs) -> Status {
        let (Some(setup), Some(cal)) = (&self.setup, &self.results.calibration) else {
            self.stage = Stage::Done;
            return Status::Done;
        };
        match Tracking::new(
            &self.cfg.tracking,
            self.cfg.limits.torque_limit_nm,
            self.units,
            self.cfg.bus.sync_period(),
            cal.clone(),
            setup,
            self.last_torque,
        ) {
            Ok(t) => {
                self.stage = Stage::Tracking(Box::new(t));
                Status::Running
            }
            // Unreachable in practice: `with_tracking` built the stage once.
            Err(_) => self.fail(Failure::TrackingSetup, out),
        }
    }

    /// Starts the excitation run from the current pose.
    fn enter_identification(&mut self, inp: &Inputs, integrators: [f64; DRIVES]) -> Status {
        let (Some(poses), Some(cal)) = (self.excitation.clone(), &self.results.calibration) else {
            self.stage = Stage::Done;
            return Status::Done;
        };
        // The nominal model was validated in `with_tracking`.
        let Ok(model) = robot::Mechanism::new(self.cfg.robot.clone()) else {
            self.stage = Stage::Failed(Failure::Identification);
            return Status::Failed(Failure::Identification);
        };
        let lengths = cal.lengths_m(&inp.drives.map(|d| f64::from(d.position_counts)));
        let from = model
            .direct_kinematics(&lengths, &model.home(), &robot::DkOptions::default())
            .q;
        let id = Identification::new(
            &self.cfg.identification,
            self.units,
            self.cfg.cycle_period_s(),
            model,
            cal.clone(),
            poses,
            from,
            integrators,
        );
        self.stage = Stage::Identification(Box::new(id));
        Status::Running
    }

    /// Identifies the geometry from the records; tracks with it next when
    /// the plan tracks. Runs once, within one cycle, with the robot at rest
    /// at the last excitation pose (the drives hold the last torques).
    fn finish_identification(&mut self, out: &mut Outputs) -> Status {
        let data: Vec<robot::LegSample> = self
            .results
            .identification_records
            .iter()
            .map(|r| robot::LegSample {
                lengths_m: r.lengths_m.into(),
            })
            .collect();
        match robot::identify(
            &self.cfg.robot.geometry,
            &data,
            &robot::IdentifyOptions::default(),
        ) {
            Ok(id) => {
                let geometry = id.geometry.clone();
                self.results.identification = Some(id);
                if let Some(setup) = self.setup.take() {
                    match setup.with_geometry(geometry) {
                        Ok(s) => self.setup = Some(s),
                        Err(e) => {
                            self.results.identification_error =
                                Some(format!("the identified geometry cannot be used: {e}"));
                            return self.fail(Failure::Identification, out);
                        }
                    }
                    return self.enter_tracking(out);
                }
                self.stage = Stage::Done;
                Status::Done
            }
            Err(e) => {
                self.results.identification_error = Some(e.to_string());
                self.fail(Failure::Identification, out)
            }
        }
    }

    fn next_after_homing(&mut self, holds: [homing::Hold; DRIVES]) -> Status {
        match self.plan {
            Plan::Home => {
                self.stage = Stage::Done;
                Status::Done
            }
            Plan::Calibrate | Plan::Run | Plan::Track | Plan::Compare | Plan::Identify => {
                match Calibration::new(&self.cfg, self.units, holds) {
                    Ok(c) => self.stage = Stage::Calibration(Box::new(c)),
                    Err(_) => {
                        // The model was validated in `new`; unreachable in practice.
                        self.stage = Stage::Failed(Failure::Timeout {
                            phase: "calibration",
                        });
                        return Status::Failed(Failure::Timeout {
                            phase: "calibration",
                        });
                    }
                }
                Status::Running
            }
        }
    }

    fn safety(&self, inp: &Inputs) -> Option<Failure> {
        let speed_limit = match self.stage {
            Stage::Tracking(_) => self.cfg.tracking.speed_limit_m_per_s,
            _ => self.cfg.limits.speed_limit_m_per_s,
        };
        safety(inp, speed_limit / self.units.m_per_count)
    }

    fn fail(&mut self, f: Failure, out: &mut Outputs) -> Status {
        // Keep what the interrupted phase recorded (a safety stop ends it
        // from outside its own step).
        match &mut self.stage {
            // Every row, the ended ones and the interrupted one.
            Stage::Tracking(t) => {
                self.results.tracking = t.take_runs();
            }
            Stage::Identification(i) if self.results.identification_records.is_empty() => {
                self.results.identification_records = i.records().to_vec();
            }
            _ => {}
        }
        out.torque_nm = [0.0; DRIVES];
        self.results.failed_phase = Some(self.phase_name());
        self.stage = Stage::Failed(f);
        self.results.failure = Some(f);
        Status::Failed(f)
    }
}

/// How one phase's step ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PhaseStatus {
    /// Still working.
    Running,
    /// Finished.
    Done,
    /// Stopped.
    Failed(Failure),
}

/// The checks of every cycle that stop everything: a drive's fault bit, a
/// limit switch, a leg faster than `limit_counts_per_s` (the sequence's, and
/// one-axis commissioning's, [`crate::axis`]).
pub(crate) fn safety(inp: &Inputs, limit_counts_per_s: f64) -> Option<Failure> {
    for (i, d) in inp.drives.iter().enumerate() {
        if d.fault() {
            return Some(Failure::DriveFault { drive: i + 1 });
        }
        if d.limit_switch() {
            return Some(Failure::LimitSwitch { drive: i + 1 });
        }
        if f64::from(d.velocity_counts_per_s).abs() > limit_counts_per_s {
            return Some(Failure::OverSpeed {
                drive: i + 1,
                speed_counts_per_s: d.velocity_counts_per_s,
            });
        }
    }
    None
}

/// Tracks "all legs still for a while".
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub(crate) struct Settle {
    still_cycles: u64,
    start: [i32; DRIVES],
}

impl Settle {
    /// Feed one cycle of `dt_s`; true once no drive's position has moved
    /// more than `speed`·T (+ 2 counts of quantisation) over the last
    /// `cycles` cycles (T = `cycles`·`dt_s`).
    ///
    /// From positions, not from the drives' velocity (0x606C): a real drive's
    /// velocity is a filtered difference of encoder counts, so a leg creeping
    /// far below `speed` still shows a spike of one count per velocity sample
    /// each time it passes a count, and "every velocity below `speed` for T"
    /// would never hold.
    pub(crate) fn update(
        &mut self,
        inp: &Inputs,
        speed_counts_per_s: f64,
        cycles: u64,
        dt_s: f64,
    ) -> bool {
        let allowance = speed_counts_per_s * cycles as f64 * dt_s + 2.0;
        let moved = (0..DRIVES).any(|i| {
            (f64::from(inp.drives[i].position_counts) - f64::from(self.start[i])).abs() > allowance
        });
        if self.still_cycles == 0 || moved {
            self.start = std::array::from_fn(|i| inp.drives[i].position_counts);
            self.still_cycles = 1;
        } else {
            self.still_cycles += 1;
        }
        self.still_cycles > cycles
    }

    /// Start over.
    pub(crate) fn reset(&mut self) {
        self.still_cycles = 0;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::Config;
    use crate::sequence::reconstruct::reconstruct;
    use crate::sequence::testbed::{random_pose, run};

    fn cfg() -> Config {
        Config::load(None).expect("built-in default")
    }

    /// A leg creeping at a tenth of the settle speed shows velocity spikes of
    /// one count per 125 µs sample (filtered: ~940 counts/s) whenever it
    /// passes a count, as a real drive's 0x606C does; it is still settled.
    /// A leg moving at twice the settle speed is not.
    #[test]
    fn settled_is_judged_from_positions_not_from_velocity_spikes() {
        let dt = 0.002;
        let speed = 400.0; // counts/s
        let cycles = 150;
        let run = |counts_per_s: f64| {
            let mut s = Settle::default();
            (0..1000u64).any(|k| {
                let pos = (counts_per_s * k as f64 * dt).floor() as i32;
                let spike = if k % 25 == 0 { 940 } else { 0 };
                let inp = Inputs {
                    cycle: k,
                    drives: std::array::from_fn(|_| DriveSample {
                        position_counts: pos,
                        velocity_counts_per_s: spike,
                        ..DriveSample::default()
                    }),
                };
                s.update(&inp, speed, cycles, dt)
            })
        };
        assert!(run(0.1 * speed), "creeping is settled");
        assert!(!run(2.0 * speed), "moving is not");
    }

    /// The whole sequence against the plant, from seeded random start poses:
    /// homing succeeds, each origin is within the calibration data's error + 1
    /// count, and the backward motion returns to the start pose. For seed 0
    /// the plan goes on with tracking (the MPC on a short path, to keep the
    /// test fast): the stage starts from the verification's end, moves to the
    /// path start and completes the run.
    #[test]
    fn run_closes_the_loop_against_the_plant() {
        let cfg = cfg();
        let mpc = cfg.units().m_per_count;
        let mut sq = 0.0;
        let n = 4;
        for seed in 0..n {
            let start = random_pose(&cfg, seed);
            let setup = (seed == 0).then(|| {
                TrackingSetup::new(
                    &cfg,
                    &[Controller::Mpc],
                    Some("G21 G90 F6000\nG1 X20 Y0\nG1 X0 Y0\n"),
                )
                .expect("path")
            });
            let (seq, world, status) = run(&cfg, Plan::Run, setup, seed, start, 500_000);
            let r = seq.results();
            assert_eq!(
                status,
                Status::Done,
                "seed {seed}: {:?} in {:?}",
                r.failure,
                r.failed_phase
            );
            assert!(!world.limit_hit, "seed {seed}");
            let h = r.homing.expect("homing result");
            let cal = r.calibration.clone().expect("calibration result");
            let true_l = world.true_lengths();
            let inp = world.sample(0);
            for i in 0..DRIVES {
                let est = cal.length_m(i, f64::from(inp.drives[i].position_counts));
                let err_counts = (est - true_l[i]) / mpc;
                let ref_err = world.reference_error_m[i] / mpc;
                println!(
                    "seed {seed} drive {i}: origin error {err_counts:.2} counts, reference error {ref_err:.2}"
                );
                assert!(
                    err_counts.abs() <= ref_err.abs() + 1.0,
                    "seed {seed} drive {i}"
                );
            }
            if seed == 0 {
                let t = &r.tracking;
                assert_eq!(t.len(), 1);
                assert_eq!(t[0].controller, Controller::Mpc);
                assert!(!t[0].periods.is_empty());
                let v = r.verification.expect("verification");
                assert!(t[0].start_cycle > v.done_cycle);
                let worst = t[0]
                    .periods
                    .iter()
                    .map(|p| (p.estimate - p.reference).xy().norm())
                    .fold(0.0, f64::max);
                println!(
                    "seed 0: tracking after verification, worst estimate error {:.4} mm",
                    worst * 1e3
                );
                assert!(worst < 1e-3, "{worst}");
            }
            // The return is judged where the verification ended.
            let end_q = world.verification_end_q.expect("verification finished");
            let ret = (end_q - start).xy().norm() * 1e3;
            sq += ret * ret;
            let rec = reconstruct(
                &robot::Mechanism::new(cfg.robot.clone()).expect("nominal"),
                &cal,
                &r.homing_path_counts,
                &h.home_counts,
            );
            let st = rec.start().expect("path");
            let ab = rec.absolute_start().expect("path");
            println!(
                "seed {seed}: start {:.4} {:.4} {:.4}, homing {:.2} s growth {:.4} N·m, return {ret:.4} mm, \
                 start pose err anchored {:.3} mm absolute {:.3} mm, cycles {}",
                start.x,
                start.y,
                start.z,
                h.time_s,
                h.integrator_growth_nm(),
                (st - start).xy().norm() * 1e3,
                (ab - start).xy().norm() * 1e3,
                r.verification.map(|v| v.done_cycle).unwrap_or(0),
            );
        }
        let rms = (sq / n as f64).sqrt();
        println!("return error rms {rms:.4} mm");
        assert!(rms <= 0.2, "{rms}");
    }
}
