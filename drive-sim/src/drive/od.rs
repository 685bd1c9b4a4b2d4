//! The object dictionary of the simulated CiA 402 servo drive (docs/ARCHITECTURE.md, "Processes"),
//! declared with the protocol crate's [`ObjectDictionary`] builder, and the
//! drive's own SDO write checks ([`DriveValidator`]).
//!
//! Defaults: the mappings of [`protocol::process_data::drive_default`]
//! (TPDO1 = 0x6064 + 0x606C, TPDO2 = 0x6041 + 0x60FD + 0x60B9,
//! RPDO1 = 0x6040 + 0x6071, RPDO2 = 0x60FF + 0x60B8 + 0x6060), all
//! synchronous (type 1) on their pre-defined COB-IDs. TPDO1 and TPDO2 are
//! the gateway's own ([`protocol::process_data::Tpdo1`],
//! [`protocol::process_data::Tpdo2`]), so the drive also works with a
//! master that does not remap.
//! The EDS in `drive-sim/eds/` is generated from this (see [`crate::eds`]);
//! `drive --eds FILE` serves a dictionary read from a file instead
//! ([`super::from_eds`]), behind the same [`DriveValidator`].

use super::profile::DriveProfile;
use crate::config::Config;
use protocol::od::{DataType, Entry, ObjectDictionary, Value, WriteValidator};
use protocol::pdo::{CommParams, PdoValidator, TransmissionType, declare_rpdo, declare_tpdo};
use protocol::process_data::drive_default::{RPDO1, RPDO2, TPDO1, TPDO2};
use protocol::sdo::{SdoAbort, SdoServer};
use protocol::{Index, NodeId, SubIndex};

/// 0x1000 device type: CiA 402 (0x0192) servo drive (0x0002).
pub const DEVICE_TYPE: u32 = 0x0002_0192;

/// The homing methods this drive supports (0x60E3), CiA 402.
pub const HOMING_METHODS: [i8; 8] = [19, 20, 21, 22, 33, 34, 35, 37];

/// Supported modes (0x6502): profile velocity, homing, CSP, CSV, CST.
pub const SUPPORTED_MODES: u32 = (1 << 2) | (1 << 5) | (1 << 7) | (1 << 8) | (1 << 9);

