//! Bring-up, as a real CANopen master does it (design §5, §7 step 1):
//! boot-up (NMT reset communication where a node is silent, bounded
//! attempts), identification by SDO against the node's drive profile
//! ([`crate::profile`], issue 11): 0x1000 CiA 402, 0x1018 vendor and product,
//! 0x1008, 0x6502 (the operating mode), 0x60E3 (a configured drive homing
//! method), 0x6076 rated torque (the unit of 0x6071 / 0x6072, per node),
//! 0x6072 / 0x6080 the drive's limits (a configuration asking for more is
//! refused with both numbers), the optional 0x607C, 0x1006, 0x60B8, 0x1017
//! and the PDO COB-IDs as the drive has them; then configuration by SDO (PDO
//! remapping by the CiA 301 procedure keeping bit 30, 0x1017, 0x1006 where
//! present, 0x6072, 0x6060), heartbeat consumer, NMT start, and the CiA 402
//! walk to Operation enabled (by SDO, before any SYNC, so the lockstep world
//! does not move during bring-up).
//!
//! Every object's finding and handling is recorded in [`NodeBringup`]
//! (summary.json `drives[i].bringup`); an absent optional object (SDO abort
//! 0x06020000 or 0x06090011) is worked around and the work-around recorded.
//! A dry run ([`BringupOptions::dry_run`]) sends SDO uploads only — no NMT, no
//! download, no SYNC, no PDO — and records the writes it would make.

use std::time::Duration;

use protocol::cia402::{Controlword, PowerState, Statusword, Target, next_controlword};
use protocol::nmt::{NmtCommand, NmtMessage, NmtTarget};
use protocol::pdo::MappingEntry;
use protocol::pdo::PdoCobId;
use protocol::{CobId, NodeId};
use tokio::time::Instant;

use super::MasterError;
use super::link::Link;
use crate::config::{Config, Units};
use crate::profile::{HomingStrategy, ProfileRefusal, choose_mode, motor_rpm};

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
    /// The operating mode chosen (`CST`).
    pub mode: String,
    /// 0x6076 motor rated torque, N·m: the unit of 0x6071 / 0x6072.
    pub rated_torque_nm: f64,
    /// The drive's torque limit read from 0x6072 before writing it, N·m.
    pub drive_max_torque_nm: Option<f64>,
    /// 0x6080 max motor speed, rpm, when the drive has it.
    pub max_motor_speed_rpm: Option<u32>,
    /// The homing strategy (`marks` or `drive method N`).
    pub homing: String,
    /// Per object: what was found, and what was done about it.
    pub objects: Vec<ObjectCheck>,
    /// The work-arounds made (empty for a drive that has everything).
    pub workarounds: Vec<String>,
    /// `--dry-run`: the SDO writes bring-up would make, none sent.
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub planned_writes: Vec<PlannedWrite>,
    /// Which optional objects configure() may write.
    #[serde(skip)]
    present: Present,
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
    /// What it does.
    pub meaning: String,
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

/// How bring-up runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct BringupOptions {
    /// Read and plan only: no NMT, no SDO download, no enable; the planned
    /// writes are in each [`NodeBringup::planned_writes`].
    pub dry_run: bool,
    /// The bus is real (not virtual, [`crate::profile::motion_needs_consent`]):
    /// every profile must name the identity it expects.
    pub real_bus: bool,
    /// A virtual bus without `--enable-motion`: every node's 0x1018 must be
    /// the simulator's ([`crate::profile::SIM_VENDOR_ID`]), or bring-up
    /// stops before any SDO write.
    pub simulator_only: bool,
}

/// TPDO1: position and velocity actual value.
pub const TPDO1: [MappingEntry; 2] = [
    MappingEntry::new(0x6064, 0, 32),
    MappingEntry::new(0x606C, 0, 32),
];
/// TPDO2: statusword, digital inputs (homing mark), touch-probe status.
pub const TPDO2: [MappingEntry; 3] = [
    MappingEntry::new(0x6041, 0, 16),
    MappingEntry::new(0x60FD, 0, 32),
    MappingEntry::new(0x60B9, 0, 16),
];
/// RPDO1: controlword, target torque, touch-probe function.
pub const RPDO1: [MappingEntry; 3] = [
    MappingEntry::new(0x6040, 0, 16),
    MappingEntry::new(0x6071, 0, 16),
    MappingEntry::new(0x60B8, 0, 16),
];

