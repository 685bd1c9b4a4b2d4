//! Drive profiles (docs/REAL-DRIVES.md): what the gateway expects of the CiA 402 drive
//! at each node — identity (0x1018), encoder and screw, direction, torque
//! and speed limits, the homing strategy and the operating modes it may use —
//! and the checks bring-up makes against what the drive reports.
//!
//! A node without a `[[drives]]` entry in the configuration gets
//! [`DriveProfile::simulated`]: the identity and scaling of drive-sim's
//! default drive, so configurations written before profiles existed keep
//! working against the simulator, and are refused by a real drive's 0x1018.
//!
//! Guarantees: every check that refuses a drive names the node, the object
//! and both the expected and the found value ([`ProfileRefusal`]). Does not
//! do: per-drive encoder resolution or screw lead different from the
//! controllers' model (`robot.*`, one value for the four legs), an inverted
//! direction (wire it or set the drive's own polarity), or a velocity- or
//! position-level sequence (the homing, calibration and tracking laws all
//! command torque, so CSV/CSP fall-backs are refused rather than faked).
//!
//! The "is this bus virtual" rule of `--enable-motion` is
//! [`motion_needs_consent`]: `vcan*` and `mem` are virtual, so is socketcand
//! on a loopback address (the project's hub); `canN`, any other SocketCAN
//! name and socketcand to any other host are real.

use serde::{Deserialize, Serialize};

use bus::BusSpec;
use protocol::NodeId;

/// How a drive is homed.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum HomingStrategy {
    /// The sequence's own homing on the binary marks (paper §2) in CST, with
    /// the touch probe; no drive homing method is used (the default).
    #[default]
    Marks,
    /// A CiA 402 homing method number for 0x6098: checked against 0x60E3
    /// and written at bring-up. The sequence still homes and calibrates on
    /// the marks; the method is what the drive runs if homing mode (6) is
    /// entered by another tool.
    DriveMethod(i8),
}

/// A CiA 402 cyclic synchronous operating mode.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum OperatingMode {
    /// Cyclic synchronous torque, 0x6060 = 10, 0x6502 bit 9 (the default: the
    /// only mode the gateway runs).
    #[default]
    Cst,
    /// Cyclic synchronous velocity, 0x6060 = 9, 0x6502 bit 8.
    Csv,
    /// Cyclic synchronous position, 0x6060 = 8, 0x6502 bit 7.
    Csp,
}

impl OperatingMode {
    /// The 0x6060 modes-of-operation value, CiA 402.
    pub fn code(self) -> i8 {
        match self {
            OperatingMode::Cst => 10,
            OperatingMode::Csv => 9,
            OperatingMode::Csp => 8,
        }
    }

    /// The 0x6502 supported-drive-modes bit, CiA 402.
    pub fn supported_bit(self) -> u32 {
        match self {
            OperatingMode::Cst => 1 << 9,
            OperatingMode::Csv => 1 << 8,
            OperatingMode::Csp => 1 << 7,
        }
    }

    /// The short name (`CST`, `CSV`, `CSP`).
    pub fn name(self) -> &'static str {
        match self {
            OperatingMode::Cst => "CST",
            OperatingMode::Csv => "CSV",
            OperatingMode::Csp => "CSP",
        }
    }
}

