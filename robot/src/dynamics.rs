//! Dynamics in independent coordinates (paper §4.1), the state-space
//! form for the controller (paper eq. 3–5), and the redistribution matrix with
//! the reducing projection of the decentralised controller (paper eq. 7–9).
//!
//! The model: kinetic energy T = ½ q̇ᵀ M_p q̇ + ½ l̇ᵀ M_m l̇ with l̇ = J q̇, so
//! M(q) = M_p + Jᵀ M_m J, and Lagrange's equations give exactly
//! M(q) q̈ + Jᵀ M_m J̇ q̇ = Jᵀ (f − friction(l̇)) (the Christoffel terms of
//! Jᵀ M_m J reduce to Jᵀ M_m J̇ q̇ because M_m is constant). No gravity: the
//! mechanism is horizontal (paper §5.1).

use nalgebra::{Matrix3, Matrix3x4, Matrix4, Matrix6, Matrix6x4, Vector3, Vector4, Vector6};

use crate::kinematics::Mechanism;

/// How the smooth Coulomb friction enters the state-space form.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum CoulombForm {
    /// Coulomb friction is returned separately as the affine term `d` of
    /// ẋ = F(x)x + G(x)u + d(x): a known disturbance for the prediction, exact
    /// at the linearisation state. Recommended for the MPC.
    Affine,
    /// Coulomb friction is folded into F(x) by the secant decomposition
    /// F_c tanh(l̇/v_s) = [F_c tanh(l̇/v_s)/l̇] · l̇ (Valášek and Steinbauer),
    /// so d = 0. Exact too, but near l̇ = 0 the factor is F_c/v_s, a very stiff
    /// damping that the predictions then carry over the whole horizon.
    Secant,
}

/// The state-dependent linear model of paper eq. (5),
/// ẋ = F(x) x + G(x) u + d(x) with x = [q; q̇] and u the four motor torques, N·m.
#[allow(non_snake_case)]
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StateSpace {
    /// State matrix F(x), 6×6: [[0, I], [0, −M⁻¹Jᵀ(M_m J̇ + C_v J (+ C_c J))]].
    pub F: Matrix6<f64>,
    /// Input matrix G(x), 6×4: [[0], [M⁻¹ Jᵀ k]] with k = 2πη/h.
    pub G: Matrix6x4<f64>,
    /// Affine term d(x): [0; −M⁻¹Jᵀ F_c tanh(l̇/v_s)] for [`CoulombForm::Affine`],
    /// zero for [`CoulombForm::Secant`].
    pub d: Vector6<f64>,
}

/// A torque vector split by the reducing projection of paper eq. (9).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TorqueSplit {
    /// u_red = Aᵀ(AAᵀ)⁻¹A u: the least-norm torques producing the same
    /// generalised forces as u, N·m.
    pub reduced: Vector4<f64>,
    /// (I − P) u: the antagonistic part, which only strains the mechanism, N·m.
    pub null_space: Vector4<f64>,
}

impl Mechanism {
    /// The mass matrix M(q) = M_p + Jᵀ M_m J (3×3), with
    /// M_p = diag(m, m, I_z) and M_m = diag(J_rotor,i (2π/h)²). Units: kg in the
    /// x, y block, kg·m per rad off the diagonal, kg·m² per rad² for φ.
    #[allow(non_snake_case)]
    pub fn mass_matrix(&self, q: &Vector3<f64>) -> Matrix3<f64> {
        let J = self.jacobian(q);
        self.mass_matrix_with(&J)
    }

    /// The reflected rotor inertia per leg, J_rotor(2π/h)², kg.
    pub fn reflected_inertia_kg(&self) -> Vector4<f64> {
        self.m_motor
    }

    /// Leg forces from motor torques, f = τ·2π·η/h, N (docs/ARCHITECTURE.md, "The simulated world").
    pub fn leg_forces(&self, torques_nm: &Vector4<f64>) -> Vector4<f64> {
        torques_nm * self.force_per_torque
    }

    /// Friction force per leg opposing the leg velocity,
    /// c_v l̇ + F_c tanh(l̇/v_s), N (viscous plus smooth Coulomb).
    pub fn friction_forces(&self, leg_velocities_m_per_s: &Vector4<f64>) -> Vector4<f64> {
        let d = &self.params().dynamics;
        Vector4::from_fn(|i, _| {
            let v = leg_velocities_m_per_s[i];
            d.viscous_friction_n_s_per_m[i] * v
                + d.coulomb_friction_n[i] * (v / d.coulomb_smoothing_m_per_s).tanh()
        })
    }

