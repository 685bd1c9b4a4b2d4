//! The mechanism model and its kinematics: inverse kinematics, the Jacobian and
//! its time derivative, direct kinematics by least squares over four legs, the
//! conditioning over the workspace, and the motor-angle / encoder relations.

use std::f64::consts::TAU;

use nalgebra::{Matrix3, Matrix4x3, Vector2, Vector3, Vector4};

use crate::params::{ParamError, RobotParams};

/// The 4×RPR mechanism built from one parameter set (nominal, calibrated or
/// true). Cheap to clone; every method is allocation-free.
#[derive(Debug, Clone)]
pub struct Mechanism {
    params: RobotParams,
    pub(crate) a: [Vector2<f64>; 4],
    pub(crate) b: [Vector2<f64>; 4],
    pub(crate) l0: Vector4<f64>,
    pub(crate) lead_m: f64,
    pub(crate) char_len_m: f64,
    /// Reflected rotor inertia per leg, J_rotor(2π/h)², kg.
    pub(crate) m_motor: Vector4<f64>,
    /// Leg force per motor torque, 2πη/h, N per N·m.
    pub(crate) force_per_torque: f64,
}

/// Options of the direct kinematics.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DkOptions {
    /// Iteration limit. Default 50 (Gauss–Newton needs 3–6 from the home pose).
    pub max_iterations: u32,
    /// Convergence when the step is below this, m (φ weighted by the
    /// characteristic length). Default 1e-12 m.
    pub step_tolerance_m: f64,
    /// Convergence when the gradient Jᵀr is below this, m. Default 1e-14 m.
    pub gradient_tolerance_m: f64,
}

impl Default for DkOptions {
    fn default() -> Self {
        Self {
            max_iterations: 50,
            step_tolerance_m: 1e-12,
            gradient_tolerance_m: 1e-14,
        }
    }
}

/// How the direct kinematics ended. A numerical outcome, not an error.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum DkStatus {
    /// Step or gradient below tolerance: `pose` is the least-squares pose.
    Converged,
    /// The iteration limit was reached; `pose` is the best iterate.
    IterationLimit,
    /// JᵀJ could not be factorised (singular configuration or degenerate guess);
    /// `pose` is the best iterate.
    Singular,
    /// A length or the guess was NaN or infinite; `pose` is the guess.
    NonFinite,
}

/// The result of the direct kinematics.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DkSolution {
    /// The pose q = (x, y, φ) minimising Σ (lᵢ(q) − Lᵢ)².
    pub q: Vector3<f64>,
    /// How the iteration ended.
    pub status: DkStatus,
    /// Iterations used.
    pub iterations: u32,
    /// Residuals lᵢ(q) − Lᵢ at `q`, m. With four legs and three degrees of freedom
    /// they are zero only for consistent lengths; their size tells how
    /// inconsistent the four measured lengths are.
    pub residual_m: Vector4<f64>,
}

impl DkSolution {
    /// Root-mean-square residual over the four legs, m.
    pub fn residual_rms_m(&self) -> f64 {
        (self.residual_m.norm_squared() / 4.0).sqrt()
    }
}

/// Conditioning of J over a grid in the workspace.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Conditioning {
    /// Largest condition number found.
    pub worst: f64,
    /// Pose of the largest.
    pub worst_q: Vector3<f64>,
    /// Smallest condition number found.
    pub best: f64,
    /// Pose of the smallest.
    pub best_q: Vector3<f64>,
}

impl Mechanism {
    /// Builds the model from a parameter set, after [`RobotParams::validate`].
    pub fn new(params: RobotParams) -> Result<Self, ParamError> {
        params.validate()?;
        let g = &params.geometry;
        let d = &params.dynamics;
        let v = |p: [f64; 2]| Vector2::new(p[0], p[1]);
        let ratio = TAU / g.screw_lead_m;
        Ok(Self {
            a: g.base_anchors_m.map(v),
            b: g.platform_anchors_m.map(v),
            l0: Vector4::from(g.leg_offset_m),
            lead_m: g.screw_lead_m,
            char_len_m: g.characteristic_length_m(),
            m_motor: Vector4::from(d.rotor_inertia_kg_m2) * ratio * ratio,
            force_per_torque: ratio * d.screw_efficiency,
            params,
        })
    }

    /// The parameter set this model was built from.
    pub fn params(&self) -> &RobotParams {
        &self.params
    }

    /// The home pose as q.
    pub fn home(&self) -> Vector3<f64> {
        self.params.geometry.home_pose.to_vector()
    }