/// Object indices the drive itself reads and writes (those of the process
/// data and the touch probes from [`protocol::objects`]).
pub mod idx {
    #![allow(missing_docs)]
    use protocol::objects;
    pub const ERROR_REGISTER: u16 = 0x1001;
    pub const COB_ID_SYNC: u16 = 0x1005;
    pub const CYCLE_PERIOD: u16 = 0x1006;
    pub const SYNC_WINDOW: u16 = 0x1007;
    pub const EMCY_INHIBIT: u16 = 0x1015;
    pub const HEARTBEAT: u16 = 0x1017;
    pub const CONSUMER_HEARTBEAT: u16 = 0x1016;
    pub const VELOCITY_KP: u16 = 0x2001;
    pub const VELOCITY_KI: u16 = 0x2002;
    pub const POSITION_KP: u16 = 0x2003;
    pub const HOME_SWITCH_POLARITY: u16 = 0x2004;
    pub const ERROR_CODE: u16 = 0x603F;
    pub const ABORT_CONNECTION: u16 = 0x6007;
    pub const CONTROLWORD: u16 = objects::CONTROLWORD;
    pub const STATUSWORD: u16 = objects::STATUSWORD;
    pub const QUICK_STOP_OPTION: u16 = 0x605A;
    pub const MODES: u16 = objects::MODES_OF_OPERATION;
    pub const MODES_DISPLAY: u16 = 0x6061;
    pub const POSITION_ACTUAL: u16 = objects::POSITION_ACTUAL_VALUE;
    pub const FOLLOWING_WINDOW: u16 = 0x6065;
    pub const FOLLOWING_TIMEOUT: u16 = 0x6066;
    pub const VELOCITY_ACTUAL: u16 = objects::VELOCITY_ACTUAL_VALUE;
    pub const TARGET_TORQUE: u16 = objects::TARGET_TORQUE;
    pub const MAX_TORQUE: u16 = 0x6072;
    pub const RATED_TORQUE: u16 = 0x6076;
    pub const TORQUE_ACTUAL: u16 = 0x6077;
    pub const TARGET_POSITION: u16 = 0x607A;
    pub const HOME_OFFSET: u16 = 0x607C;
    pub const MAX_MOTOR_SPEED: u16 = 0x6080;
    pub const PROFILE_ACCELERATION: u16 = 0x6083;
    pub const PROFILE_DECELERATION: u16 = 0x6084;
    pub const QUICK_STOP_DECELERATION: u16 = 0x6085;
    pub const HOMING_METHOD: u16 = 0x6098;
    pub const HOMING_SPEEDS: u16 = 0x6099;
    pub const HOMING_ACCELERATION: u16 = 0x609A;
    pub const TOUCH_PROBE_FUNCTION: u16 = objects::TOUCH_PROBE_FUNCTION;
    pub const TOUCH_PROBE_STATUS: u16 = objects::TOUCH_PROBE_STATUS;
    pub const TOUCH_PROBE_1_POS: u16 = objects::TOUCH_PROBE_1_POSITIVE_VALUE;
    pub const SUPPORTED_HOMING: u16 = 0x60E3;
    pub const FOLLOWING_ERROR_ACTUAL: u16 = 0x60F4;
    pub const DIGITAL_INPUTS: u16 = objects::DIGITAL_INPUTS;
    pub const TARGET_VELOCITY: u16 = objects::TARGET_VELOCITY;
    pub const SUPPORTED_MODES: u16 = 0x6502;
}

/// The default drive's dictionary for `node` with the defaults from `cfg`.
pub fn build(node: NodeId, cfg: &Config) -> ObjectDictionary {
    build_profile(node, cfg, DriveProfile::Default)
}

