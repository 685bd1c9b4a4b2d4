//! The backward verification (paper §3.2, §5.2): from home, drive the
//! recorded homing motion backwards, in drive coordinates, and arrive at the
//! unknown start pose.
//!
//! The reference is the recorded homing path itself (raw counts of every
//! homing cycle, which the calibration maps to physical leg lengths by a
//! constant offset per drive), reversed in time: first a smooth move from
//! wherever the calibration left the robot to the counts at the end of homing,
//! a settle, then the reversed samples with the reversed measured velocities
//! as feed-forward, then a hold at the first sample (the start) until settled.
//! The four references are consistent by construction — a rigid mechanism
//! produced them — so stiff position PIDs on all four drives do not fight.

use super::{DRIVES, Failure, Inputs, Outputs, PhaseStatus, Settle};
use crate::config::{Units, VerificationConfig};
use crate::control::PositionPid;

/// What the verification did (the evaluation against the truth is in the report).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct VerificationResult {
    /// Cycle the reversed replay started (robot at home).
    pub replay_start_cycle: u64,
    /// Cycle the replay reached the start sample.
    pub replay_end_cycle: u64,
    /// Cycle the robot had settled at the start: the end of the verification.
    pub done_cycle: u64,
    /// Raw counts at `done_cycle`.
    pub final_counts: [f64; DRIVES],
    /// Largest |reference − position| of any drive during the replay, counts.
    pub max_tracking_error_counts: f64,
}

#[derive(Debug, Clone, Copy, PartialEq)]
enum Step {
    ToHome { t_s: f64, duration_s: f64 },
    SettleHome { until_cycle: u64 },
    Replay { t_s: f64 },
    Final { min_cycle: u64 },
    Done,
}

/// The verification state machine.
#[derive(Debug, Clone)]
pub struct Verification {
    cfg: VerificationConfig,
    units: Units,
    dt_s: f64,
    from: [f64; DRIVES],
    home: [f64; DRIVES],
    path: Vec<[i32; DRIVES]>,
    velocity: Vec<[i32; DRIVES]>,
    pids: [PositionPid; DRIVES],
    step: Step,
    settle: Settle,
    started_cycle: Option<u64>,
    result: VerificationResult,
}

impl Verification {
    /// A verification from the current counts `from` to `home`, then back
    /// along `path` (with its velocities); PIDs start at `integrators`.
    #[allow(clippy::too_many_arguments)]
    pub fn new(
        cfg: &VerificationConfig,
        units: Units,
        dt_s: f64,
        from: [f64; DRIVES],
        home: [f64; DRIVES],
        path: &[[i32; DRIVES]],
        velocity: &[[i32; DRIVES]],
        integrators: [f64; DRIVES],
    ) -> Self {
        let distance_m = (0..DRIVES)
            .map(|i| (home[i] - from[i]).abs() * units.m_per_count)
            .fold(0.0, f64::max);
        let duration_s = (1.5 * distance_m / cfg.move_speed_m_per_s).max(0.1);
        Self {
            cfg: cfg.clone(),
            units,
            dt_s,
            from,
            home,
            path: path.to_vec(),
            velocity: velocity.to_vec(),
            pids: integrators.map(|i| PositionPid::new(cfg.tracking, i)),
            step: Step::ToHome {
                t_s: 0.0,
                duration_s,
            },
            settle: Settle::default(),
            started_cycle: None,
            result: VerificationResult::default(),
        }
    }

