//! Simultaneous homing of the four drives (paper §2.1 steps ①–⑤, §2.2).
//!
//! ① The first cycle reads the four marks. ② Each drive gets a direction from
//! its mark (mark "1" = leg longer than its edge → shorten; "0" → lengthen)
//! and a safe, limited effort: a velocity PI at the homing speed whose torque
//! is capped (no drive can push harder than the cap, however the others fight
//! it). ③ Counts are recorded every cycle ([`super::Results::homing_path_counts`]).
//! ④ At its mark change a drive latches its position (touch probe 1, both
//! edges) and is held there by a soft PI whose integrator clamp is below the
//! seekers' cap, so that it cannot stop the others. ⑤ When all four marks have
//! changed and the robot has settled, homing is done; the holds then go on for
//! `observe_s` so the integrators' growth against the inconsistent marks
//! (the paper's Fig. 7 effect) is measured.
//!
//! Stall (docs/RELIABILITY.md): a seeker asked for at least half the homing speed that
//! moves slower than `stall_speed_m_per_s` in its direction while another
//! leg moves at half the homing speed or more, for `stall_time_s` in a row
//! (a jammed leg, a seized screw), fails homing with [`Failure::Stalled`]
//! naming the drive, instead of pushing on until the homing timeout. Not a
//! stall: four seekers blocking each other near inconsistent marks (nothing
//! moves; one of them is released in turn until the others move, see the
//! `Deadlock` type), and a last seeker dragging the others' soft holds
//! (nothing else moves). A jammed last seeker is therefore found only by
//! the homing timeout.
//!
//! Not settling (docs/RELIABILITY.md): when every mark has been found (all four legs
//! hold) and the robot is still not at rest `settle_timeout_s` later,
//! homing fails with [`Failure::Unsettled`] naming the fastest leg. A leg
//! jammed near its mark edge slides under the holds (the seized screw's
//! friction is a very stiff damper, not a lock, in the plant) and keeps the
//! whole mechanism creeping; nothing settles it.

use super::probe::{Latch, ProbeCtl};
use super::{DRIVES, Failure, Inputs, Outputs, PhaseStatus, Settle};
use crate::config::{HomingConfig, Units};
use crate::control::{PositionPid, Ramp, VelocityPi};
use protocol::process_data::TouchProbeFunction as Tpf;

/// Fastest leg speed tolerated, in homing speeds, before the governor slows the seekers.
const GOVERNOR: f64 = 1.3;

/// A drive's hold at the end of homing, handed to the next phase for a
/// bumpless continuation.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Hold {
    /// Position held, counts.
    pub target_counts: f64,
    /// Integrator of the holding PI, N·m.
    pub integrator_nm: f64,
}

/// What homing found.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct HomingResult {
    /// All four marks changed and the robot settled within the timeout.
    pub success: bool,
    /// Cycle of the first homing sample.
    pub start_cycle: u64,
    /// Cycle homing finished (all marks changed, settled).
    pub done_cycle: u64,
    /// Homing time, s (start to done).
    pub time_s: f64,
    /// Initial marks.
    pub initial_marks: [bool; DRIVES],
    /// Cycle of each drive's mark change.
    pub edge_cycle: [u64; DRIVES],
    /// Hold position of each drive (its latched mark edge), counts.
    pub latched_counts: [f64; DRIVES],
    /// Whether the hold position came from the touch probe (else from the
    /// first cycle's count after the change).
    pub latched_by_probe: [bool; DRIVES],
    /// Positions at `done_cycle`: the home the verification starts from, counts.
    pub home_counts: [f64; DRIVES],
    /// Holding integrators at `done_cycle`, N·m.
    pub integrator_at_home_nm: [f64; DRIVES],
    /// Holding integrators after the observation hold, N·m.
    pub integrator_after_observe_nm: [f64; DRIVES],
    /// Length of the observation hold, s.
    pub observe_s: f64,
}

