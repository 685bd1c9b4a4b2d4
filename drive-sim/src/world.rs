//! The simulated world without I/O: the true mechanism (robot crate's
//! [`robot::Plant`] with perturbed parameters), the per-leg sensors (homing
//! marks with mounting errors, index pulses at seeded angles, limit switches),
//! one cycle of integration with the exact sensor events inside it, the truth
//! log's rows and the mechanical calibration data.
//!
//! Seeds: the true robot parameters come from `RobotParams::perturbed(seed)`;
//! the drive-sim's own draws (mark mounting errors, index phases, calibration
//! measurement errors, random initial pose) come from ChaCha8 seeded with the
//! same seed on stream 1 (stream 2 for the initial pose), in that order.
//!
//! Guarantees: deterministic (same seed, configuration and torques → bit-
//! identical states); a leg outside its stroke is a limit-switch reading, never
//! a panic. Does not do: sockets, clocks, file writing.

use crate::config::Config;
use crate::link::Sensors;
use crate::sensor::{self, Edge, EdgeKind, HomingMark, Screw};
use nalgebra::{Vector3, Vector4};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use robot::{Mechanism, Plant, Pose, RobotParams, State, StrokeEnd};
use std::fmt::Write as _;
use std::num::NonZeroU32;
use std::time::Duration;

/// A jammed leg (fault injection): from simulated time `at`, leg `leg`
/// (1..=4) has `extra_coulomb_n` more Coulomb friction (a friction spike: a
/// seized screw or a crash into an obstacle along the leg).
///
/// Parsed from `LEG@TIME` or `LEG@TIME,FORCE_N` (default 600 N: more than
/// the 20 N of the model, less than the ~1700 N a drive pushes at its peak
/// torque). The force is bounded to 1000 N: the smooth Coulomb law's slope
/// F/v_s must stay inside the RK4 stability region at the default 250 µs
/// sub-step.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Jam {
    /// Leg number, 1..=4.
    pub leg: usize,
    /// Simulated time of the jam.
    pub at: Duration,
    /// Coulomb friction added to the leg, N.
    pub extra_coulomb_n: f64,
}

impl Jam {
    /// Default added friction, N.
    pub const DEFAULT_FORCE_N: f64 = 600.0;
    /// Largest added friction accepted, N.
    pub const MAX_FORCE_N: f64 = 1000.0;
}

impl std::str::FromStr for Jam {
    type Err = String;
    fn from_str(s: &str) -> Result<Jam, String> {
        let bad = || format!("expected LEG@TIME or LEG@TIME,FORCE_N (e.g. 2@1.5s,600), got `{s}`");
        let (leg, rest) = s.split_once('@').ok_or_else(bad)?;
        let leg: usize = leg.trim().parse().map_err(|_| bad())?;
        if !(1..=4).contains(&leg) {
            return Err(format!("jam leg {leg}: expected 1..=4"));
        }
        let (at, force) = match rest.split_once(',') {
            Some((a, f)) => (a, f.trim().parse::<f64>().map_err(|_| bad())?),
            None => (rest, Jam::DEFAULT_FORCE_N),
        };
        if !(force > 0.0 && force <= Jam::MAX_FORCE_N) {
            return Err(format!(
                "jam force {force} N: expected 0 < F ≤ {} N",
                Jam::MAX_FORCE_N
            ));
        }
        let at = bus::hub_faults::parse_duration(at.trim()).map_err(|e| e.to_string())?;
        Ok(Jam {
            leg,
            at,
            extra_coulomb_n: force,
        })
    }
}

/// Where the robot stands at power-on.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum InitialPose {
    /// Uniform in the (shrunk) workspace, drawn from the seed.
    Random,
    /// This pose (m, m, rad).
    At(Pose),
}

impl std::str::FromStr for InitialPose {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        if s == "random" {
            return Ok(InitialPose::Random);
        }
        let parts: Vec<&str> = s.split(',').map(str::trim).collect();
        let [x, y, phi] = parts.as_slice() else {
            return Err(format!(
                "expected `random` or `x,y,phi` (m, m, rad), got `{s}`"
            ));
        };
        let num = |v: &str| v.parse::<f64>().ok().filter(|v| v.is_finite());
        match (num(x), num(y), num(phi)) {
            (Some(x_m), Some(y_m), Some(phi_rad)) => {
                Ok(InitialPose::At(Pose { x_m, y_m, phi_rad }))
            }
            _ => Err(format!(
                "expected three finite numbers `x,y,phi` (m, m, rad), got `{s}`"
            )),
        }
    }
}

