//! The plant integrator: the mechanism's state advanced over one communication
//! cycle with fixed RK4 sub-steps, torques held over the cycle (zero-order hold,
//! as a drive applies a synchronous RPDO from one SYNC to the next).

use std::num::NonZeroU32;
use std::time::Duration;

use nalgebra::{Vector3, Vector4};

use crate::kinematics::Mechanism;

/// The mechanism's state x = (q, q̇).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct State {
    /// Pose q = (x, y, φ), m, m, rad.
    pub q: Vector3<f64>,
    /// Velocity q̇, m/s, m/s, rad/s.
    pub qd: Vector3<f64>,
}

impl State {
    /// At rest at pose `q`.
    pub fn at_rest(q: Vector3<f64>) -> Self {
        Self {
            q,
            qd: Vector3::zeros(),
        }
    }

    fn is_finite(&self) -> bool {
        self.q.iter().chain(self.qd.iter()).all(|v| v.is_finite())
    }
}

/// What the drives' sensors see of the true mechanism.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LegOutputs {
    /// True leg lengths, m.
    pub leg_lengths_m: Vector4<f64>,
    /// True leg velocities, m/s.
    pub leg_velocities_m_per_s: Vector4<f64>,
    /// Motor angles θᵢ = 2π(lᵢ − l₀ᵢ)/h, rad (absolute, from the leg offset; an
    /// encoder's power-on zero is the drive simulation's business).
    pub motor_angles_rad: Vector4<f64>,
    /// Motor angular velocities, rad/s.
    pub motor_velocities_rad_per_s: Vector4<f64>,
}

/// Which end of its stroke a leg has passed.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum StrokeEnd {
    /// Shorter than `stroke_min_m`.
    Min,
    /// Longer than `stroke_max_m`.
    Max,
}

/// A leg outside its stroke at the end of a cycle: a fault for the drive (limit
/// switch), not a panic. The model keeps integrating (there is no end stop in
/// it); the caller decides what happens.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StrokeViolation {
    /// Leg index 0..=3 (CANopen node id − 1 by convention).
    pub leg: usize,
    /// Which end.
    pub end: StrokeEnd,
    /// How far beyond the end, m (positive).
    pub excess_m: f64,
}

/// The outcome of one cycle.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StepReport {
    /// Sensor values at the end of the cycle.
    pub outputs: LegOutputs,
    /// Per leg, whether and how far it is outside its stroke at the end of the
    /// cycle.
    pub stroke: [Option<StrokeViolation>; 4],
    /// Per leg, whether its commanded torque was NaN or infinite and replaced by
    /// zero for this cycle.
    pub rejected_torque: [bool; 4],
    /// The integration produced a non-finite state or a singular mass matrix; the
    /// state was left at the start of the cycle, with zero velocity.
    pub diverged: bool,
}

impl StepReport {
    /// No stroke violation, no rejected torque, no divergence.
    pub fn is_nominal(&self) -> bool {
        self.stroke.iter().all(Option::is_none)
            && !self.rejected_torque.iter().any(|r| *r)
            && !self.diverged
    }
}

/// The simulated mechanism: a [`Mechanism`] (normally with the true parameters)
/// and its state, advanced one cycle at a time.
#[derive(Debug, Clone)]
pub struct Plant {
    mechanism: Mechanism,
    state: State,
    substeps: NonZeroU32,
}

impl Plant {
    /// A plant at `state`, integrating each cycle in `substeps` RK4 steps. With
    /// the default friction smoothing (2 mm/s) RK4 is stable for sub-steps below
    /// about 5.7 ms (see `coulomb_smoothing_m_per_s`); 1–2 ms is a safe choice.
    pub fn new(mechanism: Mechanism, state: State, substeps: NonZeroU32) -> Self {
        Self {
            mechanism,
            state,
            substeps,
        }
    }

    /// The model the plant integrates.
    pub fn mechanism(&self) -> &Mechanism {
        &self.mechanism
    }

