//! The realistic mechanism of the simulated world: the effects a real Moving
//! Slide has and the gateway's model (the `robot` crate's rigid dynamics,
//! docs/ARCHITECTURE.md "The simulated world") does not contain.
//!
//! Per leg, between the drive's torque command and the platform:
//! - the drive's current loop, a first-order lag τ̇ = (τ_cmd − τ)/T_i, and a
//!   torque-constant error k (true torque k·τ for the commanded τ);
//! - torque ripple and cogging tied to the motor angle, Σ A_j sin(n_j θ + ψ_j);
//! - the motor rotor as its own body, J_r θ̈ = k τ + ripple − (h/2πη)(F + F_f);
//! - a compliant screw and coupling with lost motion between the screw-implied
//!   length x_m = l₀ + hθ/2π and the true leg length l(q): stiffness k_s,
//!   damping c_s, and a backlash gap b (no force while |x_m − l| < b/2);
//! - friction in the screw with break-away above the Coulomb level (the
//!   Stribeck curve, Armstrong-Hélouvry 1994:
//!   g(v) = F_c + (F_s − F_c)·exp(−(v/v_S)²), regularised by tanh(v/v_reg)) and
//!   a ripple with the screw's pitch, plus viscous friction;
//! - the leg's moving parts (nut and tube) as a point mass riding a fixed
//!   distance behind the platform anchor along the leg, so it both slides
//!   and swings with the leg.
//!
//! The platform obeys M(q) q̈ = Σ Jᵢᵀ Fᵢ − Σ mᵢ J_cᵢᵀ (J̇_cᵢ q̇) with
//! M(q) = M_p + Σ mᵢ J_cᵢᵀ J_cᵢ, J_cᵢ = ∂p_cᵢ/∂q the Jacobian of the leg
//! mass's position (Lagrange's equations for point masses). State: the pose
//! and its rate, the four motor angles and rates, the four current-loop
//! torques (17 numbers); classical RK4 with the torque commands held over
//! each sub-interval.
//!
//! Guarantees: deterministic; non-finite commands are replaced by zero; a
//! step that diverges is undone (the state kept, every velocity zeroed) and
//! reported. Does not do: sensors (crate::sensor, crate::world), sockets.

use nalgebra::{Matrix2, Matrix3, Vector2, Vector3, Vector4};
use std::f64::consts::TAU;

/// The true, seeded physics of one leg and its drive (SI units).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LegPhysics {
    /// Base anchor aᵢ, m.
    pub base_anchor_m: [f64; 2],
    /// Platform anchor bᵢ in the platform frame, m.
    pub platform_anchor_m: [f64; 2],
    /// Leg length at motor angle 0, m (x_m = l₀ + hθ/2π).
    pub leg_offset_m: f64,
    /// Screw lead h, m per revolution.
    pub lead_m: f64,
    /// Screw efficiency η, 1.
    pub efficiency: f64,
    /// Rotor + coupling + screw inertia at the motor, kg·m².
    pub rotor_inertia_kg_m2: f64,
    /// True torque per commanded torque (torque-constant error), 1.
    pub torque_constant_ratio: f64,
    /// Current-loop time constant T_i, s (0: torque follows at once).
    pub current_loop_s: f64,
    /// Commutation ripple: amplitude relative to the motor's torque, periods
    /// per motor revolution, phase rad.
    pub ripple: (f64, f64, f64),
    /// Cogging: amplitude N·m (present without current), periods per motor
    /// revolution, phase rad.
    pub cogging: (f64, f64, f64),
    /// Axial stiffness of screw and coupling, N/m.
    pub stiffness_n_per_m: f64,
    /// Axial damping of screw and coupling, N·s/m.
    pub damping_n_s_per_m: f64,
    /// Total backlash (lost motion), m.
    pub backlash_m: f64,
    /// Viscous friction, N·s/m.
    pub viscous_n_s_per_m: f64,
    /// Coulomb friction F_c, N.
    pub coulomb_n: f64,
    /// Break-away (static) friction F_s ≥ F_c, N.
    pub breakaway_n: f64,
    /// Stribeck velocity v_S, m/s.
    pub stribeck_m_per_s: f64,
    /// Regularisation velocity v_reg of the friction's sign, m/s.
    pub regularisation_m_per_s: f64,
    /// Friction ripple with the screw pitch: relative amplitude and phase.
    pub friction_ripple: (f64, f64),
    /// Moving mass of nut and tube, kg.
    pub moving_mass_kg: f64,
    /// Distance of that mass behind the platform anchor along the leg, m.
    pub moving_mass_offset_m: f64,
}

