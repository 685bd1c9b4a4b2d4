//! Drive profiles of the simulated drive (docs/REAL-DRIVES.md): the default drive, and
//! a "quirky" one that behaves the way another real drive family differs
//! from it, so that the gateway is tested against drives it did not grow up
//! with.
//!
//! The quirky drive, against the default:
//! - 0x1018:2 product code [`QUIRKY_PRODUCT_CODE`], its own 0x1008 name;
//! - no RTR on its PDOs: bit 30 of 0x1800..=0x1803 / 0x1400..=0x1403 sub 1 is
//!   set (CiA 301's "RTR not allowed") and fixed: a write that clears it is
//!   refused with SDO abort 0x06090030 (value range exceeded);
//! - no 0x607C home offset (homing sets the position to 0), no 0x1006
//!   communication cycle period (it keeps its own fixed cycle,
//!   `drive.cycle_period_us`, as a drive that measures the SYNC interval);
//! - 0x60E3 lists only the methods [`QUIRKY_HOMING_METHODS`];
//! - 0x6076 motor rated torque [`QUIRKY_RATED_TORQUE_NM`] (0x6071 and 0x6072
//!   are ‰ of it), the same physical motor;
//! - heartbeat off (0x1017 = 0) until the master sets it, as the default;
//! - 0x6007 abort connection option code 0 (no action) at boot: its
//!   watchdogs (RPDO1's event timer, 0x1016) find a lost master and do
//!   nothing until the master sets a reaction (the default drive: 3, quick stop).
//!
//! Does not do: methods 7, 11, 23 and 27 are listed but not run by the
//! simulated homing (it runs 35/37, 19–22, 33, 34; anything else is a
//! homing error, statusword bit 13), as their listing is what is tested.

/// Which drive the simulator plays.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, clap::ValueEnum)]
pub enum DriveProfile {
    /// The drive the gateway is built for (docs/ARCHITECTURE.md, "Processes").
    #[default]
    Default,
    /// The quirks listed in the module doc.
    Quirky,
}

/// 0x1018:2 of the quirky drive.
pub const QUIRKY_PRODUCT_CODE: u32 = 0x0403;
/// 0x60E3 of the quirky drive.
pub const QUIRKY_HOMING_METHODS: [i8; 5] = [7, 11, 23, 27, 37];
/// 0x6076 of the quirky drive, N·m.
pub const QUIRKY_RATED_TORQUE_NM: f64 = 0.8;

impl DriveProfile {
    /// The homing methods of 0x60E3.
    pub fn homing_methods(self) -> &'static [i8] {
        match self {
            DriveProfile::Default => &super::od::HOMING_METHODS,
            DriveProfile::Quirky => &QUIRKY_HOMING_METHODS,
        }
    }

    /// The rated torque of 0x6076, N·m (`default_nm` for the default drive).
    pub fn rated_torque_nm(self, default_nm: f64) -> f64 {
        match self {
            DriveProfile::Default => default_nm,
            DriveProfile::Quirky => QUIRKY_RATED_TORQUE_NM,
        }
    }

    /// Whether the dictionary has `index` (the quirky drive lacks some).
    pub fn has(self, index: u16) -> bool {
        !(self == DriveProfile::Quirky
            && matches!(
                index,
                super::od::idx::HOME_OFFSET | super::od::idx::CYCLE_PERIOD
            ))
    }

    /// 0x6007 at boot: 3 (quick stop), the quirky drive 0 (no action).
    pub fn abort_connection_at_boot(self) -> i16 {
        match self {
            DriveProfile::Default => 3,
            DriveProfile::Quirky => 0,
        }
    }

    /// Bit 30 of the PDO COB-IDs is fixed at 1 (no RTR support).
    pub fn rtr_fixed_off(self) -> bool {
        self == DriveProfile::Quirky
    }
}
