//! Bring-up's rules and findings, pure (docs/ARCHITECTURE.md, "The
//! master"): what is read at each node ([`READS`]: 0x1000 CiA 402, 0x1018
//! vendor and product, 0x1008, 0x6502 the operating mode, 0x60E3 a
//! configured drive homing method, 0x6076 rated torque — the unit of 0x6071 /
//! 0x6072, per node —, 0x6072 / 0x6080 the drive's limits, the optional
//! 0x607C, 0x1006, 0x60B8, 0x1017 and the PDO COB-IDs as the drive has them),
//! what it means against the node's drive profile ([`evaluate`],
//! [`crate::profile`]: a configuration asking for more than the drive has is
//! refused with both numbers), and what is then written ([`plan_writes`]:
//! PDO remapping by the CiA 301 procedure keeping bit 30, 0x1017, 0x1006
//! where present, 0x6072, 0x6060). The exchanges themselves — boot-up, the
//! uploads and downloads, NMT start and the CiA 402 walk to Operation
//! enabled, all before any SYNC so that the lockstep world does not move —
//! are the state machine's ([`super::machine`]).
//!
//! Every object's finding and handling is recorded in [`NodeBringup`]
//! (summary.json `drives[i].bringup`); an absent optional object (SDO abort
//! 0x06020000 or 0x06090011) is worked around and the work-around recorded.
//! A dry run ([`BringupOptions::dry_run`]) sends SDO uploads only — no NMT, no
//! download, no SYNC, no PDO — and records the writes it would make.

use protocol::pdo::MappingEntry;
use protocol::pdo::PdoCobId;
use protocol::process_data::{Rpdo1, Tpdo1, Tpdo2};
use protocol::{CobId, NodeId};

use super::MasterError;
use crate::config::{Config, Units};
use crate::identity::Present;
pub use crate::identity::{Identity, NodeBringup, ObjectCheck, PlannedWrite, WriteOrigin};
use crate::profile::{DriveProfile, HomingStrategy, ProfileRefusal, choose_mode, motor_rpm};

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
    /// Walk only this node to Operation enabled; the others are configured
    /// and started but left as they are (one-axis commissioning,
    /// [`crate::axis`]). `None`: every node.
    pub enable_only: Option<protocol::NodeId>,
    /// After each node's configuration, 0x1010:1 "save" (CiA 301
    /// §7.5.2.13): the drive keeps it over a power cycle. Never by default.
    pub store: bool,
}

/// The "save" signature of 0x1010 (CiA 301 §7.5.2.13: ASCII `s a v e`,
/// little-endian).
pub const SAVE_SIGNATURE: u32 = 0x6576_6173;

fn u32_of(d: &[u8]) -> u32 {
    let mut b = [0u8; 4];
    for (i, x) in d.iter().take(4).enumerate() {
        b[i] = *x;
    }
    u32::from_le_bytes(b)
}

/// How bring-up treats an object's upload (the rules of [`READS`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Need {
    /// Any failure stops bring-up (CiA 301 mandatory, or needed by the gateway).
    Required,
    /// An abort meaning "not there" ([`SdoAbort::is_absent`]) records the object
    /// as absent, for [`evaluate`] to work around or refuse; any other failure
    /// stops bring-up.
    Optional,
    /// Any failure records the object as absent (informative only: 0x1008).
    Tolerated,
}

/// One upload of the identification: object, sub-index, rule.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ObjectRead {
    /// Object index.
    pub index: u16,
    /// Sub-index.
    pub sub: u8,
    /// What a failure means.
    pub need: Need,
}

const fn read(index: u16, sub: u8, need: Need) -> ObjectRead {
    ObjectRead { index, sub, need }
}