impl LegPhysics {
    /// The screw-implied leg length of a motor angle, m.
    pub fn screw_length_m(&self, theta_rad: f64) -> f64 {
        self.leg_offset_m + self.lead_m * theta_rad / TAU
    }

    /// The motor angle whose screw-implied length is `length_m`, rad.
    pub fn screw_angle_rad(&self, length_m: f64) -> f64 {
        TAU * (length_m - self.leg_offset_m) / self.lead_m
    }

    /// The friction force opposing the screw's axial velocity `v` at the
    /// screw-implied length `x`, N: the regularised Stribeck curve with the
    /// pitch ripple, plus viscous friction.
    pub fn friction_n(&self, v: f64, x: f64) -> f64 {
        let g = self.coulomb_n
            + (self.breakaway_n - self.coulomb_n) * (-(v / self.stribeck_m_per_s).powi(2)).exp();
        let (r, psi) = self.friction_ripple;
        let ripple = 1.0 + r * (TAU * x / self.lead_m + psi).sin();
        g * ripple * (v / self.regularisation_m_per_s).tanh() + self.viscous_n_s_per_m * v
    }

    /// The axial force the transmission puts on the leg for a deflection
    /// δ = x_m − l and its rate, N (positive lengthens the leg): zero inside
    /// the backlash gap, spring and damper in contact, never pulling.
    pub fn transmission_force_n(&self, delta_m: f64, rate_m_per_s: f64) -> f64 {
        let half = 0.5 * self.backlash_m;
        if delta_m > half {
            (self.stiffness_n_per_m * (delta_m - half) + self.damping_n_s_per_m * rate_m_per_s)
                .max(0.0)
        } else if delta_m < -half {
            (self.stiffness_n_per_m * (delta_m + half) + self.damping_n_s_per_m * rate_m_per_s)
                .min(0.0)
        } else {
            0.0
        }
    }

    /// Ripple and cogging torque at motor angle θ for the motor torque
    /// `torque_nm`, N·m.
    pub fn ripple_nm(&self, theta_rad: f64, torque_nm: f64) -> f64 {
        let (r, n, psi) = self.ripple;
        let (c, m, chi) = self.cogging;
        r * torque_nm.abs() * (n * theta_rad + psi).sin() + c * (m * theta_rad + chi).sin()
    }
}

/// The platform's rigid-body numbers.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PlatformPhysics {
    /// Platform mass, kg.
    pub mass_kg: f64,
    /// Platform inertia about its frame origin, kg·m².
    pub inertia_kg_m2: f64,
}

/// The state of the realistic mechanism.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FlexState {
    /// Pose (x, y, φ), m, m, rad.
    pub q: Vector3<f64>,
    /// Pose rate.
    pub qd: Vector3<f64>,
    /// Motor (screw) angles θ, rad.
    pub theta: Vector4<f64>,
    /// Motor rates, rad/s.
    pub omega: Vector4<f64>,
    /// Current-loop torques (before the torque-constant error), N·m.
    pub torque: Vector4<f64>,
}

impl FlexState {
    fn axpy(&self, k: &FlexState, c: f64) -> FlexState {
        FlexState {
            q: self.q + k.q * c,
            qd: self.qd + k.qd * c,
            theta: self.theta + k.theta * c,
            omega: self.omega + k.omega * c,
            torque: self.torque + k.torque * c,
        }
    }

    fn is_finite(&self) -> bool {
        self.q
            .iter()
            .chain(self.qd.iter())
            .chain(self.theta.iter())
            .chain(self.omega.iter())
            .chain(self.torque.iter())
            .all(|v| v.is_finite())
    }
}