/// The dictionary of a drive of `profile` (see [`super::profile`]).
pub fn build_profile(node: NodeId, cfg: &Config, profile: DriveProfile) -> ObjectDictionary {
    let d = &cfg.drive;
    let dy = &cfg.robot.dynamics;
    let rated_nm = profile.rated_torque_nm(dy.rated_torque_nm);
    let rated_mnm = (rated_nm * 1000.0).round().clamp(1.0, f64::from(u32::MAX)) as u32;
    let max_torque_permille = (dy.peak_torque_nm / rated_nm * 1000.0)
        .round()
        .clamp(0.0, 65535.0) as u16;
    let sync = TransmissionType::SyncCyclic(1);
    let serial = d.serial_base.wrapping_add(u32::from(node.get()) - 1);
    let homing: Vec<(u8, String, Entry)> = profile
        .homing_methods()
        .iter()
        .enumerate()
        .map(|(i, m)| {
            (
                i as u8 + 1,
                format!("Homing method {}", i + 1),
                Entry::i8(*m).constant(),
            )
        })
        .collect();
    let product_code = match profile {
        DriveProfile::Default => d.product_code,
        DriveProfile::Quirky => super::profile::QUIRKY_PRODUCT_CODE,
    };
    let device_name = match profile {
        DriveProfile::Default => d.device_name.clone(),
        DriveProfile::Quirky => format!("{} (quirky profile)", d.device_name),
    };
    let b = ObjectDictionary::builder()
        .var(0x1000, "Device type", Entry::u32(DEVICE_TYPE).constant())
        .var(0x1001, "Error register", Entry::u8(0).ro().mappable())
        .var(0x1005, "COB-ID SYNC message", Entry::u32(0x80))
        .with(|b| {
            if profile.has(idx::CYCLE_PERIOD) {
                b.var(
                    0x1006,
                    "Communication cycle period",
                    Entry::u32(d.cycle_period_us),
                )
            } else {
                b
            }
        })
        .var(0x1007, "Synchronous window length", Entry::u32(0))
        .var(
            0x1008,
            "Manufacturer device name",
            Entry::string(&device_name).constant(),
        )
        .var(
            0x1009,
            "Manufacturer hardware version",
            Entry::string(&d.hardware_version).constant(),
        )
        .var(
            0x100A,
            "Manufacturer software version",
            Entry::string(&d.software_version).constant(),
        )
        .var(
            0x1014,
            "COB-ID EMCY",
            Entry::u32(0x80 + u32::from(node.get())).ro(),
        )
        .var(0x1015, "Inhibit time EMCY", Entry::u16(0))
        // One consumer entry (CiA 301 §7.5.2.31): the master's heartbeat;
        // its loss while the drive function is enabled is an abort of the
        // connection (0x6007, CiA 402).
        .array(
            0x1016,
            "Consumer heartbeat time",
            [(1, "Consumer heartbeat time 1", Entry::u32(0))],
        )
        .var(0x1017, "Producer heartbeat time", Entry::u16(0))
        .record(
            0x1018,
            "Identity object",
            [
                (1, "Vendor-ID", Entry::u32(d.vendor_id).ro()),
                (2, "Product code", Entry::u32(product_code).ro()),
                (3, "Revision number", Entry::u32(d.revision).ro()),
                (4, "Serial number", Entry::u32(serial).ro()),
            ],
        )
        .with(|b| declare_rpdo(b, 1, CommParams::default_rpdo(1, node, sync), &RPDO1))
        .with(|b| declare_rpdo(b, 2, CommParams::default_rpdo(2, node, sync), &RPDO2))
        .with(|b| declare_tpdo(b, 1, CommParams::default_tpdo(1, node, sync), &TPDO1))
        .with(|b| declare_tpdo(b, 2, CommParams::default_tpdo(2, node, sync), &TPDO2))
        .var(
            0x2001,
            "Velocity loop Kp (N.m per rad/s)",
            Entry::f32(d.velocity_kp_nm_s_per_rad),
        )
        .var(
            0x2002,
            "Velocity loop Ki (N.m per rad)",
            Entry::f32(d.velocity_ki_nm_per_rad),
        )
        .var(
            0x2003,
            "Position loop Kp (1/s)",
            Entry::f32(d.position_kp_per_s),
        )
        .var(
            0x2004,
            "Home switch polarity (0 normal, 1 inverted)",
            Entry::u8(0).range(0u8, 1u8),
        )
        // 0x6007 (CiA 402): 0 no action, 1 fault, 2 disable voltage, 3 quick stop
        .var(
            0x6007,
            "Abort connection option code",
            Entry::i16(profile.abort_connection_at_boot()).range(0i16, 3i16),
        )
        .var(0x603F, "Error code", Entry::u16(0).ro().mappable())
        .var(0x6040, "Controlword", Entry::u16(0).mappable())
        .var(0x6041, "Statusword", Entry::u16(0).ro().mappable())
        .var(
            0x605A,
            "Quick stop option code",
            Entry::i16(2).range(0i16, 8i16),
        )
        .var(0x6060, "Modes of operation", Entry::i8(0).mappable())
        .var(
            0x6061,
            "Modes of operation display",
            Entry::i8(0).ro().mappable(),
        )
        .var(
            0x6064,
            "Position actual value",
            Entry::i32(0).ro().mappable(),
        )
        .var(
            0x6065,
            "Following error window",
            Entry::u32(d.following_error_window_counts),
        )
        .var(
            0x6066,
            "Following error time out",
            Entry::u16(d.following_error_timeout_ms),
        )
        .var(
            0x606C,
            "Velocity actual value",
            Entry::i32(0).ro().mappable(),
        )
        .var(0x6071, "Target torque", Entry::i16(0).mappable())
        .var(
            0x6072,
            "Max torque",
            Entry::u16(max_torque_permille).mappable(),
        )
        .var(0x6076, "Motor rated torque", Entry::u32(rated_mnm))
        .var(0x6077, "Torque actual value", Entry::i16(0).ro().mappable())
        .var(0x607A, "Target position", Entry::i32(0).mappable())
        .with(|b| {
            if profile.has(idx::HOME_OFFSET) {
                b.var(0x607C, "Home offset", Entry::i32(0).mappable())
            } else {
                b
            }
        })
        .var(0x6080, "Max motor speed", Entry::u32(3000))
        .var(
            0x6083,
            "Profile acceleration",
            Entry::u32(d.homing_acceleration_counts_per_s2),
        )
        .var(
            0x6084,
            "Profile deceleration",
            Entry::u32(d.homing_acceleration_counts_per_s2),
        )
        // 32 × the homing acceleration: 2.1e6 counts/s² = 2.6 m/s² at the
        // leg with the default numbers, well inside the peak torque, so a
        // quick stop from 0.5 m/s takes about 0.2 s
        .var(
            0x6085,
            "Quick stop deceleration",
            Entry::u32(d.homing_acceleration_counts_per_s2.saturating_mul(32)),
        )
        .record(
            0x608F,
            "Position encoder resolution",
            [
                (
                    1,
                    "Encoder increments",
                    Entry::u32(dy.encoder_counts_per_rev).ro(),
                ),
                (2, "Motor revolutions", Entry::u32(1).ro()),
            ],
        )
        .var(0x6098, "Homing method", Entry::i8(37).mappable())
        .record(
            0x6099,
            "Homing speeds",
            [
                (
                    1,
                    "Speed during search for switch",
                    Entry::u32(d.homing_switch_speed_counts_per_s).mappable(),
                ),
                (
                    2,
                    "Speed during search for zero",
                    Entry::u32(d.homing_zero_speed_counts_per_s).mappable(),
                ),
            ],
        )
        .var(
            0x609A,
            "Homing acceleration",
            Entry::u32(d.homing_acceleration_counts_per_s2).mappable(),
        )
        .var(0x60B8, "Touch probe function", Entry::u16(0).mappable())
        .var(0x60B9, "Touch probe status", Entry::u16(0).ro().mappable())
        .var(
            0x60BA,
            "Touch probe 1 positive edge",
            Entry::i32(0).ro().mappable(),
        )
        .var(
            0x60BB,
            "Touch probe 1 negative edge",
            Entry::i32(0).ro().mappable(),
        )
        .var(
            0x60BC,
            "Touch probe 2 positive edge",
            Entry::i32(0).ro().mappable(),
        )
        .var(
            0x60BD,
            "Touch probe 2 negative edge",
            Entry::i32(0).ro().mappable(),
        )
        .array(
            0x60E3,
            "Supported homing methods",
            homing
                .iter()
                .map(|(s, n, e)| (*s, n.as_str(), e.clone()))
                .collect::<Vec<_>>(),
        )
        .var(
            0x60F4,
            "Following error actual value",
            Entry::i32(0).ro().mappable(),
        )
        .var(0x60FD, "Digital inputs", Entry::u32(0).ro().mappable())
        .var(0x60FF, "Target velocity", Entry::i32(0).mappable())
        .var(
            0x6502,
            "Supported drive modes",
            Entry::u32(SUPPORTED_MODES).constant(),
        );
    match b.build() {
        Ok(od) => od,
        // The declaration above is fixed; a unit test builds it for every
        // node, so this arm is unreachable in a tested build.
        Err(e) => unreachable_od(e),
    }
}

