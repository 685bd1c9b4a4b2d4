//! The drive's sensor model, as pure functions: incremental encoder, index
//! pulse, binary homing mark, limit switches and the CiA 402 touch probe.
//!
//! Conventions (documented here once):
//! - The plant reports the *screw angle* θ of each motor, in radians, with
//!   l = l₀ + h·θ/2π (l the true leg length, l₀ the robot crate's leg offset,
//!   h the screw lead): θ grows as the leg lengthens. This absolute angle never leaves the simulator; a drive turns
//!   it into incremental counts relative to the angle it saw at power-on.
//! - Encoder counts: `floor(cpr · (θ − θ_power_on) / 2π)`, so the count is 0 at
//!   power-on wherever the robot stands.
//! - Index pulse: one per motor revolution, at every θ ≡ φ (mod 2π), φ a seeded
//!   per-drive angle in [0, 2π).
//! - Homing mark: reads `true` ("1") while the leg is *longer* than its edge
//!   length l_mark = true home length + mounting error, `false` ("0") while
//!   shorter. Lengthening across the edge is a rising edge, shortening a
//!   falling edge. On 0x60FD the mark is bit 2 (home switch); with the
//!   mark active on the positive side it is a "positive home switch" in
//!   CiA 402 homing terms (methods 19/20).
//!
//! What it does not do: integrate motion (the plant does) or talk CAN.

use protocol::process_data::{Probe, TouchProbeFunction, TouchProbeStatus};
use serde::{Deserialize, Serialize};
use std::f64::consts::TAU;

/// A leg's screw: l = l₀ + h·θ/2π.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Screw {
    /// Leg length at θ = 0, m.
    pub offset_m: f64,
    /// Lead h, m per revolution.
    pub lead_m: f64,
}

impl Screw {
    /// Screw angle (rad) of a leg length (m).
    pub fn angle_rad(&self, length_m: f64) -> f64 {
        TAU * (length_m - self.offset_m) / self.lead_m
    }

    /// Leg length (m) of a screw angle (rad).
    pub fn length_m(&self, angle_rad: f64) -> f64 {
        self.offset_m + angle_rad * self.lead_m / TAU
    }
}

/// An incremental encoder on the motor shaft.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Encoder {
    /// Counts per motor revolution (after quadrature), e.g. 8192.
    pub counts_per_rev: u32,
    /// Screw angle at power-on, where the count is 0.
    pub power_on_angle_rad: f64,
}

impl Encoder {
    /// The raw incremental count at screw angle `angle_rad`.
    pub fn counts(&self, angle_rad: f64) -> i64 {
        let c = (angle_rad - self.power_on_angle_rad) * f64::from(self.counts_per_rev) / TAU;
        // Snap values within a few ulps of an integer so that an angle computed
        // as "exactly k counts" does not fall to k−1 by rounding.
        let r = c.round();
        if (c - r).abs() < 1e-9 {
            r as i64
        } else {
            c.floor() as i64
        }
    }

    /// Velocity in counts per second for a screw angular velocity.
    pub fn counts_per_s(&self, velocity_rad_s: f64) -> f64 {
        velocity_rad_s * f64::from(self.counts_per_rev) / TAU
    }
}

/// What crossed a sensor during one interval.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub enum EdgeKind {
    /// The homing mark went 0 → 1 (leg lengthening across its edge).
    MarkRising,
    /// The homing mark went 1 → 0 (leg shortening across its edge).
    MarkFalling,
    /// The encoder's zero (index) impulse, moving in +θ.
    IndexPositive,
    /// The encoder's zero (index) impulse, moving in −θ.
    IndexNegative,
}

impl EdgeKind {
    /// True for the homing mark's edges (touch-probe input source).
    pub fn is_mark(self) -> bool {
        matches!(self, EdgeKind::MarkRising | EdgeKind::MarkFalling)
    }
}

/// One sensor event inside a cycle: what, when and at which screw angle.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Edge {
    /// What crossed.
    pub kind: EdgeKind,
    /// Nanoseconds from the start of the cycle's interval.
    pub offset_ns: u64,
    /// The exact screw angle of the crossing, rad.
    pub angle_rad: f64,
}