/// Per-leg kinematic quantities at one state.
#[derive(Debug, Clone, Copy)]
struct LegKin {
    /// Leg length l, m.
    l: f64,
    /// Leg rate l̇, m/s.
    ld: f64,
    /// Row of ∂l/∂q.
    j: Vector3<f64>,
}

/// The realistic mechanism and its state.
#[derive(Debug, Clone)]
pub struct FlexPlant {
    legs: [LegPhysics; 4],
    platform: PlatformPhysics,
    state: FlexState,
}

impl FlexPlant {
    /// At rest at pose `q`, every transmission unloaded (x_m = l, in the
    /// middle of its backlash), no torque.
    pub fn at_rest(legs: [LegPhysics; 4], platform: PlatformPhysics, q: Vector3<f64>) -> Self {
        let mut p = FlexPlant {
            legs,
            platform,
            state: FlexState {
                q,
                qd: Vector3::zeros(),
                theta: Vector4::zeros(),
                omega: Vector4::zeros(),
                torque: Vector4::zeros(),
            },
        };
        let l = p.leg_lengths();
        for i in 0..4 {
            p.state.theta[i] = p.legs[i].screw_angle_rad(l[i]);
        }
        p
    }

    /// The current state.
    pub fn state(&self) -> FlexState {
        self.state
    }

    /// The legs' physics.
    pub fn legs(&self) -> &[LegPhysics; 4] {
        &self.legs
    }

    /// Mutable access to one leg's physics (fault injection), `i` in 0..=3.
    pub fn leg_mut(&mut self, i: usize) -> &mut LegPhysics {
        &mut self.legs[i.min(3)]
    }

    /// True leg lengths l(q), m.
    pub fn leg_lengths(&self) -> Vector4<f64> {
        let k = self.kinematics(&self.state);
        Vector4::from_fn(|i, _| k[i].l)
    }

    /// True leg rates l̇, m/s.
    pub fn leg_velocities(&self) -> Vector4<f64> {
        let k = self.kinematics(&self.state);
        Vector4::from_fn(|i, _| k[i].ld)
    }

    /// The axial transmission forces on the legs, N.
    pub fn transmission_forces(&self) -> Vector4<f64> {
        let k = self.kinematics(&self.state);
        Vector4::from_fn(|i, _| self.force_of(&self.state, i, &k[i]))
    }

    fn force_of(&self, s: &FlexState, i: usize, k: &LegKin) -> f64 {
        let leg = &self.legs[i];
        let delta = leg.screw_length_m(s.theta[i]) - k.l;
        let rate = leg.lead_m * s.omega[i] / TAU - k.ld;
        leg.transmission_force_n(delta, rate)
    }

    fn kinematics(&self, s: &FlexState) -> [LegKin; 4] {
        let (c, sn) = (s.q.z.cos(), s.q.z.sin());
        std::array::from_fn(|i| {
            let leg = &self.legs[i];
            let b = Vector2::from(leg.platform_anchor_m);
            let rb = Vector2::new(c * b.x - sn * b.y, sn * b.x + c * b.y);
            let erb = Vector2::new(-rb.y, rb.x);
            let d = Vector2::new(s.q.x, s.q.y) + rb - Vector2::from(leg.base_anchor_m);
            let l = d.norm();
            let u = d / l;
            let dd = Vector2::new(s.qd.x, s.qd.y) + erb * s.qd.z;
            LegKin {
                l,
                ld: u.dot(&dd),
                j: Vector3::new(u.x, u.y, u.dot(&erb)),
            }
        })
    }