    /// Direct dynamics: q̈ from M(q) q̈ + Jᵀ M_m J̇ q̇ = Jᵀ (f − friction(l̇)),
    /// f = τ·2π·η/h (docs/ARCHITECTURE.md, "The simulated world"; paper eq. 2 in independent coordinates, eq. 3).
    /// `None` if M(q) is not positive definite (degenerate leg, NaN state).
    #[allow(non_snake_case)]
    pub fn acceleration(
        &self,
        q: &Vector3<f64>,
        qd: &Vector3<f64>,
        torques_nm: &Vector4<f64>,
    ) -> Option<Vector3<f64>> {
        let J = self.jacobian(q);
        let Jd = self.jacobian_dot(q, qd);
        let M = self.mass_matrix_with(&J);
        let ld = J * qd;
        let rhs = J.transpose()
            * (self.leg_forces(torques_nm)
                - self.friction_forces(&ld)
                - self.m_motor.component_mul(&(Jd * qd)));
        let qdd = M.cholesky()?.solve(&rhs);
        qdd.iter().all(|v| v.is_finite()).then_some(qdd)
    }

    /// Kinetic energy ½ q̇ᵀ M(q) q̇ (platform plus rotors), J.
    pub fn kinetic_energy(&self, q: &Vector3<f64>, qd: &Vector3<f64>) -> f64 {
        0.5 * qd.dot(&(self.mass_matrix(q) * qd))
    }

    /// The state-space form ẋ = F(x)x + G(x)u + d(x) of paper eq. (5) (from
    /// eq. 3 and 4), for x = [q; q̇] and u the motor torques (N·m), recomputed
    /// for the current state as the paper prescribes; a controller discretises it
    /// each cycle (eq. 6). The output matrix H of eq. (5) is [I 0] and not
    /// returned.
    ///
    /// The velocity term Jᵀ M_m J̇(q, q̇) q̇ and the viscous friction go into F
    /// (the decomposition: J̇ depends on x, and multiplies q̇). Coulomb friction
    /// goes into `d` or into F according to `coulomb` (see [`CoulombForm`]).
    /// F x + G u + d equals [q̇; q̈] of [`Self::acceleration`] to rounding.
    /// `None` if M(q) is not positive definite.
    #[allow(non_snake_case)]
    pub fn state_space(&self, x: &Vector6<f64>, coulomb: CoulombForm) -> Option<StateSpace> {
        let q = x.fixed_rows::<3>(0).into_owned();
        let qd = x.fixed_rows::<3>(3).into_owned();
        let J = self.jacobian(&q);
        let Jd = self.jacobian_dot(&q, &qd);
        let chol = self.mass_matrix_with(&J).cholesky()?;
        let dyn_p = &self.params().dynamics;
        let ld = J * qd;
        // Leg-space damping: viscous, plus the Coulomb secant in the secant form.
        let mut damping = Vector4::from(dyn_p.viscous_friction_n_s_per_m);
        let mut coulomb_force = Vector4::zeros();
        for i in 0..4 {
            let vs = dyn_p.coulomb_smoothing_m_per_s;
            let fc = dyn_p.coulomb_friction_n[i];
            match coulomb {
                CoulombForm::Affine => coulomb_force[i] = fc * (ld[i] / vs).tanh(),
                CoulombForm::Secant => damping[i] += fc * tanh_secant(ld[i], vs),
            }
        }
        // Leg-space matrix multiplying q̇: M_m J̇ + C J (4×3).
        let leg_term =
            Matrix4::from_diagonal(&self.m_motor) * Jd + Matrix4::from_diagonal(&damping) * J;
        let Fvv = -chol.solve(&(J.transpose() * leg_term));
        let Gv = chol.solve(&(J.transpose() * self.force_per_torque));
        let dv = -chol.solve(&(J.transpose() * coulomb_force));
        let mut F = Matrix6::zeros();
        F.fixed_view_mut::<3, 3>(0, 3)
            .copy_from(&Matrix3::identity());
        F.fixed_view_mut::<3, 3>(3, 3).copy_from(&Fvv);
        let mut G = Matrix6x4::zeros();
        G.fixed_view_mut::<3, 4>(3, 0).copy_from(&Gv);
        let mut d = Vector6::zeros();
        d.fixed_rows_mut::<3>(3).copy_from(&dv);
        Some(StateSpace { F, G, d })
    }

    /// The redistribution matrix A(q) = Jᵀ k (3×4) of paper eq. (7), k = 2πη/h:
    /// generalised forces (N, N, N·m) produced by the four motor torques (N·m),
    /// i.e. Jᵀ scaled to torques (the paper's RᵀT).
    #[allow(non_snake_case)]
    pub fn redistribution_matrix(&self, q: &Vector3<f64>) -> Matrix3x4<f64> {
        self.jacobian(q).transpose() * self.force_per_torque
    }