/// Bring every node up; returns the identities in leg order. With
/// `opts.dry_run` only SDO uploads are sent (no NMT, no download, no SYNC,
/// no PDO) and the writes are returned as planned.
pub async fn bring_up(
    link: &mut Link,
    cfg: &Config,
    nodes: &[NodeId],
    opts: BringupOptions,
) -> Result<Vec<Identity>, MasterError> {
    if !opts.dry_run {
        boot(link, cfg, nodes).await?;
    }
    let mut ids = Vec::new();
    for (leg, n) in nodes.iter().enumerate() {
        ids.push(identify(link, cfg, leg, *n, opts).await?);
    }
    for (n, id) in nodes.iter().zip(ids.iter_mut()) {
        let mut w = Writer {
            link: &mut *link,
            dry_run: opts.dry_run,
            node: *n,
            attempts: cfg.bus.sdo_attempts,
            planned: Vec::new(),
        };
        configure(&mut w, cfg, &mut id.bringup).await?;
        id.bringup.planned_writes = w.planned;
    }
    if opts.dry_run {
        return Ok(ids);
    }
    link.monitor_heartbeats(u16::try_from(cfg.bus.heartbeat_timeout_ms).unwrap_or(u16::MAX));
    start(link, cfg, nodes).await?;
    for n in nodes {
        enable(link, cfg, *n).await?;
    }
    Ok(ids)
}

/// NMT start, confirmed by each node's heartbeat saying Operational. An NMT
/// command has no acknowledgement (CiA 301 §7.2.8.3.1): one lost on the bus
/// (seen with the hub dropping 1 % of frames) left the drives
/// pre-operational, ignoring SYNC and RPDOs. A node that has not reported
/// Operational within three heartbeat periods gets NMT start again, at most
/// `bus.boot_attempts` times in all.
async fn start(link: &mut Link, cfg: &Config, nodes: &[NodeId]) -> Result<(), MasterError> {
    use protocol::nmt::NodeState;
    link.send(NmtMessage::new(NmtCommand::Start, NmtTarget::All).emit())
        .await?;
    tracing::info!("NMT start sent to all nodes");
    let wait = Duration::from_millis(3 * u64::from(cfg.bus.heartbeat_producer_ms).max(10));
    for attempt in 1..=cfg.bus.boot_attempts {
        let deadline = Instant::now() + wait;
        let pending = |link: &Link| -> Vec<NodeId> {
            nodes
                .iter()
                .copied()
                .filter(|n| link.node_state(*n) != Some(NodeState::Operational))
                .collect()
        };
        while !pending(link).is_empty() && Instant::now() < deadline {
            link.recv_until(deadline).await?;
        }
        let missing = pending(link);
        let Some(first) = missing.first() else {
            return Ok(());
        };
        if attempt == cfg.bus.boot_attempts {
            return Err(MasterError::NotOperational {
                node: first.get(),
                attempts: attempt,
            });
        }
        tracing::warn!(attempt, ?missing, "not operational yet; NMT start again");
        for n in &missing {
            link.send(NmtMessage::new(NmtCommand::Start, NmtTarget::Node(*n)).emit())
                .await?;
        }
    }
    Ok(())
}