/// Index pulses between two screw angles of one sub-step: every angle
/// φ + 2πn strictly after `from` and at or before `to` (either direction).
/// Returns the crossing angles in the order they are passed.
pub fn index_crossings(from_rad: f64, to_rad: f64, phase_rad: f64) -> Vec<f64> {
    let mut out = Vec::new();
    if from_rad == to_rad || !from_rad.is_finite() || !to_rad.is_finite() {
        return out;
    }
    if to_rad > from_rad {
        // smallest n with φ + 2πn > from
        let mut n = ((from_rad - phase_rad) / TAU).floor() + 1.0;
        loop {
            let a = phase_rad + TAU * n;
            if a > to_rad || out.len() > 1_000 {
                break;
            }
            if a > from_rad {
                out.push(a);
            }
            n += 1.0;
        }
    } else {
        // largest n with φ + 2πn < from
        let mut n = ((from_rad - phase_rad) / TAU).ceil() - 1.0;
        loop {
            let a = phase_rad + TAU * n;
            if a < to_rad || out.len() > 1_000 {
                break;
            }
            if a < from_rad {
                out.push(a);
            }
            n -= 1.0;
        }
    }
    out
}

/// The homing mark of one leg.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct HomingMark {
    /// Leg length of the mark's edge, m (true home length + mounting error).
    pub edge_length_m: f64,
}

impl HomingMark {
    /// The mark's reading at a leg length: `true` above the edge.
    pub fn state(&self, length_m: f64) -> bool {
        length_m > self.edge_length_m
    }

    /// The edge crossed when the leg moves from `from_m` to `to_m`, if any.
    pub fn crossing(&self, from_m: f64, to_m: f64) -> Option<EdgeKind> {
        match (self.state(from_m), self.state(to_m)) {
            (false, true) => Some(EdgeKind::MarkRising),
            (true, false) => Some(EdgeKind::MarkFalling),
            _ => None,
        }
    }
}

/// A homing mark as a real switch: hysteresis around its mounting point and a
/// repeatability error drawn anew after every switching (the next threshold
/// is `centre ± hysteresis/2 + σ·N(0,1)`). Datasheets of inductive and
/// optical position switches give a hysteresis of 1–2 % of the switching
/// distance and a repeatability of a few µm; the defaults are in
/// `config/default.toml` `[world.marks]`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MarkSwitch {
    /// Leg length at the middle of the hysteresis band, m.
    pub centre_m: f64,
    /// Width of the hysteresis band, m.
    pub hysteresis_m: f64,
    /// Repeatability (standard deviation of each switching point), m.
    pub sigma_m: f64,
    on: bool,
    on_at_m: f64,
    off_at_m: f64,
}

impl MarkSwitch {
    /// A switch reading what a leg of length `length_m` shows at power-on;
    /// `normal` draws the repeatability errors (one standard normal a call).
    pub fn new(
        centre_m: f64,
        hysteresis_m: f64,
        sigma_m: f64,
        length_m: f64,
        normal: &mut impl FnMut() -> f64,
    ) -> MarkSwitch {
        let mut m = MarkSwitch {
            centre_m,
            hysteresis_m,
            sigma_m,
            on: length_m > centre_m,
            on_at_m: 0.0,
            off_at_m: 0.0,
        };
        m.draw(normal);
        m
    }

    fn draw(&mut self, normal: &mut impl FnMut() -> f64) {
        let h = 0.5 * self.hysteresis_m;
        if self.on {
            self.off_at_m = self.centre_m - h + self.sigma_m * normal();
        } else {
            self.on_at_m = self.centre_m + h + self.sigma_m * normal();
        }
    }

    /// The switch's output.
    pub fn state(&self) -> bool {
        self.on
    }

    /// The leg length at which the output will change next, m.
    pub fn next_threshold_m(&self) -> f64 {
        if self.on { self.off_at_m } else { self.on_at_m }
    }