    #[allow(non_snake_case)]
    fn mass_matrix_with(&self, J: &nalgebra::Matrix4x3<f64>) -> Matrix3<f64> {
        let d = &self.params().dynamics;
        let Mp = Matrix3::from_diagonal(&Vector3::new(
            d.platform_mass_kg,
            d.platform_mass_kg,
            d.platform_inertia_kg_m2,
        ));
        let M = Mp + J.transpose() * Matrix4::from_diagonal(&self.m_motor) * J;
        // Symmetric by construction; symmetrise against rounding.
        (M + M.transpose()) * 0.5
    }
}

/// The reducing projection P = Aᵀ(AAᵀ)⁻¹A of paper eq. (9) as a 4×4 matrix.
///
/// Computed without forming (AAᵀ)⁻¹: with the thin QR factorisation Aᵀ = QR,
/// P = QQᵀ (the orthogonal projector onto the range of Aᵀ), which is better
/// conditioned than solving with AAᵀ (whose condition number is the square of
/// A's). An orthogonal projector has |P| = 1, so the paper's assumption
/// |Aᵀ(AAᵀ)⁻¹A| ≤ |I| holds. `None` if A does not have full row rank 3
/// (a singular configuration).
#[allow(non_snake_case)]
pub fn projection_matrix(A: &Matrix3x4<f64>) -> Option<Matrix4<f64>> {
    let Q = orthonormal_range(A)?;
    Some(Q * Q.transpose())
}

/// Splits torques u into the reduced part u_red = Aᵀ(AAᵀ)⁻¹A u (paper eq. 9:
/// the least-norm torques with the same generalised forces, A u_red = A u, the
/// solution of eq. 7–8) and the null-space part (I − P) u. Uses the QR
/// factorisation of Aᵀ, no explicit inverse. `None` if A is rank deficient.
#[allow(non_snake_case)]
pub fn project_torques(A: &Matrix3x4<f64>, u: &Vector4<f64>) -> Option<TorqueSplit> {
    let Q = orthonormal_range(A)?;
    let reduced = Q * (Q.transpose() * u);
    Some(TorqueSplit {
        reduced,
        null_space: u - reduced,
    })
}

/// Q of the thin QR factorisation of Aᵀ (4×3, orthonormal columns spanning the
/// range of Aᵀ), or `None` if a diagonal element of R is negligible against the
/// largest.
#[allow(non_snake_case)]
fn orthonormal_range(A: &Matrix3x4<f64>) -> Option<nalgebra::Matrix4x3<f64>> {
    if !A.iter().all(|v| v.is_finite()) {
        return None;
    }
    let qr = A.transpose().qr();
    let r = qr.r();
    let diag = r.diagonal().abs();
    // A is finite, so R is: no NaN can slip through this comparison.
    if diag.min() <= 1e-12 * diag.max() {
        return None;
    }
    Some(qr.q())
}