async fn boot(link: &mut Link, cfg: &Config, nodes: &[NodeId]) -> Result<(), MasterError> {
    // A node started before us has booted already; a reset communication makes
    // every node announce itself, and resets its communication objects to
    // their defaults before we configure them.
    let mut missing: Vec<NodeId> = nodes.to_vec();
    for attempt in 1..=cfg.bus.boot_attempts {
        link.booted.clear();
        for n in &missing {
            link.send(NmtMessage::new(NmtCommand::ResetCommunication, NmtTarget::Node(*n)).emit())
                .await?;
        }
        let deadline = Instant::now() + Duration::from_millis(cfg.bus.boot_timeout_ms);
        while !missing.is_empty() && Instant::now() < deadline {
            link.recv_until(deadline).await?;
            missing.retain(|n| !link.booted.contains(n));
        }
        if missing.is_empty() {
            tracing::info!(attempt, "all nodes booted");
            return Ok(());
        }
        tracing::warn!(
            attempt,
            ?missing,
            "no boot-up yet; resetting communication again"
        );
    }
    Err(MasterError::NoBootUp {
        node: missing[0].get(),
        attempts: cfg.bus.boot_attempts,
    })
}

fn u32_of(d: &[u8]) -> u32 {
    let mut b = [0u8; 4];
    for (i, x) in d.iter().take(4).enumerate() {
        b[i] = *x;
    }
    u32::from_le_bytes(b)
}

/// The abort code of an SDO refusal (`MasterError::SdoAbort`'s text starts
/// `SDO abort 0xCCCCCCCC`).
fn abort_code(e: &MasterError) -> Option<u32> {
    let MasterError::SdoAbort { abort, .. } = e else {
        return None;
    };
    let hex = abort.strip_prefix("SDO abort 0x")?.get(..8)?;
    u32::from_str_radix(hex, 16).ok()
}

/// True for the refusals that mean "this object is not there": 0x06020000
/// object does not exist, 0x06090011 sub-index does not exist.
fn is_absent(e: &MasterError) -> bool {
    matches!(abort_code(e), Some(0x0602_0000 | 0x0609_0011))
}

/// Reads an optional object: `Ok(None)` when the drive says it does not exist.
async fn read_optional(
    link: &mut Link,
    n: NodeId,
    index: u16,
    sub: u8,
    attempts: u32,
) -> Result<Option<Vec<u8>>, MasterError> {
    match link.sdo_read(n, index, sub, attempts).await {
        Ok(d) => Ok(Some(d.to_vec())),
        Err(e) if is_absent(&e) => Ok(None),
        Err(e) => Err(e),
    }
}

const ABSENT: &str = "absent (SDO abort 0x06020000)";

fn check(rec: &mut NodeBringup, object: &str, found: String, handling: &str) {
    rec.objects.push(ObjectCheck {
        object: object.to_owned(),
        found,
        handling: handling.to_owned(),
    });
}

fn workaround(rec: &mut NodeBringup, object: &str, handling: &str) {
    check(rec, object, ABSENT.to_owned(), handling);
    rec.workarounds.push(format!("{object}: {handling}"));
}

/// The presence of the optional objects configure() writes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
struct Present {
    cycle_period: bool,
    max_torque: bool,
    home_offset: bool,
    /// Bit 30 clear (RTR allowed) in 0x1800, 0x1801, 0x1400, 0x1401 sub 1 as read.
    rtr_allowed: [bool; 4],
}

