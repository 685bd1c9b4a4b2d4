//! Per-drive feedback laws of the homing, calibration and verification phases:
//! a torque-capped velocity PI (homing's "safe, limited effort") and a position
//! PID with a clamped integrator (the soft hold of paper §2.1 step ④, and the
//! stiffer tracking of the calibration moves and the backward verification).
//!
//! Units: leg length in m, leg velocity in m/s, motor torque in N·m — the
//! gateway converts counts and ‰ of rated torque at its edge (see
//! [`crate::config::Units`]). Every law is allocation-free and clock-free: the
//! sample period is an argument.
//!
//! Guarantees: the output never exceeds the law's torque cap, and the
//! integrator never exceeds its clamp (anti-windup by clamping and by
//! conditional integration while the output saturates in the same direction).

use serde::{Deserialize, Serialize};

/// A torque-capped velocity PI on one leg: τ = kp·(v_ref − v) + I, |τ| ≤ cap.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct VelocityPi {
    gains: VelocityGains,
    integrator_nm: f64,
}

/// Gains of [`VelocityPi`].
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct VelocityGains {
    /// Proportional gain, N·m per m/s of leg velocity error.
    pub kp_nm_per_m_per_s: f64,
    /// Integral gain, N·m per m of integrated leg velocity error.
    pub ki_nm_per_m: f64,
    /// Torque cap of the output and clamp of the integrator, N·m.
    pub torque_cap_nm: f64,
}

impl VelocityPi {
    /// A loop at rest (integrator 0).
    pub fn new(gains: VelocityGains) -> Self {
        Self {
            gains,
            integrator_nm: 0.0,
        }
    }

    /// One sample: the torque for reference `v_ref_m_per_s` at measured
    /// `v_m_per_s`, integrating over `dt_s`.
    pub fn update(&mut self, v_ref_m_per_s: f64, v_m_per_s: f64, dt_s: f64) -> f64 {
        let g = &self.gains;
        let e = v_ref_m_per_s - v_m_per_s;
        let unclamped = g.kp_nm_per_m_per_s * e + self.integrator_nm;
        // Conditional integration: do not integrate further into saturation.
        let saturated_same_way =
            unclamped.abs() >= g.torque_cap_nm && unclamped.signum() == e.signum();
        if !saturated_same_way {
            self.integrator_nm = (self.integrator_nm + g.ki_nm_per_m * e * dt_s)
                .clamp(-g.torque_cap_nm, g.torque_cap_nm);
        }
        (g.kp_nm_per_m_per_s * e + self.integrator_nm).clamp(-g.torque_cap_nm, g.torque_cap_nm)
    }

    /// The integrator state, N·m.
    pub fn integrator_nm(&self) -> f64 {
        self.integrator_nm
    }
}

/// A position PID on one leg with a clamped integrator:
/// τ = kp·e + I + kd·(v_ref − v), İ = ki·e, |I| ≤ i_limit, |τ| ≤ cap.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PositionPid {
    gains: PositionGains,
    integrator_nm: f64,
}

/// Gains of [`PositionPid`].
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PositionGains {
    /// Proportional gain, N·m per m of leg length error.
    pub kp_nm_per_m: f64,
    /// Integral gain, N·m per m·s of integrated leg length error.
    pub ki_nm_per_m_s: f64,
    /// Derivative (velocity error) gain, N·m per m/s.
    pub kd_nm_per_m_per_s: f64,
    /// Clamp of the integrator, N·m.
    pub integrator_limit_nm: f64,
    /// Torque cap of the output, N·m.
    pub torque_cap_nm: f64,
}

impl PositionPid {
    /// A loop with its integrator at `integrator_nm` (clamped): 0 for a fresh
    /// hold, the previous loop's state for a bumpless switch.
    pub fn new(gains: PositionGains, integrator_nm: f64) -> Self {
        let i = integrator_nm.clamp(-gains.integrator_limit_nm, gains.integrator_limit_nm);
        Self {
            gains,
            integrator_nm: i,
        }
    }