    /// The leg moves from `from_m` to `to_m` (one short interval): the edge
    /// it switches, with the fraction of the interval at which it did.
    pub fn update(
        &mut self,
        from_m: f64,
        to_m: f64,
        normal: &mut impl FnMut() -> f64,
    ) -> Option<(EdgeKind, f64)> {
        let at = self.next_threshold_m();
        let crossed = if self.on { to_m < at } else { to_m > at };
        if !crossed {
            return None;
        }
        let s = if to_m == from_m {
            1.0
        } else {
            ((at - from_m) / (to_m - from_m)).clamp(0.0, 1.0)
        };
        self.on = !self.on;
        self.draw(normal);
        Some((
            if self.on {
                EdgeKind::MarkRising
            } else {
                EdgeKind::MarkFalling
            },
            s,
        ))
    }
}

/// The velocity a drive reports (0x606C): the difference of encoder counts
/// over its sampling period, low-pass filtered (first order, exact
/// discretisation), as real servo drives compute it. The counts are the
/// encoder's absolute line count ⌊cpr·θ/2π⌋, so the quantisation falls where
/// the encoder's lines are, wherever the drive's count started.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CountVelocity {
    counts_per_rev: u32,
    sample_s: f64,
    alpha: f64,
    last_count: i64,
    filtered_counts_per_s: f64,
}

impl CountVelocity {
    /// At rest at angle `angle_rad`, sampling every `sample_s` seconds through
    /// a filter of time constant `filter_s` (0: no filter).
    pub fn new(counts_per_rev: u32, sample_s: f64, filter_s: f64, angle_rad: f64) -> Self {
        let alpha = if filter_s > 0.0 {
            1.0 - (-sample_s / filter_s).exp()
        } else {
            1.0
        };
        CountVelocity {
            counts_per_rev,
            sample_s,
            alpha,
            last_count: line_count(angle_rad, counts_per_rev),
            filtered_counts_per_s: 0.0,
        }
    }

    /// One sample at angle `angle_rad`.
    pub fn sample(&mut self, angle_rad: f64) {
        let c = line_count(angle_rad, self.counts_per_rev);
        let raw = (c - self.last_count) as f64 / self.sample_s;
        self.last_count = c;
        self.filtered_counts_per_s += self.alpha * (raw - self.filtered_counts_per_s);
    }

    /// The filtered velocity, rad/s.
    pub fn rad_per_s(&self) -> f64 {
        self.filtered_counts_per_s * TAU / f64::from(self.counts_per_rev)
    }
}

fn line_count(angle_rad: f64, counts_per_rev: u32) -> i64 {
    let c = (angle_rad * f64::from(counts_per_rev) / TAU).floor();
    if c.is_finite() {
        c.clamp(i64::MIN as f64, i64::MAX as f64) as i64
    } else {
        0
    }
}

/// The leg length of the reference index pulse of the mechanical calibration
/// data: the *first index pulse met when shortening the leg across the mark
/// edge from the mark's "1" side*, i.e. the largest leg length strictly below
/// `edge_length_m` where θ ≡ φ (mod 2π).
pub fn reference_index_length_m(edge_length_m: f64, screw: Screw, phase_rad: f64) -> f64 {
    let edge_angle = screw.angle_rad(edge_length_m);
    let n = ((edge_angle - phase_rad) / TAU).ceil() - 1.0;
    let mut a = phase_rad + TAU * n;
    if a >= edge_angle {
        a -= TAU;
    }
    screw.length_m(a)
}

/// Linear interpolation of the instant a crossing at `at` happens between
/// `a0` (at `t0_ns`) and `a1` (at `t1_ns`).
pub fn crossing_instant_ns(a0: f64, a1: f64, t0_ns: u64, t1_ns: u64, at: f64) -> u64 {
    if a1 == a0 {
        return t0_ns;
    }
    let s = ((at - a0) / (a1 - a0)).clamp(0.0, 1.0);
    t0_ns + ((t1_ns - t0_ns) as f64 * s).round() as u64
}