    /// Phase name for telemetry.
    pub fn phase_name(&self) -> &'static str {
        match self.step {
            Step::ToHome { .. } | Step::SettleHome { .. } => "verification-home",
            Step::Replay { .. } => "verification-replay",
            Step::Final { .. } | Step::Done => "verification-settle",
        }
    }

    /// The result (complete once [`Verification::step`] returned Done).
    pub fn result(&self) -> VerificationResult {
        self.result
    }

    /// One cycle.
    pub fn step(&mut self, inp: &Inputs, out: &mut Outputs) -> PhaseStatus {
        let started = *self.started_cycle.get_or_insert(inp.cycle);
        let mpc = self.units.m_per_count;
        let n = self.path.len();
        if n == 0 {
            return PhaseStatus::Failed(Failure::Timeout {
                phase: "verification (no homing record)",
            });
        }
        let mut reference = [0.0; DRIVES];
        let mut v_ref = [0.0; DRIVES];
        match &mut self.step {
            Step::ToHome { t_s, duration_s } => {
                *t_s += self.dt_s;
                let u = (*t_s / *duration_s).min(1.0);
                // Cosine blend: zero velocity at both ends.
                let w = 0.5 - 0.5 * (std::f64::consts::PI * u).cos();
                let wd =
                    0.5 * std::f64::consts::PI * (std::f64::consts::PI * u).sin() / *duration_s;
                for i in 0..DRIVES {
                    reference[i] = self.from[i] + (self.home[i] - self.from[i]) * w;
                    v_ref[i] = if u < 1.0 {
                        (self.home[i] - self.from[i]) * wd * mpc
                    } else {
                        0.0
                    };
                }
                if u >= 1.0 {
                    let hold = (self.cfg.settle_s / self.dt_s).ceil() as u64;
                    self.step = Step::SettleHome {
                        until_cycle: inp.cycle + hold,
                    };
                }
            }
            Step::SettleHome { until_cycle } => {
                reference = self.home;
                if inp.cycle >= *until_cycle {
                    self.result.replay_start_cycle = inp.cycle;
                    self.step = Step::Replay { t_s: 0.0 };
                }
            }
            Step::Replay { t_s } => {
                *t_s += self.dt_s * self.cfg.speed_factor;
                // Sample position counted backwards from the end of the record.
                let x = (*t_s / self.dt_s).min((n - 1) as f64);
                let k0 = x.floor() as usize;
                let k1 = (k0 + 1).min(n - 1);
                let f = x - k0 as f64;
                let (a, b) = (&self.path[n - 1 - k0], &self.path[n - 1 - k1]);
                let (va, vb) = (&self.velocity[n - 1 - k0], &self.velocity[n - 1 - k1]);
                for i in 0..DRIVES {
                    reference[i] = f64::from(a[i]) * (1.0 - f) + f64::from(b[i]) * f;
                    let v = f64::from(va[i]) * (1.0 - f) + f64::from(vb[i]) * f;
                    v_ref[i] = -v * self.cfg.speed_factor * mpc;
                    let e = (reference[i] - f64::from(inp.drives[i].position_counts)).abs();
                    self.result.max_tracking_error_counts =
                        self.result.max_tracking_error_counts.max(e);
                }
                if x >= (n - 1) as f64 {
                    self.result.replay_end_cycle = inp.cycle;
                    let hold = (self.cfg.settle_s / self.dt_s).ceil() as u64;
                    self.step = Step::Final {
                        min_cycle: inp.cycle + hold,
                    };
                    self.settle.reset();
                }
            }
            Step::Final { .. } | Step::Done => {
                reference = self.path[0].map(f64::from);
            }
        }
        for i in 0..DRIVES {
            let d = &inp.drives[i];
            let pos = f64::from(d.position_counts);
            let v = f64::from(d.velocity_counts_per_s) * mpc;
            out.torque_nm[i] =
                self.pids[i].update(reference[i] * mpc, v_ref[i], pos * mpc, v, self.dt_s);
            out.integrator_nm[i] = self.pids[i].integrator_nm();
            out.reference_counts[i] = reference[i];
        }
        if let Step::Final { min_cycle } = self.step {
            let settled = self.settle.update(
                inp,
                self.cfg.settle_speed_m_per_s / mpc,
                (self.cfg.settle_s / self.dt_s).ceil() as u64,
                self.dt_s,
            );
            let close = (0..DRIVES).all(|i| {
                (f64::from(inp.drives[i].position_counts) - reference[i]).abs()
                    <= self.cfg.final_tolerance_counts
            });
            if inp.cycle >= min_cycle && settled && close {
                self.result.done_cycle = inp.cycle;
                self.result.final_counts = inp.drives.map(|d| f64::from(d.position_counts));
                self.step = Step::Done;
                return PhaseStatus::Done;
            }
        }
        if (inp.cycle - started) as f64 * self.dt_s > self.cfg.timeout_s {
            return PhaseStatus::Failed(Failure::Timeout {
                phase: "verification",
            });
        }
        PhaseStatus::Running
    }
}