#[cold]
fn unreachable_od(e: protocol::od::BuildError) -> ObjectDictionary {
    tracing::error!("drive object dictionary declaration is inconsistent: {e}");
    ObjectDictionary::default()
}

/// The modes of operation (0x6060) the simulated drive runs: 0 (none),
/// profile velocity, homing, CSP, CSV, CST.
pub const RUNNABLE_MODES: [i8; 6] = [0, 3, 6, 8, 9, 10];

/// The drive's SDO write checks on top of the PDO rules, read from the
/// dictionary they guard (the built-in one or one from an EDS,
/// [`super::from_eds`]): modes of operation must be one the drive runs
/// ([`RUNNABLE_MODES`]) and 0x6502 offers (or 0), the homing method must be
/// one of 0x60E3 (one the drive runs, [`HOMING_METHODS`], in a dictionary
/// without 0x60E3), and (quirky profile) a PDO COB-ID must keep bit 30 set.
#[derive(Debug, Clone, Copy, Default)]
pub struct DriveValidator {
    /// The profile whose rules apply (the RTR bit).
    pub profile: DriveProfile,
}

/// Whether mode `m` may be written to 0x6060 in `od`: 0, or a mode the
/// drive runs that 0x6502 offers (CiA 402: bit m − 1 for the modes 1..=10);
/// every mode the drive runs when `od` has no UNSIGNED32 0x6502.
fn mode_offered(od: &ObjectDictionary, m: i8) -> bool {
    if m == 0 {
        return true;
    }
    if !RUNNABLE_MODES.contains(&m) {
        return false;
    }
    match od.get_u32(Index(idx::SUPPORTED_MODES), SubIndex(0)) {
        Ok(bits) => bits & (1 << (m - 1)) != 0,
        Err(_) => true,
    }
}