    /// Inverse kinematics: leg lengths lᵢ(q) = |p + R(φ)bᵢ − aᵢ|, m (docs/ARCHITECTURE.md, "The simulated world").
    pub fn leg_lengths(&self, q: &Vector3<f64>) -> Vector4<f64> {
        let (c, s) = (q.z.cos(), q.z.sin());
        Vector4::from_fn(|i, _| self.leg_vector(q, c, s, i).norm())
    }

    /// The Jacobian J = ∂l/∂q (4×3), analytically: row i is
    /// [uᵢᵀ, (R bᵢ) × uᵢ] with uᵢ = dᵢ/lᵢ the leg's unit vector. Units: 1 in the
    /// x and y columns, m/rad in the φ column.
    #[allow(non_snake_case)]
    pub fn jacobian(&self, q: &Vector3<f64>) -> Matrix4x3<f64> {
        let (c, s) = (q.z.cos(), q.z.sin());
        let mut J = Matrix4x3::zeros();
        for i in 0..4 {
            let rb = rotate(c, s, &self.b[i]);
            let d = Vector2::new(q.x, q.y) + rb - self.a[i];
            let u = d / d.norm();
            J[(i, 0)] = u.x;
            J[(i, 1)] = u.y;
            J[(i, 2)] = cross(&rb, &u);
        }
        J
    }

    /// The time derivative J̇(q, q̇) of the Jacobian, analytically: with
    /// ḋᵢ = ṗ + φ̇ E R bᵢ (E the 90° rotation), l̇ᵢ = uᵢ·ḋᵢ and
    /// u̇ᵢ = (ḋᵢ − uᵢ l̇ᵢ)/lᵢ, row i is [u̇ᵢᵀ, (R bᵢ) × u̇ᵢ − φ̇ (R bᵢ)·uᵢ].
    #[allow(non_snake_case)]
    pub fn jacobian_dot(&self, q: &Vector3<f64>, qd: &Vector3<f64>) -> Matrix4x3<f64> {
        let (c, s) = (q.z.cos(), q.z.sin());
        let mut Jd = Matrix4x3::zeros();
        for i in 0..4 {
            let rb = rotate(c, s, &self.b[i]);
            let d = Vector2::new(q.x, q.y) + rb - self.a[i];
            let l = d.norm();
            let u = d / l;
            let erb = Vector2::new(-rb.y, rb.x);
            let dd = Vector2::new(qd.x, qd.y) + erb * qd.z;
            let ud = (dd - u * u.dot(&dd)) / l;
            Jd[(i, 0)] = ud.x;
            Jd[(i, 1)] = ud.y;
            Jd[(i, 2)] = cross(&rb, &ud) - qd.z * rb.dot(&u);
        }
        Jd
    }

    /// Leg velocities l̇ = J(q) q̇, m/s.
    pub fn leg_velocities(&self, q: &Vector3<f64>, qd: &Vector3<f64>) -> Vector4<f64> {
        self.jacobian(q) * qd
    }

    /// Direct kinematics from four leg lengths: the pose minimising
    /// Σ (lᵢ(q) − Lᵢ)² by Levenberg–Marquardt (Gauss–Newton with a damping that
    /// is only raised when a step fails to reduce the residual), from `guess`.
    /// Redundant (four legs, three DOF), so inconsistent lengths give a nonzero
    /// residual instead of a failure. Which of the mechanism's assembly modes is
    /// found depends on the guess: start from the home pose or the last known one.
    #[allow(non_snake_case)]
    pub fn direct_kinematics(
        &self,
        lengths_m: &Vector4<f64>,
        guess: &Vector3<f64>,
        options: &DkOptions,
    ) -> DkSolution {
        let residual = |q: &Vector3<f64>| self.leg_lengths(q) - lengths_m;
        if !lengths_m.iter().chain(guess.iter()).all(|v| v.is_finite()) {
            return DkSolution {
                q: *guess,
                status: DkStatus::NonFinite,
                iterations: 0,
                residual_m: Vector4::repeat(f64::NAN),
            };
        }
        let weight = Vector3::new(1.0, 1.0, self.char_len_m);
        let mut q = *guess;
        let mut r = residual(&q);
        let mut cost = r.norm_squared();
        let mut lambda = 1e-6;
        let mut status = DkStatus::IterationLimit;
        let mut iterations = 0;
        while iterations < options.max_iterations {
            iterations += 1;
            let J = self.jacobian(&q);
            let g = J.transpose() * r;
            if g.component_mul(&Vector3::new(1.0, 1.0, 1.0 / self.char_len_m))
                .norm()
                < options.gradient_tolerance_m
            {
                status = DkStatus::Converged;
                break;
            }
            let H = J.transpose() * J;
            let mut accepted = false;
            // Raise the damping until a step reduces the cost (bounded tries).
            for _ in 0..16 {
                let damped = H + Matrix3::from_diagonal(&H.diagonal()) * lambda;
                let Some(chol) = damped.cholesky() else {
                    lambda *= 10.0;
                    continue;
                };
                let step = -chol.solve(&g);
                let q_new = q + step;
                let r_new = residual(&q_new);
                let cost_new = r_new.norm_squared();
                if cost_new.is_finite() && cost_new <= cost {
                    let step_size = step.component_mul(&weight).norm();
                    q = q_new;
                    r = r_new;
                    cost = cost_new;
                    lambda = (lambda * 0.1).max(1e-12);
                    accepted = true;
                    if step_size < options.step_tolerance_m {
                        status = DkStatus::Converged;
                    }
                    break;
                }
                lambda *= 10.0;
            }
            if status == DkStatus::Converged {
                break;
            }
            if !accepted {
                // No descent step exists at this damping: either a minimum to
                // machine precision or a singular configuration.
                status = if H.cholesky().is_some() {
                    DkStatus::Converged
                } else {
                    DkStatus::Singular
                };
                break;
            }
        }
        DkSolution {
            q,
            status,
            iterations,
            residual_m: r,
        }
    }