async fn identify(
    link: &mut Link,
    cfg: &Config,
    leg: usize,
    n: NodeId,
    opts: BringupOptions,
) -> Result<Identity, MasterError> {
    let a = cfg.bus.sdo_attempts;
    let node = n.get();
    let (profile, entry) = cfg.drive_profile(leg);
    let mut rec = NodeBringup {
        profile: entry.map_or("built-in simulated drive".to_owned(), |i| {
            format!("drives[{i}]")
        }),
        ..NodeBringup::default()
    };
    let device_type = u32_of(&link.sdo_read(n, 0x1000, 0, a).await?);
    if device_type & 0xFFFF != 0x0192 {
        return Err(MasterError::NotCia402 { node, device_type });
    }
    check(
        &mut rec,
        "0x1000",
        format!("{device_type:#010x}"),
        "CiA 402 device",
    );
    // 0x1018: vendor-ID and product code are mandatory (CiA 301), revision
    // and serial optional.
    let mut identity = [0u32; 4];
    for s in 1..=4u8 {
        let v = if s <= 2 {
            Some(link.sdo_read(n, 0x1018, s, a).await?.to_vec())
        } else {
            read_optional(link, n, 0x1018, s, a).await?
        };
        identity[usize::from(s - 1)] = v.as_deref().map_or(0, u32_of);
    }
    if opts.simulator_only && identity[0] != crate::profile::SIM_VENDOR_ID {
        return Err(ProfileRefusal::NotSimulator {
            node,
            vendor: identity[0],
            product: identity[1],
        }
        .into());
    }
    for (sub, what, field, expected) in [
        (1u8, "vendor-ID", "vendor_id", profile.vendor_id),
        (2, "product code", "product_code", profile.product_code),
    ] {
        let found = identity[usize::from(sub - 1)];
        let object = format!("0x1018:{sub}");
        match expected {
            Some(e) if e != found => {
                return Err(ProfileRefusal::Identity {
                    node,
                    sub,
                    what,
                    field,
                    profile: rec.profile.clone(),
                    expected: e,
                    found,
                }
                .into());
            }
            Some(_) => check(
                &mut rec,
                &object,
                format!("{found:#x}"),
                "matches the profile",
            ),
            None if opts.real_bus => {
                return Err(ProfileRefusal::IdentityUnchecked {
                    node,
                    profile: rec.profile.clone(),
                    field,
                }
                .into());
            }
            None => check(
                &mut rec,
                &object,
                format!("{found:#x}"),
                "not checked (the profile names none; virtual bus)",
            ),
        }
    }
    let name = match link.sdo_read(n, 0x1008, 0, a).await {
        Ok(d) => String::from_utf8_lossy(&d).into_owned(),
        Err(e) => {
            tracing::warn!(node, "0x1008 not readable: {e}");
            String::new()
        }
    };
    let supported_modes = u32_of(&link.sdo_read(n, 0x6502, 0, a).await?);
    let mode = choose_mode(node, supported_modes, &profile.modes)?;
    rec.mode = mode.name().to_owned();
    check(
        &mut rec,
        "0x6502",
        format!("{supported_modes:#x}"),
        &format!("{} chosen (0x6060 = {})", mode.name(), mode.code()),
    );
    // 0x60E3 is optional in CiA 402; needed only for a drive homing method.
    let mut homing_methods = Vec::new();
    match read_optional(link, n, 0x60E3, 0, a).await? {
        Some(d) => {
            let count = d.first().copied().unwrap_or(0);
            for s in 1..=count {
                if let Some(m) = link.sdo_read(n, 0x60E3, s, a).await?.first() {
                    homing_methods.push(*m as i8);
                }
            }
        }
        None => workaround(
            &mut rec,
            "0x60E3",
            "no list of homing methods; only the marks strategy can be used",
        ),
    }
    match profile.homing {
        HomingStrategy::Marks => {
            rec.homing = "marks".to_owned();
            if !homing_methods.is_empty() {
                check(
                    &mut rec,
                    "0x60E3",
                    format!("{homing_methods:?}"),
                    "not needed: the sequence homes on the marks in CST with the touch probe",
                );
            }
        }
        HomingStrategy::DriveMethod(m) => {
            if !homing_methods.contains(&m) {
                return Err(ProfileRefusal::HomingMethod {
                    node,
                    profile: rec.profile.clone(),
                    method: m,
                    offered: homing_methods,
                }
                .into());
            }
            rec.homing = format!("drive method {m}");
            check(
                &mut rec,
                "0x60E3",
                format!("{homing_methods:?}"),
                &format!("method {m} offered; written to 0x6098"),
            );
        }
    }
    // 0x6076 rated torque, mN·m (CiA 402): the unit of every torque object.
    let rated_nm = match read_optional(link, n, 0x6076, 0, a).await? {
        Some(d) => {
            let v = f64::from(u32_of(&d)) / 1000.0;
            if let Some(e) = profile.rated_torque_nm
                && entry.is_some()
                && (v - e).abs() > 0.01 * e
            {
                return Err(ProfileRefusal::RatedTorque {
                    node,
                    profile: rec.profile.clone(),
                    expected_nm: e,
                    found_nm: v,
                }
                .into());
            }
            if v <= 0.0 {
                return Err(ProfileRefusal::Limit {
                    node,
                    what: "rated torque",
                    object: "0x6076",
                    configured: "a rated torque > 0".into(),
                    drive: "0 mN·m".into(),
                }
                .into());
            }
            check(
                &mut rec,
                "0x6076",
                format!("{} mN·m", u32_of(&d)),
                "0x6071 and 0x6072 scaled by it (‰ of this rated torque)",
            );
            v
        }
        None => match profile.rated_torque_nm.filter(|_| entry.is_some()) {
            Some(e) => {
                workaround(
                    &mut rec,
                    "0x6076",
                    &format!("rated torque taken from the profile: {e} N·m"),
                );
                e
            }
            None => {
                return Err(ProfileRefusal::Required {
                    node,
                    object: 0x6076,
                    what: "motor rated torque",
                    why: "0x6071 is in ‰ of it; give drives[].rated_torque_nm for this node",
                }
                .into());
            }
        },
    };
    rec.rated_torque_nm = rated_nm;
    let mut present = Present::default();
    // 0x6072: the drive's own torque limit as found, ‰ of 0x6076.
    match read_optional(link, n, 0x6072, 0, a).await? {
        Some(d) => {
            present.max_torque = true;
            let permille = u32_of(&d) & 0xFFFF;
            let drive_nm = f64::from(permille) / 1000.0 * rated_nm;
            rec.drive_max_torque_nm = Some(drive_nm);
            if cfg.limits.torque_limit_nm > drive_nm + 1e-9 {
                return Err(ProfileRefusal::Limit {
                    node,
                    what: "torque limit (limits.torque_limit_nm)",
                    object: "0x6072 max torque",
                    configured: format!("{} N·m", cfg.limits.torque_limit_nm),
                    drive: format!("{drive_nm} N·m ({permille} ‰ of {rated_nm} N·m)"),
                }
                .into());
            }
            check(
                &mut rec,
                "0x6072",
                format!("{permille} ‰ = {drive_nm} N·m"),
                "at least limits.torque_limit_nm; lowered to it",
            );
        }
        None => workaround(
            &mut rec,
            "0x6072",
            "the drive has no torque limit to check or set; limits.torque_limit_nm is enforced by the gateway's controllers only",
        ),
    }
    // 0x6080 max motor speed, rpm.
    let leg_speed = cfg
        .limits
        .speed_limit_m_per_s
        .max(cfg.tracking.speed_limit_m_per_s);
    let need_rpm = motor_rpm(leg_speed, cfg.robot.geometry.screw_lead_m);
    match read_optional(link, n, 0x6080, 0, a).await? {
        Some(d) => {
            let rpm = u32_of(&d);
            rec.max_motor_speed_rpm = Some(rpm);
            if need_rpm > f64::from(rpm) {
                return Err(ProfileRefusal::Limit {
                    node,
                    what: "leg speed limit (limits / tracking.speed_limit_m_per_s)",
                    object: "0x6080 max motor speed",
                    configured: format!("{leg_speed} m/s = {need_rpm:.0} rpm"),
                    drive: format!("{rpm} rpm"),
                }
                .into());
            }
            check(
                &mut rec,
                "0x6080",
                format!("{rpm} rpm"),
                &format!("above the configured {need_rpm:.0} rpm"),
            );
        }
        None => workaround(
            &mut rec,
            "0x6080",
            "no motor speed limit to check; the gateway's speed limits stop the sequence",
        ),
    }
    // Optional objects.
    match read_optional(link, n, 0x607C, 0, a).await? {
        Some(d) => {
            present.home_offset = true;
            check(
                &mut rec,
                "0x607C",
                format!("{}", u32_of(&d) as i32),
                "present; the gateway keeps the calibrated encoder origin itself",
            );
        }
        None => workaround(
            &mut rec,
            "0x607C",
            "no home offset: the calibrated encoder origin is kept in the gateway (as always)",
        ),
    }
    match read_optional(link, n, 0x1006, 0, a).await? {
        Some(d) => {
            present.cycle_period = true;
            check(
                &mut rec,
                "0x1006",
                format!("{} µs", u32_of(&d)),
                &format!("set to bus.sync_period_us = {}", cfg.bus.sync_period_us),
            );
        }
        None => workaround(
            &mut rec,
            "0x1006",
            &format!(
                "no communication cycle period: not written; the drive takes its cycle from the SYNC interval, paced at bus.sync_period_us = {} µs",
                cfg.bus.sync_period_us
            ),
        ),
    }
    match read_optional(link, n, 0x60B8, 0, a).await? {
        Some(_) => check(
            &mut rec,
            "0x60B8",
            "present".into(),
            "touch probe mapped in RPDO1 (its status 0x60B9 in TPDO2)",
        ),
        None => {
            return Err(ProfileRefusal::Required {
                node,
                object: 0x60B8,
                what: "touch probe function",
                why: "homing and calibration latch the mark edges and the index pulse with it;                       a per-cycle sample of 0x60FD would be a cycle period too coarse",
            }
            .into());
        }
    }
    match read_optional(link, n, 0x1017, 0, a).await? {
        Some(d) => {
            let ms = u32_of(&d) & 0xFFFF;
            let how = format!(
                "{}set to bus.heartbeat_producer_ms = {}",
                if ms == 0 { "heartbeat was off; " } else { "" },
                cfg.bus.heartbeat_producer_ms
            );
            check(&mut rec, "0x1017", format!("{ms} ms"), &how);
            if ms == 0 {
                rec.workarounds
                    .push(format!("0x1017: heartbeat off at boot (0 ms): {how}"));
            }
        }
        None => {
            return Err(ProfileRefusal::Required {
                node,
                object: 0x1017,
                what: "producer heartbeat time",
                why: "the gateway stops every drive when one is lost, and needs its heartbeat to know",
            }
            .into());
        }
    }
    // The PDO COB-IDs as the drive has them: bit 30 (no RTR) is kept.
    for (k, (index, what)) in [
        (0x1800u16, "TPDO1"),
        (0x1801, "TPDO2"),
        (0x1400, "RPDO1"),
        (0x1401, "RPDO2"),
    ]
    .into_iter()
    .enumerate()
    {
        let raw = u32_of(&link.sdo_read(n, index, 1, a).await?);
        let object = format!("{index:#06x}:1");
        match PdoCobId::from_u32(raw) {
            Ok(c) => {
                present.rtr_allowed[k] = c.rtr_allowed;
                check(
                    &mut rec,
                    &object,
                    format!("{raw:#010x}"),
                    &format!(
                        "{what} COB-ID; bit 30 (RTR {}) kept when rewritten",
                        if c.rtr_allowed {
                            "allowed"
                        } else {
                            "not allowed"
                        }
                    ),
                );
            }
            Err(e) => check(
                &mut rec,
                &object,
                format!("{raw:#010x}"),
                &format!("{what} COB-ID not a CiA 301 form ({e}); rewritten with bit 30 set"),
            ),
        }
    }
    tracing::info!(
        node,
        device_type = format!("{device_type:#010x}"),
        vendor = format!("{:#x}", identity[0]),
        product = format!("{:#x}", identity[1]),
        revision = format!("{:#x}", identity[2]),
        serial = identity[3],
        %name,
        modes = format!("{supported_modes:#x}"),
        ?homing_methods,
        rated_torque_nm = rated_nm,
        workarounds = rec.workarounds.len(),
        "identified"
    );
    rec.present = present;
    Ok(Identity {
        node,
        device_type,
        identity,
        name,
        supported_modes,
        homing_methods,
        bringup: rec,
    })
}
/// Sends bring-up's SDO writes, or (dry run) records them unsent.
struct Writer<'a> {
    link: &'a mut Link,
    dry_run: bool,
    node: NodeId,
    attempts: u32,
    planned: Vec<PlannedWrite>,
}