impl HomingResult {
    /// Growth of the holding integrators over the observation hold: the
    /// largest |ΔIᵢ|, N·m (`homing.integrator_growth`).
    pub fn integrator_growth_nm(&self) -> f64 {
        (0..DRIVES)
            .map(|i| (self.integrator_after_observe_nm[i] - self.integrator_at_home_nm[i]).abs())
            .fold(0.0, f64::max)
    }
}

#[derive(Debug, Clone, Copy)]
enum Leg {
    Seeking {
        dir: f64,
        ramp: Ramp,
        pi: VelocityPi,
        /// Cycles in a row pushing at full homing effort without progress.
        stalled_cycles: u64,
    },
    Holding {
        pid: PositionPid,
        target_counts: f64,
        from_probe: bool,
    },
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Step {
    Start,
    Seek,
    Observe { until_cycle: u64 },
    Done,
}

/// The homing state machine.
#[derive(Debug, Clone)]
pub struct Homing {
    cfg: HomingConfig,
    units: Units,
    dt_s: f64,
    observe: bool,
    step: Step,
    legs: [Leg; DRIVES],
    probes: [ProbeCtl; DRIVES],
    settle: Settle,
    /// Cycle from which every leg holds (all marks found).
    all_holding_since: Option<u64>,
    /// The seekers' mutual block and its release ([`Deadlock`]).
    deadlock: Deadlock,
    result: HomingResult,
}

/// Four seekers blocking each other: near the home pose, where every mark
/// switches, the directions the marks give can point along the redundant
/// robot's internal-force direction (legs 1 and 3 shortening, 2 and 4
/// lengthening), in which no motion exists: the efforts cancel as antagonism
/// and the robot only creeps on its compliance (seen: 286 counts in 118 s,
/// past the homing timeout). When nothing has moved faster than
/// `stall_speed_m_per_s` for `stall_time_s` (1 s when the stall check is off)
/// while at least two legs seek at full effort, one seeker, in turn, is
/// released for [`RELEASE_S`]: zero torque, free to follow. Three seekers
/// always have a motion of the three-degree-of-freedom platform, which the
/// released leg follows; its mark may change meanwhile (then it holds, as any
/// seeker), else it seeks again afresh.
#[derive(Debug, Clone, Copy, Default)]
struct Deadlock {
    blocked_cycles: u64,
    /// The released leg and the cycle its release ends.
    released: Option<(usize, u64)>,
    /// The next leg to release.
    next: usize,
    /// Releases so far (`homing.deadlock_releases` in the report's log).
    releases: u32,
}

/// How long a released seeker stays free, s.
const RELEASE_S: f64 = 1.0;

impl Homing {
    /// A homing run; `observe` adds the integrator-observation hold after it.
    pub fn new(cfg: &HomingConfig, units: Units, dt_s: f64, observe: bool) -> Self {
        let seek = Leg::Seeking {
            dir: 0.0,
            ramp: Ramp::new(0.0),
            pi: VelocityPi::new(cfg.velocity),
            stalled_cycles: 0,
        };
        Self {
            cfg: cfg.clone(),
            units,
            dt_s,
            observe,
            step: Step::Start,
            legs: [seek; DRIVES],
            probes: [ProbeCtl::default(); DRIVES],
            settle: Settle::default(),
            all_holding_since: None,
            deadlock: Deadlock::default(),
            result: HomingResult::default(),
        }
    }