/// One `[[drives]]` entry: the profile of the drive at `node`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DriveProfile {
    /// Node-ID (one of `bus.node_ids`).
    pub node: NodeId,
    /// Expected 0x1018:1 vendor-ID; absent: not checked.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub vendor_id: Option<u32>,
    /// Expected 0x1018:2 product code; absent: not checked.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub product_code: Option<u32>,
    /// Encoder counts per motor revolution; absent: the model's
    /// `robot.dynamics.encoder_counts_per_rev` (it must equal it).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub encoder_counts_per_rev: Option<u32>,
    /// Screw lead, m per revolution; absent: the model's
    /// `robot.geometry.screw_lead_m` (it must equal it).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub screw_lead_m: Option<f64>,
    /// +1: positive counts lengthen the leg (the only direction supported).
    #[serde(default = "plus_one")]
    pub direction: i8,
    /// Expected 0x6076 motor rated torque, N·m; absent: whatever the drive
    /// reports is used. Present: the drive's value must match within 1 %.
    /// Either way 0x6071 / 0x6072 are scaled by the drive's 0x6076.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub rated_torque_nm: Option<f64>,
    /// The profile's own torque limit, N·m (the motor's or the mechanism's);
    /// `limits.torque_limit_nm` may not exceed it. The drive's 0x6072 is
    /// checked at bring-up in any case.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub max_torque_nm: Option<f64>,
    /// The profile's own motor speed limit, rpm; the configured leg speed
    /// limits may not exceed it. The drive's 0x6080 is checked at bring-up
    /// when the drive has it.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub max_motor_speed_rpm: Option<u32>,
    /// Homing strategy: `"marks"` or `{ drive_method = N }`.
    #[serde(default = "marks")]
    pub homing: HomingStrategy,
    /// Operating modes allowed, in order of preference; default `["cst"]`.
    #[serde(default = "cst_only")]
    pub modes: Vec<OperatingMode>,
    /// The drive's EDS or DCF (CiA 306-1; relative to the configuration
    /// file's folder): bring-up's writes and PDO mappings are checked against
    /// it before anything is written, the tools name its objects
    /// ([`crate::dictionary`]).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub eds: Option<std::path::PathBuf>,
    /// The drive's vendor set-up, written in order at bring-up before the
    /// gateway's own configuration ([`crate::dictionary::InitWrite`]).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub sdo: Vec<crate::dictionary::InitWrite>,
    /// `eds` as read when the configuration was loaded.
    #[serde(skip)]
    pub dictionary: Option<std::sync::Arc<protocol::eds::Eds>>,
    /// `sdo` resolved to bytes when the configuration was loaded.
    #[serde(skip)]
    pub init: Vec<crate::dictionary::ResolvedWrite>,
}

fn plus_one() -> i8 {
    1
}

fn marks() -> HomingStrategy {
    HomingStrategy::Marks
}

fn cst_only() -> Vec<OperatingMode> {
    vec![OperatingMode::Cst]
}

/// drive-sim's 0x1018:1 vendor-ID, of every simulated drive (0: no vendor
/// CiA has registered, so no real drive's): on a virtual bus without
/// `--enable-motion` every node must show it.
pub const SIM_VENDOR_ID: u32 = 0;
/// drive-sim's default 0x1018:2 product code.
pub const SIM_PRODUCT_CODE: u32 = 0x0402;

impl DriveProfile {
    /// The profile of drive-sim's default drive at `node`, scaled like `robot`.
    pub fn simulated(node: NodeId, robot: &robot::RobotParams) -> DriveProfile {
        DriveProfile {
            node,
            vendor_id: Some(SIM_VENDOR_ID),
            product_code: Some(SIM_PRODUCT_CODE),
            encoder_counts_per_rev: Some(robot.dynamics.encoder_counts_per_rev),
            screw_lead_m: Some(robot.geometry.screw_lead_m),
            direction: 1,
            rated_torque_nm: Some(robot.dynamics.rated_torque_nm),
            max_torque_nm: None,
            max_motor_speed_rpm: None,
            homing: HomingStrategy::Marks,
            modes: cst_only(),
            eds: None,
            sdo: Vec::new(),
            dictionary: None,
            init: Vec::new(),
        }
    }

