//! An in-process world for the sequencer's unit tests: the robot crate's RK4
//! plant with perturbed ("true") parameters and a sensor model that follows
//! drive-sim's definitions (`drive-sim/src/sensor.rs`): counts
//! floor(cpr·(θ − θ₀)/2π) with θ = 2πl/h, an index pulse at θ ≡ φᵢ (mod 2π),
//! the mark "1" above edge = true home length + mounting error, touch probes
//! latching the exact count of an edge, and the mechanical calibration data =
//! the first index pulse below the edge plus a measurement error. A torque
//! computed from the sample of cycle k acts over [k+1, k+2] (one period of
//! transport delay).

use std::f64::consts::TAU;
use std::num::NonZeroU32;
use std::time::Duration;

use nalgebra::{Vector3, Vector4};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use protocol::process_data::{Probe, TouchProbeFunction, TouchProbeStatus};

use crate::config::{CalibrationDatum, Config};
use crate::sequence::probe::Latch;
use crate::sequence::{
    DRIVES, DriveSample, Inputs, Outputs, Plan, Sequencer, Status, TrackingSetup,
};

/// Truth for evaluation.
#[derive(Debug, Clone)]
pub struct World {
    pub plant: robot::Plant,
    pub lead_m: f64,
    pub cpr: u32,
    pub theta0: [f64; DRIVES],
    pub phase: [f64; DRIVES],
    pub edge_m: [f64; DRIVES],
    pub reference_m: [f64; DRIVES],
    pub reference_error_m: [f64; DRIVES],
    probe_fn: [u16; DRIVES],
    probe_status: [u16; DRIVES],
    probe_values: [[i32; 4]; DRIVES],
    pending_torque: Vector4<f64>,
    pending_probe: [u16; DRIVES],
    pub limit_hit: bool,
    /// The true pose when the sequencer reported the verification finished
    /// (set by [`run`]).
    pub verification_end_q: Option<Vector3<f64>>,
}

fn normal(rng: &mut ChaCha8Rng) -> f64 {
    let u1 = 1.0 - rng.random::<f64>();
    let u2 = rng.random::<f64>();
    (-2.0 * u1.ln()).sqrt() * (TAU * u2).cos()
}