    /// Condition number of J(q) (ratio of the largest to the smallest singular
    /// value), raw: φ in rad, so the φ column is in m/rad. Infinite at a
    /// singularity.
    pub fn condition_number(&self, q: &Vector3<f64>) -> f64 {
        condition(&self.jacobian(q))
    }

    /// Condition number of J(q) with its φ column divided by the characteristic
    /// length (the platform's circumradius), i.e. with the rotation measured as
    /// arc length at the platform anchors: dimensionless and 1 for an isotropic
    /// mechanism.
    #[allow(non_snake_case)]
    pub fn scaled_condition_number(&self, q: &Vector3<f64>) -> f64 {
        let mut J = self.jacobian(q);
        J.column_mut(2).scale_mut(1.0 / self.char_len_m);
        condition(&J)
    }

    /// Scans the workspace box on a regular grid of `points_per_axis`³ poses
    /// (at least 2 per axis; bounds included) and returns the worst and best
    /// condition number, raw ([`Self::condition_number`]) if `scaled` is false,
    /// scaled ([`Self::scaled_condition_number`]) if true.
    pub fn workspace_conditioning(&self, points_per_axis: usize, scaled: bool) -> Conditioning {
        let n = points_per_axis.max(2);
        let w = &self.params.geometry.workspace;
        let at = |r: [f64; 2], k: usize| r[0] + (r[1] - r[0]) * k as f64 / (n - 1) as f64;
        let mut out = Conditioning {
            worst: f64::NEG_INFINITY,
            worst_q: Vector3::zeros(),
            best: f64::INFINITY,
            best_q: Vector3::zeros(),
        };
        for ix in 0..n {
            for iy in 0..n {
                for ip in 0..n {
                    let q = Vector3::new(
                        at(w.x_range_m, ix),
                        at(w.y_range_m, iy),
                        at(w.phi_range_rad, ip),
                    );
                    let k = if scaled {
                        self.scaled_condition_number(&q)
                    } else {
                        self.condition_number(&q)
                    };
                    let k = if k.is_nan() { f64::INFINITY } else { k };
                    if k > out.worst {
                        out.worst = k;
                        out.worst_q = q;
                    }
                    if k < out.best {
                        out.best = k;
                        out.best_q = q;
                    }
                }
            }
        }
        out
    }

    /// Motor angles θᵢ = 2π (lᵢ − l₀ᵢ)/h from leg lengths, rad.
    pub fn motor_angles(&self, lengths_m: &Vector4<f64>) -> Vector4<f64> {
        (lengths_m - self.l0) * (TAU / self.lead_m)
    }

    /// Leg lengths lᵢ = l₀ᵢ + h θᵢ/2π from motor angles, m.
    pub fn leg_lengths_from_motor_angles(&self, angles_rad: &Vector4<f64>) -> Vector4<f64> {
        self.l0 + angles_rad * (self.lead_m / TAU)
    }

    /// Motor angular velocity from leg velocity, θ̇ = 2π l̇/h, rad/s.
    pub fn motor_velocities(&self, leg_velocities_m_per_s: &Vector4<f64>) -> Vector4<f64> {
        leg_velocities_m_per_s * (TAU / self.lead_m)
    }