    /// Checks the entry against the model and the limits; `at` is its field
    /// path (`drives[2]`). Returns the offending field and why.
    pub fn validate(
        &self,
        at: &str,
        robot: &robot::RobotParams,
        torque_limit_nm: f64,
        leg_speed_limit_m_per_s: f64,
    ) -> Result<(), (String, String)> {
        let f = |name: &str| format!("{at}.{name}");
        if let Some(c) = self.encoder_counts_per_rev
            && c != robot.dynamics.encoder_counts_per_rev
        {
            return Err((
                f("encoder_counts_per_rev"),
                format!(
                    "{c} differs from robot.dynamics.encoder_counts_per_rev = {}: the controllers' model has one encoder resolution for the four legs",
                    robot.dynamics.encoder_counts_per_rev
                ),
            ));
        }
        if let Some(l) = self.screw_lead_m
            && (!l.is_finite() || (l - robot.geometry.screw_lead_m).abs() > 1e-9)
        {
            return Err((
                f("screw_lead_m"),
                format!(
                    "{l} differs from robot.geometry.screw_lead_m = {}: the controllers' model has one screw lead for the four legs",
                    robot.geometry.screw_lead_m
                ),
            ));
        }
        match self.direction {
            1 => {}
            -1 => {
                return Err((
                    f("direction"),
                    "-1 is not supported: wire the motor, or set the drive's own polarity \
                     (0x607E), so that positive counts lengthen the leg, and give +1"
                        .into(),
                ));
            }
            d => return Err((f("direction"), format!("{d}: expected +1 or -1"))),
        }
        if let Some(t) = self.rated_torque_nm
            && !(t.is_finite() && t > 0.0)
        {
            return Err((f("rated_torque_nm"), "expected a finite number > 0".into()));
        }
        if let Some(t) = self.max_torque_nm {
            if !(t.is_finite() && t > 0.0) {
                return Err((f("max_torque_nm"), "expected a finite number > 0".into()));
            }
            if torque_limit_nm > t {
                return Err((
                    f("max_torque_nm"),
                    format!(
                        "limits.torque_limit_nm = {torque_limit_nm} N·m asks for more than this drive's {t} N·m"
                    ),
                ));
            }
        }
        if let Some(rpm) = self.max_motor_speed_rpm {
            let need = motor_rpm(leg_speed_limit_m_per_s, robot.geometry.screw_lead_m);
            if rpm == 0 || need > f64::from(rpm) {
                return Err((
                    f("max_motor_speed_rpm"),
                    format!(
                        "the configured leg speed limit {leg_speed_limit_m_per_s} m/s needs {need:.0} rpm, more than this drive's {rpm} rpm"
                    ),
                ));
            }
        }
        if self.modes.is_empty() {
            return Err((
                f("modes"),
                "expected at least one of \"cst\", \"csv\", \"csp\"".into(),
            ));
        }
        for (i, m) in self.modes.iter().enumerate() {
            if self.modes[..i].contains(m) {
                return Err((f("modes"), format!("{} listed twice", m.name())));
            }
        }
        Ok(())
    }
}

/// Motor speed for a leg speed through a screw of `lead_m`, rpm.
pub fn motor_rpm(leg_m_per_s: f64, lead_m: f64) -> f64 {
    leg_m_per_s / lead_m * 60.0
}

/// Why bring-up refused a drive: always the node, the object, and both the
/// expected and the found value.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ProfileRefusal {
    /// 0x1018 does not match the profile.
    #[error(
        "node {node}: 0x1018:{sub} {what} is {found:#x}, the profile ({profile}, `{field}`) expects {expected:#x}"
    )]
    Identity {
        /// Node-ID.
        node: u8,
        /// 0x1018 sub-index.
        sub: u8,
        /// "vendor-ID" or "product code".
        what: &'static str,
        /// The profile's field name.
        field: &'static str,
        /// The profile: `drives[i]` or the built-in one.
        profile: String,
        /// Expected value.
        expected: u32,
        /// Read value.
        found: u32,
    },
    /// On a real bus, motion needs an identity to check.
    #[error(
        "node {node}: the bus is not virtual and the profile ({profile}) has no `{field}`: \
         --enable-motion checks every drive's 0x1018 identity, give the expected value"
    )]
    IdentityUnchecked {
        /// Node-ID.
        node: u8,
        /// The profile: `drives[i]` or the built-in one.
        profile: String,
        /// `vendor_id` or `product_code`.
        field: &'static str,
    },
    /// On a virtual bus without `--enable-motion`, a node whose 0x1018 is
    /// not the simulator's: a real drive behind a bus that looks virtual (a
    /// socketcand port forwarded from another machine, an interface named
    /// `vcan*`).
    #[error(
        "node {node}: 0x1018 vendor-ID {vendor:#x}, product code {product:#x} is not the \
         simulator's (vendor-ID {SIM_VENDOR_ID:#x}): a real drive on a bus that looks virtual \
         is enabled only with --enable-motion (docs/REAL-DRIVES.md, section 6)"
    )]
    NotSimulator {
        /// Node-ID.
        node: u8,
        /// 0x1018:1 read.
        vendor: u32,
        /// 0x1018:2 read.
        product: u32,
    },
    /// No allowed mode the gateway can run.
    #[error("node {node}: {why}")]
    Mode {
        /// Node-ID.
        node: u8,
        /// The modes found and why none can be used.
        why: String,
    },
    /// The configured homing method is not offered.
    #[error(
        "node {node}: homing method {method} (profile {profile}, `homing`) is not among the drive's 0x60E3 methods {offered:?}"
    )]
    HomingMethod {
        /// Node-ID.
        node: u8,
        /// The profile: `drives[i]` or the built-in one.
        profile: String,
        /// Configured method.
        method: i8,
        /// What 0x60E3 lists.
        offered: Vec<i8>,
    },
    /// The configuration asks for more than the drive allows.
    #[error(
        "node {node}: {what}: the configuration asks for {configured}, the drive's {object} allows {drive}"
    )]
    Limit {
        /// Node-ID.
        node: u8,
        /// Which limit.
        what: &'static str,
        /// The drive's object.
        object: &'static str,
        /// The configured value, with unit.
        configured: String,
        /// The drive's value, with unit.
        drive: String,
    },
    /// 0x6076 differs from the profile.
    #[error(
        "node {node}: 0x6076 motor rated torque is {found_nm} N·m, the profile ({profile}, `rated_torque_nm`) expects {expected_nm} N·m"
    )]
    RatedTorque {
        /// Node-ID.
        node: u8,
        /// The profile: `drives[i]` or the built-in one.
        profile: String,
        /// Profile.
        expected_nm: f64,
        /// Drive.
        found_nm: f64,
    },
    /// Bring-up's writes do not fit the drive's EDS ([`crate::dictionary::check_plan`]).
    #[error(
        "node {node}: the configuration does not fit the drive's EDS ({profile}.eds = {file}), \
         nothing written: {problems}"
    )]
    Eds {
        /// Node-ID.
        node: u8,
        /// `drives[i]`.
        profile: String,
        /// The EDS's path as configured.
        file: String,
        /// Every reason, `; `-separated.
        problems: String,
    },
    /// An object the sequence cannot work without is absent.
    #[error("node {node}: {object:#06x} {what} is absent (SDO abort 0x06020000): {why}")]
    Required {
        /// Node-ID.
        node: u8,
        /// Object index.
        object: u16,
        /// Its name.
        what: &'static str,
        /// Why there is no work-around.
        why: &'static str,
    },
}

