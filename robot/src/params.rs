//! Parameters of the mechanism: geometry, drive train, friction, and the seeded
//! perturbation that turns the nominal set into a "true" one.
//!
//! Every number has its unit in its field name; every default is documented with
//! its reason, so that the TOML default configuration can mirror it line by line.

use std::f64::consts::PI;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

/// A planar pose of the platform frame in the base frame: the independent
/// coordinates q = (x, y, φ).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Pose {
    /// x of the platform centre (the spindle axis) in the base frame, m.
    pub x_m: f64,
    /// y of the platform centre in the base frame, m.
    pub y_m: f64,
    /// Rotation of the platform frame against the base frame, rad (counter-clockwise).
    pub phi_rad: f64,
}

impl Pose {
    /// The pose as the coordinate vector q = (x, y, φ).
    pub fn to_vector(self) -> nalgebra::Vector3<f64> {
        nalgebra::Vector3::new(self.x_m, self.y_m, self.phi_rad)
    }

    /// The pose from a coordinate vector q = (x, y, φ).
    pub fn from_vector(q: &nalgebra::Vector3<f64>) -> Self {
        Self {
            x_m: q.x,
            y_m: q.y,
            phi_rad: q.z,
        }
    }
}

/// The operating workspace: an axis-aligned box in (x, y, φ).
///
/// The box is where the controllers may command the platform and where the
/// conditioning of the Jacobian is guaranteed by the default geometry (see
/// [`crate::Mechanism::workspace_conditioning`]); it is not a mechanical limit
/// (the strokes are).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Workspace {
    /// [min, max] of x, m. Default ±0.15 m (docs/ARCHITECTURE.md, "The simulated world").
    pub x_range_m: [f64; 2],
    /// [min, max] of y, m. Default ±0.15 m (docs/ARCHITECTURE.md, "The simulated world").
    pub y_range_m: [f64; 2],
    /// [min, max] of φ, rad. Default ±10° = ±0.174 532 9 rad (docs/ARCHITECTURE.md, "The simulated world").
    pub phi_range_rad: [f64; 2],
}

impl Workspace {
    /// Whether `pose` lies inside the box (bounds included).
    pub fn contains(&self, pose: Pose) -> bool {
        let within = |v: f64, r: [f64; 2]| v >= r[0] && v <= r[1];
        within(pose.x_m, self.x_range_m)
            && within(pose.y_m, self.y_range_m)
            && within(pose.phi_rad, self.phi_range_rad)
    }
}

impl Default for Workspace {
    fn default() -> Self {
        let phi = 10.0_f64.to_radians();
        Self {
            x_range_m: [-0.15, 0.15],
            y_range_m: [-0.15, 0.15],
            phi_range_rad: [-phi, phi],
        }
    }
}