/// Whether homing method `m` may be written to 0x6098 in `od`: one of the
/// entries 1.. of 0x60E3, or of [`HOMING_METHODS`] when `od` has no 0x60E3.
fn homing_offered(od: &ObjectDictionary, m: i8) -> bool {
    match od.object(Index(idx::SUPPORTED_HOMING)) {
        Some(o) => o
            .entries()
            .filter(|(s, _)| s.0 >= 1)
            .any(|(_, e)| e.value().to_raw_bits().map(|b| b as u8 as i8) == Some(m)),
        None => HOMING_METHODS.contains(&m),
    }
}

impl WriteValidator for DriveValidator {
    fn validate(
        &mut self,
        od: &ObjectDictionary,
        index: Index,
        sub: SubIndex,
        value: &Value,
    ) -> Result<(), SdoAbort> {
        let pdo_cob_id = matches!(index.0, 0x1400..=0x1403 | 0x1800..=0x1803) && sub.0 == 1;
        match (index.0, value) {
            (idx::MODES, Value::I8(m)) if !mode_offered(od, *m) => Err(SdoAbort::InvalidValue),
            (idx::HOMING_METHOD, Value::I8(m)) if !homing_offered(od, *m) => {
                Err(SdoAbort::InvalidValue)
            }
            (_, Value::U32(v))
                if pdo_cob_id && self.profile.rtr_fixed_off() && v & (1 << 30) == 0 =>
            {
                Err(SdoAbort::InvalidValue)
            }
            _ => Ok(()),
        }
    }
}

/// The validator the drive's SDO server uses.
pub type Validator = (PdoValidator, DriveValidator);

/// The drive's SDO server for `node`: its dictionary ([`build`]) behind the
/// PDO rules and the drive's own checks — exactly what a drive process
/// serves (also the fuzz target's subject).
pub fn sdo_server(node: NodeId, cfg: &Config) -> SdoServer<Validator> {
    sdo_server_profile(node, cfg, DriveProfile::Default)
}

/// The SDO server of a drive of `profile`.
pub fn sdo_server_profile(
    node: NodeId,
    cfg: &Config,
    profile: DriveProfile,
) -> SdoServer<Validator> {
    SdoServer::with_validator(
        node,
        build_profile(node, cfg, profile),
        (PdoValidator, DriveValidator { profile }),
    )
}

