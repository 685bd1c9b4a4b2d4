//! Motion controllers of the Moving Slide (paper §4–5), as
//! pure code: no I/O, no clock, no bus. The gateway calls them every SYNC in
//! the tracking phase.
//!
//! # What it is for
//!
//! - [`Mpc`]: model-based predictive control (paper §4.3). Every period the
//!   state-dependent model ẋ = F(x)x + G(x)u + d (eq. 5, from the `robot`
//!   crate) is rebuilt at the estimate, discretised exactly with a zero-order
//!   hold (eq. 6, [`discretise`]), the one-period transport delay of the
//!   synchronous bus is predicted with the torque already sent, the outputs
//!   over the horizon N are predicted (eq. 10) with the path's future as the
//!   reference, and the criterion (eq. 11, with velocity-error rows against
//!   the intersample ripple and an optional Δu term) is
//!   minimised in the square-root form of eq. (12) by Householder QR, not by
//!   normal equations (the unconstrained optimum by the equivalent
//!   square-root Riccati recursion, [`riccati`]). Torque limits are box
//!   constraints on all N moves, enforced inside the optimisation by an
//!   active set whose sub-problems (some moves held at a bound) are again
//!   Riccati recursions, warm-started from the last step's active set; it
//!   gives the bounded least-squares optimum of the condensed factor
//!   ([`lsq`], tested to 1e-9) at a cost linear in N. Coulomb friction enters
//!   the prediction as a known term evaluated at the reference velocities; an
//!   input-disturbance estimate (from the one-step velocity residual) removes
//!   the rest of the offsets from friction and model error.
//! - [`PiController`]: one PI per drive on the leg-length error (paper §4.2),
//!   projected by u_red = Aᵀ(AAᵀ)⁻¹A u (eq. 9) or raw; bumpless hand-over in
//!   both directions ([`PiController::align_to`], [`Mpc::set_previous_input`]);
//!   optionally with the model's inverse dynamics along the path as torque
//!   feed-forward ([`Feedforward::Model`], [`inverse_dynamics_torques`]).
//! - [`Path`]: lines and arcs (from a G-code subset, [`gcode`]), grouped into
//!   tangent-continuous runs with jerk-limited rest-to-rest profiles, sampled
//!   at Ts, or at any time ([`Path::sample_at`]); the contour error of a
//!   point is its distance to the curve ([`Path::contour_distance_m`]); the
//!   paper's nine-segment path ships as `paths/nine-segment.ngc`.
//! - [`metrics`]: RMS/max error (to the time-matched reference and to the
//!   curve), energy ∫Στ²dt, antagonism share, peak torque, integrator
//!   growth, percentiles.
//! - [`estimate_state`]: pose by direct kinematics, velocity through J.
//! - [`sim`]: a closed loop on the robot crate's RK4 plant, for tests and
//!   reports.
//!
//! # What it guarantees
//!
//! - No heap allocation in [`Mpc::step`], [`PiController::step`] and
//!   [`estimate_state`] after construction (a counting allocator test).
//! - The MPC's move satisfies the torque limits whenever its status is usable
//!   ([`SolveStatus::is_usable`]); numerical outcomes are statuses
//!   (solved / limited / iteration limit / failed), never panics; on
//!   `Failed` the previous move is returned and the caller should fall back.
//! - The constrained solution satisfies the KKT conditions (tested, and
//!   against Clarabel as the reference solver).
//! - G-code errors carry line and column; no input makes the parser panic.
//!
//! # What it does not do
//!
//! - No timing: the time budget and the fallback decision belong to the
//!   caller (the gateway), which can measure [`Mpc::step`]. What it costs
//!   (`cargo bench -p control --bench mpc`, criterion medians and the ratio
//!   to Clarabel on the same QP in the same run) is in BENCHMARKS.md,
//!   "MPC step".
//!
//! # Example: one MPC step towards a pose 5 mm away
//!
//! ```
//! use control::{Mpc, MpcConfig, Path};
//! use nalgebra::{Vector3, Vector6};
//! use robot::{Mechanism, RobotParams};
//! use std::time::Duration;
//!
//! let model = Mechanism::new(RobotParams::default()).unwrap();
//! let ts = Duration::from_millis(20);
//! let cfg = MpcConfig {
//!     ts,
//!     horizon: 10,
//!     torque_limit_nm: [0.2; 4],
//!     ..MpcConfig::default()
//! };
//! let mut mpc = Mpc::new(model, cfg).unwrap();
//! // the reference: the path's samples, here all at x = 5 mm, at rest
//! let path = Path::nine_segment(ts).unwrap();
//! let mut reference = path.samples()[..12].to_vec();
//! for s in &mut reference {
//!     s.q = Vector3::new(0.005, 0.0, 0.0);
//!     s.qd = Vector3::zeros();
//! }
//! // at rest at the origin: [x, y, φ, ẋ, ẏ, φ̇]
//! let out = mpc.step(&Vector6::zeros(), &reference);
//! assert!(out.status.is_usable());
//! // a move, inside the limits
//! assert!(out.torque_nm.iter().all(|t| t.abs() <= 0.2 + 1e-12));
//! assert!(out.torque_nm.norm() > 0.0);
//! ```
//! - No constraints other than torque boxes (no stroke or velocity limits in
//!   the optimisation); the model is frozen over the horizon (F, G at the
//!   current state, as the paper does).
//! - No φ motion in paths (φ reference 0) and no feed override inside a run
//!   (a run's feed is the lowest programmed feed of its segments).
//! - No kinematic calibration of the anchors: with the nominal geometry the
//!   controller tracks its own estimate of the pose; the difference to the
//!   true pose is a model error no controller in this crate can see.

pub mod estimate;
pub mod gcode;
pub mod lsq;
pub mod metrics;
pub mod mpc;
pub mod path;
pub mod pi;
pub mod riccati;
pub mod sim;

pub use estimate::{StateEstimate, estimate_state};
pub use lsq::SolveStatus;
pub use metrics::{TrackingMetrics, TrackingSample};
pub use mpc::{Discrete, Mpc, MpcConfig, MpcConfigError, MpcOutput, discretise};
pub use path::{Path, PathError, PathSample, ProfileLimits, Segment};
pub use pi::{
    Feedforward, PiConfig, PiConfigError, PiController, PiOutput, Projection,
    inverse_dynamics_torques,
};