    /// The seekers' mutual block ([`Deadlock`]): count the cycles in which
    /// nothing moves while at least two legs seek at full effort; past the
    /// block time release the next seeker, and end a release on time.
    fn update_deadlock(&mut self, inp: &Inputs, v_max_m_per_s: f64) {
        let cycle = inp.cycle;
        if let Some((_, until)) = self.deadlock.released {
            if cycle < until {
                return;
            }
            self.deadlock.released = None;
            self.deadlock.blocked_cycles = 0;
        }
        let pushing = self
            .legs
            .iter()
            .filter(|l| matches!(l, Leg::Seeking { ramp, .. } if ramp.value().abs() >= 0.5 * self.cfg.speed_m_per_s))
            .count();
        if pushing >= 2 && v_max_m_per_s < self.cfg.stall_speed_m_per_s {
            self.deadlock.blocked_cycles += 1;
        } else {
            self.deadlock.blocked_cycles = 0;
        }
        let block_s = if self.cfg.stall_time_s > 0.0 {
            self.cfg.stall_time_s
        } else {
            1.0
        };
        if self.deadlock.blocked_cycles as f64 * self.dt_s < block_s {
            return;
        }
        let Some(k) = (0..DRIVES)
            .map(|j| (self.deadlock.next + j) % DRIVES)
            .find(|j| matches!(self.legs[*j], Leg::Seeking { .. }))
        else {
            return;
        };
        let cycles = (RELEASE_S / self.dt_s).round() as u64;
        self.deadlock.released = Some((k, cycle + cycles));
        self.deadlock.next = (k + 1) % DRIVES;
        self.deadlock.releases += 1;
        self.deadlock.blocked_cycles = 0;
        tracing::info!(
            drive = k + 1,
            cycle,
            releases = self.deadlock.releases,
            "homing: the seekers block each other; drive {} released for {RELEASE_S} s",
            k + 1
        );
    }

    /// Phase name for telemetry.
    pub fn phase_name(&self) -> &'static str {
        match self.step {
            Step::Start | Step::Seek => "homing",
            Step::Observe { .. } => "homing-hold",
            Step::Done => "homed",
        }
    }

    /// True while the homing motion is being recorded (start to done).
    pub fn is_recording(&self) -> bool {
        matches!(self.step, Step::Start | Step::Seek)
    }

    /// The result (complete once [`Homing::step`] returned Done).
    pub fn result(&self) -> HomingResult {
        self.result
    }

    /// The holds, for a bumpless handover.
    pub fn holds(&self) -> [Hold; DRIVES] {
        self.legs.map(|l| match l {
            Leg::Holding {
                pid, target_counts, ..
            } => Hold {
                target_counts,
                integrator_nm: pid.integrator_nm(),
            },
            Leg::Seeking { .. } => Hold::default(),
        })
    }