impl Writer<'_> {
    async fn write(
        &mut self,
        index: u16,
        sub: u8,
        data: &[u8],
        meaning: &str,
    ) -> Result<(), MasterError> {
        if self.dry_run {
            let value = match data.len() {
                1 => format!("{:#04x}", data[0]),
                2 => format!("{:#06x}", u16::from_le_bytes([data[0], data[1]])),
                4 => format!(
                    "{:#010x}",
                    u32::from_le_bytes([data[0], data[1], data[2], data[3]])
                ),
                _ => data.iter().map(|b| format!("{b:02x}")).collect(),
            };
            self.planned.push(PlannedWrite {
                node: self.node.get(),
                index,
                sub,
                value,
                meaning: meaning.to_owned(),
            });
            return Ok(());
        }
        self.link
            .sdo_write(self.node, index, sub, data, self.attempts)
            .await
    }

    /// The CiA 301 remapping procedure for one PDO: disable (COB-ID bit 31),
    /// transmission type, mapping count 0, entries, count n, enable. Bit 30
    /// (RTR not allowed) is written as the drive had it.
    async fn map_pdo(
        &mut self,
        what: &str,
        comm: u16,
        mapping: u16,
        cob: CobId,
        rtr_allowed: bool,
        entries: &[MappingEntry],
    ) -> Result<(), MasterError> {
        let valid = PdoCobId {
            valid: true,
            rtr_allowed,
            can_id: cob.into(),
        }
        .to_u32();
        let invalid = PdoCobId {
            valid: false,
            rtr_allowed,
            can_id: cob.into(),
        }
        .to_u32();
        self.write(
            comm,
            1,
            &invalid.to_le_bytes(),
            &format!("{what} COB-ID: disabled for remapping"),
        )
        .await?;
        self.write(comm, 2, &[1u8], &format!("{what}: synchronous, every SYNC"))
            .await?;
        self.write(mapping, 0, &[0u8], &format!("{what} mapping: cleared"))
            .await?;
        for (i, e) in entries.iter().enumerate() {
            self.write(
                mapping,
                i as u8 + 1,
                &e.to_u32().to_le_bytes(),
                &format!(
                    "{what} mapping {}: {:#06x}:{} ({} bits)",
                    i + 1,
                    e.index.0,
                    e.sub.0,
                    e.bits
                ),
            )
            .await?;
        }
        self.write(
            mapping,
            0,
            &[entries.len() as u8],
            &format!("{what} mapping: {} entries", entries.len()),
        )
        .await?;
        self.write(
            comm,
            1,
            &valid.to_le_bytes(),
            &format!("{what} COB-ID: enabled"),
        )
        .await
    }
}