/// The kinematic geometry of the 4×RPR mechanism.
///
/// Leg i runs from the base anchor aᵢ (a revolute joint on the frame) to the
/// platform anchor bᵢ (a revolute joint on the platform, given in the platform
/// frame): dᵢ = p + R(φ) bᵢ − aᵢ, lᵢ = |dᵢ| (docs/ARCHITECTURE.md, "The simulated world").
///
/// Default: a square base frame 1 m × 1 m with the anchors at its corners, a
/// square platform 0.2 m × 0.2 m, and each leg attached to the platform corner
/// that is turned by +90° against its base corner. The legs are therefore far
/// from radial: each leg's line passes the platform centre at 0.139 m, so the four
/// legs produce a moment about the centre and the rotation is as well actuated as
/// the translation. Measured condition number of J over the default workspace:
/// 5.10 at home, 5.77 worst (raw, φ in rad); 1.39 at home, 1.50 worst when the φ
/// column is scaled by the platform's characteristic length (see
/// [`Geometry::characteristic_length_m`]). Radial legs (platform anchor at the
/// corner facing its base anchor) would be singular in φ.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Geometry {
    /// Base anchors aᵢ in the base frame, m. Default: the corners of a 1 m square
    /// centred on the origin, leg i at the corner at 45° + i·90°:
    /// (0.5, 0.5), (−0.5, 0.5), (−0.5, −0.5), (0.5, −0.5).
    pub base_anchors_m: [[f64; 2]; 4],
    /// Platform anchors bᵢ in the platform frame, m. Default: the corners of a
    /// 0.2 m square, leg i at the corner at 135° + i·90° (its base corner turned by
    /// +90°): (−0.1, 0.1), (−0.1, −0.1), (0.1, −0.1), (0.1, 0.1).
    pub platform_anchors_m: [[f64; 2]; 4],
    /// Ball-screw lead h (leg travel per motor revolution), m. Default 0.01 m
    /// (10 mm screws).
    pub screw_lead_m: f64,
    /// Leg offset l₀ᵢ in lᵢ = l₀ᵢ + h·θᵢ/2π: the leg length at motor angle 0, m.
    /// Default: the nominal home length √(0.6² + 0.4²) = 0.721 110 255 m for every
    /// leg, so that θ = 0 at the nominal home pose.
    pub leg_offset_m: [f64; 4],
    /// Shortest admissible leg length per leg (limit switch), m. Default 0.45 m:
    /// the shortest leg over the default workspace is 0.491 m, plus a 41 mm margin.
    pub stroke_min_m: [f64; 4],
    /// Longest admissible leg length per leg (limit switch), m. Default 1.00 m:
    /// the longest leg over the default workspace is 0.954 m, plus a 46 mm margin.
    pub stroke_max_m: [f64; 4],
    /// The home pose, where the homing marks switch. Default: the workspace centre
    /// (0, 0, 0) (paper §5.2).
    pub home_pose: Pose,
    /// The operating workspace. Default ±0.15 m, ±0.15 m, ±10°.
    pub workspace: Workspace,
}

impl Geometry {
    /// A length that makes the rotation commensurate with the translation: the
    /// platform's circumradius (largest |bᵢ|), m. 0.141 m by default. Used to scale
    /// the φ column of J for a dimensionless condition number and to weigh φ in
    /// the direct kinematics' step criterion.
    pub fn characteristic_length_m(&self) -> f64 {
        self.platform_anchors_m
            .iter()
            .map(|b| b[0].hypot(b[1]))
            .fold(0.0, f64::max)
    }
}

impl Default for Geometry {
    fn default() -> Self {
        let home_leg_m = 0.6_f64.hypot(0.4);
        Self {
            base_anchors_m: [[0.5, 0.5], [-0.5, 0.5], [-0.5, -0.5], [0.5, -0.5]],
            platform_anchors_m: [[-0.1, 0.1], [-0.1, -0.1], [0.1, -0.1], [0.1, 0.1]],
            screw_lead_m: 0.01,
            leg_offset_m: [home_leg_m; 4],
            stroke_min_m: [0.45; 4],
            stroke_max_m: [1.0; 4],
            home_pose: Pose {
                x_m: 0.0,
                y_m: 0.0,
                phi_rad: 0.0,
            },
            workspace: Workspace::default(),
        }
    }
}