    /// The current state.
    pub fn state(&self) -> State {
        self.state
    }

    /// Replaces the state (e.g. to place the robot at a random initial pose).
    pub fn set_state(&mut self, state: State) {
        self.state = state;
    }

    /// Sensor values of the current state.
    pub fn outputs(&self) -> LegOutputs {
        outputs_of(&self.mechanism, &self.state)
    }

    /// The stroke status of the current state.
    pub fn stroke_status(&self) -> [Option<StrokeViolation>; 4] {
        stroke_of(&self.mechanism, &self.outputs().leg_lengths_m)
    }

    /// Advances the state by `period` with the four motor torques (N·m) held
    /// constant, in the configured number of RK4 sub-steps. Never panics:
    /// non-finite torques are replaced by zero and reported, a diverging step
    /// is undone and reported, and legs outside their strokes are reported.
    pub fn step(&mut self, torques_nm: &Vector4<f64>, period: Duration) -> StepReport {
        let mut rejected_torque = [false; 4];
        let mut u = *torques_nm;
        for i in 0..4 {
            if !u[i].is_finite() {
                u[i] = 0.0;
                rejected_torque[i] = true;
            }
        }
        let n = self.substeps.get();
        let h = period.as_secs_f64() / f64::from(n);
        let start = self.state;
        let mut x = start;
        let mut diverged = false;
        for _ in 0..n {
            match rk4_step(&self.mechanism, &x, &u, h) {
                Some(next) if next.is_finite() => x = next,
                _ => {
                    diverged = true;
                    break;
                }
            }
        }
        self.state = if diverged { State::at_rest(start.q) } else { x };
        let outputs = self.outputs();
        StepReport {
            stroke: stroke_of(&self.mechanism, &outputs.leg_lengths_m),
            outputs,
            rejected_torque,
            diverged,
        }
    }
}

/// One classical Runge–Kutta step of ẋ = f(x, u) for the direct dynamics.
fn rk4_step(m: &Mechanism, x: &State, u: &Vector4<f64>, h: f64) -> Option<State> {
    let f = |s: &State| -> Option<(Vector3<f64>, Vector3<f64>)> {
        Some((s.qd, m.acceleration(&s.q, &s.qd, u)?))
    };
    let add = |s: &State, k: &(Vector3<f64>, Vector3<f64>), c: f64| State {
        q: s.q + k.0 * c,
        qd: s.qd + k.1 * c,
    };
    let k1 = f(x)?;
    let k2 = f(&add(x, &k1, h / 2.0))?;
    let k3 = f(&add(x, &k2, h / 2.0))?;
    let k4 = f(&add(x, &k3, h))?;
    Some(State {
        q: x.q + (k1.0 + (k2.0 + k3.0) * 2.0 + k4.0) * (h / 6.0),
        qd: x.qd + (k1.1 + (k2.1 + k3.1) * 2.0 + k4.1) * (h / 6.0),
    })
}

fn outputs_of(m: &Mechanism, s: &State) -> LegOutputs {
    let l = m.leg_lengths(&s.q);
    let ld = m.leg_velocities(&s.q, &s.qd);
    LegOutputs {
        leg_lengths_m: l,
        leg_velocities_m_per_s: ld,
        motor_angles_rad: m.motor_angles(&l),
        motor_velocities_rad_per_s: m.motor_velocities(&ld),
    }
}