async fn configure(
    w: &mut Writer<'_>,
    cfg: &Config,
    rec: &mut NodeBringup,
) -> Result<(), MasterError> {
    let n = w.node;
    let p = rec.present;
    w.map_pdo(
        "TPDO1",
        0x1800,
        0x1A00,
        CobId::tpdo(1, n),
        p.rtr_allowed[0],
        &TPDO1,
    )
    .await?;
    w.map_pdo(
        "TPDO2",
        0x1801,
        0x1A01,
        CobId::tpdo(2, n),
        p.rtr_allowed[1],
        &TPDO2,
    )
    .await?;
    w.map_pdo(
        "RPDO1",
        0x1400,
        0x1600,
        CobId::rpdo(1, n),
        p.rtr_allowed[2],
        &RPDO1,
    )
    .await?;
    // RPDO2 unused: disabled.
    let rpdo2 = PdoCobId {
        valid: false,
        rtr_allowed: p.rtr_allowed[3],
        can_id: CobId::rpdo(2, n).into(),
    }
    .to_u32();
    w.write(
        0x1401,
        1,
        &rpdo2.to_le_bytes(),
        "RPDO2 COB-ID: disabled (unused)",
    )
    .await?;
    // The drive's own watchdog on a lost master (CiA 301 deadline
    // monitoring of RPDO1): it faults and quick-stops by itself when no RPDO
    // comes for this long (issue 8). RPDO2 is disabled: no 0x1401:5.
    w.write(
        0x1400,
        5,
        &cfg.bus.rpdo_event_timer_ms.to_le_bytes(),
        &format!(
            "RPDO1 event timer: {} ms (the drive's watchdog on a lost master)",
            cfg.bus.rpdo_event_timer_ms
        ),
    )
    .await?;
    w.write(
        0x1017,
        0,
        &cfg.bus.heartbeat_producer_ms.to_le_bytes(),
        "producer heartbeat time, ms",
    )
    .await?;
    if p.cycle_period {
        w.write(
            0x1006,
            0,
            &cfg.bus.sync_period_us.to_le_bytes(),
            "communication cycle period, µs",
        )
        .await?;
    }
    let units = Units {
        rated_torque_nm: rec.rated_torque_nm,
        ..cfg.units()
    };
    if p.max_torque {
        let max_torque =
            u16::try_from(units.torque_permille(cfg.limits.torque_limit_nm).max(0)).unwrap_or(0);
        w.write(
            0x6072,
            0,
            &max_torque.to_le_bytes(),
            &format!(
                "max torque, ‰ of {} N·m = limits.torque_limit_nm {} N·m",
                rec.rated_torque_nm, cfg.limits.torque_limit_nm
            ),
        )
        .await?;
    }
    w.write(0x6071, 0, &0i16.to_le_bytes(), "target torque 0")
        .await?;
    w.write(0x60B8, 0, &0u16.to_le_bytes(), "touch probe function: off")
        .await?;
    if let Some(m) = rec
        .homing
        .strip_prefix("drive method ")
        .and_then(|m| m.parse::<i8>().ok())
    {
        w.write(0x6098, 0, &[m as u8], "homing method").await?;
        if p.home_offset {
            w.write(0x607C, 0, &0i32.to_le_bytes(), "home offset 0")
                .await?;
        }
    }
    let mode = match rec.mode.as_str() {
        "CSV" => 9i8,
        "CSP" => 8,
        _ => 10,
    };
    w.write(
        0x6060,
        0,
        &[mode as u8],
        &format!("modes of operation: {}", rec.mode),
    )
    .await?;
    if !w.dry_run {
        tracing::info!(
            node = n.get(),
            mode = %rec.mode,
            "configured: PDOs, heartbeat, SYNC period, max torque, mode"
        );
    }
    Ok(())
}

