//! Encoder calibration (paper §3.2, steps 1–4), one drive after the other.
//!
//! For drive i:
//! 1. home (the homing of [`super::homing`]; for the first drive the homing
//!    just done);
//! 2. all drives slowly cross their marks and stop just past the edge on the
//!    agreed side, the mark's "1" side (every drive approaches its edge from
//!    the "0" side, latches the rising edge and holds `margin_m` above it);
//! 3. drive i moves back (shortens) across its edge to its next index pulse:
//!    touch probe 1 latches the mark's falling edge, then touch probe 2 the
//!    encoder's zero impulse. The reference index of the mechanical calibration
//!    data is by definition (drive-sim `sensor::reference_index_length_m`) the
//!    first index pulse met when shortening across the edge from the "1"
//!    side, so its count is `c_mark − ((c_mark − c_index) mod cpr)` — index
//!    counts are exactly periodic in cpr, which also makes the result right if
//!    a later pulse was latched. The origin is set so that this count reads
//!    the reference length: l = L_ref + (c − c_ref)·h/cpr;
//! 4. drive i returns, and the next drive starts at step 1.
//!
//! How drive i moves back although no leg of a rigid, redundant mechanism can
//! move alone: the gateway commands a small pose change q(s) = home + s·Δq,
//! with Δq = −J⁺eᵢ/(JJ⁺)ᵢᵢ from the nominal model at home — the least-squares
//! pose change whose leg-i component is −1 m per unit s; the other legs then
//! move by about a third of that. All four drives follow their legs' lengths
//! along q(s) (nominal inverse kinematics, relative to where they stand, so
//! only differences of the nominal model are used): drive i stiffly, the
//! others with the soft holding gains, so they comply with what the nominal
//! model gets wrong instead of fighting it.

use nalgebra::{Vector3, Vector4};

use super::homing::{Hold, Homing, friction_feedforward_nm};
use super::probe::{Latch, ProbeCtl};
use super::{DRIVES, Failure, Inputs, Outputs, PhaseStatus, Settle};
use crate::config::{CalibrationConfig, Config, HomingConfig, Units};
use crate::control::{PositionGains, PositionPid, Ramp, VelocityGains, VelocityPi};
use protocol::process_data::TouchProbeFunction as Tpf;

/// Fastest leg speed tolerated in step 2, in approach speeds.
const APPROACH_GOVERNOR: f64 = 4.0;

/// Time constant of the handover of a seeker's push to its hold, s.
const CARRY_DECAY_S: f64 = 0.3;

/// One drive's calibration.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct DriveCalibration {
    /// Count latched at the mark's falling edge, counts.
    pub mark_falling_counts: i32,
    /// Count latched at an index pulse below the edge, counts.
    pub index_counts: i32,
    /// Count of the reference index pulse, counts.
    pub reference_index_counts: i32,
    /// Its leg length from the mechanical calibration data, m.
    pub reference_length_m: f64,
    /// Offset added to raw counts to give the leg length in counts:
    /// l = (c + offset)·h/cpr.
    pub offset_counts: f64,
    /// Cycle the index was found.
    pub cycle: u64,
}

/// All four drives' calibration.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct CalibrationResult {
    /// Per drive, leg order.
    pub drives: [DriveCalibration; DRIVES],
    /// Metres per count.
    pub m_per_count: f64,
    /// Cycle the calibration finished.
    pub done_cycle: u64,
}

impl CalibrationResult {
    /// Calibrated leg length of drive `i` at raw count `counts`, m.
    pub fn length_m(&self, i: usize, counts: f64) -> f64 {
        (counts + self.drives[i].offset_counts) * self.m_per_count
    }

    /// Calibrated leg lengths of all drives, m.
    pub fn lengths_m(&self, counts: &[f64; DRIVES]) -> Vector4<f64> {
        Vector4::from_fn(|i, _| self.length_m(i, counts[i]))
    }
}

#[derive(Debug, Clone, Copy)]
enum ApproachLeg {
    Down {
        ramp: Ramp,
        pi: VelocityPi,
    },
    /// On the "0" side, held softly until every drive is there.
    Wait {
        pid: PositionPid,
        at_counts: f64,
        carry_nm: f64,
    },
    Up {
        ramp: Ramp,
        pi: VelocityPi,
    },
    Hold {
        pid: PositionPid,
        target_counts: f64,
        from_probe: bool,
        /// The seeker's last integrator, handed over as a decaying torque
        /// (bumpless: a hold never drops a seeker's push at once).
        carry_nm: f64,
    },
}