fn stroke_of(m: &Mechanism, l: &Vector4<f64>) -> [Option<StrokeViolation>; 4] {
    let g = &m.params().geometry;
    std::array::from_fn(|leg| {
        if l[leg] < g.stroke_min_m[leg] {
            Some(StrokeViolation {
                leg,
                end: StrokeEnd::Min,
                excess_m: g.stroke_min_m[leg] - l[leg],
            })
        } else if l[leg] > g.stroke_max_m[leg] {
            Some(StrokeViolation {
                leg,
                end: StrokeEnd::Max,
                excess_m: l[leg] - g.stroke_max_m[leg],
            })
        } else {
            None
        }
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::params::RobotParams;

    fn frictionless() -> Mechanism {
        let mut p = RobotParams::default();
        p.dynamics.viscous_friction_n_s_per_m = [0.0; 4];
        p.dynamics.coulomb_friction_n = [0.0; 4];
        Mechanism::new(p).expect("valid parameters")
    }

    fn substeps(n: u32) -> NonZeroU32 {
        NonZeroU32::new(n).expect("nonzero literal")
    }

    /// Energy without input and friction. Measured relative drift with 2 ms
    /// sub-steps: about 1e-14 per simulated second (rounding level; RK4's O(h⁴)
    /// error is tiny for this slowly varying M(q)); asserted bound: 1e-9 of the
    /// energy per simulated second, also for 5 ms sub-steps.
    #[test]
    fn energy_is_conserved_without_input_and_friction() {
        let m = frictionless();
        let s0 = State {
            q: Vector3::new(0.02, -0.01, 0.03),
            qd: Vector3::new(0.1, -0.08, 0.3),
        };
        for (sub, period_ms) in [(1, 2), (1, 5), (4, 20)] {
            let mut plant = Plant::new(m.clone(), s0, substeps(sub));
            let e0 = m.kinetic_energy(&s0.q, &s0.qd);
            let period = Duration::from_millis(period_ms);
            let seconds = 1.0;
            let cycles = (seconds / period.as_secs_f64()).round() as usize;
            let mut worst = 0.0_f64;
            for _ in 0..cycles {
                let r = plant.step(&Vector4::zeros(), period);
                assert!(!r.diverged);
                let s = plant.state();
                worst = worst.max((m.kinetic_energy(&s.q, &s.qd) - e0).abs() / e0);
            }
            let s = plant.state();
            println!(
                "energy {e0:.6} J, sub-step {} ms: worst relative drift {worst:.3e} over {seconds} s; moved to {:?}",
                period_ms as f64 / f64::from(sub),
                s.q.as_slice()
            );
            // It moved a fair distance (so the test exercises the velocity term).
            assert!((s.q - s0.q).norm() > 0.1);
            assert!(worst / seconds < 1e-9, "relative drift {worst:e}");
        }
    }

    #[test]
    fn friction_dissipates_energy() {
        let m = Mechanism::new(RobotParams::default()).expect("valid");
        let s0 = State {
            q: Vector3::zeros(),
            qd: Vector3::new(0.2, 0.1, 0.5),
        };
        // 2 ms sub-steps: stable through the stiff tanh region at rest.
        let mut plant = Plant::new(m.clone(), s0, substeps(1));
        let mut e = m.kinetic_energy(&s0.q, &s0.qd);
        for _ in 0..200 {
            plant.step(&Vector4::zeros(), Duration::from_millis(2));
            let s = plant.state();
            let e_new = m.kinetic_energy(&s.q, &s.qd);
            assert!(e_new <= e + 1e-12);
            e = e_new;
        }
        assert!(e < 1e-6, "came to rest, {e} J left");
    }

    #[test]
    fn leaving_the_stroke_is_reported() {
        let m = Mechanism::new(RobotParams::default()).expect("valid");
        // At the +x workspace edge, moving +x at 0.5 m/s: legs 1 and 2 (on the −x
        // side of the base) lengthen past their 1.0 m maximum.
        let s0 = State {
            q: Vector3::new(0.15, 0.0, 0.0),
            qd: Vector3::new(0.5, 0.0, 0.0),
        };
        // Least-norm torques for a 200 N push along +x: Aᵀ(AAᵀ)⁻¹ b.
        let a = m.redistribution_matrix(&s0.q);
        let y = (a * a.transpose())
            .cholesky()
            .expect("full rank")
            .solve(&Vector3::new(200.0, 0.0, 0.0));
        let u = a.transpose() * y;
        let mut plant = Plant::new(m, s0, substeps(4));
        let mut seen = None;
        for _ in 0..500 {
            let r = plant.step(&u, Duration::from_millis(2));
            assert!(!r.diverged);
            if let Some(v) = r.stroke.iter().flatten().next() {
                seen = Some(*v);
                break;
            }
        }
        let v = seen.expect("a leg leaves its stroke");
        println!("stroke violation {v:?}");
        assert!(v.excess_m > 0.0 && v.excess_m < 0.01);
        let l = plant.outputs().leg_lengths_m[v.leg];
        let g = &plant.mechanism().params().geometry;
        match v.end {
            StrokeEnd::Max => assert!((l - g.stroke_max_m[v.leg] - v.excess_m).abs() < 1e-12),
            StrokeEnd::Min => assert!((g.stroke_min_m[v.leg] - l - v.excess_m).abs() < 1e-12),
        }
        assert_eq!(plant.stroke_status()[v.leg], Some(v));
    }

    #[test]
    fn non_finite_torques_are_rejected_not_applied() {
        let m = Mechanism::new(RobotParams::default()).expect("valid");
        let mut plant = Plant::new(m, State::at_rest(Vector3::zeros()), substeps(2));
        let r = plant.step(
            &Vector4::new(f64::NAN, 0.0, f64::INFINITY, 0.0),
            Duration::from_millis(2),
        );
        assert_eq!(r.rejected_torque, [true, false, true, false]);
        assert!(!r.diverged);
        assert!(!r.is_nominal());
        assert_eq!(plant.state(), State::at_rest(Vector3::zeros()));
    }

    #[test]
    fn divergence_is_reported_and_undone() {
        let m = Mechanism::new(RobotParams::default()).expect("valid");
        let q = Vector3::new(0.01, 0.0, 0.0);
        let mut plant = Plant::new(
            m,
            State {
                q,
                qd: Vector3::new(f64::NAN, 0.0, 0.0),
            },
            substeps(2),
        );
        let r = plant.step(&Vector4::zeros(), Duration::from_millis(2));
        assert!(r.diverged);
        assert_eq!(plant.state(), State::at_rest(q));
    }

    #[test]
    fn outputs_are_consistent() {
        let m = Mechanism::new(RobotParams::default()).expect("valid");
        let s = State {
            q: Vector3::new(0.05, 0.02, -0.1),
            qd: Vector3::new(0.1, 0.0, 0.3),
        };
        let plant = Plant::new(m.clone(), s, substeps(1));
        let o = plant.outputs();
        assert_eq!(o.leg_lengths_m, m.leg_lengths(&s.q));
        let h = m.params().geometry.screw_lead_m;
        assert!(
            (o.motor_velocities_rad_per_s * h / std::f64::consts::TAU - o.leg_velocities_m_per_s)
                .norm()
                < 1e-12
        );
        assert!(plant.stroke_status().iter().all(Option::is_none));
    }

    #[test]
    fn a_torque_accelerates_along_the_expected_direction() {
        // Pushing the legs in the null space does nothing; pushing with the reduced
        // torques for a force along x moves along x.
        let m = Mechanism::new(RobotParams::default()).expect("valid");
        let a = m.redistribution_matrix(&m.home());
        // Least-norm torques for 100 N along x: Aᵀ(AAᵀ)⁻¹ b.
        let b = Vector3::new(100.0, 0.0, 0.0);
        let y = (a * a.transpose()).cholesky().expect("full rank").solve(&b);
        let u = a.transpose() * y;
        let qdd = m
            .acceleration(&m.home(), &Vector3::zeros(), &u)
            .expect("regular");
        assert!(
            qdd.x > 0.0 && qdd.y.abs() < 1e-9 * qdd.x && qdd.z.abs() < 1e-9 * qdd.x,
            "{qdd}"
        );
        let qdd0 = m
            .acceleration(
                &m.home(),
                &Vector3::zeros(),
                &Vector4::new(1.0, -1.0, 1.0, -1.0),
            )
            .expect("regular");
        assert!(qdd0.norm() < 1e-12, "{qdd0}");
    }
}