impl World {
    pub fn new(cfg: &Config, seed: u64, start: Vector3<f64>) -> World {
        let nominal = cfg.robot.clone();
        let true_params = nominal.perturbed(seed, &robot::Perturbation::default());
        let truth = robot::Mechanism::new(true_params).expect("perturbed defaults are valid");
        let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0x5eed);
        let lead_m = cfg.robot.geometry.screw_lead_m;
        let cpr = cfg.robot.dynamics.encoder_counts_per_rev;
        let home_l = truth.leg_lengths(&truth.home());
        let start_l = truth.leg_lengths(&start);
        let mut w = World {
            plant: robot::Plant::new(
                truth.clone(),
                robot::State::at_rest(start),
                NonZeroU32::new(2).expect("2 > 0"),
            ),
            lead_m,
            cpr,
            theta0: [0.0; DRIVES],
            phase: [0.0; DRIVES],
            edge_m: [0.0; DRIVES],
            reference_m: [0.0; DRIVES],
            reference_error_m: [0.0; DRIVES],
            probe_fn: [0; DRIVES],
            probe_status: [0; DRIVES],
            probe_values: [[0; 4]; DRIVES],
            pending_torque: Vector4::zeros(),
            pending_probe: [0; DRIVES],
            limit_hit: false,
            verification_end_q: None,
        };
        for i in 0..DRIVES {
            w.theta0[i] = TAU * start_l[i] / lead_m;
            w.phase[i] = rng.random::<f64>() * TAU;
            w.edge_m[i] = home_l[i] + 0.0005 * normal(&mut rng);
            let edge_angle = TAU * w.edge_m[i] / lead_m;
            let n = ((edge_angle - w.phase[i]) / TAU).ceil() - 1.0;
            let mut a = w.phase[i] + TAU * n;
            if a >= edge_angle {
                a -= TAU;
            }
            let r = a * lead_m / TAU;
            w.reference_error_m[i] = 2e-6 * normal(&mut rng);
            w.reference_m[i] = r + w.reference_error_m[i];
        }
        w
    }

    pub fn calibration_data(&self, cfg: &Config) -> Vec<CalibrationDatum> {
        (0..DRIVES)
            .map(|i| CalibrationDatum {
                node: cfg.bus.node_ids[i],
                reference_index_length_m: self.reference_m[i],
            })
            .collect()
    }

    fn angle(&self, l: f64) -> f64 {
        TAU * l / self.lead_m
    }

    pub fn counts_at(&self, i: usize, l: f64) -> i64 {
        let c = (self.angle(l) - self.theta0[i]) * f64::from(self.cpr) / TAU;
        let r = c.round();
        if (c - r).abs() < 1e-9 {
            r as i64
        } else {
            c.floor() as i64
        }
    }

    /// The sample at the current state.
    pub fn sample(&self, cycle: u64) -> Inputs {
        let out = self.plant.outputs();
        let mut drives = [DriveSample::default(); DRIVES];
        for i in 0..DRIVES {
            let l = out.leg_lengths_m[i];
            let mark = l > self.edge_m[i];
            let v = out.leg_velocities_m_per_s[i] / self.lead_m * f64::from(self.cpr);
            let mut values = [None; 4];
            for (v, latch) in values.iter_mut().zip(Latch::ALL) {
                if self.probe_status[i] & latch.status_bit() != 0 {
                    *v = Some(self.probe_values[i][latch as usize]);
                }
            }
            let level = TouchProbeStatus::P1_INPUT_LEVEL | TouchProbeStatus::P2_INPUT_LEVEL;
            drives[i] = DriveSample {
                position_counts: self.counts_at(i, l) as i32,
                velocity_counts_per_s: v.round() as i32,
                statusword: 0x1237,
                digital_inputs: if mark { 0b100 } else { 0 },
                probe_status: self.probe_status[i] | if mark { level } else { 0 },
                probe_values: values,
            };
        }
        Inputs { cycle, drives }
    }

    /// Write 0x60B8 of drive `i`: a probe switched off clears its status, one
    /// switched on clears its stored edges.
    fn set_probe(&mut self, i: usize, f: u16) {
        let (old, new) = (TouchProbeFunction(self.probe_fn[i]), TouchProbeFunction(f));
        for p in Probe::ALL {
            let enabled = TouchProbeStatus::ENABLED << p.shift();
            let stored =
                TouchProbeStatus::stored_bit(p, true) | TouchProbeStatus::stored_bit(p, false);
            if !new.is_enabled(p) {
                self.probe_status[i] &= !(enabled | stored);
                continue;
            }
            self.probe_status[i] |= enabled;
            if !old.is_enabled(p) {
                self.probe_status[i] &= !stored;
            }
        }
        self.probe_fn[i] = f;
    }

    fn edge(&mut self, i: usize, mark_edge: Option<bool>, index: bool, count: i32) {
        let f = TouchProbeFunction(self.probe_fn[i]);
        for p in Probe::ALL {
            if !f.is_enabled(p) {
                continue;
            }
            let src_index = f.triggers_on_zero_impulse(p);
            let (pos, neg) = match (src_index, mark_edge, index) {
                (false, Some(true), _) => (true, false),
                (false, Some(false), _) => (false, true),
                (true, _, true) => (true, true),
                _ => (false, false),
            };
            let st = &mut self.probe_status[i];
            let (pos_bit, neg_bit) = (
                TouchProbeStatus::stored_bit(p, true),
                TouchProbeStatus::stored_bit(p, false),
            );
            if pos && f.samples_positive_edge(p) && *st & pos_bit == 0 {
                self.probe_values[i][2 * p.index()] = count;
                *st |= pos_bit;
            }
            if neg && f.samples_negative_edge(p) && *st & neg_bit == 0 {
                self.probe_values[i][2 * p.index() + 1] = count;
                *st |= neg_bit;
            }
        }
    }

    /// Apply this cycle's outputs (effective from the next SYNC) and advance one period.
    pub fn advance(&mut self, out: &Outputs, period: Duration) {
        let before = self.plant.outputs().leg_lengths_m;
        let torque = self.pending_torque;
        let probe = self.pending_probe;
        for (i, f) in probe.iter().enumerate() {
            self.set_probe(i, *f);
        }
        // Fine sub-steps so that edges are latched at their exact count.
        let n = 4;
        let mut prev = before;
        for _ in 0..n {
            let r = self.plant.step(&torque, period / n);
            if r.stroke.iter().any(Option::is_some) {
                self.limit_hit = true;
            }
            let now = r.outputs.leg_lengths_m;
            for i in 0..DRIVES {
                let (a, b) = (prev[i], now[i]);
                if (a > self.edge_m[i]) != (b > self.edge_m[i]) {
                    let c = self.counts_at(i, self.edge_m[i]) as i32;
                    self.edge(i, Some(b > self.edge_m[i]), false, c);
                }
                let (ta, tb) = (self.angle(a), self.angle(b));
                let (lo, hi) = if ta < tb { (ta, tb) } else { (tb, ta) };
                let k = ((lo - self.phase[i]) / TAU).floor() + 1.0;
                let x = self.phase[i] + TAU * k;
                if x > lo && x <= hi {
                    let c = self.counts_at(i, x * self.lead_m / TAU) as i32;
                    self.edge(i, None, true, c);
                }
            }
            prev = now;
        }
        self.pending_torque = Vector4::from(out.torque_nm);
        self.pending_probe = out.probe_function;
    }

    pub fn true_lengths(&self) -> Vector4<f64> {
        self.plant.outputs().leg_lengths_m
    }
}

