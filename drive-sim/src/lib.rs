//! The simulated world of the Moving Slide gateway (docs/ARCHITECTURE.md), as a
//! library behind the `drive-sim` binary: the plant process (true mechanism,
//! lockstep with the drives, truth log, mechanical calibration data), the
//! CiA 402 servo drive (one CANopen node per process; its dictionary built
//! in, or read from an EDS or DCF with `--eds`, [`drive::from_eds`]), the
//! `up` orchestration and the drive's EDS.
//!
//! Fault injection (docs/RELIABILITY.md): drive faults at a
//! simulated time ([`drive::faults`]), a jammed leg ([`world::Jam`]); the
//! hub's own injection is in `bus::hub_faults`.
//!
//! What it guarantees: the world moves in lockstep with the bus's SYNC, so the
//! same seed gives a byte-identical truth log; nothing read off the bus, the
//! plant link or a file panics the process. What it does not do: the CANopen
//! protocol itself (the `protocol` crate's state machines) or moving frames
//! (the `bus` crate); the drivers here are thin loops around them.

pub mod calibration;
pub mod cmd;
pub mod config;
pub mod drive;
pub mod eds;
pub mod link;
pub mod lockstep;
pub mod physics;
pub mod plant;
pub mod sensor;
pub mod up;
pub mod world;