    /// One cycle.
    pub fn step(&mut self, inp: &Inputs, out: &mut Outputs) -> PhaseStatus {
        if self.step == Step::Start {
            self.result.start_cycle = inp.cycle;
            for (i, d) in inp.drives.iter().enumerate() {
                let mark = d.mark();
                self.result.initial_marks[i] = mark;
                let dir = if mark { -1.0 } else { 1.0 };
                self.legs[i] = Leg::Seeking {
                    dir,
                    ramp: Ramp::new(0.0),
                    pi: VelocityPi::new(self.cfg.velocity),
                    stalled_cycles: 0,
                };
                self.probes[i].arm(Tpf::P1_ENABLE | Tpf::P1_POSITIVE_EDGE | Tpf::P1_NEGATIVE_EDGE);
            }
            self.step = Step::Seek;
        }
        let elapsed_s = (inp.cycle - self.result.start_cycle) as f64 * self.dt_s;
        let mpc = self.units.m_per_count;
        // Speed governor: the seekers share one mechanism, so some leg (held,
        // or seeking the other way) can be dragged faster than the homing
        // speed. Whenever the fastest leg exceeds GOVERNOR × the homing
        // speed, every seeker's reference is scaled down, so the effort that
        // drags it shrinks: the limited effort stays limited in speed too.
        let v_max = inp
            .drives
            .iter()
            .map(|d| f64::from(d.velocity_counts_per_s).abs() * mpc)
            .fold(0.0, f64::max);
        let v_gov = GOVERNOR * self.cfg.speed_m_per_s;
        let scale = if v_max > v_gov {
            (v_gov / v_max).powi(2)
        } else {
            1.0
        };
        self.update_deadlock(inp, v_max);
        let released = self.deadlock.released.map(|(k, _)| k);
        for i in 0..DRIVES {
            let d = &inp.drives[i];
            let pos = f64::from(d.position_counts);
            let v = f64::from(d.velocity_counts_per_s) * mpc;
            // ④ the mark change: latch and hold.
            if let Leg::Seeking { .. } = self.legs[i]
                && d.mark() != self.result.initial_marks[i]
            {
                self.result.edge_cycle[i] = inp.cycle;
                self.legs[i] = Leg::Holding {
                    pid: PositionPid::new(self.cfg.hold, 0.0),
                    target_counts: pos,
                    from_probe: false,
                };
            }
            let probe_value = match self.legs[i] {
                Leg::Holding {
                    from_probe: false, ..
                } => {
                    let which = if self.result.initial_marks[i] {
                        Latch::P1Neg
                    } else {
                        Latch::P1Pos
                    };
                    self.probes[i].value(d, which)
                }
                _ => None,
            };
            match &mut self.legs[i] {
                Leg::Seeking {
                    dir,
                    ramp,
                    pi,
                    stalled_cycles,
                } if released == Some(i) => {
                    // released from a mutual block: free to follow, and
                    // afresh when it seeks again
                    let _ = dir;
                    *ramp = Ramp::new(0.0);
                    *pi = VelocityPi::new(self.cfg.velocity);
                    *stalled_cycles = 0;
                    out.torque_nm[i] = 0.0;
                    out.integrator_nm[i] = 0.0;
                }
                Leg::Seeking {
                    dir,
                    ramp,
                    pi,
                    stalled_cycles,
                } => {
                    let v_ref = ramp.step(
                        *dir * self.cfg.speed_m_per_s * scale,
                        self.cfg.acceleration_m_per_s2,
                        self.dt_s,
                    );
                    out.torque_nm[i] = pi.update(v_ref, v, self.dt_s)
                        + friction_feedforward_nm(self.cfg.friction_feedforward_nm, v_ref);
                    out.integrator_nm[i] = pi.integrator_nm();
                    // Stall: asked for at least half the homing speed (full
                    // effort, the governor not holding it back), moving
                    // slower than stall_speed in its direction, while
                    // another leg moves at half the homing speed or more:
                    // the mechanism is free, this leg is not. (Four seekers
                    // that block each other near inconsistent marks all
                    // stand still; that is no stall, and `Deadlock` breaks
                    // it.)
                    let pushing = v_ref.abs() >= 0.5 * self.cfg.speed_m_per_s;
                    let others_move = inp.drives.iter().enumerate().any(|(j, o)| {
                        j != i
                            && f64::from(o.velocity_counts_per_s).abs() * mpc
                                >= 0.5 * self.cfg.speed_m_per_s
                    });
                    if pushing && others_move && *dir * v < self.cfg.stall_speed_m_per_s {
                        *stalled_cycles += 1;
                    } else {
                        *stalled_cycles = 0;
                    }
                    if self.cfg.stall_time_s > 0.0
                        && *stalled_cycles as f64 * self.dt_s >= self.cfg.stall_time_s
                    {
                        out.torque_nm = [0.0; DRIVES];
                        return PhaseStatus::Failed(Failure::Stalled {
                            drive: i + 1,
                            speed_um_per_s: (v * 1e6) as i64,
                        });
                    }
                }
                Leg::Holding {
                    pid,
                    target_counts,
                    from_probe,
                } => {
                    if let Some(latched) = probe_value {
                        // Plausible: within a homing-speed cycle budget of where we are.
                        if (f64::from(latched) - pos).abs() * mpc < 0.05 {
                            *target_counts = f64::from(latched);
                            *from_probe = true;
                        }
                    }
                    out.torque_nm[i] =
                        pid.update(*target_counts * mpc, 0.0, pos * mpc, v, self.dt_s);
                    out.integrator_nm[i] = pid.integrator_nm();
                    out.reference_counts[i] = *target_counts;
                }
            }
            out.probe_function[i] = self.probes[i].output();
        }
        let all_holding = self.legs.iter().all(|l| matches!(l, Leg::Holding { .. }));
        match self.step {
            Step::Seek => {
                let settle_speed = self.cfg.settle_speed_m_per_s / mpc;
                let settle_cycles = (self.cfg.settle_time_s / self.dt_s).ceil() as u64;
                let settled = self
                    .settle
                    .update(inp, settle_speed, settle_cycles, self.dt_s);
                if !all_holding {
                    self.settle.reset();
                }
                if all_holding && settled {
                    self.finish_homing(inp);
                    if self.observe && self.cfg.observe_s > 0.0 {
                        let n = (self.cfg.observe_s / self.dt_s).round() as u64;
                        self.step = Step::Observe {
                            until_cycle: inp.cycle + n,
                        };
                        return PhaseStatus::Running;
                    }
                    self.step = Step::Done;
                    return PhaseStatus::Done;
                }
                if all_holding {
                    let since = *self.all_holding_since.get_or_insert(inp.cycle);
                    let held_s = (inp.cycle - since) as f64 * self.dt_s;
                    if self.cfg.settle_timeout_s > 0.0 && held_s >= self.cfg.settle_timeout_s {
                        out.torque_nm = [0.0; DRIVES];
                        let (i, d) = inp
                            .drives
                            .iter()
                            .enumerate()
                            .max_by_key(|(_, d)| d.velocity_counts_per_s.unsigned_abs())
                            .unwrap_or((0, &inp.drives[0]));
                        return PhaseStatus::Failed(Failure::Unsettled {
                            drive: i + 1,
                            speed_um_per_s: (f64::from(d.velocity_counts_per_s) * mpc * 1e6) as i64,
                            after_ms: (self.cfg.settle_timeout_s * 1e3).round() as u64,
                        });
                    }
                }
                if elapsed_s > self.cfg.timeout_s {
                    return PhaseStatus::Failed(Failure::Timeout { phase: "homing" });
                }
                PhaseStatus::Running
            }
            Step::Observe { until_cycle } => {
                if inp.cycle >= until_cycle {
                    self.result.integrator_after_observe_nm = self.holds().map(|h| h.integrator_nm);
                    self.step = Step::Done;
                    return PhaseStatus::Done;
                }
                PhaseStatus::Running
            }
            Step::Start | Step::Done => PhaseStatus::Done,
        }
    }