/// tanh(v/v_s)/v, continuous at v = 0 (limit 1/v_s).
fn tanh_secant(v: f64, vs: f64) -> f64 {
    let z = v / vs;
    if z.abs() < 1e-4 {
        (1.0 - z * z / 3.0) / vs
    } else {
        z.tanh() / v
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::params::RobotParams;
    use proptest::prelude::*;

    fn nominal() -> Mechanism {
        Mechanism::new(RobotParams::default()).expect("default parameters are valid")
    }

    fn pose_in_workspace() -> impl Strategy<Value = Vector3<f64>> {
        let phi = 10.0_f64.to_radians();
        (-0.15..=0.15_f64, -0.15..=0.15_f64, -phi..=phi).prop_map(|(x, y, p)| Vector3::new(x, y, p))
    }

    fn velocity() -> impl Strategy<Value = Vector3<f64>> {
        // Up to 0.5 m/s and 2 rad/s; near zero often, where tanh is steep.
        prop_oneof![
            (-0.5..=0.5_f64, -0.5..=0.5_f64, -2.0..=2.0_f64),
            (-0.003..=0.003_f64, -0.003..=0.003_f64, -0.01..=0.01_f64),
        ]
        .prop_map(|(x, y, p)| Vector3::new(x, y, p))
    }

    fn torques() -> impl Strategy<Value = Vector4<f64>> {
        proptest::array::uniform4(-3.0..=3.0_f64).prop_map(Vector4::from)
    }

    proptest! {
        #[test]
        #[allow(non_snake_case)]
        fn mass_matrix_is_symmetric_positive_definite(q in pose_in_workspace()) {
            let m = nominal();
            let M = m.mass_matrix(&q);
            prop_assert!((M - M.transpose()).norm() < 1e-12);
            let eig = M.symmetric_eigenvalues();
            // Bounded below by the platform alone: the rotors only add inertia.
            prop_assert!(eig.min() >= 0.05 - 1e-9, "{}", eig);
            prop_assert!(M.cholesky().is_some());
        }

        #[test]
        #[allow(non_snake_case)]
        fn state_space_reproduces_the_direct_dynamics(
            q in pose_in_workspace(), qd in velocity(), u in torques()
        ) {
            let m = nominal();
            let qdd = m.acceleration(&q, &qd, &u).expect("M is positive definite in the workspace");
            let mut x = Vector6::zeros();
            x.fixed_rows_mut::<3>(0).copy_from(&q);
            x.fixed_rows_mut::<3>(3).copy_from(&qd);
            for form in [CoulombForm::Affine, CoulombForm::Secant] {
                let ss = m.state_space(&x, form).expect("M is positive definite in the workspace");
                let xd = ss.F * x + ss.G * u + ss.d;
                let err_v = (xd.fixed_rows::<3>(0) - qd).norm();
                let err_a = (xd.fixed_rows::<3>(3) - qdd).norm();
                prop_assert!(err_v < 1e-15);
                prop_assert!(err_a < 1e-9 * (1.0 + qdd.norm()), "{:?}: {} vs {}", form, xd, qdd);
                if form == CoulombForm::Secant {
                    prop_assert_eq!(ss.d, Vector6::zeros());
                }
                // Position rows are kinematic: F's top-left block is zero, top-right I.
                prop_assert_eq!(ss.F.fixed_view::<3, 3>(0, 0).into_owned(), Matrix3::zeros());
            }
        }

        #[test]
        #[allow(non_snake_case)]
        fn projection_is_idempotent_and_force_preserving(q in pose_in_workspace(), u in torques()) {
            let m = nominal();
            let A = m.redistribution_matrix(&q);
            let P = projection_matrix(&A).expect("A has full rank in the workspace");
            prop_assert!((P * P - P).norm() < 1e-12);
            prop_assert!((P - P.transpose()).norm() < 1e-12);
            let split = project_torques(&A, &u).expect("A has full rank in the workspace");
            prop_assert!((split.reduced - P * u).norm() < 1e-12);
            prop_assert!((A * split.reduced - A * u).norm() < 1e-9 * (1.0 + (A * u).norm()));
            // The null-space part produces no generalised force and is orthogonal.
            prop_assert!((A * split.null_space).norm() < 1e-9);
            prop_assert!(split.reduced.dot(&split.null_space).abs() < 1e-12);
            prop_assert!(split.reduced.norm() <= u.norm() + 1e-12);
            // Against the textbook formula with a solve.
            let AAt = A * A.transpose();
            let y = AAt.cholesky().expect("AAᵀ positive definite").solve(&(A * u));
            prop_assert!((A.transpose() * y - split.reduced).norm() < 1e-10);
        }
    }

    #[test]
    #[allow(non_snake_case)]
    fn projection_rejects_rank_deficiency() {
        let mut A = Matrix3x4::zeros();
        A[(0, 0)] = 1.0;
        A[(1, 1)] = 1.0;
        assert!(projection_matrix(&A).is_none());
        assert!(project_torques(&A, &Vector4::repeat(1.0)).is_none());
        A[(2, 2)] = f64::NAN;
        assert!(projection_matrix(&A).is_none());
    }

    #[test]
    fn equal_torques_pulling_against_each_other_are_null_space() {
        let m = nominal();
        let q = m.home();
        // At home opposite legs are antiparallel and all four have the same moment
        // arm, so (1, −1, 1, −1) pulls the legs against each other: no net force,
        // no moment. It is the null space of A, all antagonism.
        let a = m.redistribution_matrix(&q);
        let n = Vector4::new(1.0, -1.0, 1.0, -1.0);
        let split = project_torques(&a, &n).expect("full rank at home");
        assert!((a * n).norm() < 1e-12, "{}", a * n);
        assert!(split.reduced.norm() < 1e-12);
        assert!((split.null_space - n).norm() < 1e-12);
    }

    #[test]
    fn friction_is_odd_and_smooth() {
        let m = nominal();
        let v = Vector4::new(0.1, -0.1, 0.0, 1e-3);
        let f = m.friction_forces(&v);
        assert!((f[0] + f[1]).abs() < 1e-12);
        assert_eq!(f[2], 0.0);
        assert!((f[0] - (40.0 * 0.1 + 20.0 * (50.0_f64).tanh())).abs() < 1e-9);
        assert!((tanh_secant(1e-9, 0.002) - 500.0).abs() < 1e-6);
        assert!((tanh_secant(0.01, 0.002) - (5.0_f64).tanh() / 0.01).abs() < 1e-9);
    }
}