/// The operating mode to use: the first of `allowed` that the drive supports
/// (0x6502) and the gateway can run (only CST: every phase commands torque).
pub fn choose_mode(
    node: u8,
    supported_modes: u32,
    allowed: &[OperatingMode],
) -> Result<OperatingMode, ProfileRefusal> {
    let offered: Vec<&str> = [OperatingMode::Cst, OperatingMode::Csv, OperatingMode::Csp]
        .into_iter()
        .filter(|m| supported_modes & m.supported_bit() != 0)
        .map(OperatingMode::name)
        .collect();
    for m in allowed {
        if supported_modes & m.supported_bit() == 0 {
            continue;
        }
        return match m {
            OperatingMode::Cst => Ok(*m),
            OperatingMode::Csv | OperatingMode::Csp => Err(ProfileRefusal::Mode {
                node,
                why: format!(
                    "0x6502 = {supported_modes:#x} offers {offered:?} but not CST; the profile allows {}, \
                     but the gateway's homing, calibration, MPC and PI laws command torque only and it has \
                     no {}-level controller for them: refused rather than faked",
                    m.name(),
                    if *m == OperatingMode::Csv {
                        "velocity"
                    } else {
                        "position"
                    }
                ),
            }),
        };
    }
    let allowed: Vec<&str> = allowed.iter().map(|m| m.name()).collect();
    Err(ProfileRefusal::Mode {
        node,
        why: format!(
            "0x6502 = {supported_modes:#x} offers {offered:?}, none of the profile's modes {allowed:?}"
        ),
    })
}

/// True when enabling drives on `spec` needs `--enable-motion`: the bus is
/// not virtual (see the module doc for the rule).
pub fn motion_needs_consent(spec: &BusSpec) -> bool {
    !is_virtual(spec)
}

