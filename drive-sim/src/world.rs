//! The simulated world without I/O: the true mechanism, the per-leg sensors
//! (homing marks with mounting errors, index pulses at seeded angles, limit
//! switches), one cycle of integration with the sensor events inside it, the
//! truth log's rows and the mechanical calibration data.
//!
//! Two worlds (docs/ARCHITECTURE.md "The simulated world"):
//! - **realistic** (the default): the plant of [`crate::physics`] (current
//!   loops, ripple, compliant transmissions with backlash, Stribeck friction,
//!   moving leg masses), marks with hysteresis and scatter, index pulses with
//!   a repeatability error, a delayed touch-probe latch, the velocity from
//!   count differences, and per drive a seeded instant inside the cycle at
//!   which it applies its RPDO and one before the SYNC at which it samples;
//! - **ideal** (`world.ideal`): the `robot` crate's rigid [`robot::Plant`] —
//!   the gateway's own model with perturbed parameters — and exact sensors.
//!
//! Seeds: the true robot parameters come from `RobotParams::perturbed(seed)`;
//! the drive-sim's own draws (mark mounting errors, index phases, calibration
//! measurement errors, random initial pose) come from ChaCha8 seeded with the
//! same seed on stream 1 (stream 2 for the initial pose), in that order; the
//! realistic world's per-drive values from stream 3, its per-event scatter
//! (mark switching points, index pulses) from stream 4.
//!
//! Guarantees: deterministic (same seed, configuration and torques → bit-
//! identical states); a leg outside its stroke is a limit-switch reading, never
//! a panic. Does not do: sockets, clocks, file writing.

use crate::config::Config;
use crate::link::Sensors;
use crate::physics::{FlexPlant, LegPhysics, PlatformPhysics};
use crate::sensor::{self, CountVelocity, Edge, EdgeKind, HomingMark, MarkSwitch, Screw};
use nalgebra::{Vector3, Vector4};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use robot::{Mechanism, Plant, Pose, RobotParams, State};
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
    /// The homing mark (edge = home length + mounting error; in the realistic
    /// world the middle of its hysteresis band).
    pub mark: HomingMark,
    /// Width of the mark's hysteresis band, m (0 in the ideal world).
    pub mark_hysteresis_m: f64,
    /// Index pulse phase φ, rad.
    pub index_phase_rad: f64,
    /// Length of the reference index pulse (see [`crate::calibration`]), m.
    pub reference_index_length_m: f64,
    /// Its measured value in the mechanical calibration data, m.
    pub reference_index_measured_m: f64,
    /// Stroke limits (limit switches), m.
    pub stroke_m: [f64; 2],
}

/// The realistic world's per-drive truth (for the truth log's metadata).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DriveTruth {
    /// The leg's and drive's physics.
    pub physics: LegPhysics,
    /// The drive applies a SYNC's RPDO this long after it, ns.
    pub rpdo_apply_delay_ns: u64,
    /// The drive's TPDO carries the sample this long before the SYNC, ns.
    pub tpdo_sample_lead_ns: u64,
}

impl DriveTruth {
    /// The instant of this drive's sample inside a cycle of `total_ns`, ns
    /// from its start (never 0: the sample follows some integration).
    pub fn sample_at_ns(&self, total_ns: u64) -> u64 {
        total_ns.saturating_sub(self.tpdo_sample_lead_ns).max(1)
    }
}

/// The mechanism the world integrates.
#[derive(Debug, Clone)]
enum Mech {
    /// The ideal world: the rigid model with exact sensors.
    Rigid(Box<Plant>),
    /// The realistic world.
    Flex(Box<Flex>),
}