/// 0x60B8 Touch probe function and 0x60B9 status, CiA 402-2 (two probes),
/// with the bits of [`TouchProbeFunction`] and [`TouchProbeStatus`].
///
/// The touch-probe input is the homing mark (trigger source 00, and any
/// source but 01, the encoder's zero impulse). An index pulse is a short
/// pulse and so has both a positive and a negative edge at the same angle.
/// The input level bits (7 and 15) both show the homing mark. A first-event
/// probe is re-armed by switching it off and on or by clearing and setting
/// the edge's enable bit (CiA 402 behaviour).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct TouchProbe {
    function: u16,
    status: u16,
    /// 0x60BA, 0x60BB, 0x60BC, 0x60BD: probe 1 pos/neg, probe 2 pos/neg.
    values: [i32; 4],
}

impl TouchProbe {
    /// A probe with everything off.
    pub fn new() -> Self {
        Self::default()
    }

    /// Write 0x60B8. Clears what a switched-off probe or a cleared edge
    /// enable bit had stored, so that a first-event probe re-arms.
    pub fn set_function(&mut self, function: u16) {
        let (old, new) = (
            TouchProbeFunction(self.function),
            TouchProbeFunction(function),
        );
        for p in Probe::ALL {
            let enabled = TouchProbeStatus::ENABLED << p.shift();
            let (pos, neg) = (stored(p, true), stored(p, false));
            if !new.is_enabled(p) {
                self.status &= !(enabled | pos | neg);
                continue;
            }
            self.status |= enabled;
            let was_on = old.is_enabled(p);
            if !was_on {
                self.status &= !(pos | neg);
            }
            if !new.samples_positive_edge(p) || (was_on && !old.samples_positive_edge(p)) {
                self.status &= !pos;
            }
            if !new.samples_negative_edge(p) || (was_on && !old.samples_negative_edge(p)) {
                self.status &= !neg;
            }
        }
        self.function = function;
    }

    /// 0x60B8 as last written.
    pub fn function(&self) -> u16 {
        self.function
    }

    /// 0x60B9, with the input level bits for the current homing-mark state.
    pub fn status(&self, mark: bool) -> u16 {
        let level = if mark {
            TouchProbeStatus::P1_INPUT_LEVEL | TouchProbeStatus::P2_INPUT_LEVEL
        } else {
            0
        };
        self.status | level
    }

    /// 0x60BA..=0x60BD by index offset 0..=3.
    pub fn value(&self, which: usize) -> i32 {
        self.values.get(which).copied().unwrap_or(0)
    }

    /// Feed one sensor event with the position value (0x6064 units) it had.
    pub fn on_edge(&mut self, kind: EdgeKind, position: i32) {
        let f = TouchProbeFunction(self.function);
        for p in Probe::ALL {
            if !f.is_enabled(p) {
                continue;
            }
            let source_index = f.triggers_on_zero_impulse(p);
            let (pos, neg) = match kind {
                EdgeKind::MarkRising if !source_index => (true, false),
                EdgeKind::MarkFalling if !source_index => (false, true),
                EdgeKind::IndexPositive | EdgeKind::IndexNegative if source_index => (true, true),
                _ => (false, false),
            };
            let continuous = f.is_continuous(p);
            let (pos_bit, neg_bit) = (stored(p, true), stored(p, false));
            if pos && f.samples_positive_edge(p) && (continuous || self.status & pos_bit == 0) {
                self.values[2 * p.index()] = position;
                self.status |= pos_bit;
            }
            if neg && f.samples_negative_edge(p) && (continuous || self.status & neg_bit == 0) {
                self.values[2 * p.index() + 1] = position;
                self.status |= neg_bit;
            }
        }
    }
}