/// Masses, drive train and friction.
///
/// The legs' own masses are neglected (light tubes); their drives contribute the
/// reflected rotor inertia. The platform's centre of mass is at its centre (the
/// spindle axis).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Dynamics {
    /// Mass of the platform with its spindle, kg. Default 15 kg (docs/ARCHITECTURE.md, "The simulated world").
    pub platform_mass_kg: f64,
    /// Rotational inertia of platform and spindle about the spindle axis, kg·m².
    /// Default 0.05 kg·m²: a 5 kg plate 0.2 m × 0.2 m (m(a²+b²)/12 = 0.033) plus a
    /// 10 kg spindle of 0.05 m radius (½mr² = 0.0125), rounded up for clamps.
    pub platform_inertia_kg_m2: f64,
    /// Inertia rotating with each motor (rotor + coupling + ball screw), referred
    /// to the motor shaft, kg·m². Default 5·10⁻⁵ kg·m²: a low-inertia servo of
    /// about 1 N·m rated (≈ 300 W) has a rotor of about 3·10⁻⁵ kg·m², a 16 mm
    /// ball screw of 0.8 m adds ≈ 1.5·10⁻⁵, the coupling ≈ 0.5·10⁻⁵. Reflected to
    /// the leg through a 10 mm lead this is J(2π/h)² = 19.7 kg per leg: more than
    /// the platform, as is usual for ball-screw drives.
    pub rotor_inertia_kg_m2: [f64; 4],
    /// Efficiency η of the screw in f = τ·2π·η/h, 1. Default 0.9 (ball screws are
    /// 0.9–0.95). Applied in both power directions (a simplification).
    pub screw_efficiency: f64,
    /// Viscous friction per leg, referred to the leg, N·s/m. Default 40 N·s/m
    /// (≈ 1·10⁻⁴ N·m·s/rad of bearing and seal damping at the motor).
    pub viscous_friction_n_s_per_m: [f64; 4],
    /// Coulomb friction force per leg, referred to the leg, N. Default 20 N
    /// (≈ 0.032 N·m at the motor, about 3 % of the rated torque).
    pub coulomb_friction_n: [f64; 4],
    /// Velocity scale v_s of the smooth Coulomb law F_c·tanh(l̇/v_s), m/s.
    /// Default 0.002 m/s (2 mm/s, 0.2 motor rev/s): small against working speeds
    /// (0.1 m/s), large enough that RK4 stays stable at rest: the linearised
    /// damping F_c/v_s = 10⁴ N·s/m gives eigenvalues up to ≈ 490 1/s (rotation),
    /// so RK4 is stable for sub-steps below ≈ 5.7 ms; use 1–2 ms.
    pub coulomb_smoothing_m_per_s: f64,
    /// Rated motor torque, N·m; the unit of CiA 402 torque values (0x6076).
    /// Default 1 N·m (docs/ARCHITECTURE.md, "The simulated world").
    pub rated_torque_nm: f64,
    /// Peak motor torque the drive may deliver, N·m. Default 3 N·m (3 × rated,
    /// typical of servo drives for short intervals).
    pub peak_torque_nm: f64,
    /// Incremental encoder resolution, counts per motor revolution. Default 8192
    /// (13 bit).
    pub encoder_counts_per_rev: u32,
}

impl Default for Dynamics {
    fn default() -> Self {
        Self {
            platform_mass_kg: 15.0,
            platform_inertia_kg_m2: 0.05,
            rotor_inertia_kg_m2: [5.0e-5; 4],
            screw_efficiency: 0.9,
            viscous_friction_n_s_per_m: [40.0; 4],
            coulomb_friction_n: [20.0; 4],
            coulomb_smoothing_m_per_s: 0.002,
            rated_torque_nm: 1.0,
            peak_torque_nm: 3.0,
            encoder_counts_per_rev: 8192,
        }
    }
}

/// All parameters of one robot: the nominal set (`RobotParams::default()`), a
/// calibrated set, or the plant's true set (`RobotParams::perturbed`).
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RobotParams {
    /// Kinematic geometry.
    pub geometry: Geometry,
    /// Masses, drive train, friction.
    pub dynamics: Dynamics,
}

/// Size of the seeded perturbation from nominal to true parameters (
/// "errors that make it real"). All draws are Gaussian.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Perturbation {
    /// Standard deviation of each coordinate of each base and platform anchor, m.
    /// Default 0.001 m ("off by about a millimetre").
    pub anchor_sigma_m: f64,
    /// Relative standard deviation of each leg's viscous and Coulomb friction, 1.
    /// Default 0.10 (friction is poorly known).
    pub friction_rel_sigma: f64,
    /// Relative standard deviation of platform mass, platform inertia and each
    /// rotor inertia, 1. Default 0.05.
    pub inertia_rel_sigma: f64,
}

impl Default for Perturbation {
    fn default() -> Self {
        Self {
            anchor_sigma_m: 0.001,
            friction_rel_sigma: 0.10,
            inertia_rel_sigma: 0.05,
        }
    }
}

