//! The excitation run of the on-line geometric identification (paper §3.2,
//! last paragraph): after calibration, drive the robot through a
//! designed set of poses, settle at each, and record the four calibrated leg
//! lengths. Every record carries one redundant equation (four legs, three
//! degrees of freedom); `robot::identify` turns the records into the real
//! geometry.
//!
//! The moves are point to point in pose space (a cosine blend, zero speed at
//! both ends), mapped to leg references by the model's inverse kinematics.
//! The model is nominal and the real robot is not, so the four leg references
//! are slightly inconsistent (about a millimetre): four stiff position loops
//! would fight over that millimetre with wound-up integrators (the antagonism
//! of paper eq. 9). Each loop therefore sees only the consistent part of the
//! leg errors, e_p = J(JᵀJ)⁻¹Jᵀ e with J the model's leg Jacobian at the
//! reference: the error of a leg that no platform motion can remove creates
//! no torque, and the platform settles at the least-squares pose.
//!
//! Guarantees: no I/O, no clock; every pose has a settle-and-sample step that
//! needs all drives slow; the phase fails on its timeout; a record is the
//! mean over the sample window of the calibrated lengths, never an estimate.
//!
//! What it does not do: solve the identification (that is `robot::identify`,
//! called by the sequencer once the records are complete), or choose the
//! poses (the caller passes them, normally `robot::excitation_poses`).

use nalgebra::{Matrix4, Vector3, Vector4};

use super::{DRIVES, Failure, Inputs, Outputs, PhaseStatus, Settle};
use crate::config::Units;
use crate::control::PositionPid;
use crate::sequence::calibration::CalibrationResult;

pub use crate::config::IdentificationConfig;

/// One record: where the robot was sent and the calibrated lengths it reached.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct IdentificationRecord {
    /// The commanded pose (x, y, φ) in the model: a guess for the solver.
    pub target: Vector3<f64>,
    /// Mean calibrated leg lengths over the sample window, m.
    pub lengths_m: Vector4<f64>,
    /// Largest deviation of any sample in the window from the mean, m
    /// (quantisation and residual motion).
    pub spread_m: f64,
    /// Cycle the record was completed.
    pub cycle: u64,
}

#[derive(Debug, Clone, Copy, PartialEq)]
enum Step {
    Move {
        from: Vector3<f64>,
        t_s: f64,
        duration_s: f64,
    },
    Settle {
        min_cycle: u64,
    },
    Sample {
        sum_m: Vector4<f64>,
        min_m: Vector4<f64>,
        max_m: Vector4<f64>,
        n: u32,
    },
    Done,
}

/// The excitation run state machine.
#[derive(Debug, Clone)]
pub struct Identification {
    cfg: IdentificationConfig,
    units: Units,
    dt_s: f64,
    model: robot::Mechanism,
    calibration: CalibrationResult,
    poses: Vec<Vector3<f64>>,
    next: usize,
    pids: [PositionPid; DRIVES],
    step: Step,
    settle: Settle,
    started_cycle: Option<u64>,
    records: Vec<IdentificationRecord>,
}

impl Identification {
    /// A run through `poses` with the model `model` (nominal), starting at
    /// the pose `from` (the model's direct kinematics of the current
    /// calibrated lengths), the loops' integrators at `integrators`.
    #[allow(clippy::too_many_arguments)]
    pub fn new(
        cfg: &IdentificationConfig,
        units: Units,
        dt_s: f64,
        model: robot::Mechanism,
        calibration: CalibrationResult,
        poses: Vec<Vector3<f64>>,
        from: Vector3<f64>,
        integrators: [f64; DRIVES],
    ) -> Self {
        let mut s = Self {
            cfg: cfg.clone(),
            units,
            dt_s,
            model,
            calibration,
            records: Vec::with_capacity(poses.len()),
            poses,
            next: 0,
            pids: integrators.map(|i| PositionPid::new(cfg.tracking, i)),
            step: Step::Done,
            settle: Settle::default(),
            started_cycle: None,
        };
        s.step = s.move_to_next(from);
        s
    }