/// The identification's uploads, in order, for every node (CiA 301 §7.5.2
/// for 0x1000..0x1018 and 0x1400..0x1A00, CiA 402-2 for 0x6000..). 0x60E3
/// is followed by its sub-indices 1..=n once sub 0 (n) is known. What each
/// finding means is [`evaluate`]'s.
pub const READS: &[ObjectRead] = &[
    read(0x1000, 0, Need::Required),
    read(0x1018, 1, Need::Required),
    read(0x1018, 2, Need::Required),
    read(0x1018, 3, Need::Optional),
    read(0x1018, 4, Need::Optional),
    read(0x1008, 0, Need::Tolerated),
    read(0x6502, 0, Need::Required),
    read(0x60E3, 0, Need::Optional),
    read(0x6076, 0, Need::Optional),
    read(0x6072, 0, Need::Optional),
    read(0x6080, 0, Need::Optional),
    read(0x607C, 0, Need::Optional),
    read(0x1006, 0, Need::Optional),
    read(0x60B8, 0, Need::Optional),
    read(0x1017, 0, Need::Optional),
    read(0x1800, 1, Need::Required),
    read(0x1801, 1, Need::Required),
    read(0x1400, 1, Need::Required),
    read(0x1401, 1, Need::Required),
    read(0x1400, 0, Need::Optional),
    read(0x1801, 0, Need::Optional),
    read(0x1016, 0, Need::Optional),
    read(0x6007, 0, Need::Optional),
];

/// What the identification's uploads found at one node: the bytes of every
/// object read, `None` for an object found absent.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct Readings {
    found: Vec<Found>,
}

/// One object read: (index, sub-index), its bytes or `None` when absent.
type Found = ((u16, u8), Option<Vec<u8>>);

impl Readings {
    /// Record an upload's result (`None`: absent).
    pub fn insert(&mut self, index: u16, sub: u8, data: Option<Vec<u8>>) {
        self.found.retain(|(k, _)| *k != (index, sub));
        self.found.push(((index, sub), data));
    }

    /// The bytes of `index:sub`; `None` when absent or not read.
    pub fn get(&self, index: u16, sub: u8) -> Option<&[u8]> {
        self.found
            .iter()
            .find(|(k, _)| *k == (index, sub))
            .and_then(|(_, d)| d.as_deref())
    }