/// A parameter set that cannot describe a mechanism. Names the offending field
/// by its path in the configuration.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ParamError {
    /// A value is NaN or infinite.
    #[error("{field}: not a finite number ({value})")]
    NotFinite {
        /// Path of the field, e.g. `geometry.screw_lead_m`.
        field: &'static str,
        /// The value found.
        value: f64,
    },
    /// A value is out of its admissible range.
    #[error("{field}: {value} is out of range ({expected})")]
    OutOfRange {
        /// Path of the field.
        field: &'static str,
        /// The value found.
        value: f64,
        /// What the field must satisfy.
        expected: &'static str,
    },
    /// An inconsistency between fields.
    #[error("{field}: {reason}")]
    Inconsistent {
        /// Path of the field.
        field: &'static str,
        /// What is wrong.
        reason: String,
    },
}

impl ParamError {
    /// The path of the field at fault, e.g. `geometry.screw_lead_m`.
    pub fn field(&self) -> &'static str {
        match self {
            ParamError::NotFinite { field, .. }
            | ParamError::OutOfRange { field, .. }
            | ParamError::Inconsistent { field, .. } => field,
        }
    }

    /// What is wrong with the field: the message without its path.
    pub fn problem(&self) -> String {
        match self {
            ParamError::NotFinite { value, .. } => format!("not a finite number ({value})"),
            ParamError::OutOfRange {
                value, expected, ..
            } => format!("{value} is out of range ({expected})"),
            ParamError::Inconsistent { reason, .. } => reason.clone(),
        }
    }
}