#[derive(Debug, Clone, Copy, PartialEq)]
enum BackStep {
    /// Drive i is not on the "1" side: lengthen until it is, plus the margin.
    Pre { mark_seen_at_s: Option<f64> },
    /// Shortening; waiting for the falling edge, then for an index pulse.
    Down,
    /// Found: returning to s = 0.
    Return,
    /// At s = 0: settling.
    Settle,
}

#[derive(Debug, Clone)]
struct Back {
    drive: usize,
    step: BackStep,
    s_m: f64,
    ramp: Ramp,
    c0: [f64; DRIVES],
    pids: [PositionPid; DRIVES],
    mark_counts: Option<i32>,
    found: Option<DriveCalibration>,
}

#[derive(Debug, Clone)]
enum Step {
    Rehome(Box<Homing>),
    Approach(Box<[ApproachLeg; DRIVES]>),
    Back(Box<Back>),
}

/// The calibration state machine.
#[derive(Debug, Clone)]
pub struct Calibration {
    cfg: CalibrationConfig,
    homing_cfg: HomingConfig,
    tracking: PositionGains,
    units: Units,
    dt_s: f64,
    mech: robot::Mechanism,
    reference_length_m: [f64; DRIVES],
    home_q: Vector3<f64>,
    /// Pose direction per drive: leg i shortens 1 m per unit s.
    direction: [Vector3<f64>; DRIVES],
    drive: usize,
    step: Step,
    probes: [ProbeCtl; DRIVES],
    settle: Settle,
    result: CalibrationResult,
    started_cycle: Option<u64>,
    step_started_cycle: u64,
    last_integrators: [f64; DRIVES],
}

impl Calibration {
    /// Calibration starting from the holds at the end of homing.
    pub fn new(
        cfg: &Config,
        units: Units,
        holds: [Hold; DRIVES],
    ) -> Result<Self, robot::ParamError> {
        let mech = robot::Mechanism::new(cfg.robot.clone())?;
        let home_q = mech.home();
        let direction = leg_directions(&mech, &home_q);
        let approach = approach_start(cfg.calibration.approach_velocity);
        Ok(Self {
            cfg: cfg.calibration.clone(),
            homing_cfg: cfg.homing.clone(),
            tracking: cfg.calibration.tracking,
            units,
            dt_s: cfg.cycle_period_s(),
            reference_length_m: cfg.reference_lengths_m(),
            mech,
            home_q,
            direction,
            drive: 0,
            step: Step::Approach(Box::new(approach)),
            probes: [ProbeCtl::default(); DRIVES],
            settle: Settle::default(),
            result: CalibrationResult {
                m_per_count: units.m_per_count,
                ..CalibrationResult::default()
            },
            started_cycle: None,
            step_started_cycle: 0,
            last_integrators: holds.map(|h| h.integrator_nm),
        })
    }