/// The world's fixed, seeded truth about one leg's sensors.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LegTruth {
    /// The leg's screw (l = l₀ + hθ/2π).
    pub screw: Screw,
    /// The true leg length at the home pose, m.
    pub home_length_m: f64,
    /// The homing mark (edge = home length + mounting error).
    pub mark: HomingMark,
    /// Index pulse phase φ, rad.
    pub index_phase_rad: f64,
    /// Length of the reference index pulse (see [`crate::calibration`]), m.
    pub reference_index_length_m: f64,
    /// Its measured value in the mechanical calibration data, m.
    pub reference_index_measured_m: f64,
    /// Stroke limits (limit switches), m.
    pub stroke_m: [f64; 2],
}

/// The simulated world.
#[derive(Debug, Clone)]
pub struct World {
    plant: Plant,
    legs: [LegTruth; 4],
    substep: Duration,
    cycle: u64,
    time_ns: u64,
    true_params: RobotParams,
    initial_pose: Pose,
}

/// Why a world could not be built.
#[derive(Debug, thiserror::Error)]
pub enum WorldError {
    /// The perturbed parameters do not describe a mechanism.
    #[error("true robot parameters invalid: {0}")]
    Params(#[from] robot::ParamError),
    /// The initial pose puts a leg outside its stroke.
    #[error("initial pose {0:?} puts leg {1} outside its stroke")]
    OutsideStroke(Pose, usize),
}

impl World {
    /// The world of `seed` under `cfg`, standing at rest at `initial`.
    pub fn new(cfg: &Config, seed: u64, initial: InitialPose) -> Result<World, WorldError> {
        let true_params = cfg.robot.perturbed(seed, &cfg.perturbation);
        let mechanism = Mechanism::new(true_params.clone())?;
        let g = &true_params.geometry;
        let home_lengths = mechanism.leg_lengths(&g.home_pose.to_vector());

        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        rng.set_stream(1);
        let mounting: [f64; 4] =
            std::array::from_fn(|_| cfg.sensors.mark_mounting_sigma_m * normal(&mut rng));
        let phases: [f64; 4] = std::array::from_fn(|_| rng.random::<f64>() * std::f64::consts::TAU);
        let meas: [f64; 4] =
            std::array::from_fn(|_| cfg.sensors.calibration_sigma_m * normal(&mut rng));
        let legs: [LegTruth; 4] = std::array::from_fn(|i| {
            let screw = Screw {
                offset_m: g.leg_offset_m[i],
                lead_m: g.screw_lead_m,
            };
            let mark = HomingMark {
                edge_length_m: home_lengths[i] + mounting[i],
            };
            let reference = sensor::reference_index_length_m(mark.edge_length_m, screw, phases[i]);
            LegTruth {
                screw,
                home_length_m: home_lengths[i],
                mark,
                index_phase_rad: phases[i],
                reference_index_length_m: reference,
                reference_index_measured_m: reference + meas[i],
                stroke_m: [g.stroke_min_m[i], g.stroke_max_m[i]],
            }
        });

        let pose = match initial {
            InitialPose::At(p) => p,
            InitialPose::Random => {
                let mut rng = ChaCha8Rng::seed_from_u64(seed);
                rng.set_stream(2);
                let w = &g.workspace;
                let f = cfg.plant.initial_pose_fraction;
                let mut draw = |r: [f64; 2]| {
                    let c = 0.5 * (r[0] + r[1]);
                    let h = 0.5 * (r[1] - r[0]) * f;
                    c + h * (2.0 * rng.random::<f64>() - 1.0)
                };
                Pose {
                    x_m: draw(w.x_range_m),
                    y_m: draw(w.y_range_m),
                    phi_rad: draw(w.phi_range_rad),
                }
            }
        };
        let l = mechanism.leg_lengths(&pose.to_vector());
        for i in 0..4 {
            if !(l[i] >= legs[i].stroke_m[0] && l[i] <= legs[i].stroke_m[1]) {
                return Err(WorldError::OutsideStroke(pose, i + 1));
            }
        }
        let plant = Plant::new(mechanism, State::at_rest(pose.to_vector()), NonZeroU32::MIN);
        Ok(World {
            plant,
            legs,
            substep: Duration::from_micros(u64::from(cfg.plant.substep_us)),
            cycle: 0,
            time_ns: 0,
            true_params,
            initial_pose: pose,
        })
    }