/// The SDO server of a drive that presents `od` (a dictionary read from an
/// EDS or DCF, [`super::from_eds`]), behind the same checks as the built-in
/// drive's with the default profile.
pub fn sdo_server_with(node: NodeId, od: ObjectDictionary) -> SdoServer<Validator> {
    SdoServer::with_validator(
        node,
        od,
        (
            PdoValidator,
            DriveValidator {
                profile: DriveProfile::Default,
            },
        ),
    )
}

/// The type of `index`/`sub`, for tests and the EDS.
pub fn data_type(od: &ObjectDictionary, index: u16, sub: u8) -> Option<DataType> {
    od.entry(Index(index), SubIndex(sub))
        .ok()
        .map(|e| e.data_type())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn builds_for_every_node_with_the_mandatory_objects() {
        let cfg = Config::default_config();
        for n in 1..=127 {
            let od = build(NodeId::new(n).unwrap(), &cfg);
            assert_eq!(od.get_u32(Index(0x1000), SubIndex(0)), Ok(DEVICE_TYPE));
            assert_eq!(
                od.get_u32(Index(0x1014), SubIndex(0)),
                Ok(0x80 + u32::from(n))
            );
        }
        let od = build(NodeId::new(1).unwrap(), &cfg);
        for i in [
            0x1000u16, 0x1001, 0x1005, 0x1006, 0x1007, 0x1008, 0x1009, 0x100A, 0x1016, 0x1017,
            0x1018, 0x1400, 0x1401, 0x1600, 0x1601, 0x1800, 0x1801, 0x1A00, 0x1A01, 0x6040, 0x6041,
            0x6060, 0x6061, 0x6064, 0x606C, 0x6071, 0x6072, 0x6076, 0x6077, 0x607A, 0x607C, 0x6098,
            0x6099, 0x609A, 0x60B8, 0x60B9, 0x60BA, 0x60BB, 0x60BC, 0x60BD, 0x60E3, 0x60FD, 0x60FF,
            0x6502,
        ] {
            assert!(od.object(Index(i)).is_some(), "0x{i:04X} missing");
        }
        assert!(
            od.get::<String>(Index(0x1008), SubIndex(0))
                .map(|s| s.len() > 4)
                .unwrap_or(false)
        );
        assert_eq!(od.get_u32(Index(0x6502), SubIndex(0)), Ok(SUPPORTED_MODES));
        assert_eq!(od.get_u16(Index(0x6072), SubIndex(0)), Ok(3000));
    }

    /// The default mappings are the shared process data: TPDO1 and TPDO2 are
    /// the typed PDOs the gateway reads, and each mapping is valid against
    /// this dictionary (CiA 301 §7.5.2.36).
    #[test]
    fn default_mappings_are_the_process_data() {
        use protocol::pdo::{PdoKind, PdoMapping};
        use protocol::process_data::{Tpdo1, Tpdo2};
        let od = build(NodeId::new(1).unwrap(), &Config::default_config());
        let read = |kind, n| PdoMapping::read(&od, kind, n).unwrap();
        assert_eq!(read(PdoKind::Transmit, 1).entries(), Tpdo1::MAPPING);
        assert_eq!(read(PdoKind::Transmit, 2).entries(), Tpdo2::MAPPING);
        assert_eq!(read(PdoKind::Receive, 1).entries(), RPDO1);
        assert_eq!(read(PdoKind::Receive, 2).entries(), RPDO2);
        for (kind, n) in [
            (PdoKind::Transmit, 1),
            (PdoKind::Transmit, 2),
            (PdoKind::Receive, 1),
            (PdoKind::Receive, 2),
        ] {
            assert_eq!(read(kind, n).validate(&od, kind), Ok(()), "{kind:?} {n}");
        }
        // The gateway's RPDO1 (with the touch-probe function) fits too.
        let rpdo1 = PdoMapping::new(&protocol::process_data::Rpdo1::MAPPING).unwrap();
        assert_eq!(rpdo1.validate(&od, PdoKind::Receive), Ok(()));
    }

    #[test]
    fn validator_refuses_unsupported_modes_and_methods() {
        let od = build(NodeId::new(1).unwrap(), &Config::default_config());
        let mut v = DriveValidator::default();
        assert_eq!(
            v.validate(&od, Index(0x6060), SubIndex(0), &Value::I8(1)),
            Err(SdoAbort::InvalidValue)
        );
        for mode in [3, 6, 8, 9, 10] {
            assert_eq!(
                v.validate(&od, Index(0x6060), SubIndex(0), &Value::I8(mode)),
                Ok(()),
                "mode {mode}"
            );
        }
        assert_eq!(
            v.validate(&od, Index(0x6098), SubIndex(0), &Value::I8(1)),
            Err(SdoAbort::InvalidValue)
        );
        assert_eq!(
            v.validate(&od, Index(0x6098), SubIndex(0), &Value::I8(34)),
            Ok(())
        );
    }

    #[test]
    fn the_quirky_profile_differs_where_documented() {
        let cfg = Config::default_config();
        let n = NodeId::new(2).unwrap();
        let od = build_profile(n, &cfg, DriveProfile::Quirky);
        assert!(
            od.entry(Index(0x607C), SubIndex(0)).is_err(),
            "no home offset"
        );
        assert!(
            od.entry(Index(0x1006), SubIndex(0)).is_err(),
            "no cycle period"
        );
        assert_eq!(od.get_u32(Index(0x6076), SubIndex(0)), Ok(800));
        assert_eq!(od.get_u16(Index(0x6072), SubIndex(0)), Ok(3750));
        assert_eq!(od.get_u16(Index(0x1017), SubIndex(0)), Ok(0));
        assert_eq!(od.get_i16(Index(0x6007), SubIndex(0)), Ok(0), "no action");
        let default = build_profile(n, &cfg, DriveProfile::Default);
        assert_eq!(default.get_i16(Index(0x6007), SubIndex(0)), Ok(3));
        assert_eq!(
            od.get_u32(Index(0x1018), SubIndex(2)),
            Ok(super::super::profile::QUIRKY_PRODUCT_CODE)
        );
        assert_eq!(od.get_u8(Index(0x60E3), SubIndex(0)), Ok(5));
        let methods: Vec<i8> = (1..=5)
            .map(|s| od.get_i8(Index(0x60E3), SubIndex(s)).unwrap())
            .collect();
        assert_eq!(methods, [7, 11, 23, 27, 37]);
        // TPDO COB-IDs with bit 30 set (no RTR), as the default drive's
        assert_eq!(od.get_u32(Index(0x1800), SubIndex(1)), Ok(0x4000_0182));
        let mut v = DriveValidator {
            profile: DriveProfile::Quirky,
        };
        for (index, raw, ok) in [
            (0x1800u16, 0x8000_0182u32, false),
            (0x1800, 0xC000_0182, true),
            (0x1801, 0x0000_0282, false),
            (0x1400, 0x4000_0202, true),
            (0x1400, 0x0000_0202, false),
        ] {
            let r = v.validate(&od, Index(index), SubIndex(1), &Value::U32(raw));
            assert_eq!(r.is_ok(), ok, "{index:#x} = {raw:#x}: {r:?}");
        }
        assert_eq!(
            v.validate(&od, Index(0x6098), SubIndex(0), &Value::I8(35)),
            Err(SdoAbort::InvalidValue)
        );
        assert_eq!(
            v.validate(&od, Index(0x6098), SubIndex(0), &Value::I8(23)),
            Ok(())
        );
        // the default drive accepts bit 30 clear
        let mut d = DriveValidator::default();
        let od = build(n, &cfg);
        assert!(
            d.validate(&od, Index(0x1800), SubIndex(1), &Value::U32(0x182))
                .is_ok()
        );
        assert!(od.entry(Index(0x607C), SubIndex(0)).is_ok());
    }
}