/// True for a bus on which nothing can move a real machine: `vcan*`, `mem`,
/// socketcand on a loopback address (the project's hub).
pub fn is_virtual(spec: &BusSpec) -> bool {
    match spec {
        BusSpec::Mem { .. } => true,
        BusSpec::SocketCan { interface } => interface.starts_with("vcan"),
        BusSpec::Socketcand { host, .. } => {
            host == "localhost"
                || host
                    .parse::<std::net::IpAddr>()
                    .is_ok_and(|a| a.is_loopback())
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn robot() -> robot::RobotParams {
        robot::RobotParams::default()
    }

    fn sim() -> DriveProfile {
        DriveProfile::simulated(NodeId::new(2).unwrap(), &robot())
    }

    #[test]
    fn the_virtual_rule_of_enable_motion() {
        let needs = |s: &str| motion_needs_consent(&s.parse::<BusSpec>().unwrap());
        for v in [
            "vcan0",
            "vcan12",
            "socketcan:vcan1",
            "mem",
            "mem:test",
            "socketcand://127.0.0.1:29536/can0",
            "socketcand://127.1.2.3:29536/can0",
            "socketcand://localhost/can0",
            "socketcand://[::1]:29536/can0",
        ] {
            assert!(!needs(v), "{v} is virtual");
        }
        for r in [
            "can0",
            "can1",
            "socketcan:can0",
            "slcan0",
            "socketcand://192.168.1.20:29536/can0",
            "socketcand://robot.local:29536/can0",
            "socketcand://[fe80::1]:29536/vcan0",
        ] {
            assert!(needs(r), "{r} is real");
        }
    }

    #[test]
    fn mode_choice_prefers_cst_and_refuses_a_fake_fallback() {
        let all = 0x3A0; // homing, CSP, CSV, CST
        let prefs = [OperatingMode::Cst, OperatingMode::Csv];
        assert_eq!(choose_mode(1, all, &prefs), Ok(OperatingMode::Cst));
        // no CST, CSV allowed: refused honestly, naming what it offers
        let e = choose_mode(1, 0x1A0, &prefs).unwrap_err().to_string();
        assert!(
            e.contains("node 1") && e.contains("CSV") && e.contains("not CST"),
            "{e}"
        );
        assert!(e.contains("no velocity-level controller"), "{e}");
        // no CST, profile only CST
        let e = choose_mode(3, 0x180, &[OperatingMode::Cst])
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("0x180") && e.contains("[\"CSV\", \"CSP\"]"),
            "{e}"
        );
        assert!(e.contains("[\"CST\"]"), "{e}");
    }

    #[test]
    fn profile_validation_names_the_field() {
        let r = robot();
        assert_eq!(sim().validate("drives[0]", &r, 1.0, 0.2), Ok(()));
        let mut p = sim();
        p.encoder_counts_per_rev = Some(4096);
        assert_eq!(
            p.validate("drives[1]", &r, 1.0, 0.2).unwrap_err().0,
            "drives[1].encoder_counts_per_rev"
        );
        let mut p = sim();
        p.direction = -1;
        let (f, m) = p.validate("drives[2]", &r, 1.0, 0.2).unwrap_err();
        assert_eq!(f, "drives[2].direction");
        assert!(m.contains("0x607E"), "{m}");
        let mut p = sim();
        p.max_torque_nm = Some(0.8);
        let (f, m) = p.validate("drives[3]", &r, 1.0, 0.2).unwrap_err();
        assert_eq!(f, "drives[3].max_torque_nm");
        assert!(m.contains("1 N·m") && m.contains("0.8 N·m"), "{m}");
        let mut p = sim();
        p.max_motor_speed_rpm = Some(1000);
        let (f, m) = p.validate("drives[0]", &r, 1.0, 0.2).unwrap_err();
        assert_eq!(f, "drives[0].max_motor_speed_rpm");
        assert!(m.contains("1200 rpm") && m.contains("1000 rpm"), "{m}");
        let mut p = sim();
        p.modes = vec![OperatingMode::Cst, OperatingMode::Cst];
        assert_eq!(
            p.validate("drives[0]", &r, 1.0, 0.2).unwrap_err().0,
            "drives[0].modes"
        );
        p.modes.clear();
        assert_eq!(
            p.validate("drives[0]", &r, 1.0, 0.2).unwrap_err().0,
            "drives[0].modes"
        );
    }

    #[test]
    fn a_minimal_entry_parses_with_defaults() {
        let p: DriveProfile = toml::from_str(
            "node = 2\nproduct_code = 0x403\nhoming = { drive_method = 37 }\nmodes = [\"cst\", \"csv\"]\n",
        )
        .unwrap();
        assert_eq!(p.vendor_id, None);
        assert_eq!(p.product_code, Some(0x403));
        assert_eq!(p.direction, 1);
        assert_eq!(p.homing, HomingStrategy::DriveMethod(37));
        assert_eq!(p.modes, [OperatingMode::Cst, OperatingMode::Csv]);
        let p: DriveProfile = toml::from_str("node = 1\nhoming = \"marks\"\n").unwrap();
        assert_eq!(p.homing, HomingStrategy::Marks);
        assert_eq!(p.modes, [OperatingMode::Cst]);
        assert!(toml::from_str::<DriveProfile>("node = 1\nvendor = 3\n").is_err());
    }
}
