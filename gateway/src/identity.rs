//! One drive's identity and what bring-up found at it and did
//! (summary.json `drives[i]`): the data the master's bring-up
//! ([`crate::master::bringup`]) produces and the report writes. Typed;
//! strings are made only when it is serialised.

use crate::profile::{HomingStrategy, OperatingMode};

/// One drive's identity as read at bring-up, and how bring-up handled it.
#[derive(Debug, Clone, PartialEq, Default, serde::Serialize)]
pub struct Identity {
    /// Node-ID.
    pub node: u8,
    /// 0x1000 device type.
    pub device_type: u32,
    /// 0x1018:1..=4 vendor, product, revision, serial.
    pub identity: [u32; 4],
    /// 0x1008 device name.
    pub name: String,
    /// 0x6502 supported drive modes.
    pub supported_modes: u32,
    /// 0x60E3 supported homing methods.
    pub homing_methods: Vec<i8>,
    /// What bring-up found and did (summary.json `drives[i].bringup`).
    pub bringup: NodeBringup,
}

/// What bring-up found at one node and how it handled each object.
#[derive(Debug, Clone, PartialEq, Default, serde::Serialize)]
pub struct NodeBringup {
    /// The profile used: `drives[i]` of the configuration, or `built-in
    /// simulated drive`.
    pub profile: String,
    /// The operating mode chosen (summary.json: `CST`).
    #[serde(serialize_with = "mode_name")]
    pub mode: OperatingMode,
    /// 0x6076 motor rated torque, N·m: the unit of 0x6071 / 0x6072.
    pub rated_torque_nm: f64,
    /// The drive's torque limit read from 0x6072 before writing it, N·m.
    pub drive_max_torque_nm: Option<f64>,
    /// 0x6080 max motor speed, rpm, when the drive has it.
    pub max_motor_speed_rpm: Option<u32>,
    /// The homing strategy (summary.json: `marks` or `drive method N`).
    #[serde(serialize_with = "homing_name")]
    pub homing: HomingStrategy,
    /// Per object: what was found, and what was done about it.
    pub objects: Vec<ObjectCheck>,
    /// The work-arounds made (empty for a drive that has everything).
    pub workarounds: Vec<String>,
    /// The SDO writes of bring-up's configuration, in order (`--dry-run`:
    /// planned, none sent).
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub planned_writes: Vec<PlannedWrite>,
    /// Which optional objects configure() may write.
    #[serde(skip)]
    pub present: Present,
    /// The `[[drives]] sdo` init list as written, with each answer.
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub init_list: Vec<InitAnswer>,
    /// `--store`: the answer to 0x1010:1 "save", when asked for.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub stored: Option<String>,
}

/// One init-list write and the drive's answer.
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize)]
pub struct InitAnswer {
    /// Its configuration field, `drives[0].sdo[1]`.
    pub field: String,
    /// `0x60d0:1`.
    pub object: String,
    /// The object's name in the EDS, or empty.
    pub name: String,
    /// The value as configured.
    pub value: String,
    /// The answer: `written`.
    pub answer: String,
}

/// Who asked for a planned write.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum WriteOrigin {
    /// Bring-up's own configuration.
    #[default]
    Gateway,
    /// `drives[entry].sdo[k]`: (entry, k).
    InitList(usize, usize),
    /// `--store`.
    Store,
}

/// One object's check at bring-up.
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize)]
pub struct ObjectCheck {
    /// `0x1018:2`.
    pub object: String,
    /// The value read, or `absent (SDO abort 0x06020000)`.
    pub found: String,
    /// What bring-up did with it.
    pub handling: String,
}

/// An SDO write bring-up would make (`--dry-run`).
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize)]
pub struct PlannedWrite {
    /// Node-ID.
    pub node: u8,
    /// Object index.
    pub index: u16,
    /// Sub-index.
    pub sub: u8,
    /// The bytes, little-endian, as hex (`0x40000181` for 4 bytes).
    pub value: String,
    /// The bytes written (summary.json `data`: hex digits in bus order, as
    /// `gateway dcf export` reads them back).
    #[serde(rename = "data", serialize_with = "hex_bytes")]
    pub bytes: Vec<u8>,
    /// What it does.
    pub meaning: String,
    /// Who asked for it.
    #[serde(skip)]
    pub origin: WriteOrigin,
}

impl std::fmt::Display for PlannedWrite {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "node {} {:#06x}:{} = {} ({})",
            self.node, self.index, self.sub, self.value, self.meaning
        )
    }
}

/// The presence of the optional objects configure() writes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Present {
    /// 0x1006 communication cycle period.
    pub cycle_period: bool,
    /// 0x6072 max torque.
    pub max_torque: bool,
    /// 0x607C home offset.
    pub home_offset: bool,
    /// Bit 30 clear (RTR allowed) in 0x1800, 0x1801, 0x1400, 0x1401 sub 1 as read.
    pub rtr_allowed: [bool; 4],
    /// RPDO1's event timer 0x1400:5 (0x1400:0, the highest sub-index, is at
    /// least 5, or could not be read).
    pub rpdo_event_timer: bool,
    /// 0x1016 consumer heartbeat time with sub-index 1 (0x1016:0 is at
    /// least 1): the drive can watch the gateway's heartbeat.
    pub heartbeat_consumer: bool,
    /// 0x6007 abort connection option code read as 0 (no action), or not
    /// as an INTEGER16: bring-up sets it to 3 (quick stop), or the drive's
    /// watchdogs could find a lost gateway and do nothing.
    pub set_abort_connection: bool,
}

fn hex_bytes<S: serde::Serializer>(b: &[u8], s: S) -> Result<S::Ok, S::Error> {
    s.collect_str(&format_args!(
        "{}",
        b.iter().map(|x| format!("{x:02x}")).collect::<String>()
    ))
}

fn mode_name<S: serde::Serializer>(m: &OperatingMode, s: S) -> Result<S::Ok, S::Error> {
    s.serialize_str(m.name())
}

fn homing_name<S: serde::Serializer>(h: &HomingStrategy, s: S) -> Result<S::Ok, S::Error> {
    match h {
        HomingStrategy::Marks => s.serialize_str("marks"),
        HomingStrategy::DriveMethod(m) => s.collect_str(&format_args!("drive method {m}")),
    }
}
