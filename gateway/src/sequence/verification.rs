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
//! produced them — so stiff position PIDs on all four drives do not fight
//! while the encoders count true.
//!
//! What it proves, and what it cannot: it replays raw counts, so an error of
//! the calibration's offsets (a wrong mechanical calibration datum) cancels
//! out of it — only the reconstruction of the start pose (the report, against
//! the truth) shows that. Counts lost or gained after the recording do not
//! cancel: the recorded start counts then disagree with the four encoders in
//! the direction no rigid motion can change, and four integrating PIDs on
//! three degrees of freedom would wind up against each other over that
//! disagreement until the timeout. So at the start (the final hold) each PID
//! sees only the consistent part of the errors, e_p = J(JᵀJ)⁻¹Jᵀ e, J the
//! model's leg Jacobian at the start pose (as in the identification's moves);
//! the robot settles at the least-squares pose, and the rest, (I − P)e, is the
//! measured inconsistency. It is reported as the count error of one drive that
//! would explain it, |(I − P)e| / max_i √(I − P)_ii (the four legs' weights in
//! the one redundant direction are about equal on this geometry, so which
//! drive lost counts cannot be told); above
//! `verification.max_inconsistency_counts` the verification fails with
//! [`Failure::Inconsistent`].

use nalgebra::{Matrix4, Vector4};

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
    /// At `done_cycle`: the part of the errors to the start counts that no
    /// rigid motion can remove, as the count error of one drive that would
    /// explain it (module doc), counts.
    pub inconsistency_counts: f64,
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
    /// J(JᵀJ)⁻¹Jᵀ at the start pose; `None`: every error counts (a singular
    /// or unknown start).
    projector: Option<Matrix4<f64>>,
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
        projector: Option<Matrix4<f64>>,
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
            projector,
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
        // At the start: only the consistent part of the errors (module doc).
        let final_hold = matches!(self.step, Step::Final { .. } | Step::Done);
        let error =
            Vector4::from_fn(|i, _| reference[i] - f64::from(inp.drives[i].position_counts));
        let (consistent, inconsistent) = match (final_hold, self.projector) {
            (true, Some(p)) => {
                let c = p * error;
                (c, error - c)
            }
            _ => (error, Vector4::zeros()),
        };
        for i in 0..DRIVES {
            let d = &inp.drives[i];
            let pos = f64::from(d.position_counts);
            let v = f64::from(d.velocity_counts_per_s) * mpc;
            out.torque_nm[i] = self.pids[i].update(
                (pos + consistent[i]) * mpc,
                v_ref[i],
                pos * mpc,
                v,
                self.dt_s,
            );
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
            let close = consistent
                .iter()
                .all(|e| e.abs() <= self.cfg.final_tolerance_counts);
            if inp.cycle >= min_cycle && settled && close {
                let weight = self
                    .projector
                    .map(|p| (0..DRIVES).map(|i| 1.0 - p[(i, i)]).fold(0.0, f64::max))
                    .unwrap_or(1.0);
                let counts = inconsistent.norm() / weight.max(1e-6).sqrt();
                self.result.inconsistency_counts = counts;
                if counts > self.cfg.max_inconsistency_counts {
                    return PhaseStatus::Failed(Failure::Inconsistent {
                        counts: counts.round().min(f64::from(u32::MAX)) as u32,
                    });
                }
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::Config;
    use crate::sequence::DriveSample;
    use crate::sequence::identification::projector;
    use nalgebra::Vector3;

    /// The final hold at a start recorded as counts 0: standing still at
    /// `offset` counts from it. A consistent offset (a rigid motion away)
    /// is worked on and never fails; an offset no rigid motion makes is
    /// reported as the inconsistency, and above the limit it fails naming
    /// the drive with the largest part.
    fn hold_at(offset: Vector4<f64>, cycles: u64) -> (PhaseStatus, VerificationResult) {
        let cfg = Config::load(None).expect("built-in default");
        let model = robot::Mechanism::new(cfg.robot.clone()).expect("nominal");
        let p = projector(&model.jacobian(&Vector3::new(0.02, -0.01, 0.0)));
        let path = vec![[0; DRIVES]; 3];
        let mut v = Verification::new(
            &cfg.verification,
            cfg.units(),
            cfg.cycle_period_s(),
            [0.0; DRIVES],
            [0.0; DRIVES],
            &path,
            &path,
            [0.0; DRIVES],
            p,
        );
        v.step = Step::Final { min_cycle: 0 };
        let mut out = Outputs::default();
        let mut status = PhaseStatus::Running;
        for k in 0..cycles {
            let inp = Inputs {
                cycle: k,
                drives: std::array::from_fn(|i| DriveSample {
                    position_counts: offset[i].round() as i32,
                    statusword: 0x0027,
                    ..DriveSample::default()
                }),
            };
            status = v.step(&inp, &mut out);
            if status != PhaseStatus::Running {
                break;
            }
        }
        (status, v.result())
    }

    #[test]
    fn counts_lost_since_homing_fail_the_verification() {
        let cfg = Config::load(None).expect("built-in default");
        let model = robot::Mechanism::new(cfg.robot.clone()).expect("nominal");
        let j = model.jacobian(&Vector3::new(0.02, -0.01, 0.0));
        // at the start: done, nothing inconsistent
        let (s, r) = hold_at(Vector4::zeros(), 1000);
        assert_eq!(s, PhaseStatus::Done);
        assert!(r.inconsistency_counts < 1.0);
        // a rigid motion away (3 counts, inside the tolerance): done
        let rigid = j * Vector3::new(1.0, 0.5, 2.0);
        let rigid = rigid * (3.0 / rigid.abs().max());
        let (s, _) = hold_at(rigid, 1000);
        assert_eq!(s, PhaseStatus::Done, "{rigid}");
        // drive 3 lost 40 counts: the robot settles at the least-squares pose,
        // where the encoders read the part no rigid motion removes
        let p = projector(&j).expect("regular");
        let settled = |lost: Vector4<f64>| (Matrix4::identity() - p) * lost;
        let (s, _) = hold_at(settled(Vector4::new(0.0, 0.0, -40.0, 0.0)), 1000);
        let PhaseStatus::Failed(Failure::Inconsistent { counts }) = s else {
            panic!("expected an inconsistency, got {s:?}");
        };
        println!("40 counts lost on drive 3: reported as {counts} counts");
        assert!((36..=44).contains(&counts), "{counts}");
        // 8 counts lost: below the limit, done, and the inconsistency recorded
        let (s, r) = hold_at(settled(Vector4::new(0.0, 0.0, -8.0, 0.0)), 1000);
        assert_eq!(s, PhaseStatus::Done);
        assert!((6.0..=10.0).contains(&r.inconsistency_counts), "{r:?}");
    }
}