    /// Phase name for telemetry.
    pub fn phase_name(&self) -> &'static str {
        match self.step {
            Step::Move { .. } => "identification-move",
            Step::Settle { .. } => "identification-settle",
            Step::Sample { .. } | Step::Done => "identification-sample",
        }
    }

    /// The records so far (complete once [`Identification::step`] returned Done).
    pub fn records(&self) -> &[IdentificationRecord] {
        &self.records
    }

    /// The loops' integrators, N·m (for a bumpless next phase).
    pub fn integrators(&self) -> [f64; DRIVES] {
        self.pids.map(|p| p.integrator_nm())
    }

    /// One cycle.
    pub fn step(&mut self, inp: &Inputs, out: &mut Outputs) -> PhaseStatus {
        let started = *self.started_cycle.get_or_insert(inp.cycle);
        let mpc = self.units.m_per_count;
        let counts = inp.drives.map(|d| f64::from(d.position_counts));
        let lengths = self.calibration.lengths_m(&counts);
        let velocity =
            Vector4::from_fn(|i, _| f64::from(inp.drives[i].velocity_counts_per_s) * mpc);
        let Some(&target) = self.poses.get(self.next) else {
            return PhaseStatus::Done;
        };
        let (q_ref, qd_ref) = match &mut self.step {
            Step::Move {
                from,
                t_s,
                duration_s,
            } => {
                *t_s += self.dt_s;
                let u = (*t_s / *duration_s).min(1.0);
                let pi = std::f64::consts::PI;
                let w = 0.5 - 0.5 * (pi * u).cos();
                let wd = if u < 1.0 {
                    0.5 * pi * (pi * u).sin() / *duration_s
                } else {
                    0.0
                };
                let d = target - *from;
                let q = *from + d * w;
                if u >= 1.0 {
                    self.settle.reset();
                    self.step = Step::Settle {
                        min_cycle: inp.cycle + self.cycles(self.cfg.settle_s),
                    };
                }
                (q, d * wd)
            }
            _ => (target, Vector3::zeros()),
        };
        let l_ref = self.model.leg_lengths(&q_ref);
        let jac = self.model.jacobian(&q_ref);
        let v_ref = jac * qd_ref;
        // The consistent part of the leg errors (module doc).
        let e = projector(&jac)
            .map(|p| p * (l_ref - lengths))
            .unwrap_or(l_ref - lengths);
        for i in 0..DRIVES {
            out.torque_nm[i] = self.pids[i].update(
                lengths[i] + e[i],
                v_ref[i],
                lengths[i],
                velocity[i],
                self.dt_s,
            );
            out.integrator_nm[i] = self.pids[i].integrator_nm();
            out.reference_counts[i] = l_ref[i] / mpc - self.calibration.drives[i].offset_counts;
        }
        let (settle_cycles, sample_cycles) = (
            self.cycles(self.cfg.settle_s),
            self.cycles(self.cfg.sample_s),
        );
        match &mut self.step {
            Step::Settle { min_cycle } => {
                let settled = self.settle.update(
                    inp,
                    self.cfg.settle_speed_m_per_s / mpc,
                    settle_cycles,
                    self.dt_s,
                );
                if inp.cycle >= *min_cycle && settled {
                    self.step = Step::Sample {
                        sum_m: Vector4::zeros(),
                        min_m: lengths,
                        max_m: lengths,
                        n: 0,
                    };
                }
            }
            Step::Sample {
                sum_m,
                min_m,
                max_m,
                n,
            } => {
                *sum_m += lengths;
                *min_m = min_m.inf(&lengths);
                *max_m = max_m.sup(&lengths);
                *n += 1;
                if u64::from(*n) >= sample_cycles {
                    let mean = *sum_m / f64::from(*n);
                    let spread = (*max_m - mean).abs().max().max((mean - *min_m).abs().max());
                    self.records.push(IdentificationRecord {
                        target,
                        lengths_m: mean,
                        spread_m: spread,
                        cycle: inp.cycle,
                    });
                    self.next += 1;
                    if self.next >= self.poses.len() {
                        self.step = Step::Done;
                        return PhaseStatus::Done;
                    }
                    self.step = self.move_to_next(target);
                }
            }
            Step::Move { .. } | Step::Done => {}
        }
        if (inp.cycle - started) as f64 * self.dt_s > self.cfg.timeout_s {
            return PhaseStatus::Failed(Failure::Timeout {
                phase: "identification",
            });
        }
        PhaseStatus::Running
    }

    fn cycles(&self, s: f64) -> u64 {
        (s / self.dt_s).ceil().max(1.0) as u64
    }

    /// The move from `from` to the next pose: its duration from the longest
    /// leg travel at the configured peak speed (a cosine blend peaks at π/2
    /// times its mean speed).
    fn move_to_next(&self, from: Vector3<f64>) -> Step {
        let Some(target) = self.poses.get(self.next) else {
            return Step::Done;
        };
        let travel_m = (self.model.leg_lengths(target) - self.model.leg_lengths(&from)).amax();
        let duration_s = (0.5 * std::f64::consts::PI * travel_m
            / self.cfg.move_speed_m_per_s.max(1e-6))
        .max(0.2);
        Step::Move {
            from,
            t_s: 0.0,
            duration_s,
        }
    }
}

/// P = J(JᵀJ)⁻¹Jᵀ, the orthogonal projector onto the leg-length changes a
/// platform motion can make; `None` at a singular pose.
#[allow(non_snake_case)]
pub(crate) fn projector(J: &nalgebra::Matrix4x3<f64>) -> Option<Matrix4<f64>> {
    let JtJ = J.transpose() * J;
    JtJ.try_inverse().map(|inv| J * inv * J.transpose())
}