    /// The cycle the world is at (state at SYNC `cycle`).
    pub fn cycle(&self) -> u64 {
        self.cycle
    }

    /// Simulated time since power-on, ns.
    pub fn time_ns(&self) -> u64 {
        self.time_ns
    }

    /// The seeded truth of leg `i` (0..=3).
    pub fn leg(&self, i: usize) -> &LegTruth {
        &self.legs[i.min(3)]
    }

    /// The true robot parameters.
    pub fn true_params(&self) -> &RobotParams {
        &self.true_params
    }

    /// The pose at power-on.
    pub fn initial_pose(&self) -> Pose {
        self.initial_pose
    }

    /// The current true state.
    pub fn state(&self) -> State {
        self.plant.state()
    }

    /// Sensors of leg `i` (0..=3) now, without events.
    pub fn sensors(&self, i: usize) -> Sensors {
        let out = self.plant.outputs();
        let i = i.min(3);
        let l = out.leg_lengths_m[i];
        let leg = &self.legs[i];
        Sensors {
            cycle: self.cycle,
            motor_angle_rad: out.motor_angles_rad[i],
            motor_velocity_rad_s: out.motor_velocities_rad_per_s[i],
            mark: leg.mark.state(l),
            limit_negative: l < leg.stroke_m[0],
            limit_positive: l > leg.stroke_m[1],
            edges: Vec::new(),
        }
    }

    /// Integrate one cycle of `period` with `torques_nm` held; returns each
    /// leg's sensors at the end with the edges crossed inside the cycle.
    pub fn step(&mut self, torques_nm: [f64; 4], period: Duration) -> [Sensors; 4] {
        let total_ns = period.as_nanos() as u64;
        let sub_ns = (self.substep.as_nanos() as u64).max(1);
        let n = total_ns.div_ceil(sub_ns).max(1);
        let h = Duration::from_nanos(total_ns / n);
        let u = Vector4::from(torques_nm);
        let mut edges: [Vec<Edge>; 4] = Default::default();
        let mut prev = self.plant.outputs();
        let mut t_prev = 0u64;
        for k in 0..n {
            let h_k = if k + 1 == n {
                Duration::from_nanos(total_ns - t_prev)
            } else {
                h
            };
            self.plant.step(&u, h_k);
            let now = self.plant.outputs();
            let t_now = t_prev + h_k.as_nanos() as u64;
            for (i, leg) in self.legs.iter().enumerate() {
                let (a0, a1) = (prev.motor_angles_rad[i], now.motor_angles_rad[i]);
                let (l0, l1) = (prev.leg_lengths_m[i], now.leg_lengths_m[i]);
                let mut found: Vec<Edge> = Vec::new();
                if let Some(kind) = leg.mark.crossing(l0, l1) {
                    let at = leg.screw.angle_rad(leg.mark.edge_length_m);
                    let offset_ns = sensor::crossing_instant_ns(a0, a1, t_prev, t_now, at);
                    found.push(Edge {
                        kind,
                        offset_ns,
                        angle_rad: at,
                    });
                }
                let kind = if a1 > a0 {
                    EdgeKind::IndexPositive
                } else {
                    EdgeKind::IndexNegative
                };
                for at in sensor::index_crossings(a0, a1, leg.index_phase_rad) {
                    let offset_ns = sensor::crossing_instant_ns(a0, a1, t_prev, t_now, at);
                    found.push(Edge {
                        kind,
                        offset_ns,
                        angle_rad: at,
                    });
                }
                // in the order they are passed
                found.sort_by(|x, y| {
                    let dx = (x.angle_rad - a0).abs();
                    let dy = (y.angle_rad - a0).abs();
                    dx.total_cmp(&dy)
                });
                edges[i].extend(found);
            }
            prev = now;
            t_prev = t_now;
        }
        self.cycle += 1;
        self.time_ns += total_ns;
        std::array::from_fn(|i| Sensors {
            edges: std::mem::take(&mut edges[i]),
            ..self.sensors(i)
        })
    }

    /// Jam leg `leg` (1..=4) from now on: `extra_coulomb_n` more Coulomb
    /// friction (see [`Jam`]); the state is kept.
    pub fn jam(&mut self, leg: usize, extra_coulomb_n: f64) -> Result<(), WorldError> {
        let i = leg.clamp(1, 4) - 1;
        let mut params = self.plant.mechanism().params().clone();
        params.dynamics.coulomb_friction_n[i] += extra_coulomb_n;
        let state = self.plant.state();
        self.plant = Plant::new(Mechanism::new(params)?, state, NonZeroU32::MIN);
        Ok(())
    }