    fn finish_homing(&mut self, inp: &Inputs) {
        let r = &mut self.result;
        r.success = true;
        r.done_cycle = inp.cycle;
        r.time_s = (inp.cycle - r.start_cycle) as f64 * self.dt_s;
        r.home_counts = inp.drives.map(|d| f64::from(d.position_counts));
        for (i, l) in self.legs.iter().enumerate() {
            if let Leg::Holding {
                target_counts,
                from_probe,
                pid,
            } = l
            {
                r.latched_counts[i] = *target_counts;
                r.latched_by_probe[i] = *from_probe;
                r.integrator_at_home_nm[i] = pid.integrator_nm();
            }
        }
        r.integrator_after_observe_nm = r.integrator_at_home_nm;
        r.observe_s = if self.observe {
            self.cfg.observe_s
        } else {
            0.0
        };
    }
}

/// Friction feed-forward of a seeker: the nominal Coulomb torque in the
/// direction of the reference, smoothed like the model's tanh law (2 mm/s).
pub fn friction_feedforward_nm(coulomb_nm: f64, v_ref_m_per_s: f64) -> f64 {
    coulomb_nm * (v_ref_m_per_s / 0.002).tanh()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::Config;
    use crate::sequence::DriveSample;

    /// Inputs with every mark "0" (every drive seeks longer) and leg speeds
    /// `v_m_per_s`.
    /// The inputs of cycle `cycle` of legs moving at constant speeds from
    /// count 0 (positions consistent with the velocities).
    fn inputs(cfg: &Config, cycle: u64, v_m_per_s: [f64; DRIVES]) -> Inputs {
        let mpc = cfg.units().m_per_count;
        let t = cycle as f64 * cfg.cycle_period_s();
        Inputs {
            cycle,
            drives: std::array::from_fn(|i| DriveSample {
                velocity_counts_per_s: (v_m_per_s[i] / mpc) as i32,
                position_counts: (v_m_per_s[i] * t / mpc).round() as i32,
                statusword: 0x0027,
                ..DriveSample::default()
            }),
        }
    }

    #[test]
    fn a_seeker_without_progress_is_a_stall_naming_its_drive() {
        let mut cfg = Config::load(None).expect("built-in default");
        cfg.homing.stall_time_s = 1.0;
        let dt = cfg.cycle_period_s();
        let v = cfg.homing.speed_m_per_s;
        let mut h = Homing::new(&cfg.homing, cfg.units(), dt, false);
        let mut out = Outputs::default();
        // leg 3 does not move (jammed), the others seek at the homing speed
        let stalled_at =
            (0..2_000u64).find_map(
                |k| match h.step(&inputs(&cfg, k, [v, v, 0.0, v]), &mut out) {
                    PhaseStatus::Failed(f) => Some((k, f)),
                    _ => None,
                },
            );
        let (k, f) = stalled_at.expect("a stall");
        let mut off_cfg = cfg.homing.clone();
        off_cfg.stall_time_s = 0.0;
        let mut off = Homing::new(&off_cfg, cfg.units(), dt, false);
        for k in 0..2_000u64 {
            let s = off.step(&inputs(&cfg, k, [v, v, 0.0, v]), &mut Outputs::default());
            assert_eq!(s, PhaseStatus::Running, "stall check off: cycle {k}");
        }
        assert!(
            matches!(f, Failure::Stalled { drive: 3, .. }),
            "stall of drive 3: {f}"
        );
        // the reference reaches half the homing speed after 0.1 s, then the
        // stall time (1 s) runs
        let t = k as f64 * dt;
        assert!((1.0..1.2).contains(&t), "stall found at {t} s");
        assert_eq!(out.torque_nm, [0.0; DRIVES], "no torque on a stall");
    }

    /// Four seekers that block each other (nothing moves, all at full
    /// effort): after the block time one is released (zero torque) for
    /// RELEASE_S, then it seeks again and the next one is released if the
    /// block stays; no stall, no failure.
    #[test]
    fn a_mutual_block_releases_one_seeker_at_a_time() {
        let mut cfg = Config::load(None).expect("built-in default");
        cfg.homing.stall_time_s = 1.0;
        let dt = cfg.cycle_period_s();
        let mut h = Homing::new(&cfg.homing, cfg.units(), dt, false);
        // (leg, last cycle) of each run of cycles with one leg at zero torque
        let mut zero_torque_legs: Vec<(usize, u64)> = Vec::new();
        for k in 0..2_500u64 {
            let mut inp = Inputs {
                cycle: k,
                ..Default::default()
            };
            for (i, d) in inp.drives.iter_mut().enumerate() {
                d.digital_inputs = if i % 2 == 0 { 0b100 } else { 0 };
            }
            let mut out = Outputs::default();
            assert_eq!(h.step(&inp, &mut out), PhaseStatus::Running, "cycle {k}");
            if let Some(j) = (0..DRIVES).find(|j| out.torque_nm[*j] == 0.0) {
                match zero_torque_legs.last_mut() {
                    Some(last) if *last == (j, k - 1) => last.1 = k,
                    _ => zero_torque_legs.push((j, k)),
                }
            }
        }
        // cycles of 2 ms: the ramp to half the homing speed, 1 s blocked,
        // drive 1 released 1 s (to cycle 1048), 1 s blocked again, drive 2
        // released (to cycle 2047)
        let released: Vec<usize> = zero_torque_legs.iter().map(|(j, _)| *j).collect();
        assert_eq!(released, [0, 1], "{zero_torque_legs:?}");
        let ends: Vec<u64> = zero_torque_legs.iter().map(|(_, k)| *k).collect();
        assert!((1030..1070).contains(&ends[0]), "{zero_torque_legs:?}");
        assert_eq!(
            ends[1] - ends[0],
            999,
            "1 s blocked + 1 s released: {zero_torque_legs:?}"
        );
        assert_eq!(h.deadlock.releases, 2);
    }

    /// Four seekers blocking each other (none moves: the deadlock near
    /// inconsistent marks after a recovery, seen at 13 µm/s) and a lone
    /// seeker that barely moves while nothing else does: no stall.
    #[test]
    fn seekers_blocking_each_other_are_not_a_stall() {
        let mut cfg = Config::load(None).expect("built-in default");
        cfg.homing.stall_time_s = 1.0;
        let dt = cfg.cycle_period_s();
        let creep = 13e-6;
        let mut h = Homing::new(&cfg.homing, cfg.units(), dt, false);
        let mut out = Outputs::default();
        for k in 0..2_000u64 {
            let s = h.step(&inputs(&cfg, k, [creep; DRIVES]), &mut out);
            assert_eq!(s, PhaseStatus::Running, "cycle {k}");
        }
    }

    /// Every mark found at cycle 1, then the legs keep creeping at 1 mm/s
    /// (a jammed leg sliding under the holds): not settled after
    /// `settle_timeout_s`, homing fails naming the fastest leg. At rest
    /// instead, homing finishes.
    #[test]
    fn all_marks_found_but_never_at_rest_is_unsettled_naming_the_fastest_leg() {
        let cfg = Config::load(None).expect("built-in default");
        assert!(cfg.homing.settle_timeout_s > cfg.homing.settle_time_s);
        let dt = cfg.cycle_period_s();
        let creeping = [0.0004, -0.0006, 0.0003, -0.001];
        let run = |v: [f64; DRIVES]| {
            let mut h = Homing::new(&cfg.homing, cfg.units(), dt, false);
            let mut out = Outputs::default();
            for k in 0..20_000u64 {
                let mut inp = inputs(&cfg, k, if k == 0 { [0.0; DRIVES] } else { v });
                if k > 0 {
                    for d in &mut inp.drives {
                        d.digital_inputs = 0b100; // every mark changed
                    }
                }
                match h.step(&inp, &mut out) {
                    PhaseStatus::Running => {}
                    s => return (k, s, out.torque_nm),
                }
            }
            (20_000, PhaseStatus::Running, out.torque_nm)
        };
        let (k, s, torque) = run(creeping);
        let PhaseStatus::Failed(f) = s else {
            panic!("expected a failure, got {s:?} at cycle {k}");
        };
        assert!(
            matches!(
                f,
                Failure::Unsettled {
                    drive: 4,
                    speed_um_per_s: -1000..=-999,
                    after_ms: 5000
                }
            ),
            "{f}"
        );
        let t = k as f64 * dt;
        assert!(
            (cfg.homing.settle_timeout_s..cfg.homing.settle_timeout_s + 0.01).contains(&t),
            "found at {t} s"
        );
        assert_eq!(torque, [0.0; DRIVES], "no torque when homing fails");
        let (k, s, _) = run([0.0; DRIVES]);
        assert_eq!(s, PhaseStatus::Done, "at rest: homing done (cycle {k})");
        assert!((k as f64 * dt) < 1.0);
    }

    #[test]
    fn seekers_that_move_are_not_stalled() {
        let mut cfg = Config::load(None).expect("built-in default");
        cfg.homing.stall_time_s = 1.0;
        let dt = cfg.cycle_period_s();
        let v = cfg.homing.speed_m_per_s;
        let mut h = Homing::new(&cfg.homing, cfg.units(), dt, false);
        let mut out = Outputs::default();
        // slow (a quarter of the homing speed) but moving: not a stall
        for k in 0..2_000u64 {
            let s = h.step(&inputs(&cfg, k, [v, 0.25 * v, v, v]), &mut out);
            assert_eq!(s, PhaseStatus::Running, "cycle {k}");
        }
    }
}