/// RMS error of the 16 anchor coordinates of `g` against `t`, both taken in
/// the gauge of `nominal` (`robot::shape_part`: the frames in which the base
/// and the platform anchors best fit their nominal positions), m.
pub fn anchor_error_rms_m(
    nominal: &robot::Geometry,
    g: &robot::Geometry,
    t: &robot::Geometry,
) -> f64 {
    let mut sq = 0.0;
    for (a, b, n) in [
        (
            &g.base_anchors_m,
            &t.base_anchors_m,
            &nominal.base_anchors_m,
        ),
        (
            &g.platform_anchors_m,
            &t.platform_anchors_m,
            &nominal.platform_anchors_m,
        ),
    ] {
        let (a, b) = (robot::shape_part(n, a), robot::shape_part(n, b));
        for i in 0..4 {
            sq += (a[i][0] - b[i][0]).powi(2) + (a[i][1] - b[i][1]).powi(2);
        }
    }
    (sq / 16.0).sqrt()
}

#[cfg(test)]
mod tests {
    use super::anchor_error_rms_m;
    use super::*;
    use crate::config::Config;
    use crate::sequence::testbed::run;
    use crate::sequence::{Failure, Plan, Status};

    /// `gateway identify` against the plant: every designed pose recorded at
    /// rest, the geometry identified, and the identified anchors closer to
    /// the plant's true ones than the nominal anchors are.
    #[test]
    fn identify_plan_records_every_pose_and_improves_on_nominal() {
        let cfg = Config::load(None).expect("built-in default");
        let seed = 3;
        let start = nalgebra::Vector3::new(0.01, -0.005, 0.01);
        let (seq, world, status) = run(&cfg, Plan::Identify, None, seed, start, 300_000);
        let r = seq.results();
        assert_eq!(
            status,
            Status::Done,
            "{:?} {:?}",
            r.failure,
            r.identification_error
        );
        assert!(!world.limit_hit);
        assert_eq!(r.identification_records.len(), cfg.identification.poses);
        for rec in &r.identification_records {
            // Settled: at most the configured creep over the window.
            assert!(
                rec.spread_m
                    <= cfg.identification.settle_speed_m_per_s * cfg.identification.sample_s + 2e-6,
                "{rec:?}"
            );
        }
        let id = r.identification.as_ref().expect("identified");
        let truth = &world.plant.mechanism().params().geometry;
        let nominal = &cfg.robot.geometry;
        let e_id = anchor_error_rms_m(nominal, &id.geometry, truth);
        let e_nom = anchor_error_rms_m(nominal, nominal, truth);
        println!(
            "identified anchors {:.1} µm rms, nominal {:.1} µm; residual {:.3} µm, cond {:.0}",
            e_id * 1e6,
            e_nom * 1e6,
            id.residual_rms_m * 1e6,
            id.identifiability.condition_number
        );
        assert!(e_id < 0.6 * e_nom, "{e_id} vs {e_nom}");
        assert!(id.residual_rms_m < 2e-6, "{}", id.residual_rms_m);
    }

    /// Poses bunched at the centre cannot identify the geometry: the run
    /// stops with the identification failure and the reason with numbers.
    #[test]
    fn too_little_motion_fails_clearly() {
        let mut cfg = Config::load(None).expect("built-in default");
        cfg.identification.workspace_fraction = 0.002;
        let start = nalgebra::Vector3::new(0.002, 0.001, 0.0);
        let (seq, _world, status) = run(&cfg, Plan::Identify, None, 1, start, 300_000);
        let r = seq.results();
        assert_eq!(status, Status::Failed(Failure::Identification));
        let why = r.identification_error.as_deref().expect("a reason");
        assert!(
            why.contains("condition number") || why.contains("rank"),
            "{why}"
        );
        assert!(r.identification.is_none());
    }

    #[test]
    #[allow(non_snake_case)]
    fn projector_is_idempotent_and_removes_the_inconsistent_direction() {
        let m = robot::Mechanism::new(robot::RobotParams::default()).expect("nominal");
        let q = Vector3::new(0.05, -0.03, 0.08);
        let J = m.jacobian(&q);
        let P = projector(&J).expect("regular pose");
        assert!((P * P - P).abs().max() < 1e-12);
        // Leg-length changes of a platform motion pass unchanged.
        let dl = J * Vector3::new(1e-3, -2e-3, 5e-3);
        assert!((P * dl - dl).abs().max() < 1e-15);
        // The direction no platform motion can produce is removed.
        let n = (Matrix4::identity() - P) * Vector4::new(1.0, -1.0, 1.0, -1.0);
        assert!(n.norm() > 0.1);
        assert!((P * n).norm() < 1e-12);
    }
}
