//! The 4×RPR "Moving Slide" planar parallel mechanism (paper §5.1):
//! four length-actuated legs (motor + ball screw), three degrees of freedom
//! q = (x, y, φ), one redundant drive.
//!
//! # What it is for
//!
//! One model, two users with different parameters: the simulator's plant
//! integrates it with the *true* (seeded, perturbed) parameters, the gateway's
//! controllers use it with the *nominal* or calibrated ones. It provides
//!
//! - parameters with documented defaults and a seeded perturbation
//!   ([`RobotParams`], [`Perturbation`]);
//! - kinematics: inverse kinematics, J = ∂l/∂q and J̇, direct kinematics by
//!   least squares over the four legs with a consistency residual, conditioning
//!   over the workspace, leg length ↔ motor angle ↔ encoder counts ([`Mechanism`]);
//! - dynamics: M(q), the direct dynamics, the state-space form
//!   ẋ = F(x)x + G(x)u (+ d) of paper eq. (3)–(5), the redistribution matrix A of
//!   eq. (7) and the reducing projection of eq. (9) ([`project_torques`]);
//! - a fixed-step RK4 plant integrator over one communication cycle ([`Plant`]).
//!
//! # What it guarantees
//!
//! - No heap allocation in inverse kinematics, Jacobians, mass matrix, dynamics,
//!   state-space form, projection or plant step (static nalgebra matrices; a test
//!   counts allocations).
//! - No panics on bad numbers: non-finite inputs, a singular configuration, a leg
//!   outside its stroke or a diverging step come back as statuses
//!   ([`DkStatus`], [`StepReport`], `Option`).
//! - Determinism: the same parameters, seed and inputs give bit-identical results.
//! - The dynamics are exact Lagrange equations for the stated model (massless legs,
//!   rigid platform, reflected rotor inertia), so kinetic energy is conserved
//!   without input and friction, up to the integrator's error (tested).
//!
//! # What it does not do
//!
//! - No end stops, no elasticity, no backlash, no gravity (the mechanism is
//!   horizontal); leaving the stroke is reported, the model keeps going.
//! - No sensors beyond true leg lengths, velocities and motor angles: encoders'
//!   power-on zero, index pulses, homing marks and limit switches belong to the
//!   drive simulation.
//! - No trajectories and no controllers; no discretisation of the state-space form
//!   (the MPC does that).
//! - Motor angles and leg lengths are related by the ideal screw lᵢ = l₀ᵢ + hθᵢ/2π;
//!   the screw efficiency acts on force in both power directions.
//!
//! # Example: inverse, then direct kinematics on the nominal robot
//!
//! ```
//! use nalgebra::Vector3;
//! use robot::{DkOptions, DkStatus, Mechanism, RobotParams};
//!
//! let mech = Mechanism::new(RobotParams::default()).unwrap();
//! let q = Vector3::new(0.05, -0.03, 0.1); // x, y in m, φ in rad
//! // inverse kinematics: the four leg lengths at q
//! let l = mech.leg_lengths(&q);
//! // direct kinematics: back from the lengths, starting at home
//! let dk = mech.direct_kinematics(&l, &Vector3::zeros(), &DkOptions::default());
//! assert_eq!(dk.status, DkStatus::Converged);
//! assert!((dk.q - q).norm() < 1e-9);
//! // four consistent lengths: the least-squares residual vanishes
//! assert!(dk.residual_m.norm() < 1e-9);
//! ```

mod dynamics;
mod identify;
mod kinematics;
mod params;
mod plant;

pub use dynamics::{CoulombForm, StateSpace, TorqueSplit, project_torques, projection_matrix};
pub use identify::{
    ExcitationOptions, Identifiability, Identification, IdentifyError, IdentifyOptions,
    IdentifyStatus, LegSample, RigidFit, SHAPE_DOF, excitation_poses, identifiability, identify,
    rigid_fit, shape_part,
};
pub use kinematics::{
    Conditioning, DkOptions, DkSolution, DkStatus, Mechanism, angle_to_counts, counts_to_angle,
};
pub use params::{Dynamics, Geometry, ParamError, Perturbation, Pose, RobotParams, Workspace};
pub use plant::{LegOutputs, Plant, State, StepReport, StrokeEnd, StrokeViolation};
