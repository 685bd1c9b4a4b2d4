//! Indices of the CiA 402 objects the project's process data maps
//! ([`crate::process_data`]) and the drives' touch-probe values, named in one
//! place.
//!
//! What it is for: mapping entries ([`crate::pdo::MappingEntry::new`]),
//! object dictionary declarations and decoders name these objects by these
//! constants instead of by number. All are sub-index 0 variables.
//!
//! What it does not do: list every CiA 301 / CiA 402 object; only those the
//! process data and the touch probes need.

/// 0x6040 Controlword, UNSIGNED16 (CiA 402-2 §6.3.1).
pub const CONTROLWORD: u16 = 0x6040;
/// 0x6041 Statusword, UNSIGNED16 (CiA 402-2 §6.3.2).
pub const STATUSWORD: u16 = 0x6041;
/// 0x6060 Modes of operation, INTEGER8 (CiA 402-2, object 0x6060).
pub const MODES_OF_OPERATION: u16 = 0x6060;
/// 0x6064 Position actual value, INTEGER32, encoder counts (CiA 402-2,
/// object 0x6064).
pub const POSITION_ACTUAL_VALUE: u16 = 0x6064;
/// 0x606C Velocity actual value, INTEGER32, counts per second (CiA 402-2,
/// object 0x606C).
pub const VELOCITY_ACTUAL_VALUE: u16 = 0x606C;
/// 0x6071 Target torque, INTEGER16, per mille of the rated torque 0x6076
/// (CiA 402-2, object 0x6071).
pub const TARGET_TORQUE: u16 = 0x6071;
/// 0x60B8 Touch probe function, UNSIGNED16 (CiA 402-2, object 0x60B8);
/// its bits are [`crate::process_data::TouchProbeFunction`].
pub const TOUCH_PROBE_FUNCTION: u16 = 0x60B8;
/// 0x60B9 Touch probe status, UNSIGNED16 (CiA 402-2, object 0x60B9); its
/// bits are [`crate::process_data::TouchProbeStatus`].
pub const TOUCH_PROBE_STATUS: u16 = 0x60B9;
/// 0x60BA Touch probe 1 positive edge value, INTEGER32, counts.
pub const TOUCH_PROBE_1_POSITIVE_VALUE: u16 = 0x60BA;
/// 0x60BB Touch probe 1 negative edge value, INTEGER32, counts.
pub const TOUCH_PROBE_1_NEGATIVE_VALUE: u16 = 0x60BB;
/// 0x60BC Touch probe 2 positive edge value, INTEGER32, counts.
pub const TOUCH_PROBE_2_POSITIVE_VALUE: u16 = 0x60BC;
/// 0x60BD Touch probe 2 negative edge value, INTEGER32, counts.
pub const TOUCH_PROBE_2_NEGATIVE_VALUE: u16 = 0x60BD;
/// 0x60FD Digital inputs, UNSIGNED32 (CiA 402-2 §6.12).
pub const DIGITAL_INPUTS: u16 = 0x60FD;
/// 0x60FF Target velocity, INTEGER32, counts per second (CiA 402-2, object
/// 0x60FF).
pub const TARGET_VELOCITY: u16 = 0x60FF;