    /// ẋ of the state for torque commands `cmd` (N·m); `None` if the mass
    /// matrix is not positive definite.
    fn derivative(&self, s: &FlexState, cmd: &Vector4<f64>) -> Option<FlexState> {
        let (c, sn) = (s.q.z.cos(), s.q.z.sin());
        let mut m = Matrix3::from_diagonal(&Vector3::new(
            self.platform.mass_kg,
            self.platform.mass_kg,
            self.platform.inertia_kg_m2,
        ));
        let mut generalised = Vector3::zeros();
        let mut out = FlexState {
            q: s.qd,
            qd: Vector3::zeros(),
            theta: s.omega,
            omega: Vector4::zeros(),
            torque: Vector4::zeros(),
        };
        for i in 0..4 {
            let leg = &self.legs[i];
            let b = Vector2::from(leg.platform_anchor_m);
            let rb = Vector2::new(c * b.x - sn * b.y, sn * b.x + c * b.y);
            let erb = Vector2::new(-rb.y, rb.x);
            let d = Vector2::new(s.q.x, s.q.y) + rb - Vector2::from(leg.base_anchor_m);
            let l = d.norm();
            let u = d / l;
            // ḋ = J_d q̇ with J_d = [I₂ | E R b]; d̈ at q̈ = 0 is −φ̇² R b.
            let dd = Vector2::new(s.qd.x, s.qd.y) + erb * s.qd.z;
            let dd0 = -rb * (s.qd.z * s.qd.z);
            let ld = u.dot(&dd);
            let jrow = Vector3::new(u.x, u.y, u.dot(&erb));

            // Transmission: force on the leg, reaction on the motor.
            let x_m = leg.screw_length_m(s.theta[i]);
            let v_m = leg.lead_m * s.omega[i] / TAU;
            let f = leg.transmission_force_n(x_m - l, v_m - ld);
            let friction = leg.friction_n(v_m, x_m);
            let to_motor = leg.lead_m / (TAU * leg.efficiency);
            let motor = leg.torque_constant_ratio * s.torque[i];
            let tau = motor + leg.ripple_nm(s.theta[i], motor);
            out.omega[i] = (tau - to_motor * (f + friction)) / leg.rotor_inertia_kg_m2;
            out.torque[i] = if leg.current_loop_s > 0.0 {
                (cmd[i] - s.torque[i]) / leg.current_loop_s
            } else {
                0.0
            };
            generalised += jrow * f;

            // The leg's moving mass at p_c = anchor − c·u:
            // J_c = (I − (c/l) P) J_d with P = I − u uᵀ, and
            // J̇_c q̇ = d̈₀ − c·ü₀, ü₀ = (Ṗ ḋ + P d̈₀)/l − P ḋ l̇/l², Ṗ = −(u̇uᵀ + uu̇ᵀ).
            let mass = leg.moving_mass_kg;
            if mass > 0.0 {
                let cm = leg.moving_mass_offset_m;
                let p = Matrix2::identity() - u * u.transpose();
                let ud = p * dd / l;
                let pd = -(ud * u.transpose() + u * ud.transpose());
                let udd0 = (pd * dd + p * dd0) / l - p * dd * (ld / (l * l));
                let a = Matrix2::identity() - p * (cm / l);
                // J_c columns: a·e_x, a·e_y, a·(E R b)
                let jc = nalgebra::Matrix2x3::from_columns(&[
                    a.column(0).into_owned(),
                    a.column(1).into_owned(),
                    a * erb,
                ]);
                let bias = dd0 - udd0 * cm;
                m += jc.transpose() * jc * mass;
                generalised -= jc.transpose() * bias * mass;
            }
        }
        let m = (m + m.transpose()) * 0.5;
        out.qd = m.cholesky()?.solve(&generalised);
        Some(out)
    }

    /// Advances the state by `h` seconds with the commands `cmd` held (one
    /// RK4 step). Non-finite commands count as zero. Returns `false` (and
    /// zeroes every rate, keeping the positions) if the step diverged.
    pub fn step(&mut self, cmd: &Vector4<f64>, h: f64) -> bool {
        let cmd = cmd.map(|v| if v.is_finite() { v } else { 0.0 });
        let x = self.state;
        let stepped = (|| {
            let k1 = self.derivative(&x, &cmd)?;
            let k2 = self.derivative(&x.axpy(&k1, h / 2.0), &cmd)?;
            let k3 = self.derivative(&x.axpy(&k2, h / 2.0), &cmd)?;
            let k4 = self.derivative(&x.axpy(&k3, h), &cmd)?;
            let sum = FlexState {
                q: k1.q + (k2.q + k3.q) * 2.0 + k4.q,
                qd: k1.qd + (k2.qd + k3.qd) * 2.0 + k4.qd,
                theta: k1.theta + (k2.theta + k3.theta) * 2.0 + k4.theta,
                omega: k1.omega + (k2.omega + k3.omega) * 2.0 + k4.omega,
                torque: k1.torque + (k2.torque + k3.torque) * 2.0 + k4.torque,
            };
            Some(x.axpy(&sum, h / 6.0)).filter(FlexState::is_finite)
        })();
        match stepped {
            Some(next) => {
                self.state = next;
                true
            }
            None => {
                self.state.qd = Vector3::zeros();
                self.state.omega = Vector4::zeros();
                self.state.torque = Vector4::zeros();
                false
            }
        }
    }