    /// The leg vector dᵢ = p + R(φ)bᵢ − aᵢ of leg `leg` (0..=3), m, from the base
    /// anchor to the platform anchor.
    ///
    /// # Panics
    /// If `leg` > 3.
    pub fn leg_vector_at(&self, q: &Vector3<f64>, leg: usize) -> Vector2<f64> {
        self.leg_vector(q, q.z.cos(), q.z.sin(), leg)
    }

    fn leg_vector(&self, q: &Vector3<f64>, c: f64, s: f64, i: usize) -> Vector2<f64> {
        Vector2::new(q.x, q.y) + rotate(c, s, &self.b[i]) - self.a[i]
    }
}

/// Encoder counts of a motor angle measured from the encoder's zero:
/// ⌊θ·cpr/2π⌋ (an incremental encoder shows the last edge passed, so the floor,
/// not the rounding). Saturates at the i64 range; NaN gives 0.
pub fn angle_to_counts(angle_rad: f64, counts_per_rev: u32) -> i64 {
    (angle_rad * f64::from(counts_per_rev) / TAU).floor() as i64
}

/// Motor angle of an encoder count, rad: counts·2π/cpr (the angle of the count's
/// lower edge; add π/cpr for the centre of the count).
pub fn counts_to_angle(counts: i64, counts_per_rev: u32) -> f64 {
    counts as f64 * TAU / f64::from(counts_per_rev)
}

fn rotate(c: f64, s: f64, v: &Vector2<f64>) -> Vector2<f64> {
    Vector2::new(c * v.x - s * v.y, s * v.x + c * v.y)
}

/// z component of the planar cross product a × b.
fn cross(a: &Vector2<f64>, b: &Vector2<f64>) -> f64 {
    a.x * b.y - a.y * b.x
}