    /// The truth log's header line (without newline); see [`World::truth_row`].
    pub fn truth_header() -> &'static str {
        "cycle,time_s,x_m,y_m,phi_rad,\
         l1_m,l2_m,l3_m,l4_m,\
         tau1_nm,tau2_nm,tau3_nm,tau4_nm,\
         ld1_m_per_s,ld2_m_per_s,ld3_m_per_s,ld4_m_per_s,\
         mark1,mark2,mark3,mark4,\
         stroke1,stroke2,stroke3,stroke4,\
         powered1,powered2,powered3,powered4"
    }

    /// One truth-log row for the current state and the torques that act over
    /// [cycle, cycle+1]: cycle, simulated time (s), true pose (m, m, rad), true
    /// leg lengths (m), applied torques (N·m), true leg velocities (m/s), marks
    /// (0/1), stroke status (−1 below the stroke, 0 inside, 1 above) and whether
    /// each drive was powered (connected to the plant). Numbers are printed in
    /// Rust's shortest round-trip form, so the log is exact and deterministic.
    pub fn truth_row(&self, torques_nm: [f64; 4], powered: [bool; 4]) -> String {
        let s = self.plant.state();
        let out = self.plant.outputs();
        let mut r = String::with_capacity(400);
        let _ = write!(
            r,
            "{},{},{},{},{}",
            self.cycle,
            self.time_ns as f64 * 1e-9,
            s.q.x,
            s.q.y,
            s.q.z
        );
        for v in out.leg_lengths_m.iter() {
            let _ = write!(r, ",{v}");
        }
        for v in torques_nm {
            let _ = write!(r, ",{v}");
        }
        for v in out.leg_velocities_m_per_s.iter() {
            let _ = write!(r, ",{v}");
        }
        for i in 0..4 {
            let _ = write!(
                r,
                ",{}",
                u8::from(self.legs[i].mark.state(out.leg_lengths_m[i]))
            );
        }
        let stroke = self.plant.stroke_status();
        for st in stroke {
            let v = match st.map(|v| v.end) {
                Some(StrokeEnd::Min) => -1,
                Some(StrokeEnd::Max) => 1,
                None => 0,
            };
            let _ = write!(r, ",{v}");
        }
        for p in powered {
            let _ = write!(r, ",{}", u8::from(p));
        }
        r
    }

    /// The true pose vector.
    pub fn q(&self) -> Vector3<f64> {
        self.plant.state().q
    }
}

