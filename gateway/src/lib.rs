//! `gateway`: the CANopen master of the Moving Slide robot (docs/ARCHITECTURE.md, "The master").
//!
//! What it is for: from an unknown pose to a calibrated robot standing at
//! home, proven by driving back to the unknown start pose (paper §2–3), then
//! the path tracking with the square-root MPC, the projected PI and the raw
//! PI over the bus (paper §4–5, [`sequence::tracking`]) and the report.
//!
//! Layout: [`config`] (one TOML file), [`control`] (per-drive laws),
//! [`sequence`] (homing, calibration, verification, tracking as pure state
//! machines fed one cycle's measurements; the MPC's time budget through an
//! injected clock), [`reconstruct`] (direct kinematics of the
//! recorded path), [`master`] (bring-up and the SYNC-paced cycle loop over a
//! bus: the protocol crate's state machines in a thin tokio driver),
//! [`progress`] (a spinner on a terminal, plain lines otherwise),
//! [`report`] (summary.json, telemetry CSV, SVG figures, evaluation against
//! the truth log).
//!
//! Guarantees: nothing of the simulated truth reaches the sequence; the truth
//! log is read only by [`report`] for evaluation. Any lost heartbeat, EMCY,
//! fault, limit switch or over-speed stops every drive.

// Per-leg loops index several parallel arrays (samples, outputs, laws) by
// the leg number; an index reads better there than zipped iterators.
#![allow(clippy::needless_range_loop)]

pub mod axis;
pub mod config;
pub mod control;
pub mod dictionary;
pub mod exit;
pub mod identity;
pub mod master;
pub mod profile;
pub mod progress;
pub mod report;
pub mod sequence;
pub mod tools;
pub mod tune;