impl RobotParams {
    /// Checks that the set describes a mechanism the model can work with:
    /// finite numbers, positive masses, lead, smoothing and torques, η in (0, 1],
    /// non-negative friction, l_min < l_max, distinct anchors, home inside the
    /// workspace, and the home pose's legs inside their strokes.
    pub fn validate(&self) -> Result<(), ParamError> {
        let g = &self.geometry;
        let d = &self.dynamics;
        for a in g.base_anchors_m.iter().flatten() {
            finite("geometry.base_anchors_m", *a)?;
        }
        for b in g.platform_anchors_m.iter().flatten() {
            finite("geometry.platform_anchors_m", *b)?;
        }
        positive("geometry.screw_lead_m", g.screw_lead_m)?;
        for i in 0..4 {
            finite("geometry.leg_offset_m", g.leg_offset_m[i])?;
            positive("geometry.stroke_min_m", g.stroke_min_m[i])?;
            positive("geometry.stroke_max_m", g.stroke_max_m[i])?;
            if g.stroke_min_m[i] >= g.stroke_max_m[i] {
                return Err(ParamError::Inconsistent {
                    field: "geometry.stroke_min_m",
                    reason: format!(
                        "leg {i}: stroke_min_m {} is not below stroke_max_m {}",
                        g.stroke_min_m[i], g.stroke_max_m[i]
                    ),
                });
            }
        }
        finite("geometry.home_pose.x_m", g.home_pose.x_m)?;
        finite("geometry.home_pose.y_m", g.home_pose.y_m)?;
        finite("geometry.home_pose.phi_rad", g.home_pose.phi_rad)?;
        for (field, r) in [
            ("geometry.workspace.x_range_m", g.workspace.x_range_m),
            ("geometry.workspace.y_range_m", g.workspace.y_range_m),
            (
                "geometry.workspace.phi_range_rad",
                g.workspace.phi_range_rad,
            ),
        ] {
            finite(field, r[0])?;
            finite(field, r[1])?;
            if r[0] > r[1] {
                return Err(ParamError::Inconsistent {
                    field,
                    reason: format!("min {} above max {}", r[0], r[1]),
                });
            }
        }
        if !g.workspace.contains(g.home_pose) {
            return Err(ParamError::Inconsistent {
                field: "geometry.home_pose",
                reason: "home pose outside the workspace".to_owned(),
            });
        }
        if g.characteristic_length_m() <= 0.0 {
            return Err(ParamError::Inconsistent {
                field: "geometry.platform_anchors_m",
                reason: "all platform anchors at the platform centre".to_owned(),
            });
        }
        positive("dynamics.platform_mass_kg", d.platform_mass_kg)?;
        positive("dynamics.platform_inertia_kg_m2", d.platform_inertia_kg_m2)?;
        for i in 0..4 {
            positive("dynamics.rotor_inertia_kg_m2", d.rotor_inertia_kg_m2[i])?;
            non_negative(
                "dynamics.viscous_friction_n_s_per_m",
                d.viscous_friction_n_s_per_m[i],
            )?;
            non_negative("dynamics.coulomb_friction_n", d.coulomb_friction_n[i])?;
        }
        positive("dynamics.screw_efficiency", d.screw_efficiency)?;
        if d.screw_efficiency > 1.0 {
            return Err(ParamError::OutOfRange {
                field: "dynamics.screw_efficiency",
                value: d.screw_efficiency,
                expected: "0 < η ≤ 1",
            });
        }
        positive(
            "dynamics.coulomb_smoothing_m_per_s",
            d.coulomb_smoothing_m_per_s,
        )?;
        positive("dynamics.rated_torque_nm", d.rated_torque_nm)?;
        positive("dynamics.peak_torque_nm", d.peak_torque_nm)?;
        if d.encoder_counts_per_rev == 0 {
            return Err(ParamError::OutOfRange {
                field: "dynamics.encoder_counts_per_rev",
                value: 0.0,
                expected: "at least 1",
            });
        }
        // Four distinct base anchors: two legs from one point is a different
        // mechanism (and four from one point cannot hold the platform).
        let scale = g.characteristic_length_m();
        for i in 0..4 {
            for j in 0..i {
                let [ax, ay] = g.base_anchors_m[i];
                let [bx, by] = g.base_anchors_m[j];
                if (ax - bx).hypot(ay - by) < 1e-3 * scale {
                    return Err(ParamError::Inconsistent {
                        field: "geometry.base_anchors_m",
                        reason: format!("legs {j} and {i} start at the same base anchor"),
                    });
                }
            }
        }
        // Legs at home inside their strokes, and no leg of zero length there;
        // and the legs determine the pose there (the Jacobian of eq. 1 has
        // rank 3: otherwise no controller can hold it, paper §2).
        let (c, s) = (g.home_pose.phi_rad.cos(), g.home_pose.phi_rad.sin());
        let mut jac = nalgebra::Matrix4x3::<f64>::zeros();
        for i in 0..4 {
            let [bx, by] = g.platform_anchors_m[i];
            let [ax, ay] = g.base_anchors_m[i];
            let dx = g.home_pose.x_m + c * bx - s * by - ax;
            let dy = g.home_pose.y_m + s * bx + c * by - ay;
            let l = dx.hypot(dy);
            if !(g.stroke_min_m[i]..=g.stroke_max_m[i]).contains(&l) {
                return Err(ParamError::Inconsistent {
                    field: "geometry.stroke_min_m",
                    reason: format!(
                        "leg {i}: home length {l} m outside stroke [{}, {}] m",
                        g.stroke_min_m[i], g.stroke_max_m[i]
                    ),
                });
            }
            // Row i: ∂l_i/∂(x, y, φ) = (u, (R b) × u) with u the leg direction.
            let (ux, uy) = (dx / l, dy / l);
            let (rbx, rby) = (c * bx - s * by, s * bx + c * by);
            jac.set_row(
                i,
                &nalgebra::RowVector3::new(ux, uy, (rbx * uy - rby * ux) / scale),
            );
        }
        let sv = jac.singular_values();
        if sv.min().is_nan() || sv.min() <= 1e-6 * sv.max() {
            return Err(ParamError::Inconsistent {
                field: "geometry.base_anchors_m",
                reason: "the legs do not determine the platform's pose at the home pose \
                         (the leg Jacobian has rank below 3)"
                    .to_owned(),
            });
        }
        Ok(())
    }