#[allow(non_snake_case)]
fn condition(J: &Matrix4x3<f64>) -> f64 {
    let sv = J.svd(false, false).singular_values;
    sv.max() / sv.min()
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn nominal() -> Mechanism {
        Mechanism::new(RobotParams::default()).expect("default parameters are valid")
    }

    fn pose_in_workspace() -> impl Strategy<Value = Vector3<f64>> {
        let phi = 10.0_f64.to_radians();
        (-0.15..=0.15_f64, -0.15..=0.15_f64, -phi..=phi).prop_map(|(x, y, p)| Vector3::new(x, y, p))
    }

    fn velocity() -> impl Strategy<Value = Vector3<f64>> {
        (-0.5..=0.5_f64, -0.5..=0.5_f64, -2.0..=2.0_f64).prop_map(|(x, y, p)| Vector3::new(x, y, p))
    }

    proptest! {
        #[test]
        fn ik_dk_round_trip(q in pose_in_workspace()) {
            let m = nominal();
            let l = m.leg_lengths(&q);
            let sol = m.direct_kinematics(&l, &m.home(), &DkOptions::default());
            prop_assert_eq!(sol.status, DkStatus::Converged);
            prop_assert!((sol.q - q).norm() < 1e-10, "q {:?} got {:?}", q, sol.q);
            prop_assert!(sol.residual_rms_m() < 1e-12);
            prop_assert!(sol.iterations <= 12, "{} iterations", sol.iterations);
        }

        #[test]
        fn jacobian_matches_finite_differences(q in pose_in_workspace()) {
            let m = nominal();
            let j = m.jacobian(&q);
            let h = 1e-6;
            for k in 0..3 {
                let mut dq = Vector3::zeros();
                dq[k] = h;
                let fd = (m.leg_lengths(&(q + dq)) - m.leg_lengths(&(q - dq))) / (2.0 * h);
                prop_assert!((fd - j.column(k)).norm() < 1e-8, "column {}: {:?} vs {:?}", k, fd, j.column(k));
            }
        }

        #[test]
        fn jacobian_dot_matches_finite_differences(q in pose_in_workspace(), qd in velocity()) {
            let m = nominal();
            let h = 1e-6;
            let fd = (m.jacobian(&(q + qd * h)) - m.jacobian(&(q - qd * h))) / (2.0 * h);
            let jd = m.jacobian_dot(&q, &qd);
            prop_assert!((fd - jd).norm() < 1e-7, "{} vs {}", fd, jd);
        }

        #[test]
        fn motor_angle_round_trip(q in pose_in_workspace()) {
            let m = nominal();
            let l = m.leg_lengths(&q);
            let back = m.leg_lengths_from_motor_angles(&m.motor_angles(&l));
            prop_assert!((back - l).norm() < 1e-14);
        }
    }

    #[test]
    fn dk_reports_inconsistent_lengths() {
        let m = nominal();
        let q = Vector3::new(0.05, -0.03, 0.05);
        let mut l = m.leg_lengths(&q);
        l[2] += 0.001;
        let sol = m.direct_kinematics(&l, &m.home(), &DkOptions::default());
        assert_eq!(sol.status, DkStatus::Converged);
        // One leg 1 mm long: the least-squares fit spreads the inconsistency.
        let rms = sol.residual_rms_m();
        println!(
            "1 mm error on one leg: residual rms {rms:.3e} m, pose error {:.3e}",
            (sol.q - q).norm()
        );
        assert!(rms > 1e-5 && rms < 1e-3, "{rms}");
        // Gradient zero at the solution: the residual is orthogonal to J's range.
        assert!((m.jacobian(&sol.q).transpose() * sol.residual_m).norm() < 1e-12);
    }

    #[test]
    fn dk_reports_non_finite_input() {
        let m = nominal();
        let l = Vector4::new(0.7, f64::NAN, 0.7, 0.7);
        let sol = m.direct_kinematics(&l, &m.home(), &DkOptions::default());
        assert_eq!(sol.status, DkStatus::NonFinite);
    }

    #[test]
    fn dk_iteration_limit_is_a_status() {
        let m = nominal();
        let q = Vector3::new(0.1, 0.1, 0.1);
        let l = m.leg_lengths(&q);
        let opts = DkOptions {
            max_iterations: 1,
            ..DkOptions::default()
        };
        let sol = m.direct_kinematics(&l, &m.home(), &opts);
        assert_eq!(sol.status, DkStatus::IterationLimit);
        assert_eq!(sol.iterations, 1);
    }

    #[test]
    fn conditioning_at_home_and_over_the_workspace() {
        let m = nominal();
        let home_raw = m.condition_number(&m.home());
        let home_scaled = m.scaled_condition_number(&m.home());
        let raw = m.workspace_conditioning(21, false);
        let scaled = m.workspace_conditioning(21, true);
        println!(
            "cond(J) raw: home {home_raw:.3}, worst {:.3} at {:?}, best {:.3}",
            raw.worst,
            raw.worst_q.as_slice(),
            raw.best
        );
        println!(
            "cond(J) scaled by {:.4} m: home {home_scaled:.3}, worst {:.3} at {:?}, best {:.3}",
            m.char_len_m,
            scaled.worst,
            scaled.worst_q.as_slice(),
            scaled.best
        );
        assert!(home_raw < 5.2, "{home_raw}");
        assert!(raw.worst < 6.0, "{}", raw.worst);
        assert!(home_scaled < 1.45, "{home_scaled}");
        assert!(scaled.worst < 1.6, "{}", scaled.worst);
        assert!(raw.best >= 1.0 && raw.best <= home_raw);
    }

    #[test]
    fn default_strokes_cover_the_workspace() {
        let m = nominal();
        let g = &m.params().geometry;
        let w = g.workspace;
        let n = 11;
        for ix in 0..n {
            for iy in 0..n {
                for ip in 0..n {
                    let f =
                        |r: [f64; 2], k: usize| r[0] + (r[1] - r[0]) * k as f64 / (n - 1) as f64;
                    let q = Vector3::new(
                        f(w.x_range_m, ix),
                        f(w.y_range_m, iy),
                        f(w.phi_range_rad, ip),
                    );
                    let l = m.leg_lengths(&q);
                    for i in 0..4 {
                        assert!(l[i] > g.stroke_min_m[i] + 0.03 && l[i] < g.stroke_max_m[i] - 0.03);
                    }
                }
            }
        }
    }

    #[test]
    fn encoder_counts() {
        let cpr = 8192;
        assert_eq!(angle_to_counts(TAU, cpr), 8192);
        assert_eq!(angle_to_counts(-1e-9, cpr), -1);
        assert_eq!(
            angle_to_counts(counts_to_angle(12345, cpr) + 1e-9, cpr),
            12345
        );
        assert_eq!(angle_to_counts(f64::NAN, cpr), 0);
        let m = nominal();
        // One motor revolution is one lead of leg travel.
        let l = m.leg_lengths_from_motor_angles(&Vector4::repeat(TAU));
        assert!((l - m.l0 - Vector4::repeat(0.01)).norm() < 1e-15);
        assert!(m.motor_angles(&m.leg_lengths(&m.home())).norm() < 1e-12);
    }
}