/// The realistic world's plant, sensors and their state.
#[derive(Debug, Clone)]
struct Flex {
    plant: FlexPlant,
    drives: [DriveTruth; 4],
    marks: [MarkSwitch; 4],
    velocity: [CountVelocity; 4],
    /// Commands in effect until each drive's apply instant, N·m.
    held: Vector4<f64>,
    latch_delay_s: f64,
    index_sigma_rad: f64,
    velocity_sample_ns: u64,
    substep_ns: u64,
    /// Edges crossed after a drive's sample instant: reported with the next.
    pending: [Vec<Edge>; 4],
    /// Each drive's last sample.
    last: [Sensors; 4],
    noise: ChaCha8Rng,
    events: Vec<u64>,
    /// Largest stable friction slope per leg at the sub-step, N·s/m.
    max_slope: [f64; 4],
}

/// The simulated world.
#[derive(Debug, Clone)]
pub struct World {
    mech: Mech,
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
        let meas: [f64; 4] = std::array::from_fn(|_| cfg.calibration_sigma_m() * normal(&mut rng));
        let hysteresis = if cfg.world.ideal {
            0.0
        } else {
            cfg.world.marks.hysteresis_m
        };
        let legs: [LegTruth; 4] = std::array::from_fn(|i| {
            let screw = Screw {
                offset_m: g.leg_offset_m[i],
                lead_m: g.screw_lead_m,
            };
            let mark = HomingMark {
                edge_length_m: home_lengths[i] + mounting[i],
            };
            // the first index pulse met when the mark falls, i.e. below the
            // lower side of its hysteresis band
            let reference = sensor::reference_index_length_m(
                mark.edge_length_m - 0.5 * hysteresis,
                screw,
                phases[i],
            );
            LegTruth {
                screw,
                home_length_m: home_lengths[i],
                mark,
                mark_hysteresis_m: hysteresis,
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
        let mech = if cfg.world.ideal {
            Mech::Rigid(Box::new(Plant::new(
                mechanism,
                State::at_rest(pose.to_vector()),
                NonZeroU32::MIN,
            )))
        } else {
            Mech::Flex(Box::new(Flex::new(
                cfg,
                seed,
                &true_params,
                &legs,
                pose.to_vector(),
            )))
        };
        Ok(World {
            mech,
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
        match &self.mech {
            Mech::Rigid(p) => p.state(),
            Mech::Flex(f) => {
                let s = f.plant.state();
                State { q: s.q, qd: s.qd }
            }
        }
    }

    /// `"realistic"` or `"ideal"`: the world this is (for the truth log).
    pub fn kind(&self) -> &'static str {
        match &self.mech {
            Mech::Rigid(_) => "ideal",
            Mech::Flex(_) => "realistic",
        }
    }

    /// The realistic world's per-drive truth; `None` in the ideal world.
    pub fn drive_truth(&self) -> Option<[DriveTruth; 4]> {
        match &self.mech {
            Mech::Rigid(_) => None,
            Mech::Flex(f) => Some(std::array::from_fn(|i| {
                let mut d = f.drives[i];
                d.physics = f.plant.legs()[i];
                d
            })),
        }
    }

    /// True leg lengths, m.
    fn leg_lengths(&self) -> Vector4<f64> {
        match &self.mech {
            Mech::Rigid(p) => p.outputs().leg_lengths_m,
            Mech::Flex(f) => f.plant.leg_lengths(),
        }
    }

    /// The homing marks' outputs.
    fn marks(&self) -> [bool; 4] {
        match &self.mech {
            Mech::Rigid(p) => {
                let l = p.outputs().leg_lengths_m;
                std::array::from_fn(|i| self.legs[i].mark.state(l[i]))
            }
            Mech::Flex(f) => std::array::from_fn(|i| f.marks[i].state()),
        }
    }

    /// Sensors of leg `i` (0..=3) now, without events (in the realistic
    /// world: the drive's last sample).
    pub fn sensors(&self, i: usize) -> Sensors {
        let plant = match &self.mech {
            Mech::Rigid(p) => p,
            Mech::Flex(f) => {
                return Sensors {
                    cycle: self.cycle,
                    edges: Vec::new(),
                    ..f.last[i.min(3)].clone()
                };
            }
        };
        let out = plant.outputs();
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
        let plant = match &mut self.mech {
            Mech::Rigid(p) => p,
            Mech::Flex(f) => {
                let total_ns = period.as_nanos() as u64;
                let out = f.step(&self.legs, torques_nm, total_ns);
                self.cycle += 1;
                self.time_ns += total_ns;
                return out.map(|s| Sensors {
                    cycle: self.cycle,
                    ..s
                });
            }
        };
        let total_ns = period.as_nanos() as u64;
        let sub_ns = (self.substep.as_nanos() as u64).max(1);
        let n = total_ns.div_ceil(sub_ns).max(1);
        let h = Duration::from_nanos(total_ns / n);
        let u = Vector4::from(torques_nm);
        let mut edges: [Vec<Edge>; 4] = Default::default();
        let mut prev = plant.outputs();
        let mut t_prev = 0u64;
        for k in 0..n {
            let h_k = if k + 1 == n {
                Duration::from_nanos(total_ns - t_prev)
            } else {
                h
            };
            plant.step(&u, h_k);
            let now = plant.outputs();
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
        match &mut self.mech {
            Mech::Rigid(plant) => {
                let mut params = plant.mechanism().params().clone();
                params.dynamics.coulomb_friction_n[i] += extra_coulomb_n;
                let state = plant.state();
                **plant = Plant::new(Mechanism::new(params)?, state, NonZeroU32::MIN);
            }
            Mech::Flex(f) => {
                let max_slope = f.max_slope[i];
                let l = f.plant.leg_mut(i);
                l.coulomb_n += extra_coulomb_n;
                l.breakaway_n += extra_coulomb_n;
                l.regularisation_m_per_s = l.regularisation_m_per_s.max(stable_regularisation(
                    l.breakaway_n,
                    l.viscous_n_s_per_m,
                    max_slope,
                ));
            }
        }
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
         powered1,powered2,powered3,powered4,\
         s1_m,s2_m,s3_m,s4_m"
    }

    /// The screw-implied leg lengths of the motor angles, m: what an exact
    /// encoder measures (leg offset + lead·θ/2π), the quantity the
    /// mechanical calibration data and the calibration refer to. In the
    /// realistic world they differ from the leg lengths by the
    /// transmission's lost motion and compliance; in the ideal world they
    /// are the leg lengths.
    fn screw_lengths(&self) -> Vector4<f64> {
        match &self.mech {
            Mech::Rigid(p) => p.outputs().leg_lengths_m,
            Mech::Flex(f) => {
                let th = f.plant.state().theta;
                Vector4::from_fn(|i, _| f.plant.legs()[i].screw_length_m(th[i]))
            }
        }
    }

    /// One truth-log row for the current state and the torques that act over
    /// [cycle, cycle+1]: cycle, simulated time (s), true pose (m, m, rad), true
    /// leg lengths (m), applied torques (N·m), true leg velocities (m/s), marks
    /// (0/1), stroke status (−1 below the stroke, 0 inside, 1 above) and whether
    /// each drive was powered (connected to the plant), and the screw-implied
    /// lengths of the motor angles (m, [`World::screw_lengths`]). Numbers are printed in
    /// Rust's shortest round-trip form, so the log is exact and deterministic.
    pub fn truth_row(&self, torques_nm: [f64; 4], powered: [bool; 4]) -> String {
        let s = self.state();
        let lengths = self.leg_lengths();
        let velocities = match &self.mech {
            Mech::Rigid(p) => p.outputs().leg_velocities_m_per_s,
            Mech::Flex(f) => f.plant.leg_velocities(),
        };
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
        for v in lengths.iter() {
            let _ = write!(r, ",{v}");
        }
        for v in torques_nm {
            let _ = write!(r, ",{v}");
        }
        for v in velocities.iter() {
            let _ = write!(r, ",{v}");
        }
        for m in self.marks() {
            let _ = write!(r, ",{}", u8::from(m));
        }
        for i in 0..4 {
            let [lo, hi] = self.legs[i].stroke_m;
            let v = if lengths[i] < lo {
                -1
            } else if lengths[i] > hi {
                1
            } else {
                0
            };
            let _ = write!(r, ",{v}");
        }
        for p in powered {
            let _ = write!(r, ",{}", u8::from(p));
        }
        for v in self.screw_lengths().iter() {
            let _ = write!(r, ",{v}");
        }
        r
    }

    /// The true pose vector.
    pub fn q(&self) -> Vector3<f64> {
        self.state().q
    }
}

/// The smallest regularisation velocity of a friction law with break-away
/// force `breakaway_n` and viscous coefficient `viscous` whose slope at rest
/// stays below `max_slope` (N·s/m), m/s.
fn stable_regularisation(breakaway_n: f64, viscous: f64, max_slope: f64) -> f64 {
    let room = (max_slope - viscous).max(0.1 * max_slope);
    breakaway_n / room
}

impl Flex {
    fn new(
        cfg: &Config,
        seed: u64,
        true_params: &RobotParams,
        legs: &[LegTruth; 4],
        q: Vector3<f64>,
    ) -> Flex {
        let w = &cfg.world;
        let g = &true_params.geometry;
        let d = &true_params.dynamics;
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        rng.set_stream(3);
        let h = f64::from(w.substep_us) * 1e-6;
        let rated = d.rated_torque_nm;
        let spread =
            |rng: &mut ChaCha8Rng, half: f64| 1.0 + half * (2.0 * rng.random::<f64>() - 1.0);
        let sigma = |rng: &mut ChaCha8Rng, s: f64| (1.0 + s * normal(rng)).max(0.2);
        let mut max_slope = [0.0; 4];
        let drives: [DriveTruth; 4] = std::array::from_fn(|i| {
            let mass = w.legs.moving_mass_kg * sigma(&mut rng, w.legs.moving_mass_rel_sigma);
            let tau_i = w.current_loop.time_constant_us
                * 1e-6
                * spread(&mut rng, w.current_loop.time_constant_rel_spread);
            let kt = sigma(&mut rng, w.current_loop.torque_constant_rel_sigma);
            let ripple_phase = rng.random::<f64>() * std::f64::consts::TAU;
            let cogging_phase = rng.random::<f64>() * std::f64::consts::TAU;
            let stiffness = w.transmission.stiffness_n_per_um
                * 1e6
                * sigma(&mut rng, w.transmission.stiffness_rel_sigma);
            let backlash = w.transmission.backlash_um
                * 1e-6
                * spread(&mut rng, w.transmission.backlash_rel_spread);
            let pitch_phase = rng.random::<f64>() * std::f64::consts::TAU;
            let apply = (rng.random::<f64>() * f64::from(w.timing.rpdo_apply_delay_max_us)).round()
                as u64
                * 1000;
            let lead = (rng.random::<f64>() * f64::from(w.timing.tpdo_sample_lead_max_us)).round()
                as u64
                * 1000;
            let lead_m = g.screw_lead_m;
            let eta = d.screw_efficiency;
            let j_r = d.rotor_inertia_kg_m2[i];
            // the motor as a linear mass at the nut: J_r (2π/h)² η
            let m_lin = j_r * (std::f64::consts::TAU / lead_m).powi(2) * eta;
            // RK4 is stable for λh up to 2.8 on the real axis; keep 1.5
            max_slope[i] = 1.5 * m_lin / h;
            let coulomb = d.coulomb_friction_n[i];
            let breakaway = coulomb * w.friction.breakaway_ratio;
            let viscous = d.viscous_friction_n_s_per_m[i];
            DriveTruth {
                physics: LegPhysics {
                    base_anchor_m: g.base_anchors_m[i],
                    platform_anchor_m: g.platform_anchors_m[i],
                    leg_offset_m: g.leg_offset_m[i],
                    lead_m,
                    efficiency: eta,
                    rotor_inertia_kg_m2: j_r,
                    torque_constant_ratio: kt,
                    current_loop_s: tau_i,
                    ripple: (
                        w.current_loop.ripple_rel_torque,
                        w.current_loop.ripple_per_rev,
                        ripple_phase,
                    ),
                    cogging: (
                        w.current_loop.cogging_rel_rated * rated,
                        w.current_loop.cogging_per_rev,
                        cogging_phase,
                    ),
                    stiffness_n_per_m: stiffness,
                    damping_n_s_per_m: 2.0
                        * w.transmission.damping_ratio
                        * (stiffness * m_lin).sqrt(),
                    backlash_m: backlash,
                    viscous_n_s_per_m: viscous,
                    coulomb_n: coulomb,
                    breakaway_n: breakaway,
                    stribeck_m_per_s: w.friction.stribeck_velocity_m_per_s,
                    regularisation_m_per_s: w
                        .friction
                        .regularisation_m_per_s
                        .max(stable_regularisation(breakaway, viscous, max_slope[i])),
                    friction_ripple: (w.friction.pitch_ripple_rel, pitch_phase),
                    moving_mass_kg: mass,
                    moving_mass_offset_m: w.legs.moving_mass_offset_m,
                },
                rpdo_apply_delay_ns: apply,
                tpdo_sample_lead_ns: lead,
            }
        });
        let plant = FlexPlant::at_rest(
            std::array::from_fn(|i| drives[i].physics),
            PlatformPhysics {
                mass_kg: d.platform_mass_kg,
                inertia_kg_m2: d.platform_inertia_kg_m2,
            },
            q,
        );
        let mut noise = ChaCha8Rng::seed_from_u64(seed);
        noise.set_stream(4);
        let l = plant.leg_lengths();
        let theta = plant.state().theta;
        let marks: [MarkSwitch; 4] = std::array::from_fn(|i| {
            MarkSwitch::new(
                legs[i].mark.edge_length_m,
                w.marks.hysteresis_m,
                w.marks.repeatability_sigma_m,
                l[i],
                &mut || normal(&mut noise),
            )
        });
        let cpr = d.encoder_counts_per_rev;
        let sample_s = f64::from(w.encoder.velocity_sample_us) * 1e-6;
        let velocity = std::array::from_fn(|i| {
            CountVelocity::new(cpr, sample_s, w.encoder.velocity_filter_us * 1e-6, theta[i])
        });
        let last = std::array::from_fn(|i| Sensors {
            cycle: 0,
            motor_angle_rad: theta[i],
            motor_velocity_rad_s: 0.0,
            mark: marks[i].state(),
            limit_negative: l[i] < legs[i].stroke_m[0],
            limit_positive: l[i] > legs[i].stroke_m[1],
            edges: Vec::new(),
        });
        Flex {
            plant,
            drives,
            marks,
            velocity,
            held: Vector4::zeros(),
            latch_delay_s: w.marks.touch_probe_delay_us * 1e-6,
            index_sigma_rad: w.marks.index_repeatability_sigma_counts * std::f64::consts::TAU
                / f64::from(cpr),
            velocity_sample_ns: u64::from(w.encoder.velocity_sample_us) * 1000,
            substep_ns: u64::from(w.substep_us) * 1000,
            pending: Default::default(),
            last,
            noise,
            events: Vec::new(),
            max_slope,
        }
    }

    /// One cycle of `total_ns`: each drive's new command from its apply
    /// instant on, the sensor events in between, each drive's sample at its
    /// instant before the cycle's end.
    fn step(&mut self, legs: &[LegTruth; 4], torques_nm: [f64; 4], total_ns: u64) -> [Sensors; 4] {
        let new = Vector4::from(torques_nm).map(|v| if v.is_finite() { v } else { 0.0 });
        // the event instants: sub-steps, velocity samples, apply and sample instants
        let mut events = std::mem::take(&mut self.events);
        events.clear();
        let mut t = self.substep_ns.max(1);
        while t < total_ns {
            events.push(t);
            t += self.substep_ns.max(1);
        }
        let mut t = self.velocity_sample_ns.max(1);
        while t <= total_ns {
            events.push(t);
            t += self.velocity_sample_ns.max(1);
        }
        for d in &self.drives {
            if d.rpdo_apply_delay_ns > 0 && d.rpdo_apply_delay_ns < total_ns {
                events.push(d.rpdo_apply_delay_ns);
            }
            events.push(d.sample_at_ns(total_ns));
        }
        events.push(total_ns);
        events.sort_unstable();
        events.dedup();

        let mut edges: [Vec<Edge>; 4] =
            std::array::from_fn(|i| std::mem::take(&mut self.pending[i]));
        let mut out: [Option<Sensors>; 4] = Default::default();
        let mut t0 = 0u64;
        for &t1 in &events {
            let h = (t1 - t0) as f64 * 1e-9;
            let cmd = Vector4::from_fn(|i, _| {
                if t0 >= self.drives[i].rpdo_apply_delay_ns {
                    new[i]
                } else {
                    self.held[i]
                }
            });
            let l0 = self.plant.leg_lengths();
            let th0 = self.plant.state().theta;
            self.plant.step(&cmd, h);
            let l1 = self.plant.leg_lengths();
            let th1 = self.plant.state().theta;
            for i in 0..4 {
                let sample_at = self.drives[i].sample_at_ns(total_ns);
                let rate = if h > 0.0 { (th1[i] - th0[i]) / h } else { 0.0 };
                let noise = &mut self.noise;
                let mut found: Vec<(u64, Edge)> = Vec::new();
                if let Some((kind, s)) = self.marks[i].update(l0[i], l1[i], &mut || normal(noise)) {
                    let at = t0 + ((t1 - t0) as f64 * s).round() as u64;
                    let angle = th0[i] + s * (th1[i] - th0[i]) + rate * self.latch_delay_s;
                    found.push((
                        at,
                        Edge {
                            kind,
                            offset_ns: at,
                            angle_rad: angle,
                        },
                    ));
                }
                let kind = if th1[i] > th0[i] {
                    EdgeKind::IndexPositive
                } else {
                    EdgeKind::IndexNegative
                };
                for a in sensor::index_crossings(th0[i], th1[i], legs[i].index_phase_rad) {
                    let at = sensor::crossing_instant_ns(th0[i], th1[i], t0, t1, a);
                    let angle = a
                        + self.index_sigma_rad * normal(&mut self.noise)
                        + rate * self.latch_delay_s;
                    found.push((
                        at,
                        Edge {
                            kind,
                            offset_ns: at,
                            angle_rad: angle,
                        },
                    ));
                }
                found.sort_by_key(|(at, _)| *at);
                for (at, e) in found {
                    if at <= sample_at {
                        edges[i].push(e);
                    } else {
                        self.pending[i].push(e);
                    }
                }
            }
            if t1 % self.velocity_sample_ns.max(1) == 0 {
                for i in 0..4 {
                    self.velocity[i].sample(th1[i]);
                }
            }
            for i in 0..4 {
                let sample_at = self.drives[i].sample_at_ns(total_ns);
                if t1 == sample_at {
                    self.last[i] = Sensors {
                        cycle: 0,
                        motor_angle_rad: th1[i],
                        motor_velocity_rad_s: self.velocity[i].rad_per_s(),
                        mark: self.marks[i].state(),
                        limit_negative: l1[i] < legs[i].stroke_m[0],
                        limit_positive: l1[i] > legs[i].stroke_m[1],
                        edges: Vec::new(),
                    };
                    out[i] = Some(Sensors {
                        edges: std::mem::take(&mut edges[i]),
                        ..self.last[i].clone()
                    });
                }
            }
            t0 = t1;
        }
        self.events = events;
        self.held = new;
        std::array::from_fn(|i| out[i].take().unwrap_or_else(|| self.last[i].clone()))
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
        // the ideal world: the rigid model's smooth friction law
        let cfg = Config::default_config().ideal();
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
        // the ideal world: exact index angles
        let mut w = World::new(
            &Config::default_config().ideal(),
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

    fn centre() -> InitialPose {
        InitialPose::At(Pose {
            x_m: 0.0,
            y_m: 0.0,
            phi_rad: 0.0,
        })
    }

    /// The realistic world: the same seed and torques give the same sensors;
    /// the index pulses scatter around their exact angles by the
    /// repeatability and the latch delay; the encoder is not the leg.
    #[test]
    fn the_realistic_world_is_reproducible_and_its_sensors_are_not_exact() {
        let cfg = Config::default_config();
        assert!(!cfg.world.ideal);
        let mut a = World::new(&cfg, 3, centre()).unwrap();
        let mut b = World::new(&cfg, 3, centre()).unwrap();
        assert_eq!(a.kind(), "realistic");
        let cpr = f64::from(a.true_params().dynamics.encoder_counts_per_rev);
        let count = std::f64::consts::TAU / cpr;
        let phase = a.leg(0).index_phase_rad;
        let mut worst_index: f64 = 0.0;
        let mut n_index = 0;
        let mut worst_gap: f64 = 0.0;
        // a velocity loop on the reported velocities: 30 rad/s ≈ 48 mm/s
        let dir = [-1.0, 1.0, 1.0, -1.0];
        let mut tau = [0.0; 4];
        for _ in 0..1000 {
            let sa = a.step(tau, Duration::from_millis(2));
            let sb = b.step(tau, Duration::from_millis(2));
            assert_eq!(sa, sb);
            tau = std::array::from_fn(|i| {
                (0.01 * (30.0 * dir[i] - sa[i].motor_velocity_rad_s)).clamp(-0.5, 0.5)
            });
            for e in sa[0].edges.iter().filter(|e| !e.kind.is_mark()) {
                let k = ((e.angle_rad - phase) / std::f64::consts::TAU).round();
                let off = e.angle_rad - (phase + k * std::f64::consts::TAU);
                worst_index = worst_index.max(off.abs());
                n_index += 1;
            }
            // the screw-implied length of the encoder's angle against the leg
            let leg = a.leg(0);
            let l = a.truth_row([0.0; 4], [true; 4]);
            let l1: f64 = l.split(',').nth(5).unwrap().parse().unwrap();
            let implied = leg.screw.length_m(a.sensors(0).motor_angle_rad);
            worst_gap = worst_gap.max((implied - l1).abs());
        }
        println!(
            "{n_index} index pulses, worst {:.2} counts from the exact angle; encoder vs leg up to {:.2} µm",
            worst_index / count,
            worst_gap * 1e6
        );
        assert!(n_index >= 5);
        // σ 0.2 count; the 20 µs latch at about 30 rad/s adds 0.8 count
        assert!(
            worst_index > 0.0 && worst_index < 2.5 * count,
            "{worst_index}"
        );
        // backlash, deflection and the sample lead (≤ 125 µs at 48 mm/s):
        // more than a count, less than 0.03 mm
        assert!(worst_gap > 1e-6 && worst_gap < 3e-5, "{worst_gap}");
    }

    /// The reported velocity is quantised count differences: at rest it is
    /// exactly zero, while moving it is within a few per cent of the truth.
    #[test]
    fn the_realistic_velocity_is_quantised() {
        let cfg = Config::default_config();
        let mut w = World::new(&cfg, 4, centre()).unwrap();
        for _ in 0..10 {
            let s = w.step([0.0; 4], Duration::from_millis(2));
            assert_eq!(s[0].motor_velocity_rad_s, 0.0);
        }
        let mut s = w.step([0.0; 4], Duration::from_millis(2));
        for _ in 0..200 {
            s = w.step([-0.4, 0.4, 0.4, -0.4], Duration::from_millis(2));
        }
        let lead = w.leg(0).screw.lead_m;
        let ld: f64 = w
            .truth_row([0.0; 4], [true; 4])
            .split(',')
            .nth(13)
            .unwrap()
            .parse()
            .unwrap();
        let truth = ld * std::f64::consts::TAU / lead;
        let q = std::f64::consts::TAU / 8192.0 / 125e-6;
        let k = s[0].motor_velocity_rad_s / q;
        println!(
            "reported {:.3} rad/s, true {truth:.3} rad/s ({k:.3} counts per sample)",
            s[0].motor_velocity_rad_s
        );
        assert!(truth.abs() > 5.0 * q);
        assert!((s[0].motor_velocity_rad_s - truth).abs() < 0.05 * truth.abs() + q);
    }

    /// A 1000 N jam in the realistic world stays stable (the friction's
    /// regularisation is raised for the sub-step) and holds the leg.
    #[test]
    fn a_jam_in_the_realistic_world_is_stable() {
        let cfg = Config::default_config();
        let mut w = World::new(&cfg, 5, centre()).unwrap();
        w.jam(1, Jam::MAX_FORCE_N).unwrap();
        let mut peak: f64 = 0.0;
        for _ in 0..500 {
            let s = w.step([0.5, 0.0, 0.0, 0.0], Duration::from_millis(2));
            peak = peak.max(s[0].motor_velocity_rad_s.abs());
            assert!(s[0].motor_angle_rad.is_finite());
        }
        println!("jammed leg under 0.5 N·m: peak {peak:.3} rad/s");
        assert!(peak < 5.0, "{peak}");
    }

    /// The ideal world is the rigid model: a truth log row of seed 7 equals
    /// the robot crate's plant integrated alone.
    #[test]
    fn the_ideal_world_is_the_rigid_model() {
        let cfg = Config::default_config().ideal();
        let mut w = World::new(&cfg, 7, centre()).unwrap();
        assert_eq!(w.kind(), "ideal");
        let m = Mechanism::new(w.true_params().clone()).unwrap();
        let mut p = Plant::new(
            m,
            State::at_rest(Vector3::zeros()),
            NonZeroU32::new(8).unwrap(),
        );
        for _ in 0..50 {
            w.step([0.3, -0.2, 0.1, 0.0], Duration::from_millis(2));
            p.step(&Vector4::new(0.3, -0.2, 0.1, 0.0), Duration::from_millis(2));
        }
        assert!((w.q() - p.state().q).norm() < 1e-12);
        let s = w.sensors(0);
        assert_eq!(
            s.motor_velocity_rad_s,
            p.outputs().motor_velocities_rad_per_s[0]
        );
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

    /// The truth log's screw-implied lengths (what an exact encoder
    /// measures) are the leg lengths in the ideal world, and differ from
    /// them by the lost motion in the realistic one: after a push one way
    /// and then the other, by about the backlash.
    #[test]
    fn the_truth_log_has_the_motor_side_lengths() {
        let col = |row: &str, name: &str| -> f64 {
            let i = World::truth_header()
                .split(',')
                .position(|h| h == name)
                .unwrap();
            row.split(',').nth(i).unwrap().parse().unwrap()
        };
        let mut ideal = World::new(&Config::default_config().ideal(), 7, centre()).unwrap();
        let mut real = World::new(&Config::default_config(), 7, centre()).unwrap();
        let mut gap = [0.0f64; 2];
        for (k, t) in [0.3, -0.3].into_iter().enumerate() {
            for _ in 0..100 {
                ideal.step([t, 0.0, 0.0, 0.0], Duration::from_millis(2));
                real.step([t, 0.0, 0.0, 0.0], Duration::from_millis(2));
            }
            let r = ideal.truth_row([0.0; 4], [true; 4]);
            assert!((col(&r, "s1_m") - col(&r, "l1_m")).abs() < 1e-12, "{r}");
            let r = real.truth_row([0.0; 4], [true; 4]);
            gap[k] = col(&r, "s1_m") - col(&r, "l1_m");
        }
        let backlash = real.drive_truth().unwrap()[0].physics.backlash_m;
        let swing = (gap[0] - gap[1]).abs();
        println!("s - l after +/- pushes: {gap:?} m, backlash {backlash} m");
        assert!(
            swing > 0.5 * backlash && swing < 3.0 * backlash,
            "{swing} vs {backlash}"
        );
    }
}