async fn enable(link: &mut Link, cfg: &Config, n: NodeId) -> Result<(), MasterError> {
    let a = cfg.bus.sdo_attempts;
    let deadline = Instant::now() + Duration::from_millis(cfg.bus.enable_timeout_ms);
    let mut cw = Controlword(0);
    loop {
        let sw = Statusword(
            u16::try_from(u32_of(&link.sdo_read(n, 0x6041, 0, a).await?) & 0xFFFF).unwrap_or(0),
        );
        let state = sw.power_state();
        if state == Some(PowerState::OperationEnabled) {
            tracing::info!(node = n.get(), "operation enabled (CST)");
            return Ok(());
        }
        if Instant::now() > deadline {
            // what keeps a drive in Fault: 0x603F (optional; absent → None)
            let error_code = if state == Some(PowerState::Fault) {
                link.sdo_read(n, 0x603F, 0, a)
                    .await
                    .ok()
                    .and_then(|b| u16::try_from(u32_of(&b) & 0xFFFF).ok())
            } else {
                None
            };
            return Err(MasterError::NotEnabled {
                node: n.get(),
                statusword: sw.0,
                timeout_ms: cfg.bus.enable_timeout_ms,
                error_code,
            });
        }
        let Some(state) = state else {
            tokio::time::sleep(Duration::from_millis(5)).await;
            continue;
        };
        cw = next_controlword(state, Target::OperationEnabled, cw);
        link.sdo_write(n, 0x6040, 0, &cw.0.to_le_bytes(), a).await?;
    }
}