    /// Kinetic energy of platform, leg masses and rotors, J (for tests).
    pub fn kinetic_energy(&self) -> f64 {
        let s = &self.state;
        let mut e = 0.5
            * (self.platform.mass_kg * (s.qd.x * s.qd.x + s.qd.y * s.qd.y)
                + self.platform.inertia_kg_m2 * s.qd.z * s.qd.z);
        for i in 0..4 {
            let leg = &self.legs[i];
            e += 0.5 * leg.rotor_inertia_kg_m2 * s.omega[i] * s.omega[i];
            // velocity of the leg mass by a central difference of its position
            let pos = |t: f64| {
                let q = s.q + s.qd * t;
                let (c, sn) = (q.z.cos(), q.z.sin());
                let b = Vector2::from(leg.platform_anchor_m);
                let anchor =
                    Vector2::new(q.x, q.y) + Vector2::new(c * b.x - sn * b.y, sn * b.x + c * b.y);
                let d = anchor - Vector2::from(leg.base_anchor_m);
                anchor - d / d.norm() * leg.moving_mass_offset_m
            };
            let eps = 1e-6;
            let v = (pos(eps) - pos(-eps)) / (2.0 * eps);
            e += 0.5 * leg.moving_mass_kg * v.norm_squared();
        }
        e
    }

    /// Potential energy stored in the transmissions, J (for tests).
    pub fn spring_energy(&self) -> f64 {
        let k = self.kinematics(&self.state);
        (0..4)
            .map(|i| {
                let leg = &self.legs[i];
                let delta = leg.screw_length_m(self.state.theta[i]) - k[i].l;
                let e = (delta.abs() - 0.5 * leg.backlash_m).max(0.0);
                0.5 * leg.stiffness_n_per_m * e * e
            })
            .sum()
    }