    /// One sample: the torque towards `l_ref_m` moving at `v_ref_m_per_s`, at
    /// measured `l_m`, `v_m_per_s`, integrating over `dt_s`.
    pub fn update(
        &mut self,
        l_ref_m: f64,
        v_ref_m_per_s: f64,
        l_m: f64,
        v_m_per_s: f64,
        dt_s: f64,
    ) -> f64 {
        let g = &self.gains;
        let e = l_ref_m - l_m;
        let pd = g.kp_nm_per_m * e + g.kd_nm_per_m_per_s * (v_ref_m_per_s - v_m_per_s);
        let unclamped = pd + self.integrator_nm;
        let saturated_same_way =
            unclamped.abs() >= g.torque_cap_nm && unclamped.signum() == e.signum();
        if !saturated_same_way {
            self.integrator_nm = (self.integrator_nm + g.ki_nm_per_m_s * e * dt_s)
                .clamp(-g.integrator_limit_nm, g.integrator_limit_nm);
        }
        (pd + self.integrator_nm).clamp(-g.torque_cap_nm, g.torque_cap_nm)
    }

    /// The integrator state, N·m (the paper's I/S channel).
    pub fn integrator_nm(&self) -> f64 {
        self.integrator_nm
    }
}

/// A velocity reference that ramps towards a target with a bounded
/// acceleration (a trapezoid's flanks).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Ramp {
    value: f64,
}

impl Ramp {
    /// A ramp starting at `value`.
    pub fn new(value: f64) -> Self {
        Self { value }
    }

    /// Move towards `target` by at most `rate · dt`; returns the new value.
    pub fn step(&mut self, target: f64, rate: f64, dt_s: f64) -> f64 {
        let max = rate * dt_s;
        self.value += (target - self.value).clamp(-max, max);
        self.value
    }

    /// The current value.
    pub fn value(&self) -> f64 {
        self.value
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn velocity_pi_respects_cap_and_clamps_integrator() {
        let g = VelocityGains {
            kp_nm_per_m_per_s: 2.0,
            ki_nm_per_m: 20.0,
            torque_cap_nm: 0.3,
        };
        let mut pi = VelocityPi::new(g);
        for _ in 0..10_000 {
            let t = pi.update(1.0, 0.0, 0.002);
            assert!(t.abs() <= 0.3 + 1e-12);
        }
        assert!(pi.integrator_nm() <= 0.3 + 1e-12);
        // Reversal: the integrator is not wound beyond the cap, so it recovers at once.
        let t = pi.update(-1.0, 0.0, 0.002);
        assert!(t < 0.0, "{t}");
    }

    #[test]
    fn position_pid_integrator_is_clamped_and_output_capped() {
        let g = PositionGains {
            kp_nm_per_m: 10.0,
            ki_nm_per_m_s: 30.0,
            kd_nm_per_m_per_s: 1.0,
            integrator_limit_nm: 0.1,
            torque_cap_nm: 0.25,
        };
        let mut pid = PositionPid::new(g, 5.0);
        assert_eq!(pid.integrator_nm(), 0.1);
        for _ in 0..10_000 {
            let t = pid.update(0.001, 0.0, 0.0, 0.0, 0.002);
            assert!(t.abs() <= 0.25 + 1e-12);
        }
        assert!((pid.integrator_nm() - 0.1).abs() < 1e-12);
        let t = pid.update(0.0, 0.0, 0.0, 0.0, 0.002);
        assert!((t - 0.1).abs() < 1e-12, "{t}");
    }

    #[test]
    fn ramp_is_rate_limited() {
        let mut r = Ramp::new(0.0);
        assert!((r.step(1.0, 10.0, 0.01) - 0.1).abs() < 1e-12);
        for _ in 0..100 {
            r.step(1.0, 10.0, 0.01);
        }
        assert_eq!(r.value(), 1.0);
        assert!((r.step(-1.0, 10.0, 0.01) - 0.9).abs() < 1e-12);
    }
}