/// The 0x60B9 bit of `probe`'s positive (`true`) or negative stored edge.
const fn stored(probe: Probe, positive: bool) -> u16 {
    TouchProbeStatus::stored_bit(probe, positive)
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    #[test]
    fn encoder_starts_at_zero_and_counts_whole_revolutions() {
        let e = Encoder {
            counts_per_rev: 8192,
            power_on_angle_rad: 12.345,
        };
        assert_eq!(e.counts(12.345), 0);
        assert_eq!(e.counts(12.345 + TAU), 8192);
        assert_eq!(e.counts(12.345 - TAU), -8192);
        assert_eq!(e.counts(12.345 + TAU / 8192.0 * 0.5), 0);
        assert_eq!(e.counts(12.345 - TAU / 8192.0 * 0.5), -1);
        assert!((e.counts_per_s(TAU) - 8192.0).abs() < 1e-9);
    }

    #[test]
    fn index_crossings_both_directions() {
        let phase = 1.0;
        let up = index_crossings(0.0, 1.0 + 2.0 * TAU, phase);
        assert_eq!(up.len(), 3);
        assert!((up[0] - 1.0).abs() < 1e-12 && (up[2] - (1.0 + 2.0 * TAU)).abs() < 1e-12);
        let down = index_crossings(1.0 + 2.0 * TAU, 0.5, phase);
        // strictly after `from`: the start angle itself is not crossed again
        assert_eq!(down.len(), 2);
        assert!(down[0] > down[1]);
        assert!(index_crossings(2.0, 3.0, phase).is_empty());
        assert!(index_crossings(2.0, 2.0, phase).is_empty());
        assert!(index_crossings(f64::NAN, 2.0, phase).is_empty());
    }

    #[test]
    fn mark_is_one_above_its_edge() {
        let m = HomingMark { edge_length_m: 0.5 };
        assert!(m.state(0.5001));
        assert!(!m.state(0.4999));
        assert_eq!(m.crossing(0.49, 0.51), Some(EdgeKind::MarkRising));
        assert_eq!(m.crossing(0.51, 0.49), Some(EdgeKind::MarkFalling));
        assert_eq!(m.crossing(0.51, 0.52), None);
    }

    /// The hysteresis loop of a mark: lengthening switches on above the band,
    /// shortening switches off below it, and each switching point scatters
    /// with the repeatability.
    #[test]
    fn a_mark_switches_with_hysteresis_and_scatter() {
        let mut seq = [0.0, 0.0, 0.0, 0.0].into_iter();
        let mut none = || seq.next().unwrap_or(0.0);
        let mut m = MarkSwitch::new(0.7, 20e-6, 0.0, 0.69, &mut none);
        assert!(!m.state());
        // up in 1 µm steps: on at centre + 10 µm
        let mut on_at = None;
        let mut l = 0.6999;
        while l < 0.7001 {
            if let Some((k, s)) = m.update(l, l + 1e-6, &mut none) {
                assert_eq!(k, EdgeKind::MarkRising);
                on_at = Some(l + s * 1e-6);
            }
            l += 1e-6;
        }
        let mut off_at = None;
        while l > 0.6999 {
            if let Some((k, s)) = m.update(l, l - 1e-6, &mut none) {
                assert_eq!(k, EdgeKind::MarkFalling);
                off_at = Some(l - s * 1e-6);
            }
            l -= 1e-6;
        }
        let (on_at, off_at) = (on_at.unwrap(), off_at.unwrap());
        println!(
            "on at +{:.2} µm, off at {:.2} µm",
            (on_at - 0.7) * 1e6,
            (off_at - 0.7) * 1e6
        );
        assert!((on_at - 0.70001).abs() < 1e-9 && (off_at - 0.69999).abs() < 1e-9);
        // with scatter: 200 switchings spread with σ around ±h/2
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        let mut normal = || {
            use rand::Rng;
            let u1: f64 = 1.0 - rng.random::<f64>();
            let u2: f64 = rng.random::<f64>();
            (-2.0 * u1.ln()).sqrt() * (TAU * u2).cos()
        };
        let mut m = MarkSwitch::new(0.7, 20e-6, 3e-6, 0.69, &mut normal);
        let mut ons = Vec::new();
        for _ in 0..200 {
            let t = m.next_threshold_m();
            m.update(t - 1e-9, t + 1e-9, &mut normal);
            ons.push(t);
            let t = m.next_threshold_m();
            m.update(t + 1e-9, t - 1e-9, &mut normal);
        }
        let mean = ons.iter().sum::<f64>() / 200.0;
        let sd = (ons.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / 199.0).sqrt();
        println!(
            "on threshold mean +{:.2} µm, σ {:.2} µm",
            (mean - 0.7) * 1e6,
            sd * 1e6
        );
        assert!((mean - 0.70001).abs() < 1e-6 && (sd - 3e-6).abs() < 1e-6);
    }

    /// The reported velocity is quantised: at a constant speed it is the
    /// mean of whole counts per sample, and a speed below one count per
    /// sample shows as pulses, not as the true value.
    #[test]
    fn the_reported_velocity_comes_from_count_differences() {
        let cpr = 8192;
        let q = TAU / f64::from(cpr);
        let dt = 1e-4;
        // 12.3 counts per sample: the filtered value settles to 123 000 counts/s
        let mut v = CountVelocity::new(cpr, dt, 1e-3, 0.0);
        let w = 12.3 * q / dt;
        for k in 1..=400 {
            v.sample(w * dt * k as f64);
        }
        assert!(
            (v.rad_per_s() - w).abs() < 0.05 * q / dt,
            "{} vs {w}",
            v.rad_per_s()
        );
        // 0.3 counts per sample: the unfiltered value is 0 or one count per sample
        let mut v = CountVelocity::new(cpr, dt, 0.0, 0.0);
        let w = 0.3 * q / dt;
        let mut seen = std::collections::BTreeSet::new();
        for k in 1..=100 {
            v.sample(w * dt * k as f64);
            seen.insert((v.rad_per_s() / (q / dt)).round() as i64);
        }
        assert_eq!(seen.into_iter().collect::<Vec<_>>(), vec![0, 1]);
    }

    #[test]
    fn reference_index_is_the_first_below_the_edge() {
        let lead = 0.01;
        let screw = Screw {
            offset_m: 0.7,
            lead_m: lead,
        };
        let phase = 2.0;
        let edge = 0.712_345;
        let l = reference_index_length_m(edge, screw, phase);
        assert!(l < edge && edge - l <= lead + 1e-12);
        let a = screw.angle_rad(l);
        let k = (a - phase) / TAU;
        assert!((k - k.round()).abs() < 1e-9);
        assert!((screw.length_m(a) - l).abs() < 1e-15);
        // shortening from just above the edge meets exactly this pulse first
        let crossed = index_crossings(screw.angle_rad(edge), screw.angle_rad(edge - lead), phase);
        assert!((crossed[0] - a).abs() < 1e-9);
    }

    #[test]
    fn crossing_instant_interpolates() {
        assert_eq!(crossing_instant_ns(0.0, 2.0, 1000, 2000, 1.0), 1500);
        assert_eq!(crossing_instant_ns(2.0, 0.0, 0, 100, 0.5), 75);
        assert_eq!(crossing_instant_ns(1.0, 1.0, 7, 9, 1.0), 7);
    }

    #[test]
    fn touch_probe_first_event_and_rearm() {
        let mut tp = TouchProbe::new();
        // probe 1 on, first event, TP input (mark), positive edge
        tp.set_function(0x0011);
        assert_eq!(tp.status(false), 0x0001);
        tp.on_edge(EdgeKind::MarkFalling, 5);
        assert_eq!(tp.status(false) & 0b110, 0);
        tp.on_edge(EdgeKind::MarkRising, 100);
        tp.on_edge(EdgeKind::MarkRising, 200);
        assert_eq!(tp.value(0), 100, "first event only");
        assert_eq!(tp.status(true), 0x0003 | 0x8080);
        // re-arm by clearing and setting the edge enable bit
        tp.set_function(0x0001);
        assert_eq!(tp.status(false), 0x0001);
        tp.set_function(0x0011);
        tp.on_edge(EdgeKind::MarkRising, 300);
        assert_eq!(tp.value(0), 300);
        // switch off clears everything
        tp.set_function(0);
        assert_eq!(tp.status(false), 0);
    }

    #[test]
    fn touch_probe_continuous_and_index_source() {
        let mut tp = TouchProbe::new();
        // probe 2 on, continuous, zero impulse source, both edges
        tp.set_function(0x3700);
        tp.on_edge(EdgeKind::MarkRising, 1);
        assert_eq!(tp.status(false), 0x0100);
        tp.on_edge(EdgeKind::IndexNegative, 10);
        tp.on_edge(EdgeKind::IndexPositive, 20);
        assert_eq!(tp.value(2), 20);
        assert_eq!(tp.value(3), 20);
        assert_eq!(tp.status(false), 0x0700);
        assert_eq!(tp.value(9), 0);
    }
}