    /// Row i of ∂l/∂q at the current state (for tests).
    pub fn jacobian_row(&self, i: usize) -> Vector3<f64> {
        self.kinematics(&self.state)[i.min(3)].j
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn leg(i: usize) -> LegPhysics {
        let p = robot::RobotParams::default();
        let g = &p.geometry;
        LegPhysics {
            base_anchor_m: g.base_anchors_m[i],
            platform_anchor_m: g.platform_anchors_m[i],
            leg_offset_m: g.leg_offset_m[i],
            lead_m: g.screw_lead_m,
            efficiency: 0.9,
            rotor_inertia_kg_m2: 5e-5,
            torque_constant_ratio: 1.0,
            current_loop_s: 5e-4,
            ripple: (0.0, 24.0, 0.0),
            cogging: (0.0, 72.0, 0.0),
            stiffness_n_per_m: 5e7,
            damping_n_s_per_m: 2000.0,
            backlash_m: 4e-6,
            viscous_n_s_per_m: 40.0,
            coulomb_n: 20.0,
            breakaway_n: 26.0,
            stribeck_m_per_s: 0.002,
            regularisation_m_per_s: 2e-4,
            friction_ripple: (0.0, 0.0),
            moving_mass_kg: 0.8,
            moving_mass_offset_m: 0.25,
        }
    }

    fn plant(f: impl Fn(&mut LegPhysics)) -> FlexPlant {
        let legs = std::array::from_fn(|i| {
            let mut l = leg(i);
            f(&mut l);
            l
        });
        FlexPlant::at_rest(
            legs,
            PlatformPhysics {
                mass_kg: 15.0,
                inertia_kg_m2: 0.05,
            },
            Vector3::new(0.01, -0.02, 0.03),
        )
    }

    /// Without friction, damping and input, kinetic plus spring energy stays
    /// constant: the leg-mass terms of M(q) and its bias J̇_c q̇ are consistent.
    #[test]
    fn energy_is_conserved_without_friction_damping_and_input() {
        let mut p = plant(|l| {
            l.viscous_n_s_per_m = 0.0;
            l.coulomb_n = 0.0;
            l.breakaway_n = 0.0;
            l.damping_n_s_per_m = 0.0;
            l.backlash_m = 0.0;
            l.current_loop_s = 0.0;
        });
        p.state.qd = Vector3::new(0.1, -0.05, 0.3);
        let l = p.leg_lengths();
        let ld = p.leg_velocities();
        for i in 0..4 {
            p.state.theta[i] = p.legs[i].screw_angle_rad(l[i]);
            p.state.omega[i] = TAU * ld[i] / p.legs[i].lead_m;
        }
        let e0 = p.kinetic_energy() + p.spring_energy();
        let mut worst: f64 = 0.0;
        for _ in 0..4000 {
            assert!(p.step(&Vector4::zeros(), 2.5e-5));
            let e = p.kinetic_energy() + p.spring_energy();
            worst = worst.max((e - e0).abs() / e0);
        }
        println!("energy {e0:.6} J, worst relative drift {worst:.2e} over 0.1 s");
        assert!(worst < 1e-4, "relative drift {worst:e}");
        assert!(
            (p.state.q - Vector3::new(0.01, -0.02, 0.03)).norm() > 0.005,
            "it moved"
        );
    }

    /// The current loop: a torque step reaches 1 − 1/e of its value after T_i
    /// and is complete after 5 T_i; with a torque-constant error the settled
    /// torque is k·τ.
    #[test]
    fn the_current_loop_lags_a_torque_step_by_its_time_constant() {
        let mut p = plant(|l| {
            l.current_loop_s = 5e-4;
            l.torque_constant_ratio = 1.04;
        });
        let cmd = Vector4::new(0.5, 0.0, 0.0, 0.0);
        let h = 2.5e-5;
        for _ in 0..20 {
            p.step(&cmd, h);
        }
        let at_t = p.state.torque[0];
        for _ in 0..80 {
            p.step(&cmd, h);
        }
        let at_5t = p.state.torque[0];
        println!("after T_i {at_t:.4} N·m, after 5 T_i {at_5t:.4} N·m");
        assert!(
            (at_t - 0.5 * (1.0 - (-1.0f64).exp())).abs() < 1e-4,
            "{at_t}"
        );
        assert!(
            (at_5t - 0.5 * (1.0 - (-5.0f64).exp())).abs() < 1e-4,
            "{at_5t}"
        );
        // the motor's acceleration sees 1.04 × the loop's torque
        let s = p.state;
        let d = p.derivative(&s, &cmd).unwrap();
        let x_m = p.legs[0].screw_length_m(s.theta[0]);
        let k = p.kinematics(&s);
        let f = p.force_of(&s, 0, &k[0]);
        let fr = p.legs[0].friction_n(p.legs[0].lead_m * s.omega[0] / TAU, x_m);
        let load = p.legs[0].lead_m / (TAU * 0.9) * (f + fr);
        let tau = d.omega[0] * 5e-5 + load;
        assert!(
            (tau - 1.04 * s.torque[0]).abs() < 1e-9,
            "{tau} vs {}",
            s.torque[0]
        );
    }

    /// Lost motion: on a reversal the motor turns through the backlash gap
    /// before the leg follows, so the encoder does not measure the leg.
    #[test]
    fn a_reversal_shows_the_backlash_as_lost_motion() {
        let backlash = 1e-5;
        let mut p = plant(|l| {
            l.backlash_m = backlash;
            l.coulomb_n = 5.0;
            l.breakaway_n = 5.0;
        });
        // Leg 1's motor follows a slow ramp out, then in, with a stiff
        // position loop; legs 2..4 brake (torque against their motor rate),
        // so the transmission of leg 1 pushes moving out and pulls moving in:
        // x_m − l swings by the gap plus twice the elastic deflection.
        let h = 5e-5;
        let mut deflection_out = 0.0;
        let mut target = p.state.theta[0];
        for k in 0..16000 {
            let v = if k < 8000 { 0.5 } else { -0.5 }; // rad/s ≈ 0.8 mm/s
            target += v * h;
            let s = p.state;
            let cmd = Vector4::from_fn(|i, _| {
                if i == 0 {
                    (2.0 * (target - s.theta[0]) - 0.05 * (s.omega[0] - v)).clamp(-1.0, 1.0)
                } else {
                    -0.05 * s.omega[i]
                }
            });
            p.step(&cmd, h);
            if k == 7999 {
                let l = p.leg_lengths()[0];
                deflection_out = p.legs[0].screw_length_m(p.state.theta[0]) - l;
            }
        }
        let l = p.leg_lengths()[0];
        let deflection_in = p.legs[0].screw_length_m(p.state.theta[0]) - l;
        let swing = deflection_out - deflection_in;
        println!(
            "x_m − l: {:.2} µm moving out, {:.2} µm moving in: {:.2} µm lost motion (gap {:.1} µm)",
            deflection_out * 1e6,
            deflection_in * 1e6,
            swing * 1e6,
            backlash * 1e6
        );
        assert!(deflection_out > 0.5 * backlash && deflection_in < -0.5 * backlash);
        assert!(swing > backlash && swing < backlash + 5e-6, "{swing}");
    }

    /// Break-away: a force between F_c and F_s creeps far slower than one
    /// above F_s slides, and sliding friction falls back towards F_c.
    #[test]
    fn friction_breaks_away_above_the_coulomb_level() {
        let l = leg(0);
        let peak = (1..2000)
            .map(|k| l.friction_n(k as f64 * 1e-6, 0.0))
            .fold(0.0f64, f64::max);
        let sliding = l.friction_n(0.05, 0.0) - l.viscous_n_s_per_m * 0.05;
        println!("peak {peak:.2} N near rest, {sliding:.2} N sliding at 50 mm/s");
        assert!(peak > 0.95 * l.breakaway_n && peak <= l.breakaway_n);
        assert!((sliding - l.coulomb_n).abs() < 0.01);
        assert!(l.friction_n(-1e-3, 0.0) < 0.0);
        // pitch ripple: the friction varies with position along one lead
        let mut r = leg(0);
        r.friction_ripple = (0.05, 0.0);
        let f: Vec<f64> = (0..8)
            .map(|k| r.friction_n(0.05, k as f64 * r.lead_m / 8.0) - r.viscous_n_s_per_m * 0.05)
            .collect();
        let (lo, hi) = f
            .iter()
            .fold((f64::MAX, f64::MIN), |(a, b), v| (a.min(*v), b.max(*v)));
        assert!((hi - lo - 2.0).abs() < 0.05, "{lo}..{hi}");
    }

    #[test]
    fn ripple_is_tied_to_the_motor_angle() {
        let mut l = leg(0);
        l.ripple = (0.01, 24.0, 0.3);
        l.cogging = (0.005, 72.0, 1.0);
        let period = TAU / 24.0;
        for k in 0..10 {
            let th = 0.1 * k as f64;
            assert!((l.ripple_nm(th, 1.0) - l.ripple_nm(th + 3.0 * period, 1.0)).abs() < 1e-12);
        }
        let peak = |tau: f64| {
            (0..10000)
                .map(|k| l.ripple_nm(k as f64 * TAU / 10000.0, tau).abs())
                .fold(0.0, f64::max)
        };
        // at the rated torque both act; without current only the cogging
        assert!(
            peak(1.0) > 0.01 && peak(1.0) <= 0.015 + 1e-12,
            "{}",
            peak(1.0)
        );
        assert!((peak(0.0) - 0.005).abs() < 1e-6, "{}", peak(0.0));
    }

    #[test]
    fn non_finite_commands_are_zero_and_a_diverging_step_is_undone() {
        let mut p = plant(|_| {});
        assert!(p.step(&Vector4::new(f64::NAN, 0.0, f64::INFINITY, 0.0), 1e-4));
        assert!(p.state.is_finite());
        p.state.qd.x = f64::NAN;
        assert!(!p.step(&Vector4::zeros(), 1e-4));
        assert!(p.state.is_finite());
    }
}