/// Run a plan to its end; returns the sequencer, the world and the status.
/// `setup` is the tracking set-up of a tracking plan (`None`: no tracking).
pub fn run(
    cfg: &Config,
    plan: Plan,
    setup: Option<TrackingSetup>,
    seed: u64,
    start: Vector3<f64>,
    max_cycles: u64,
) -> (Sequencer, World, Status) {
    let mut world = World::new(cfg, seed, start);
    let mut cfg = cfg.clone();
    cfg.calibration_data = world.calibration_data(&cfg);
    let period = cfg.bus.sync_period();
    let mut seq = Sequencer::with_tracking(plan, cfg, setup).expect("valid model");
    let mut out = Outputs::default();
    let mut status = Status::Running;
    for k in 0..max_cycles {
        let inp = world.sample(k);
        status = seq.step(&inp, &mut out);
        if world.verification_end_q.is_none() && seq.results().verification.is_some() {
            world.verification_end_q = Some(world.plant.state().q);
        }
        if status != Status::Running {
            break;
        }
        world.advance(&out, period);
    }
    (seq, world, status)
}

/// A random start pose inside 90 % of the workspace.
pub fn random_pose(cfg: &Config, seed: u64) -> Vector3<f64> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed.wrapping_mul(0x9e37_79b9));
    let w = &cfg.robot.geometry.workspace;
    let pick = |r: [f64; 2], rng: &mut ChaCha8Rng| {
        let c = 0.5 * (r[0] + r[1]);
        c + 0.9 * (rng.random::<f64>() - 0.5) * (r[1] - r[0])
    };
    Vector3::new(
        pick(w.x_range_m, &mut rng),
        pick(w.y_range_m, &mut rng),
        pick(w.phi_range_rad, &mut rng),
    )
}