/// A standard normal draw (Box–Muller, one of the pair; two uniforms per draw).
fn normal(rng: &mut ChaCha8Rng) -> f64 {
    let u1: f64 = 1.0 - rng.random::<f64>();
    let u2: f64 = rng.random::<f64>();
    (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn world(seed: u64) -> World {
        World::new(&Config::default_config(), seed, InitialPose::Random).unwrap()
    }

    #[test]
    fn initial_pose_parses() {
        assert_eq!("random".parse::<InitialPose>(), Ok(InitialPose::Random));
        assert_eq!(
            "0.1,-0.05,0.02".parse::<InitialPose>(),
            Ok(InitialPose::At(Pose {
                x_m: 0.1,
                y_m: -0.05,
                phi_rad: 0.02
            }))
        );
        assert!("1,2".parse::<InitialPose>().is_err());
        assert!("a,b,c".parse::<InitialPose>().is_err());
        assert!("nan,0,0".parse::<InitialPose>().is_err());
    }

    #[test]
    fn jam_parses_and_bounds_the_force() {
        let j: Jam = "2@1.5s".parse().unwrap();
        assert_eq!(
            j,
            Jam {
                leg: 2,
                at: Duration::from_millis(1500),
                extra_coulomb_n: Jam::DEFAULT_FORCE_N
            }
        );
        let j: Jam = "4@200ms,900".parse().unwrap();
        assert_eq!((j.leg, j.extra_coulomb_n), (4, 900.0));
        for bad in [
            "0@1s",
            "5@1s",
            "1",
            "1@x",
            "1@1s,0",
            "1@1s,1001",
            "1@1s,nan",
        ] {
            assert!(bad.parse::<Jam>().is_err(), "{bad:?}");
        }
    }

    #[test]
    fn a_jammed_leg_stops_under_a_torque_that_moves_it_free_and_stays_stable() {
        let pose = InitialPose::At(Pose {
            x_m: 0.0,
            y_m: 0.0,
            phi_rad: 0.0,
        });
        let cfg = Config::default_config();
        let period = Duration::from_millis(2);
        let mut free = World::new(&cfg, 5, pose).unwrap();
        let mut jammed = World::new(&cfg, 5, pose).unwrap();
        // 0.5 N·m on leg 1 ≈ 280 N along it: moves freely, not against 1000 N
        let tau = [0.5, 0.0, 0.0, 0.0];
        for k in 0..400 {
            if k == 100 {
                jammed.jam(1, Jam::MAX_FORCE_N).unwrap();
            }
            free.step(tau, period);
            jammed.step(tau, period);
        }
        let v_free = free.sensors(0).motor_velocity_rad_s;
        let v_jam = jammed.sensors(0).motor_velocity_rad_s;
        assert!(v_free.abs() > 1.0, "free leg moves: {v_free} rad/s");
        // the smooth Coulomb law creeps at about v_s·atanh(F_applied/F_c)
        // (v_s = 0.002 m/s ≙ 1.26 rad/s at the motor): measured 0.96 rad/s
        // against 1129 rad/s free
        assert!(
            v_jam.abs() < 2.0 && v_jam.abs() < v_free.abs() / 100.0,
            "jammed leg creeps at {v_jam} rad/s (free {v_free})"
        );
        assert!(v_jam.is_finite());
        // at rest with no torque, the jam neither moves nor rings
        let mut rest = World::new(&cfg, 5, pose).unwrap();
        rest.jam(1, Jam::MAX_FORCE_N).unwrap();
        let mut peak: f64 = 0.0;
        for _ in 0..500 {
            let s = rest.step([0.0; 4], period);
            peak = peak.max(s[0].motor_velocity_rad_s.abs());
        }
        assert!(peak < 1e-6, "ringing {peak} rad/s");
    }

    #[test]
    fn seeded_world_is_reproducible_and_different_per_seed() {
        let (a, b, c) = (world(7), world(7), world(8));
        assert_eq!(a.initial_pose(), b.initial_pose());
        assert_eq!(a.legs, b.legs);
        assert_ne!(a.initial_pose(), c.initial_pose());
        assert_ne!(a.legs[0].mark, c.legs[0].mark);
        for leg in &a.legs {
            assert!((leg.mark.edge_length_m - leg.home_length_m).abs() < 0.005);
            assert!(leg.reference_index_length_m < leg.mark.edge_length_m);
            assert!((leg.reference_index_measured_m - leg.reference_index_length_m).abs() < 2e-5);
        }
    }

    #[test]
    fn pushing_a_leg_crosses_index_pulses_with_exact_angles() {
        let mut w = World::new(
            &Config::default_config(),
            3,
            InitialPose::At(Pose {
                x_m: 0.0,
                y_m: 0.0,
                phi_rad: 0.0,
            }),
        )
        .unwrap();
        let start = w.sensors(0).motor_angle_rad;
        let mut edges = Vec::new();
        for _ in 0..200 {
            let s = w.step([-0.5, 0.5, 0.5, -0.5], Duration::from_millis(2));
            edges.extend(s[0].edges.iter().copied());
        }
        let end = w.sensors(0).motor_angle_rad;
        assert!(
            (end - start).abs() > 2.0 * std::f64::consts::TAU,
            "leg 1 moved {} rad",
            end - start
        );
        let phase = w.leg(0).index_phase_rad;
        let idx: Vec<_> = edges.iter().filter(|e| !e.kind.is_mark()).collect();
        assert!(idx.len() >= 2);
        for e in idx {
            let k = (e.angle_rad - phase) / std::f64::consts::TAU;
            assert!((k - k.round()).abs() < 1e-9);
            assert!(e.offset_ns <= 2_000_000);
        }
    }

    #[test]
    fn leaving_the_stroke_is_a_limit_switch_not_a_panic() {
        let mut w = world(1);
        let mut hit = false;
        for _ in 0..5000 {
            let s = w.step([-3.0, 3.0, 3.0, -3.0], Duration::from_millis(2));
            if s.iter().any(|s| s.limit_positive || s.limit_negative) {
                hit = true;
                break;
            }
        }
        assert!(hit);
        assert!(
            w.truth_row([0.0; 4], [true; 4]).split(',').count()
                == World::truth_header().split(',').count()
        );
    }
}