    /// The bytes of a [`Need::Required`] object: the state machine stops
    /// bring-up before [`evaluate`] when one cannot be read, so a missing one
    /// here is a read plan that lacks it.
    fn required(&self, node: u8, index: u16, sub: u8) -> Result<&[u8], MasterError> {
        self.get(index, sub)
            .ok_or(MasterError::RequiredNotRead { node, index, sub })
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

/// What the uploads of [`READS`] at leg `leg`'s node mean, against its
/// profile ([`crate::profile`]) and the configuration: the identity and the
/// handling of every object, or the refusal. Pure: the state machine
/// ([`super::machine`]) made the uploads.
pub fn evaluate(
    cfg: &Config,
    leg: usize,
    n: NodeId,
    opts: BringupOptions,
    r: &Readings,
) -> Result<Identity, MasterError> {
    let node = n.get();
    let (profile, entry) = cfg.drive_profile(leg);
    let mut rec = NodeBringup {
        profile: entry.map_or("built-in simulated drive".to_owned(), |i| {
            format!("drives[{i}]")
        }),
        ..NodeBringup::default()
    };
    let device_type = u32_of(r.required(node, 0x1000, 0)?);
    if device_type & 0xFFFF != 0x0192 {
        return Err(MasterError::NotCia402 { node, device_type });
    }
    check(
        &mut rec,
        "0x1000",
        format!("{device_type:#010x}"),
        "CiA 402 device",
    );
    let identity = judge_identity(r, node, opts, &profile, &mut rec)?;
    let name = r
        .get(0x1008, 0)
        .map(|d| String::from_utf8_lossy(d).into_owned())
        .unwrap_or_default();
    let supported_modes = u32_of(r.required(node, 0x6502, 0)?);
    let mode = choose_mode(node, supported_modes, &profile.modes)?;
    rec.mode = mode;
    check(
        &mut rec,
        "0x6502",
        format!("{supported_modes:#x}"),
        &format!("{} chosen (0x6060 = {})", mode.name(), mode.code()),
    );
    let homing_methods = judge_homing(r, node, &profile, &mut rec)?;
    let mut present = Present::default();
    let rated_nm = judge_torque(cfg, r, node, (&profile, entry), &mut rec, &mut present)?;
    judge_speed(cfg, r, node, &mut rec)?;
    judge_optional(cfg, r, node, &mut rec, &mut present)?;
    judge_pdo_cob_ids(r, node, &mut rec, &mut present)?;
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

/// 0x6007 abort connection option code (CiA 402-2, INTEGER16):
/// what the drive does when its watchdogs (RPDO1's event timer, 0x1016)
/// find the gateway lost. 1 (fault: the 0x605E fault reaction), 2 (disable
/// voltage) and 3 (quick stop) stop the motion and are kept; 0 (no action)
/// would leave an enabled drive on its last set-point, so bring-up sets 3,
/// as it does when the answer is not two bytes; a negative
/// (manufacturer-specific) code is the drive's own and kept.
/// Absent: the drive's reaction is its manufacturer's, recorded as a
/// work-around when it has a watchdog. True: bring-up writes 3.
fn judge_abort_connection(r: &Readings, watched: bool, rec: &mut NodeBringup) -> bool {
    let Some(d) = r.get(0x6007, 0) else {
        if watched {
            workaround(
                rec,
                "0x6007",
                "no abort connection option code: the drive's reaction to a lost gateway is \
                 its manufacturer's (see its manual)",
            );
        } else {
            check(rec, "0x6007", ABSENT.to_owned(), "no watchdog to react");
        }
        return false;
    };
    let (found, handling, set) = match *d {
        [lo, hi] => {
            let code = i16::from_le_bytes([lo, hi]);
            let (handling, set) = match code {
                0 => (
                    "no action: set to 3 (quick stop), or a lost gateway would leave the \
                     drive on its last set-point",
                    true,
                ),
                1 => (
                    "fault signal: the fault reaction (0x605E) stops the drive",
                    false,
                ),
                2 => ("disable voltage: the drive coasts to a stop", false),
                3 => ("quick stop: the drive ramps to a stop (0x605A)", false),
                c if c < 0 => (
                    "manufacturer-specific: kept (see the drive's manual)",
                    false,
                ),
                _ => ("reserved by CiA 402: kept", false),
            };
            (code.to_string(), handling, set)
        }
        _ => (
            format!("{} byte(s), not an INTEGER16", d.len()),
            "not understood: set to 3 (quick stop)",
            true,
        ),
    };
    check(rec, "0x6007", found, handling);
    set
}

/// 0x1018 against the profile and the bus: the identity (vendor, product,
/// revision, serial).
fn judge_identity(
    r: &Readings,
    node: u8,
    opts: BringupOptions,
    profile: &DriveProfile,
    rec: &mut NodeBringup,
) -> Result<[u32; 4], MasterError> {
    // 0x1018: vendor-ID and product code are mandatory (CiA 301), revision
    // and serial optional.
    let mut identity = [0u32; 4];
    for s in 1..=4u8 {
        let v = if s <= 2 {
            Some(r.required(node, 0x1018, s)?)
        } else {
            r.get(0x1018, s)
        };
        identity[usize::from(s - 1)] = v.map_or(0, u32_of);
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
            Some(_) => check(rec, &object, format!("{found:#x}"), "matches the profile"),
            None if opts.real_bus => {
                return Err(ProfileRefusal::IdentityUnchecked {
                    node,
                    profile: rec.profile.clone(),
                    field,
                }
                .into());
            }
            None => check(
                rec,
                &object,
                format!("{found:#x}"),
                "not checked (the profile names none; virtual bus)",
            ),
        }
    }
    Ok(identity)
}

/// 0x60E3 against the profile's homing strategy: the methods offered.
fn judge_homing(
    r: &Readings,
    node: u8,
    profile: &DriveProfile,
    rec: &mut NodeBringup,
) -> Result<Vec<i8>, MasterError> {
    // 0x60E3 is optional in CiA 402; needed only for a drive homing method.
    let mut homing_methods = Vec::new();
    match r.get(0x60E3, 0) {
        Some(d) => {
            let count = d.first().copied().unwrap_or(0);
            for s in 1..=count {
                if let Some(m) = r.required(node, 0x60E3, s)?.first() {
                    homing_methods.push(*m as i8);
                }
            }
        }
        None => workaround(
            rec,
            "0x60E3",
            "no list of homing methods; only the marks strategy can be used",
        ),
    }
    match profile.homing {
        HomingStrategy::Marks => {
            rec.homing = HomingStrategy::Marks;
            if !homing_methods.is_empty() {
                check(
                    rec,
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
            rec.homing = HomingStrategy::DriveMethod(m);
            check(
                rec,
                "0x60E3",
                format!("{homing_methods:?}"),
                &format!("method {m} offered; written to 0x6098"),
            );
        }
    }
    Ok(homing_methods)
}

/// 0x6076 rated torque (the unit of 0x6071 / 0x6072) and the drive's own
/// torque limit 0x6072 against `limits.torque_limit_nm`: the rated torque, N·m.
fn judge_torque(
    cfg: &Config,
    r: &Readings,
    node: u8,
    (profile, entry): (&DriveProfile, Option<usize>),
    rec: &mut NodeBringup,
    present: &mut Present,
) -> Result<f64, MasterError> {
    // 0x6076 rated torque, mN·m (CiA 402): the unit of every torque object.
    let rated_nm = match r.get(0x6076, 0) {
        Some(d) => {
            let v = f64::from(u32_of(d)) / 1000.0;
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
                rec,
                "0x6076",
                format!("{} mN·m", u32_of(d)),
                "0x6071 and 0x6072 scaled by it (‰ of this rated torque)",
            );
            v
        }
        None => match profile.rated_torque_nm.filter(|_| entry.is_some()) {
            Some(e) => {
                workaround(
                    rec,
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
    // 0x6072: the drive's own torque limit as found, ‰ of 0x6076.
    match r.get(0x6072, 0) {
        Some(d) => {
            present.max_torque = true;
            let permille = u32_of(d) & 0xFFFF;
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
                rec,
                "0x6072",
                format!("{permille} ‰ = {drive_nm} N·m"),
                "at least limits.torque_limit_nm; lowered to it",
            );
        }
        None => workaround(
            rec,
            "0x6072",
            "the drive has no torque limit to check or set; limits.torque_limit_nm is enforced by the gateway's controllers only",
        ),
    }
    Ok(rated_nm)
}

/// 0x6080 max motor speed against the configured leg speeds.
fn judge_speed(
    cfg: &Config,
    r: &Readings,
    node: u8,
    rec: &mut NodeBringup,
) -> Result<(), MasterError> {
    // 0x6080 max motor speed, rpm.
    let leg_speed = cfg
        .limits
        .speed_limit_m_per_s
        .max(cfg.tracking.speed_limit_m_per_s);
    let need_rpm = motor_rpm(leg_speed, cfg.robot.geometry.screw_lead_m);
    match r.get(0x6080, 0) {
        Some(d) => {
            let rpm = u32_of(d);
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
                rec,
                "0x6080",
                format!("{rpm} rpm"),
                &format!("above the configured {need_rpm:.0} rpm"),
            );
        }
        None => workaround(
            rec,
            "0x6080",
            "no motor speed limit to check; the gateway's speed limits stop the sequence",
        ),
    }
    Ok(())
}

/// The optional objects 0x607C, 0x1006, and the needed 0x60B8, 0x1017.
fn judge_optional(
    cfg: &Config,
    r: &Readings,
    node: u8,
    rec: &mut NodeBringup,
    present: &mut Present,
) -> Result<(), MasterError> {
    // RPDO1's highest sub-index (CiA 301 §7.5.2.35): the event timer is
    // sub-index 5, which a drive whose 0x1400 ends earlier does not have.
    match r.get(0x1400, 0).and_then(|d| d.first().copied()) {
        Some(highest) if highest < 5 => {
            present.rpdo_event_timer = false;
            workaround(
                rec,
                "0x1400:5",
                &format!(
                    "0x1400:0 = {highest}: RPDO1 has no event timer, not written (the \
                     drive's own lost-master watchdog: see \"lost master\")"
                ),
            );
        }
        found => {
            present.rpdo_event_timer = true;
            check(
                rec,
                "0x1400:0",
                found.map_or_else(|| "not read".to_owned(), |h| h.to_string()),
                &format!(
                    "RPDO1 event timer 0x1400:5 set to bus.rpdo_event_timer_ms = {} ms",
                    cfg.bus.rpdo_event_timer_ms
                ),
            );
        }
    }
    // 0x1016 consumer heartbeat time: the drive's watch on the gateway's
    // heartbeat (CiA 301 §7.5.2.31), the lost-master guard that does not
    // depend on RPDO1's event timer.
    if let Some(entry) = cfg.bus.master_consumer_entry() {
        match r.get(0x1016, 0).and_then(|d| d.first().copied()) {
            Some(n) if n >= 1 => {
                present.heartbeat_consumer = true;
                check(
                    rec,
                    "0x1016:0",
                    n.to_string(),
                    &format!(
                        "0x1016:1 set to watch the gateway's heartbeat (node {}, {} ms)",
                        entry.node, entry.time_ms
                    ),
                );
            }
            found => {
                present.heartbeat_consumer = false;
                workaround(
                    rec,
                    "0x1016",
                    &format!(
                        "{}: the drive cannot watch the gateway's heartbeat (its own \
                         lost-master watchdog: see \"lost master\")",
                        found.map_or_else(|| "absent".to_owned(), |n| format!("0x1016:0 = {n}")),
                    ),
                );
            }
        }
    }
    // Which of the two guards the node when the gateway is lost
    // (docs/RELIABILITY.md): the drive quick-stops by itself on either.
    let timer = present.rpdo_event_timer && cfg.bus.rpdo_event_timer_ms > 0;
    // 0x1016:1 is written only when the gateway sends a heartbeat
    let consumer = present.heartbeat_consumer && cfg.bus.master_consumer_entry().is_some();
    let guard = match (timer, consumer) {
        (true, true) => format!(
            "RPDO1 event timer ({} ms) and heartbeat consumer ({} ms)",
            cfg.bus.rpdo_event_timer_ms, cfg.bus.master_heartbeat_consumer_ms
        ),
        (true, false) => format!(
            "RPDO1 event timer only ({} ms)",
            cfg.bus.rpdo_event_timer_ms
        ),
        (false, true) => format!(
            "heartbeat consumer only ({} ms)",
            cfg.bus.master_heartbeat_consumer_ms
        ),
        (false, false) => "none".to_owned(),
    };
    check(
        rec,
        "lost master",
        guard,
        if timer || consumer {
            "the drive detects a lost gateway by itself and reacts as its 0x6007 abort \
             connection option code says (below)"
        } else {
            "the drive has no watchdog of its own: only the gateway's quick stop and the \
             drives' heartbeat loss guard the run"
        },
    );
    present.set_abort_connection = judge_abort_connection(r, timer || consumer, rec);
    // TPDO2's highest sub-index: an event-driven TPDO2 needs its inhibit
    // time (sub-index 3) and event timer (sub-index 5).
    let tpdo2_highest = r.get(0x1801, 0).and_then(|d| d.first().copied());
    if cfg.bus.tpdo2_event_driven() {
        if let Some(h) = tpdo2_highest.filter(|h| *h < 5) {
            tracing::error!(
                node,
                "0x1801:0 = {h}: TPDO2 has no inhibit time and event timer"
            );
            return Err(ProfileRefusal::Required {
                node,
                object: 0x1801,
                what: "TPDO2 inhibit time and event timer (sub-indices 3 and 5)",
                why: "an event-driven TPDO2 needs them to bound its bus load; \
                      with bus.tpdo2_transmission_type = 1 TPDO2 goes on every SYNC instead",
            }
            .into());
        }
        check(
            rec,
            "0x1801:0",
            tpdo2_highest.map_or_else(|| "not read".to_owned(), |h| h.to_string()),
            &format!(
                "TPDO2 event-driven (type {}): inhibit time {} µs, event timer {} ms",
                cfg.bus.tpdo2_transmission_type,
                cfg.bus.tpdo2_inhibit_us,
                cfg.bus.tpdo2_event_timer_ms
            ),
        );
    }
    // Optional objects.
    match r.get(0x607C, 0) {
        Some(d) => {
            present.home_offset = true;
            check(
                rec,
                "0x607C",
                format!("{}", u32_of(d) as i32),
                "present; the gateway keeps the calibrated encoder origin itself",
            );
        }
        None => workaround(
            rec,
            "0x607C",
            "no home offset: the calibrated encoder origin is kept in the gateway (as always)",
        ),
    }
    match r.get(0x1006, 0) {
        Some(d) => {
            present.cycle_period = true;
            check(
                rec,
                "0x1006",
                format!("{} µs", u32_of(d)),
                &format!("set to bus.sync_period_us = {}", cfg.bus.sync_period_us),
            );
        }
        None => workaround(
            rec,
            "0x1006",
            &format!(
                "no communication cycle period: not written; the drive takes its cycle from the SYNC interval, paced at bus.sync_period_us = {} µs",
                cfg.bus.sync_period_us
            ),
        ),
    }
    match r.get(0x60B8, 0) {
        Some(_) => check(
            rec,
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
    match r.get(0x1017, 0) {
        Some(d) => {
            let ms = u32_of(d) & 0xFFFF;
            let how = format!(
                "{}set to bus.heartbeat_producer_ms = {}",
                if ms == 0 { "heartbeat was off; " } else { "" },
                cfg.bus.heartbeat_producer_ms
            );
            check(rec, "0x1017", format!("{ms} ms"), &how);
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
    Ok(())
}

/// The PDO COB-IDs as the drive has them: bit 30 (no RTR) is kept.
fn judge_pdo_cob_ids(
    r: &Readings,
    node: u8,
    rec: &mut NodeBringup,
    present: &mut Present,
) -> Result<(), MasterError> {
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
        let raw = u32_of(r.required(node, index, 1)?);
        let object = format!("{index:#06x}:1");
        match PdoCobId::from_u32(raw) {
            Ok(c) => {
                present.rtr_allowed[k] = c.rtr_allowed;
                check(
                    rec,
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
                rec,
                &object,
                format!("{raw:#010x}"),
                &format!("{what} COB-ID not a CiA 301 form ({e}); rewritten with bit 30 set"),
            ),
        }
    }
    Ok(())
}

/// Collects bring-up's SDO writes in order: the state machine sends them,
/// a dry run reports them unsent.
struct Writer {
    node: NodeId,
    planned: Vec<PlannedWrite>,
}

impl Writer {
    fn write(&mut self, index: u16, sub: u8, data: &[u8], meaning: &str) {
        self.write_for(index, sub, data, meaning, WriteOrigin::Gateway);
    }

    fn write_for(&mut self, index: u16, sub: u8, data: &[u8], meaning: &str, origin: WriteOrigin) {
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
            bytes: data.to_vec(),
            origin,
        });
    }

    /// The CiA 301 remapping procedure for one PDO: disable (COB-ID bit 31),
    /// transmission type (and for an event-driven TPDO its inhibit time and
    /// event timer, which may only be written while it is disabled, CiA 301
    /// §7.5.2.35), mapping count 0, entries, count n, enable. Bit 30 (RTR not
    /// allowed) is written as the drive had it.
    #[allow(clippy::too_many_arguments)]
    fn map_pdo(
        &mut self,
        what: &str,
        comm: u16,
        mapping: u16,
        cob: CobId,
        rtr_allowed: bool,
        entries: &[MappingEntry],
        send: PdoSend,
    ) {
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
        );
        match send {
            PdoSend::EverySync => {
                self.write(comm, 2, &[1u8], &format!("{what}: synchronous, every SYNC"));
            }
            PdoSend::Event {
                transmission_type,
                inhibit_100us,
                event_timer_ms,
            } => {
                self.write(
                    comm,
                    2,
                    &[transmission_type],
                    &format!("{what}: event-driven, sent when a mapped value changes"),
                );
                self.write(
                    comm,
                    3,
                    &inhibit_100us.to_le_bytes(),
                    &format!(
                        "{what} inhibit time: {} µs between two at least",
                        u32::from(inhibit_100us) * 100
                    ),
                );
                self.write(
                    comm,
                    5,
                    &event_timer_ms.to_le_bytes(),
                    &if event_timer_ms == 0 {
                        format!("{what} event timer: off")
                    } else {
                        format!("{what} event timer: sent at least every {event_timer_ms} ms")
                    },
                );
            }
        }
        self.write(mapping, 0, &[0u8], &format!("{what} mapping: cleared"));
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
            );
        }
        self.write(
            mapping,
            0,
            &[entries.len() as u8],
            &format!("{what} mapping: {} entries", entries.len()),
        );
        self.write(
            comm,
            1,
            &valid.to_le_bytes(),
            &format!("{what} COB-ID: enabled"),
        );
    }
}

/// When a PDO configured by [`Writer::map_pdo`] is sent.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum PdoSend {
    /// Transmission type 1.
    EverySync,
    /// Transmission type 254/255 with 0x1800+:3 and :5.
    Event {
        transmission_type: u8,
        inhibit_100us: u16,
        event_timer_ms: u16,
    },
}

/// The SDO writes that configure node `n`, in order, from what [`evaluate`]
/// found in `rec`: the drive's `[[drives]] sdo` init list first (vendor
/// set-up, [`crate::dictionary`]), then the gateway's own (CiA 301
/// §7.5.2.35 PDO mapping procedure, heartbeat, cycle period, CiA 402 limits
/// and mode), and with `store` 0x1010:1 "save" last.
pub fn plan_writes(cfg: &Config, n: NodeId, rec: &NodeBringup, store: bool) -> Vec<PlannedWrite> {
    let mut w = Writer {
        node: n,
        planned: Vec::new(),
    };
    if let Some(at) = cfg.drives.iter().position(|d| d.node == n) {
        for (k, init) in cfg.drives[at].init.iter().enumerate() {
            let name = if init.name.is_empty() {
                String::new()
            } else {
                format!(" {}", init.name)
            };
            w.write_for(
                init.index,
                init.sub,
                &init.bytes,
                &format!("drives[{at}].sdo[{k}]{name} = {}", init.value),
                WriteOrigin::InitList(at, k),
            );
        }
    }
    gateway_writes(cfg, &mut w, rec);
    if store {
        w.write_for(
            0x1010,
            1,
            &SAVE_SIGNATURE.to_le_bytes(),
            "store parameters: save all (\"save\", --store)",
            WriteOrigin::Store,
        );
    }
    w.planned
}

/// The gateway's own configuration writes (see [`plan_writes`]).
fn gateway_writes(cfg: &Config, w: &mut Writer, rec: &NodeBringup) {
    let n = w.node;
    let p = rec.present;
    w.map_pdo(
        "TPDO1",
        0x1800,
        0x1A00,
        CobId::tpdo(1, n),
        p.rtr_allowed[0],
        &Tpdo1::MAPPING,
        PdoSend::EverySync,
    );
    w.map_pdo(
        "TPDO2",
        0x1801,
        0x1A01,
        CobId::tpdo(2, n),
        p.rtr_allowed[1],
        &Tpdo2::MAPPING,
        if cfg.bus.tpdo2_event_driven() {
            PdoSend::Event {
                transmission_type: cfg.bus.tpdo2_transmission_type,
                inhibit_100us: cfg.bus.tpdo2_inhibit_100us(),
                event_timer_ms: cfg.bus.tpdo2_event_timer_ms,
            }
        } else {
            PdoSend::EverySync
        },
    );
    w.map_pdo(
        "RPDO1",
        0x1400,
        0x1600,
        CobId::rpdo(1, n),
        p.rtr_allowed[2],
        &Rpdo1::MAPPING,
        PdoSend::EverySync,
    );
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
    );
    // The drive's own watchdog on a lost master (CiA 301 deadline
    // monitoring of RPDO1): it faults and quick-stops by itself when no RPDO
    // comes for this long (docs/RELIABILITY.md). RPDO2 is disabled: no 0x1401:5.
    if p.rpdo_event_timer {
        w.write(
            0x1400,
            5,
            &cfg.bus.rpdo_event_timer_ms.to_le_bytes(),
            &format!(
                "RPDO1 event timer: {} ms (the drive's watchdog on a lost master)",
                cfg.bus.rpdo_event_timer_ms
            ),
        );
    }
    w.write(
        0x1017,
        0,
        &cfg.bus.heartbeat_producer_ms.to_le_bytes(),
        "producer heartbeat time, ms",
    );
    if p.heartbeat_consumer
        && let Some(entry) = cfg.bus.master_consumer_entry()
    {
        w.write(
            0x1016,
            1,
            &entry.to_raw().to_le_bytes(),
            &format!(
                "consumer heartbeat time: the gateway's heartbeat (node {}), {} ms",
                entry.node, entry.time_ms
            ),
        );
    }
    if p.set_abort_connection {
        w.write(
            0x6007,
            0,
            &3i16.to_le_bytes(),
            "abort connection option code: 3, quick stop on a lost gateway",
        );
    }
    if p.cycle_period {
        w.write(
            0x1006,
            0,
            &cfg.bus.sync_period_us.to_le_bytes(),
            "communication cycle period, µs",
        );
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
        );
    }
    w.write(0x6071, 0, &0i16.to_le_bytes(), "target torque 0");
    w.write(0x60B8, 0, &0u16.to_le_bytes(), "touch probe function: off");
    if let HomingStrategy::DriveMethod(m) = rec.homing {
        w.write(0x6098, 0, &[m as u8], "homing method");
        if p.home_offset {
            w.write(0x607C, 0, &0i32.to_le_bytes(), "home offset 0");
        }
    }
    w.write(
        0x6060,
        0,
        &[rec.mode.code() as u8],
        &format!("modes of operation: {}", rec.mode.name()),
    );
}