    /// The "true" parameter set of a simulated robot: this set perturbed by
    /// Gaussian errors of the sizes in `p`, drawn from ChaCha8 seeded with `seed`.
    ///
    /// Deterministic: the same seed, size and nominal set give bit-identical
    /// results on every platform. Draw order (part of the contract, so that old
    /// seeds keep their meaning): base anchors (leg 0 x, y, … leg 3), platform
    /// anchors (same order), platform mass, platform inertia, rotor inertias
    /// (legs 0–3), viscous friction (legs 0–3), Coulomb friction (legs 0–3).
    /// Anchors get an additive error N(0, σ²) per coordinate; the other values are
    /// multiplied by (1 + σ_rel·N(0, 1)), floored at 0.2 so that no mass or
    /// friction turns negative. Screw lead, leg offsets, efficiency, strokes,
    /// home pose and workspace are left nominal (mark mounting errors belong to
    /// the drive simulation).
    ///
    /// The gauge: leg lengths cannot tell where the base frame is or how the
    /// platform frame was chosen, so the true anchors are expressed in the
    /// frames a machine builder would define from the drawings: the base frame
    /// in which the base anchors best fit their nominal positions (least
    /// squares rigid fit), and likewise the platform frame. After the draws,
    /// the rigid part of the base anchors' deviations and, separately, of the
    /// platform anchors' deviations is removed ([`crate::shape_part`]): the
    /// deviations have zero mean and zero moment about the nominal centroid
    /// ([`crate::rigid_fit`] is zero), so the perturbation is pure shape. Each
    /// set keeps 5 of its 8 degrees of freedom, so the RMS anchor error is
    /// σ·√(5/8) ≈ 0.79σ. The identification ([`crate::identify`]) uses the
    /// same gauge, so true and identified poses and anchors are comparable.
    pub fn perturbed(&self, seed: u64, p: &Perturbation) -> RobotParams {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mut out = self.clone();
        for a in out.geometry.base_anchors_m.iter_mut().flatten() {
            *a += p.anchor_sigma_m * standard_normal(&mut rng);
        }
        for b in out.geometry.platform_anchors_m.iter_mut().flatten() {
            *b += p.anchor_sigma_m * standard_normal(&mut rng);
        }
        let g = &mut out.geometry;
        g.base_anchors_m =
            crate::identify::shape_part(&self.geometry.base_anchors_m, &g.base_anchors_m);
        g.platform_anchors_m =
            crate::identify::shape_part(&self.geometry.platform_anchors_m, &g.platform_anchors_m);
        let d = &mut out.dynamics;
        let scale = |v: &mut f64, sigma: f64, rng: &mut ChaCha8Rng| {
            *v *= (1.0 + sigma * standard_normal(rng)).max(0.2);
        };
        scale(&mut d.platform_mass_kg, p.inertia_rel_sigma, &mut rng);
        scale(&mut d.platform_inertia_kg_m2, p.inertia_rel_sigma, &mut rng);
        for j in d.rotor_inertia_kg_m2.iter_mut() {
            scale(j, p.inertia_rel_sigma, &mut rng);
        }
        for c in d.viscous_friction_n_s_per_m.iter_mut() {
            scale(c, p.friction_rel_sigma, &mut rng);
        }
        for f in d.coulomb_friction_n.iter_mut() {
            scale(f, p.friction_rel_sigma, &mut rng);
        }
        out
    }
}

/// A standard normal draw by the Box–Muller transform (one of the pair is used,
/// so that every draw consumes exactly two uniforms: simple and deterministic).
fn standard_normal(rng: &mut ChaCha8Rng) -> f64 {
    // random::<f64>() is in [0, 1); 1 − u is in (0, 1], so ln never sees 0.
    let u1 = 1.0 - rng.random::<f64>();
    let u2 = rng.random::<f64>();
    (-2.0 * u1.ln()).sqrt() * (2.0 * PI * u2).cos()
}

fn finite(field: &'static str, value: f64) -> Result<(), ParamError> {
    if value.is_finite() {
        Ok(())
    } else {
        Err(ParamError::NotFinite { field, value })
    }
}