    /// Phase name for telemetry.
    pub fn phase_name(&self) -> &'static str {
        match &self.step {
            Step::Rehome(_) => "calibration-home",
            Step::Approach(_) => "calibration-approach",
            Step::Back(b) => match b.step {
                BackStep::Pre { .. } | BackStep::Down => "calibration-index",
                BackStep::Return | BackStep::Settle => "calibration-return",
            },
        }
    }

    /// The drive being calibrated, 0-based.
    pub fn drive(&self) -> usize {
        self.drive
    }

    /// The result (complete once [`Calibration::step`] returned Done).
    pub fn result(&self) -> CalibrationResult {
        self.result.clone()
    }

    /// The integrators of the last cycle, N·m (for a bumpless handover).
    pub fn integrators(&self) -> [f64; DRIVES] {
        self.last_integrators
    }

    /// One cycle.
    pub fn step(&mut self, inp: &Inputs, out: &mut Outputs) -> PhaseStatus {
        let started = *self.started_cycle.get_or_insert(inp.cycle);
        if self.step_started_cycle < started {
            self.step_started_cycle = started;
        }
        let status = match &mut self.step {
            Step::Rehome(h) => match h.step(inp, out) {
                PhaseStatus::Running => PhaseStatus::Running,
                PhaseStatus::Failed(f) => PhaseStatus::Failed(f),
                PhaseStatus::Done => {
                    self.step =
                        Step::Approach(Box::new(approach_start(self.cfg.approach_velocity)));
                    self.begin_step(inp.cycle);
                    PhaseStatus::Running
                }
            },
            Step::Approach(_) => self.approach(inp, out),
            Step::Back(_) => self.back(inp, out),
        };
        self.last_integrators = out.integrator_nm;
        if let PhaseStatus::Running = status {
            let limit = self.cfg.step_timeout_s / self.dt_s;
            if (inp.cycle - self.step_started_cycle) as f64 > limit {
                return PhaseStatus::Failed(Failure::Timeout {
                    phase: self.phase_name(),
                });
            }
        }
        status
    }

    fn begin_step(&mut self, cycle: u64) {
        self.step_started_cycle = cycle;
        self.settle.reset();
    }

    fn approach(&mut self, inp: &Inputs, out: &mut Outputs) -> PhaseStatus {
        let Step::Approach(legs) = &mut self.step else {
            return PhaseStatus::Running;
        };
        let mpc = self.units.m_per_count;
        let margin_counts = self.cfg.margin_m / mpc;
        let speed = self.cfg.approach_speed_m_per_s;
        let accel = self.homing_cfg.acceleration_m_per_s2;
        let vel_gains = self.cfg.approach_velocity;
        let hold = self.homing_cfg.hold;
        // Speed governor: a leg faster than GOVERNOR × the approach speed
        // means stored pushes are being released; drop them all at once.
        let v_max = inp
            .drives
            .iter()
            .map(|d| f64::from(d.velocity_counts_per_s).abs() * mpc)
            .fold(0.0, f64::max);
        if v_max > APPROACH_GOVERNOR * speed {
            for l in legs.iter_mut() {
                match l {
                    ApproachLeg::Down { pi, .. } | ApproachLeg::Up { pi, .. } => {
                        *pi = VelocityPi::new(vel_gains)
                    }
                    ApproachLeg::Hold { carry_nm, .. } | ApproachLeg::Wait { carry_nm, .. } => {
                        *carry_nm = 0.0
                    }
                }
            }
        }
        for i in 0..DRIVES {
            let d = &inp.drives[i];
            let pos = f64::from(d.position_counts);
            let v = f64::from(d.velocity_counts_per_s) * mpc;
            // Transitions.
            match legs[i] {
                ApproachLeg::Down { pi, .. } if !d.mark() => {
                    legs[i] = ApproachLeg::Wait {
                        pid: PositionPid::new(hold, 0.0),
                        at_counts: pos,
                        carry_nm: pi.integrator_nm(),
                    };
                }
                ApproachLeg::Up { pi, .. } if d.mark() => {
                    // Bumpless: the hold takes over the seeker's integrator
                    // (clamped to the hold's limit).
                    legs[i] = ApproachLeg::Hold {
                        carry_nm: pi.integrator_nm(),
                        pid: PositionPid::new(hold, 0.0),
                        target_counts: pos + margin_counts,
                        from_probe: false,
                    };
                }
                _ => {}
            }
            let latched = self.probes[i].value(d, Latch::P1Pos);
            match &mut legs[i] {
                ApproachLeg::Down { ramp, pi } => {
                    let v_ref = ramp.step(-speed, accel, self.dt_s);
                    out.torque_nm[i] = pi.update(v_ref, v, self.dt_s)
                        + friction_feedforward_nm(self.homing_cfg.friction_feedforward_nm, v_ref);
                    out.integrator_nm[i] = pi.integrator_nm();
                }
                ApproachLeg::Wait {
                    pid,
                    at_counts,
                    carry_nm,
                } => {
                    *carry_nm *= (-self.dt_s / CARRY_DECAY_S).exp();
                    out.torque_nm[i] =
                        pid.update(*at_counts * mpc, 0.0, pos * mpc, v, self.dt_s) + *carry_nm;
                    out.integrator_nm[i] = pid.integrator_nm() + *carry_nm;
                    out.reference_counts[i] = *at_counts;
                }
                ApproachLeg::Up { ramp, pi } => {
                    let v_ref = ramp.step(speed, accel, self.dt_s);
                    out.torque_nm[i] = pi.update(v_ref, v, self.dt_s)
                        + friction_feedforward_nm(self.homing_cfg.friction_feedforward_nm, v_ref);
                    out.integrator_nm[i] = pi.integrator_nm();
                }
                ApproachLeg::Hold {
                    pid,
                    target_counts,
                    from_probe,
                    carry_nm,
                } => {
                    if !*from_probe
                        && let Some(c) = latched
                        && (f64::from(c) - pos).abs() * mpc < 0.01
                    {
                        *target_counts = f64::from(c) + margin_counts;
                        *from_probe = true;
                    }
                    *carry_nm *= (-self.dt_s / CARRY_DECAY_S).exp();
                    out.torque_nm[i] =
                        pid.update(*target_counts * mpc, 0.0, pos * mpc, v, self.dt_s) + *carry_nm;
                    out.integrator_nm[i] = pid.integrator_nm() + *carry_nm;
                    out.reference_counts[i] = *target_counts;
                }
            }
            out.probe_function[i] = self.probes[i].output();
        }
        // Step 2 in two moves, so that the seekers never push in the
        // mechanism's null space (marks like 1010 would make two legs pull
        // and two push against each other, with no motion): first every
        // drive on the "1" side crosses to "0" while the others wait, then
        // all four approach their edges from the "0" side together.
        if legs.iter().all(|l| matches!(l, ApproachLeg::Wait { .. })) {
            for (i, l) in legs.iter_mut().enumerate() {
                self.probes[i].arm(Tpf::P1_ENABLE | Tpf::P1_POSITIVE_EDGE);
                *l = ApproachLeg::Up {
                    ramp: Ramp::new(0.0),
                    pi: VelocityPi::new(vel_gains),
                };
            }
        }
        let all_hold = legs.iter().all(|l| matches!(l, ApproachLeg::Hold { .. }));
        let settled = self.settle.update(
            inp,
            self.homing_cfg.settle_speed_m_per_s / mpc,
            (self.homing_cfg.settle_time_s / self.dt_s).ceil() as u64,
            self.dt_s,
        );
        if !all_hold {
            self.settle.reset();
            return PhaseStatus::Running;
        }
        if settled {
            let mut c0 = [0.0; DRIVES];
            let mut pids = [PositionPid::new(hold, 0.0); DRIVES];
            for (j, l) in legs.iter().enumerate() {
                if let ApproachLeg::Hold {
                    pid, target_counts, ..
                } = l
                {
                    c0[j] = *target_counts;
                    let gains = if j == self.drive { self.tracking } else { hold };
                    pids[j] = PositionPid::new(gains, pid.integrator_nm());
                }
            }
            let pre = !inp.drives[self.drive].mark();
            let step = if pre {
                BackStep::Pre {
                    mark_seen_at_s: None,
                }
            } else {
                BackStep::Down
            };
            if !pre {
                self.probes[self.drive].arm(Tpf::P1_ENABLE | Tpf::P1_NEGATIVE_EDGE);
            }
            self.step = Step::Back(Box::new(Back {
                drive: self.drive,
                step,
                s_m: 0.0,
                ramp: Ramp::new(0.0),
                c0,
                pids,
                mark_counts: None,
                found: None,
            }));
            self.begin_step(inp.cycle);
        }
        PhaseStatus::Running
    }

    fn back(&mut self, inp: &Inputs, out: &mut Outputs) -> PhaseStatus {
        let Step::Back(b) = &mut self.step else {
            return PhaseStatus::Running;
        };
        let mpc = self.units.m_per_count;
        let i = b.drive;
        let di = &inp.drives[i];
        let speed = self.cfg.index_speed_m_per_s;
        let accel = self.homing_cfg.acceleration_m_per_s2;
        let cpr = i64::from(self.units.counts_per_rev);
        // The motion of s (leg i's shortening, m).
        let s_dot_target = match b.step {
            BackStep::Pre { mark_seen_at_s } => {
                if di.mark() && mark_seen_at_s.is_none() {
                    b.step = BackStep::Pre {
                        mark_seen_at_s: Some(b.s_m),
                    };
                }
                match b.step {
                    BackStep::Pre {
                        mark_seen_at_s: Some(at),
                    } if b.s_m <= at - self.cfg.margin_m => {
                        self.probes[i].arm(Tpf::P1_ENABLE | Tpf::P1_NEGATIVE_EDGE);
                        b.step = BackStep::Down;
                        0.0
                    }
                    _ => -speed,
                }
            }
            BackStep::Down => {
                if b.mark_counts.is_none()
                    && let Some(c) = self.probes[i].value(di, Latch::P1Neg)
                {
                    b.mark_counts = Some(c);
                    self.probes[i]
                        .arm(Tpf::P2_ENABLE | Tpf::P2_SOURCE_ZERO_IMPULSE | Tpf::P2_POSITIVE_EDGE);
                }
                if let (Some(c_mark), Some(c_idx)) =
                    (b.mark_counts, self.probes[i].value(di, Latch::P2Pos))
                {
                    let (m, x) = (i64::from(c_mark), i64::from(c_idx));
                    if x > m || m - x > 3 * cpr {
                        return PhaseStatus::Failed(Failure::ImplausibleLatch {
                            drive: i + 1,
                            phase: "calibration",
                        });
                    }
                    let c_ref = m - (m - x).rem_euclid(cpr);
                    let l_ref = self.reference_length_m[i];
                    b.found = Some(DriveCalibration {
                        mark_falling_counts: c_mark,
                        index_counts: c_idx,
                        reference_index_counts: c_ref as i32,
                        reference_length_m: l_ref,
                        offset_counts: l_ref / mpc - c_ref as f64,
                        cycle: inp.cycle,
                    });
                    b.step = BackStep::Return;
                }
                if b.s_m > self.cfg.margin_m + 2.0 * self.units.lead_m + self.cfg.extra_travel_m {
                    return PhaseStatus::Failed(Failure::Timeout {
                        phase: "calibration-index",
                    });
                }
                speed
            }
            BackStep::Return => {
                if b.s_m <= 0.0 {
                    b.s_m = 0.0;
                    b.ramp = Ramp::new(0.0);
                    b.step = BackStep::Settle;
                    self.settle.reset();
                }
                // Brake so as to stop at s = 0: |ṡ| ≤ √(2·a·s).
                -speed.min((2.0 * accel * b.s_m.max(0.0)).sqrt())
            }
            BackStep::Settle => 0.0,
        };
        let s_dot = if matches!(b.step, BackStep::Settle) {
            0.0
        } else {
            let sd = b.ramp.step(s_dot_target, accel, self.dt_s);
            if matches!(b.step, BackStep::Return) {
                sd.max(-(b.s_m / self.dt_s).max(0.0))
            } else {
                sd
            }
        };
        b.s_m += s_dot * self.dt_s;
        // References of all legs along q(s).
        let dq = self.direction[i];
        let q = self.home_q + dq * b.s_m;
        let l_home = self.mech.leg_lengths(&self.home_q);
        let l = self.mech.leg_lengths(&q);
        let ldot = self.mech.jacobian(&q) * dq * s_dot;
        for j in 0..DRIVES {
            let d = &inp.drives[j];
            let pos = f64::from(d.position_counts);
            let v = f64::from(d.velocity_counts_per_s) * mpc;
            let r = b.c0[j] + (l[j] - l_home[j]) / mpc;
            out.torque_nm[j] = b.pids[j].update(r * mpc, ldot[j], pos * mpc, v, self.dt_s);
            out.integrator_nm[j] = b.pids[j].integrator_nm();
            out.reference_counts[j] = r;
            out.probe_function[j] = self.probes[j].output();
        }
        if b.step == BackStep::Settle {
            let settled = self.settle.update(
                inp,
                self.homing_cfg.settle_speed_m_per_s / mpc,
                (self.homing_cfg.settle_time_s / self.dt_s).ceil() as u64,
                self.dt_s,
            );
            if settled && let Some(found) = b.found {
                self.result.drives[i] = found;
                self.drive += 1;
                if self.drive == DRIVES {
                    self.result.done_cycle = inp.cycle;
                    return PhaseStatus::Done;
                }
                self.step = Step::Rehome(Box::new(Homing::new(
                    &self.homing_cfg,
                    self.units,
                    self.dt_s,
                    false,
                )));
                self.begin_step(inp.cycle);
            }
        }
        PhaseStatus::Running
    }
}

/// Approach (step 2) starting state per drive from the current holds: every
/// drive starts by moving away from the "1" side if it is there.
fn approach_start(gains: VelocityGains) -> [ApproachLeg; DRIVES] {
    // The direction is decided on the first approach cycle from the mark: a
    // drive on the "1" side goes Down first; `Down` switches to `Up` at once
    // when the mark already reads "0".
    [ApproachLeg::Down {
        ramp: Ramp::new(0.0),
        pi: VelocityPi::new(gains),
    }; DRIVES]
}

/// For each leg i, the pose change per unit s that shortens leg i by 1 m with
/// the least motion of the others: Δq = −J⁺eᵢ / (JJ⁺)ᵢᵢ.
#[allow(non_snake_case)]
pub fn leg_directions(mech: &robot::Mechanism, q: &Vector3<f64>) -> [Vector3<f64>; DRIVES] {
    let J = mech.jacobian(q);
    let JtJ = J.transpose() * J;
    let inv = JtJ
        .try_inverse()
        .unwrap_or_else(nalgebra::Matrix3::identity);
    let pinv = inv * J.transpose();
    std::array::from_fn(|i| {
        let w = pinv.column(i).into_owned();
        let p_ii = (J * w)[i];
        -w / p_ii
    })
}