fn positive(field: &'static str, value: f64) -> Result<(), ParamError> {
    finite(field, value)?;
    if value > 0.0 {
        Ok(())
    } else {
        Err(ParamError::OutOfRange {
            field,
            value,
            expected: "positive",
        })
    }
}

fn non_negative(field: &'static str, value: f64) -> Result<(), ParamError> {
    finite(field, value)?;
    if value >= 0.0 {
        Ok(())
    } else {
        Err(ParamError::OutOfRange {
            field,
            value,
            expected: "non-negative",
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_error_names_its_field_apart_from_its_problem() {
        for e in [
            ParamError::NotFinite {
                field: "geometry.screw_lead_m",
                value: f64::NAN,
            },
            ParamError::OutOfRange {
                field: "dynamics.rated_torque_nm",
                value: -1.0,
                expected: "> 0",
            },
            ParamError::Inconsistent {
                field: "workspace.x_m",
                reason: "min: 0.2 above max: 0.1".into(),
            },
        ] {
            assert_eq!(format!("{}: {}", e.field(), e.problem()), e.to_string());
        }
    }

    #[test]
    fn defaults_are_valid() {
        RobotParams::default()
            .validate()
            .expect("the default parameter set is valid");
    }

    #[test]
    fn validation_names_the_field() {
        let mut p = RobotParams::default();
        p.dynamics.screw_efficiency = 1.5;
        let e = p.validate().unwrap_err();
        assert!(e.to_string().contains("dynamics.screw_efficiency"), "{e}");
        let mut p = RobotParams::default();
        p.geometry.screw_lead_m = f64::NAN;
        let e = p.validate().unwrap_err();
        assert!(e.to_string().contains("geometry.screw_lead_m"), "{e}");
        let mut p = RobotParams::default();
        p.geometry.stroke_max_m[2] = 0.6;
        let e = p.validate().unwrap_err();
        assert!(e.to_string().contains("leg 2"), "{e}");
    }

    #[test]
    fn degenerate_anchors_are_refused() {
        let mut p = RobotParams::default();
        p.geometry.base_anchors_m = [p.geometry.base_anchors_m[0]; 4];
        let e = p.validate().unwrap_err().to_string();
        assert!(
            e.contains("geometry.base_anchors_m") && e.contains("same base anchor"),
            "{e}"
        );
        // Every leg along the line through the platform's centre (radial):
        // the legs' lengths cannot see a rotation, the Jacobian has rank 2.
        let mut p = RobotParams::default();
        let g = p.geometry.clone();
        let (c, s) = (g.home_pose.phi_rad.cos(), g.home_pose.phi_rad.sin());
        for i in 0..4 {
            let [bx, by] = g.platform_anchors_m[i];
            let (rx, ry) = (c * bx - s * by, s * bx + c * by);
            let (px, py) = (g.home_pose.x_m + rx, g.home_pose.y_m + ry);
            let [ax, ay] = g.base_anchors_m[i];
            let l = (px - ax).hypot(py - ay);
            let r = rx.hypot(ry);
            p.geometry.base_anchors_m[i] = [px + rx / r * l, py + ry / r * l];
        }
        let e = p.validate().unwrap_err().to_string();
        assert!(e.contains("rank below 3"), "{e}");
    }

    #[test]
    fn toml_round_trip() {
        let p = RobotParams::default().perturbed(7, &Perturbation::default());
        let text = toml::to_string(&p).expect("serialises");
        let back: RobotParams = toml::from_str(&text).expect("parses");
        assert_eq!(p, back);
        let bad = text.replace("screw_lead_m", "screw_lead_mm");
        let e = toml::from_str::<RobotParams>(&bad).unwrap_err();
        assert!(e.to_string().contains("screw_lead_mm"), "{e}");
    }

    #[test]
    fn perturbation_is_deterministic_for_a_seed() {
        let nominal = RobotParams::default();
        let p = Perturbation::default();
        assert_eq!(nominal.perturbed(42, &p), nominal.perturbed(42, &p));
        assert_ne!(nominal.perturbed(42, &p), nominal.perturbed(43, &p));
        // A zero-size perturbation is the identity.
        let zero = Perturbation {
            anchor_sigma_m: 0.0,
            friction_rel_sigma: 0.0,
            inertia_rel_sigma: 0.0,
        };
        assert_eq!(nominal.perturbed(42, &zero), nominal);
        nominal
            .perturbed(42, &p)
            .validate()
            .expect("a perturbed default set is valid");
    }

    #[test]
    fn perturbation_has_the_configured_size() {
        let nominal = RobotParams::default();
        let p = Perturbation {
            anchor_sigma_m: 0.002,
            friction_rel_sigma: 0.1,
            inertia_rel_sigma: 0.05,
        };
        let (mut anchor_sq, mut anchor_n) = (0.0, 0.0);
        let (mut fric_sq, mut fric_n) = (0.0, 0.0);
        let (mut inertia_sq, mut inertia_n) = (0.0, 0.0);
        for seed in 0..400 {
            let t = nominal.perturbed(seed, &p);
            let pairs = t
                .geometry
                .base_anchors_m
                .iter()
                .flatten()
                .zip(nominal.geometry.base_anchors_m.iter().flatten())
                .chain(
                    t.geometry
                        .platform_anchors_m
                        .iter()
                        .flatten()
                        .zip(nominal.geometry.platform_anchors_m.iter().flatten()),
                );
            for (a, b) in pairs {
                anchor_sq += (a - b).powi(2);
                anchor_n += 1.0;
            }
            for i in 0..4 {
                let rel = |t: f64, n: f64| t / n - 1.0;
                fric_sq += rel(
                    t.dynamics.viscous_friction_n_s_per_m[i],
                    nominal.dynamics.viscous_friction_n_s_per_m[i],
                )
                .powi(2);
                fric_sq += rel(
                    t.dynamics.coulomb_friction_n[i],
                    nominal.dynamics.coulomb_friction_n[i],
                )
                .powi(2);
                fric_n += 2.0;
                inertia_sq += rel(
                    t.dynamics.rotor_inertia_kg_m2[i],
                    nominal.dynamics.rotor_inertia_kg_m2[i],
                )
                .powi(2);
                inertia_n += 1.0;
            }
            inertia_sq +=
                (t.dynamics.platform_mass_kg / nominal.dynamics.platform_mass_kg - 1.0).powi(2);
            inertia_n += 1.0;
        }
        let anchor_rms = (anchor_sq / anchor_n).sqrt();
        let fric_rms = (fric_sq / fric_n).sqrt();
        let inertia_rms = (inertia_sq / inertia_n).sqrt();
        println!(
            "anchor rms {anchor_rms:.6} m, friction rms {fric_rms:.4}, inertia rms {inertia_rms:.4}"
        );
        // 6400 anchor draws, 5 of 8 degrees of freedom per anchor set kept
        // after removing the rigid part (the gauge): σ·√(5/8).
        assert!(
            (anchor_rms / (p.anchor_sigma_m * (5.0_f64 / 8.0).sqrt()) - 1.0).abs() < 0.05,
            "{anchor_rms}"
        );
        // The gauge: no rigid part left in either anchor set.
        for seed in 0..20 {
            let t = nominal.perturbed(seed, &p);
            for (n, a) in [
                (&nominal.geometry.base_anchors_m, &t.geometry.base_anchors_m),
                (
                    &nominal.geometry.platform_anchors_m,
                    &t.geometry.platform_anchors_m,
                ),
            ] {
                let f = crate::identify::rigid_fit(n, a);
                assert!(f.translation_m.iter().all(|v| v.abs() < 1e-15), "{f:?}");
                assert!(f.rotation_rad.abs() < 1e-14, "{f:?}");
            }
        }
        assert!(
            (fric_rms / p.friction_rel_sigma - 1.0).abs() < 0.07,
            "{fric_rms}"
        );
        assert!(
            (inertia_rms / p.inertia_rel_sigma - 1.0).abs() < 0.07,
            "{inertia_rms}"
        );
    }
}
