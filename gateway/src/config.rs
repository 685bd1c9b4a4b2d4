//! The gateway's configuration: one TOML file for the bus timing, the nominal
//! robot (the controller's model, mirroring `robot::RobotParams::default()`),
//! the limits, the homing / calibration / verification laws, and the
//! mechanical calibration data table. The built-in default is
//! `gateway/config/default.toml`; `--config FILE` replaces it as a whole.
//!
//! Guarantees: unknown fields, missing fields, wrong types and out-of-range
//! values are refused with an error naming the file, the field (dotted path)
//! and what was expected. Does not do: merge partial files.
//!
//! Durations: every one is a number whose unit is the suffix of its name.
//! The bus timings (`[bus]`) are integers in the unit of the CiA 301 object
//! they are written to or compared with (0x1006 in µs, 0x1017, 0x1016 and
//! 0x1400:5 in ms) and are read as [`Duration`] through [`BusConfig`]'s
//! accessors, nowhere else; the motion's timings (`*_s`) are seconds as
//! `f64`, because they enter the laws and the paper's equations as seconds.

use protocol::NodeId;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};
use std::time::Duration;

use crate::control::{PositionGains, VelocityGains};

/// Number of drives (legs) of the 4×RPR robot.
pub const DRIVES: usize = 4;

/// Configuration of the excitation run (`[identification]`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct IdentificationConfig {
    /// Peak leg speed of the point-to-point moves, m/s.
    pub move_speed_m_per_s: f64,
    /// Hold at a pose before sampling, s.
    pub settle_s: f64,
    /// "Settled" leg speed, m/s.
    pub settle_speed_m_per_s: f64,
    /// Averaging window of one record, s.
    pub sample_s: f64,
    /// Number of excitation poses (`robot::excitation_poses`: a D-optimal
    /// design over x, y and φ, toured from home).
    pub poses: usize,
    /// Share of each workspace half-range the poses may use, 1.
    pub workspace_fraction: f64,
    /// The whole run fails after this long, s.
    pub timeout_s: f64,
    /// Position PID of every drive (on the consistent part of the errors).
    pub tracking: PositionGains,
    /// The on-line identification (`--identify=online`, records from the
    /// run itself, crate::sequence::online).
    #[serde(default)]
    pub online: crate::sequence::online::OnlineConfig,
}

/// The built-in default configuration (the text of `config/default.toml`).
pub const DEFAULT_TOML: &str = include_str!("../config/default.toml");

/// The whole configuration.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Config {
    /// CANopen timing and the nodes.
    pub bus: BusConfig,
    /// The nominal robot: the gateway's model (never the truth).
    pub robot: robot::RobotParams,
    /// Limits enforced in every phase.
    pub limits: Limits,
    /// Homing (paper §2).
    pub homing: HomingConfig,
    /// Calibration (paper §3.2).
    pub calibration: CalibrationConfig,
    /// Backward verification (paper §3.2, §5.2).
    pub verification: VerificationConfig,
    /// Path tracking with MPC / projected PI / raw PI (paper §4–5).
    pub tracking: TrackingConfig,
    /// The excitation run of the on-line geometric identification (paper
    /// §3.2): `gateway identify`, `--identify`.
    pub identification: IdentificationConfig,
    /// The mechanical calibration data: per drive, the physical leg length at
    /// the reference index pulse (see [`CalibrationDatum`]). Empty in the
    /// built-in default: it belongs to one robot; `--calibration-data FILE`
    /// supplies it.
    #[serde(default)]
    pub calibration_data: Vec<CalibrationDatum>,
    /// Drive profiles (`[[drives]]`), at most one per node; a
    /// node without one gets the simulated drive's
    /// ([`crate::profile::DriveProfile::simulated`]).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub drives: Vec<crate::profile::DriveProfile>,
}

/// CANopen nodes and timing.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BusConfig {
    /// Node-IDs of the drives of legs 1..=4.
    pub node_ids: [NodeId; DRIVES],
    /// SYNC period = 0x1006 communication cycle period written to the drives, µs.
    pub sync_period_us: u32,
    /// 0x1017 producer heartbeat time written to the drives, ms.
    pub heartbeat_producer_ms: u16,
    /// A drive whose heartbeat is not seen for this long after its last one
    /// is lost, ms; more than `heartbeat_producer_ms`, at most 65 535 (the
    /// consumer time of CiA 301 0x1016 is 16 bits).
    pub heartbeat_timeout_ms: u32,
    /// Waiting for a boot-up message, per attempt, ms.
    pub boot_timeout_ms: u64,
    /// Attempts per node (NMT reset communication between attempts).
    pub boot_attempts: u32,
    /// One SDO exchange, ms.
    pub sdo_timeout_ms: u64,
    /// Attempts per SDO exchange.
    pub sdo_attempts: u32,
    /// `--store`: waiting for the drive to confirm 0x1010:1 "save", ms (one
    /// attempt: a repeated request would be a second save). A drive writes
    /// its flash before it answers, which takes longer than an ordinary SDO
    /// exchange; at least `sdo_timeout_ms`. Optional, default 5000.
    #[serde(default = "default_store_timeout_ms")]
    pub store_timeout_ms: u64,
    /// Waiting for the TPDOs of one SYNC, ms: in fast pace for the first
    /// of them (the lockstep world steps first); in realtime pace the wait
    /// is three quarters of the SYNC period, at most this.
    pub tpdo_timeout_ms: u64,
    /// Fast pace: after the first TPDO of a SYNC, waiting this long for the
    /// others (every drive publishes after the same step), ms.
    pub tpdo_grace_ms: u64,
    /// A TPDO that does not come by its deadline is held and counted; a node
    /// missing TPDOs in more than this many SYNCs in a row stops the run.
    pub max_missed_tpdo_cycles: u32,
    /// RPDO1 event timer 0x1400:5 written to the drives, ms: a drive that
    /// receives no RPDO for this long while enabled faults and quick-stops
    /// by itself (CiA 301 deadline monitoring; 0 = off). More than
    /// `tpdo_timeout_ms` (the longest the cycle goes without an RPDO).
    pub rpdo_event_timer_ms: u16,
    /// Waiting for each drive to reach Operation enabled, ms.
    pub enable_timeout_ms: u64,
    /// CAN bit rate, bit/s (classic CAN: 10 000 ..= 1 000 000); the
    /// bus-load budget ([`Config::bus_load`]) is computed at it. Optional,
    /// default 1 Mbit/s. The gateway does not set the interface's bit rate
    /// (`ip link set can0 type can bitrate …` does).
    #[serde(default = "default_bitrate_bps")]
    pub bitrate_bps: u32,
    /// TPDO2's transmission type 0x1801:2 (statusword, digital inputs,
    /// touch-probe status): 255 or 254, event-driven (sent when a mapped value
    /// changes, CiA 301 §7.2.2.2), or 1, on every SYNC. Optional, default
    /// 255: the values change seldom, and a TPDO2 on every SYNC alone is a
    /// quarter of the default cycle's bus load.
    #[serde(default = "default_tpdo2_transmission_type")]
    pub tpdo2_transmission_type: u8,
    /// Event-driven TPDO2: its inhibit time 0x1801:3, µs (a multiple of
    /// 100, at least 100): at most one TPDO2 per drive in this time, which
    /// bounds its bus load. A change inside it is sent when it ends.
    /// Optional, default 10 000 (five 2 ms SYNC periods).
    #[serde(default = "default_tpdo2_inhibit_us")]
    pub tpdo2_inhibit_us: u32,
    /// Event-driven TPDO2: its event timer 0x1801:5, ms, at least the
    /// inhibit time: sent at least this often with no change. The gateway
    /// stops all drives when a drive's TPDO2 has not come for three
    /// event-timer periods plus `max_missed_tpdo_cycles` SYNC periods, and a
    /// recovery waits for a TPDO2 sent after it began. Optional, default 100.
    #[serde(default = "default_tpdo2_event_timer_ms")]
    pub tpdo2_event_timer_ms: u16,
    /// The gateway's own node-ID on the bus: its heartbeat goes on COB-ID
    /// 0x700 + it. Optional, default 127; not one of `node_ids`.
    #[serde(default = "default_master_node_id")]
    pub master_node_id: u8,
    /// The gateway's heartbeat period (CiA 301 §7.2.8.3.2.2), ms: produced
    /// from bring-up to exit, and each drive's 0x1016:1 set to watch it for
    /// `master_heartbeat_consumer_ms`. 0 = no heartbeat, 0x1016 left alone.
    /// Optional, default 100.
    #[serde(default = "default_master_heartbeat_ms")]
    pub master_heartbeat_ms: u16,
    /// The consumer time written to each drive's 0x1016:1, ms: a drive that
    /// hears no heartbeat of the gateway for this long sends EMCY 0x8130
    /// and, enabled, reacts as 0x6007 says (a quick stop). More than
    /// `master_heartbeat_ms`. Optional, default 1000 (a gateway stalled by
    /// a loaded host is not a lost one; as `rpdo_event_timer_ms`).
    #[serde(default = "default_master_heartbeat_consumer_ms")]
    pub master_heartbeat_consumer_ms: u16,
}

impl BusConfig {
    /// `sync_period_us`: the SYNC period (0x1006).
    pub fn sync_period(&self) -> Duration {
        Duration::from_micros(u64::from(self.sync_period_us))
    }
    /// `heartbeat_producer_ms` (0x1017).
    pub fn heartbeat_producer(&self) -> Duration {
        Duration::from_millis(u64::from(self.heartbeat_producer_ms))
    }
    /// `heartbeat_timeout_ms`: the consumer time.
    pub fn heartbeat_timeout(&self) -> Duration {
        Duration::from_millis(u64::from(self.heartbeat_timeout_ms))
    }
    /// `boot_timeout_ms`.
    pub fn boot_timeout(&self) -> Duration {
        Duration::from_millis(self.boot_timeout_ms)
    }
    /// `sdo_timeout_ms`.
    pub fn sdo_timeout(&self) -> Duration {
        Duration::from_millis(self.sdo_timeout_ms)
    }
    /// `store_timeout_ms`.
    pub fn store_timeout(&self) -> Duration {
        Duration::from_millis(self.store_timeout_ms)
    }
    /// `tpdo_timeout_ms`.
    pub fn tpdo_timeout(&self) -> Duration {
        Duration::from_millis(self.tpdo_timeout_ms)
    }
    /// `tpdo_grace_ms`.
    pub fn tpdo_grace(&self) -> Duration {
        Duration::from_millis(self.tpdo_grace_ms)
    }
    /// `enable_timeout_ms`.
    pub fn enable_timeout(&self) -> Duration {
        Duration::from_millis(self.enable_timeout_ms)
    }
    /// TPDO2 is event-driven (`tpdo2_transmission_type` 254 or 255).
    pub fn tpdo2_event_driven(&self) -> bool {
        self.tpdo2_transmission_type >= 254
    }
    /// The 0x1016:1 entry that watches the gateway's heartbeat (None: the
    /// gateway produces none).
    pub fn master_consumer_entry(&self) -> Option<protocol::heartbeat::ConsumerEntry> {
        (self.master_heartbeat_ms > 0)
            .then(|| {
                Some(protocol::heartbeat::ConsumerEntry {
                    node: NodeId::new(self.master_node_id).ok()?,
                    time_ms: self.master_heartbeat_consumer_ms,
                })
            })
            .flatten()
    }
    /// `tpdo2_inhibit_us` in the 100 µs units of 0x1801:3 (validated to fit).
    pub fn tpdo2_inhibit_100us(&self) -> u16 {
        u16::try_from(self.tpdo2_inhibit_us / 100).unwrap_or(u16::MAX)
    }
    /// `tpdo2_inhibit_us`.
    pub fn tpdo2_inhibit(&self) -> Duration {
        Duration::from_micros(u64::from(self.tpdo2_inhibit_us))
    }
    /// `tpdo2_event_timer_ms`.
    pub fn tpdo2_event_timer(&self) -> Duration {
        Duration::from_millis(u64::from(self.tpdo2_event_timer_ms))
    }
    /// An event-driven TPDO2 is overdue after three event-timer periods
    /// plus `max_missed_tpdo_cycles`, in SYNC periods (None: synchronous).
    pub fn tpdo2_deadline_cycles(&self) -> Option<u32> {
        if !self.tpdo2_event_driven() || self.tpdo2_event_timer_ms == 0 {
            return None;
        }
        let periods = (3 * self.tpdo2_event_timer().as_micros())
            .div_ceil(u128::from(self.sync_period_us.max(1)));
        Some(
            u32::try_from(periods)
                .unwrap_or(u32::MAX)
                .saturating_add(self.max_missed_tpdo_cycles),
        )
    }
}

/// The default CAN bit rate, 1 Mbit/s.
pub const DEFAULT_BITRATE_BPS: u32 = 1_000_000;

fn default_store_timeout_ms() -> u64 {
    5000
}

fn default_bitrate_bps() -> u32 {
    DEFAULT_BITRATE_BPS
}

fn default_master_node_id() -> u8 {
    127
}

fn default_master_heartbeat_ms() -> u16 {
    100
}

fn default_master_heartbeat_consumer_ms() -> u16 {
    1000
}

fn default_tpdo2_transmission_type() -> u8 {
    255
}

fn default_tpdo2_inhibit_us() -> u32 {
    10_000
}

fn default_tpdo2_event_timer_ms() -> u16 {
    100
}

/// Above this worst-case share of the bus the gateway warns (BENCHMARKS.md).
pub const BUS_LOAD_WARN: f64 = 0.6;
/// Above this worst-case share of the bus the configuration is refused.
pub const BUS_LOAD_REFUSE: f64 = 0.9;

/// Limits enforced in every phase.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Limits {
    /// Largest |torque| ever commanded, N·m; also written to 0x6072.
    pub torque_limit_nm: f64,
    /// Largest |leg speed| tolerated; above it the sequence stops, m/s.
    pub speed_limit_m_per_s: f64,
}

/// Homing (paper §2.1–2.2).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct HomingConfig {
    /// Homing speed of each seeking leg, m/s.
    pub speed_m_per_s: f64,
    /// Acceleration of the speed reference, m/s².
    pub acceleration_m_per_s2: f64,
    /// The seekers' velocity loop; its cap is the "safe, limited effort".
    /// Proportional only by default: four velocity references for three
    /// degrees of freedom are never quite consistent, and integrators would
    /// wind up against each other while seeking.
    pub velocity: VelocityGains,
    /// Coulomb friction feed-forward of a seeker, N·m (nominal friction).
    pub friction_feedforward_nm: f64,
    /// The soft holding PI at a mark edge; keep its integrator clamp below
    /// the seekers' cap so a hold never stops the others.
    pub hold: PositionGains,
    /// "Settled": every leg slower than this, m/s …
    pub settle_speed_m_per_s: f64,
    /// … for this long, s.
    pub settle_time_s: f64,
    /// Holding at home after homing, to measure the integrators' growth, s.
    pub observe_s: f64,
    /// Homing fails after this long, s.
    pub timeout_s: f64,
    /// Homing fails when every mark has been found and the robot is still
    /// not settled this long after, s (0: off).
    pub settle_timeout_s: f64,
    /// A seeker asked for at least half the homing speed that moves slower
    /// than this in its direction, while another leg moves at half the
    /// homing speed or more … (m/s)
    pub stall_speed_m_per_s: f64,
    /// … for this long in a row is stalled (a jammed leg): homing fails
    /// naming the drive, s (0: off).
    pub stall_time_s: f64,
}

/// Calibration (paper §3.2 steps 1–4).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CalibrationConfig {
    /// Speed of the slow mark crossing (step 2), m/s.
    pub approach_speed_m_per_s: f64,
    /// The seekers' velocity PI of step 2. With an integrator (unlike
    /// homing's): the last drive must overcome the others' holds to reach
    /// its edge; its cap stays above the holds' integrator clamp.
    pub approach_velocity: VelocityGains,
    /// Speed of drive i moving back to its index pulse (step 3), m/s.
    pub index_speed_m_per_s: f64,
    /// How far past the edge on the "1" side the drives stop, m.
    pub margin_m: f64,
    /// Travel allowed beyond margin + two screw leads before giving up, m.
    pub extra_travel_m: f64,
    /// Each step (re-home, approach, index search) fails after this long, s.
    pub step_timeout_s: f64,
    /// The moving drive's position PID in step 3.
    pub tracking: PositionGains,
}

/// Backward verification.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct VerificationConfig {
    /// Speed of the move back to home before the replay, m/s.
    pub move_speed_m_per_s: f64,
    /// Replay speed against the recording (1 = as recorded).
    pub speed_factor: f64,
    /// Settling holds before and after the replay, s.
    pub settle_s: f64,
    /// "Settled" speed, m/s.
    pub settle_speed_m_per_s: f64,
    /// Final |reference − position| per drive to finish, counts (of the part
    /// of the errors a rigid motion can remove).
    pub final_tolerance_counts: f64,
    /// Largest part of the final errors that no rigid motion can remove
    /// (the four recorded start counts are inconsistent with the four now:
    /// encoder counts lost or gained since the recording), counts; more at
    /// rest fails the verification naming the drive.
    pub max_inconsistency_counts: f64,
    /// Fails after this long, s.
    pub timeout_s: f64,
    /// Position PID of every drive.
    pub tracking: PositionGains,
}

/// Path tracking (paper §4–5): the move to the path start, the controller
/// rows, the fallback budget, the safety bounds.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrackingConfig {
    /// Share of each MPC row's Ts its solve may take; slower solves fall back
    /// to the projected PI ([`TrackingConfig::fallback_pi`]) for that period.
    pub fallback_budget_share: f64,
    /// Platform speed of the move to the path start, m/s.
    pub move_speed_m_per_s: f64,
    /// Settling at the path start before each controller, s.
    pub settle_s: f64,
    /// "Settled" leg speed, m/s.
    pub settle_speed_m_per_s: f64,
    /// Largest |estimated pose − path start| (x, y) to start a run, m.
    pub settle_tolerance_m: f64,
    /// The move to the start and each settle fail after this long, s.
    pub timeout_s: f64,
    /// Largest |leg speed| tolerated while tracking (replaces
    /// `limits.speed_limit_m_per_s` in this stage: the path's feed is faster
    /// than homing), m/s.
    pub speed_limit_m_per_s: f64,
    /// The estimated pose may leave the workspace box by this much in x and y
    /// before the sequence stops, m.
    pub workspace_margin_m: f64,
    /// … and by this much in φ, rad.
    pub workspace_margin_phi_rad: f64,
    /// A row whose estimated planar error exceeds this, or whose legs exceed
    /// 3/4 of the tracking speed limit, is ended early (recorded as aborted)
    /// and the stage goes on with the next row, m; 0 = off (then only the
    /// safety limits stop, and they stop the whole sequence). `gateway tune`
    /// turns it on so that an unstable candidate does not end the session.
    #[serde(default)]
    pub row_abort_error_m: f64,
    /// Position PID of every drive for the move to the start and the settles.
    pub hold: PositionGains,
    /// The velocity profile of paths read from G-code.
    pub path: PathProfileConfig,
    /// The weights of every MPC row (paper §4.3); its torque limits are
    /// `limits.torque_limit_nm`.
    pub mpc: MpcSettings,
    /// The projected PI that replaces an MPC move whose solve is late or
    /// unusable (at that MPC row's Ts, kept aligned to the MPC's plan);
    /// no feed-forward.
    pub fallback_pi: PiSettings,
    /// The controller rows by name (`[tracking.rows.NAME]`); `gateway run`
    /// and `gateway compare` run [`DEFAULT_ROWS`] in that order, `gateway
    /// track --controller NAME` one of them, `gateway tune` its candidates.
    pub rows: std::collections::BTreeMap<String, RowConfig>,
}

/// The rows `gateway run` and `gateway compare` run, in order: the MPC at
/// the paper's Ts, the MPC at a faster rate, the projected and the raw PI at
/// the SYNC rate with feed-forward, the paper-literal projected PI.
pub const DEFAULT_ROWS: [&str; 5] = [
    "mpc",
    "mpc_fast",
    "pi_projected",
    "pi_raw",
    "pi_projected_ts20",
];

/// The control law of a row.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Law {
    /// The square-root MPC with torque limits (paper §4.3).
    Mpc,
    /// Decentralised PI with the reducing projection, eq. (9) (paper §4.2).
    PiProjected,
    /// Decentralised PI without projection.
    PiRaw,
}

/// The feed-forward of a PI row.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum FeedforwardSetting {
    /// None (the paper's PI).
    #[default]
    None,
    /// The nominal model's inverse dynamics along the path, reduced to leg
    /// torques by eq. (9) ([`control::Feedforward::Model`]).
    Model,
}

/// One controller row of the tracking stage.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RowConfig {
    /// `mpc`, `pi_projected` or `pi_raw`.
    pub law: Law,
    /// The row's sample time Ts, µs: an integer multiple of
    /// `bus.sync_period_us`; the move is held between (zero-order hold).
    pub sample_period_us: u32,
    /// MPC rows: the horizon N, periods (N·Ts is the preview).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub horizon: Option<usize>,
    /// MPC rows: Δu weights replacing `tracking.mpc.qdu`, 1/(N·m)².
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub qdu: Option<[f64; 4]>,
    /// MPC rows: position-error weights replacing `tracking.mpc.qy`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub qy: Option<[f64; 3]>,
    /// MPC rows: velocity-error weights replacing `tracking.mpc.qv`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub qv: Option<[f64; 3]>,
    /// MPC rows: disturbance estimate gain per period replacing
    /// `tracking.mpc.disturbance_gain`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub disturbance_gain: Option<f64>,
    /// PI rows: proportional gain, N·m per m of leg error.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub kp_nm_per_m: Option<f64>,
    /// PI rows: integral gain, N·m per m·s.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub ki_nm_per_m_s: Option<f64>,
    /// PI rows: velocity-error gain, N·m per m/s.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub kd_nm_s_per_m: Option<f64>,
    /// PI rows: bound of each integrator, N·m.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub integrator_limit_nm: Option<f64>,
    /// PI rows: feed-forward from the path (`none` or `model`).
    #[serde(default)]
    pub feedforward: FeedforwardSetting,
}

impl RowConfig {
    /// The row's Ts.
    pub fn sample_period(&self) -> Duration {
        Duration::from_micros(u64::from(self.sample_period_us))
    }

    /// SYNC cycles per control period (Ts / SYNC period); 0 if not an integer
    /// multiple (refused by validation).
    pub fn cycles_per_period(&self, sync_period_us: u32) -> u32 {
        if sync_period_us == 0 || !self.sample_period_us.is_multiple_of(sync_period_us) {
            0
        } else {
            self.sample_period_us / sync_period_us
        }
    }

    /// A PI row's configuration with torque limit `torque_limit_nm` (absent
    /// gains as 0: validation refuses a PI row without them).
    pub fn pi_config(&self, torque_limit_nm: f64) -> control::PiConfig {
        control::PiConfig {
            kp_nm_per_m: self.kp_nm_per_m.unwrap_or(0.0),
            ki_nm_per_m_s: self.ki_nm_per_m_s.unwrap_or(0.0),
            kd_nm_s_per_m: self.kd_nm_s_per_m.unwrap_or(0.0),
            ts: self.sample_period(),
            torque_limit_nm,
            integrator_limit_nm: self.integrator_limit_nm.unwrap_or(0.0),
            projection: if self.law == Law::PiRaw {
                control::Projection::Raw
            } else {
                control::Projection::Reduced
            },
            feedforward: match self.feedforward {
                FeedforwardSetting::None => control::Feedforward::None,
                FeedforwardSetting::Model => control::Feedforward::Model,
            },
        }
    }
}

/// Velocity profile limits of a path (control::ProfileLimits).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PathProfileConfig {
    /// Tangential acceleration limit, m/s².
    pub accel_m_per_s2: f64,
    /// Tangential jerk limit, m/s³.
    pub jerk_m_per_s3: f64,
    /// Rest at each stop, s.
    pub dwell_s: f64,
}

/// MPC weights (control::MpcConfig without Ts, the horizon — both per row —
/// and the torque limits).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MpcSettings {
    /// Qy (eq. 11): x, y in 1/m², φ in 1/rad².
    pub qy: [f64; 3],
    /// Velocity-error weights: ẋ, ẏ in s²/m², φ̇ in s²/rad².
    pub qv: [f64; 3],
    /// Qu (eq. 11), 1/(N·m)², positive.
    pub qu: [f64; 4],
    /// Δu weights, 1/(N·m)².
    pub qdu: [f64; 4],
    /// Active-set iteration limit.
    pub max_iterations: u32,
    /// Disturbance estimate gain per period, [0, 1].
    pub disturbance_gain: f64,
    /// Bound of the disturbance estimate, m/s², rad/s².
    pub disturbance_limit: f64,
    /// Coulomb friction along the horizon from the reference velocities.
    pub friction_preview: bool,
}

/// PI settings (control::PiConfig without Ts, the torque limit and the projection).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PiSettings {
    /// Proportional gain, N·m per m of leg error.
    pub kp_nm_per_m: f64,
    /// Integral gain, N·m per m·s.
    pub ki_nm_per_m_s: f64,
    /// Velocity-error gain, N·m per m/s.
    pub kd_nm_s_per_m: f64,
    /// Bound of each integrator, N·m.
    pub integrator_limit_nm: f64,
}

impl TrackingConfig {
    /// The velocity profile limits of G-code paths.
    pub fn profile_limits(&self) -> control::ProfileLimits {
        control::ProfileLimits {
            accel_m_per_s2: self.path.accel_m_per_s2,
            jerk_m_per_s3: self.path.jerk_m_per_s3,
            dwell: Duration::from_secs_f64(self.path.dwell_s.max(0.0)),
            ..control::ProfileLimits::default()
        }
    }

    /// The MPC's configuration of MPC row `row` (its Ts, horizon and
    /// overrides over `tracking.mpc`) with torque limit `torque_limit_nm`.
    pub fn mpc_config(&self, row: &RowConfig, torque_limit_nm: f64) -> control::MpcConfig {
        let m = &self.mpc;
        control::MpcConfig {
            horizon: row.horizon.unwrap_or(0),
            ts: row.sample_period(),
            qy: row.qy.unwrap_or(m.qy),
            qv: row.qv.unwrap_or(m.qv),
            qu: m.qu,
            qdu: row.qdu.unwrap_or(m.qdu),
            torque_limit_nm: [torque_limit_nm; DRIVES],
            max_iterations: m.max_iterations,
            disturbance_gain: row.disturbance_gain.unwrap_or(m.disturbance_gain),
            disturbance_limit: m.disturbance_limit,
            friction_preview: m.friction_preview,
        }
    }

    /// The MPC fallback's projected PI at `ts` with torque limit `torque_limit_nm`.
    pub fn fallback_pi_config(&self, ts: Duration, torque_limit_nm: f64) -> control::PiConfig {
        let p = &self.fallback_pi;
        control::PiConfig {
            kp_nm_per_m: p.kp_nm_per_m,
            ki_nm_per_m_s: p.ki_nm_per_m_s,
            kd_nm_s_per_m: p.kd_nm_s_per_m,
            ts,
            torque_limit_nm,
            integrator_limit_nm: p.integrator_limit_nm,
            projection: control::Projection::Reduced,
            feedforward: control::Feedforward::None,
        }
    }

    /// The row called `name`.
    pub fn row(&self, name: &str) -> Option<&RowConfig> {
        self.rows.get(name)
    }

    /// Checks row `name` (errors name `tracking.rows.NAME.FIELD`): Ts a
    /// positive multiple of the SYNC period; an MPC row has a horizon and no
    /// PI gains or feed-forward; a PI row has its gains and no horizon; the
    /// controllers build with the model.
    fn check_row(
        &self,
        name: &str,
        row: &RowConfig,
        sync_period_us: u32,
        model: &robot::Mechanism,
        torque_limit_nm: f64,
    ) -> Result<(), (String, String)> {
        let at = |f: &str| format!("tracking.rows.{name}.{f}");
        let err = |f: &str, m: String| Err((at(f), m));
        if row.sample_period_us == 0 || row.cycles_per_period(sync_period_us) == 0 {
            return err(
                "sample_period_us",
                format!(
                    "expected a positive integer multiple of bus.sync_period_us ({sync_period_us} µs), got {}",
                    row.sample_period_us
                ),
            );
        }
        let gains = [
            ("kp_nm_per_m", row.kp_nm_per_m),
            ("ki_nm_per_m_s", row.ki_nm_per_m_s),
            ("kd_nm_s_per_m", row.kd_nm_s_per_m),
            ("integrator_limit_nm", row.integrator_limit_nm),
        ];
        match row.law {
            Law::Mpc => {
                if let Some((f, _)) = gains.iter().find(|(_, v)| v.is_some()) {
                    return err(
                        f,
                        "only PI rows take gains (the MPC's weights are tracking.mpc)".into(),
                    );
                }
                if row.feedforward != FeedforwardSetting::None {
                    return err(
                        "feedforward",
                        "only PI rows take a feed-forward (the MPC predicts with its model)".into(),
                    );
                }
                if row.horizon.is_none_or(|n| n == 0) {
                    return err(
                        "horizon",
                        "an MPC row needs its horizon N ≥ 1 (periods)".into(),
                    );
                };
                control::Mpc::new(model.clone(), self.mpc_config(row, torque_limit_nm))
                    .map_err(|e| (format!("tracking.rows.{name}"), e.to_string()))?;
            }
            Law::PiProjected | Law::PiRaw => {
                for (f, set) in [
                    ("horizon", row.horizon.is_some()),
                    ("qdu", row.qdu.is_some()),
                    ("qy", row.qy.is_some()),
                    ("qv", row.qv.is_some()),
                    ("disturbance_gain", row.disturbance_gain.is_some()),
                ] {
                    if set {
                        return err(f, "only MPC rows take it".into());
                    }
                }
                for (f, v) in gains {
                    match v {
                        None => return err(f, "a PI row needs it".into()),
                        Some(v) if !(v.is_finite() && v >= 0.0) => {
                            return err(f, "expected a finite number ≥ 0".into());
                        }
                        _ => {}
                    }
                }
                control::PiController::new(model.clone(), row.pi_config(torque_limit_nm))
                    .map_err(|e| (at("kp_nm_per_m"), e.to_string()))?;
            }
        }
        Ok(())
    }
}

/// One drive's mechanical calibration data (paper §3.1): the physical leg
/// length at its reference index pulse, as the fitter measured it. The
/// reference index pulse is the first index pulse met when shortening the leg
/// across its homing mark's edge from the mark's "1" side (drive-sim
/// `sensor::reference_index_length_m`).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CalibrationDatum {
    /// Node-ID of the drive.
    pub node: NodeId,
    /// Leg length at the reference index pulse, m.
    pub reference_index_length_m: f64,
}

/// Unit conversions at the gateway's edge.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Units {
    /// Leg travel per encoder count, m (lead / counts per revolution).
    pub m_per_count: f64,
    /// Encoder counts per motor revolution.
    pub counts_per_rev: u32,
    /// Screw lead, m.
    pub lead_m: f64,
    /// Rated torque: 1000 ‰ in 0x6071, N·m.
    pub rated_torque_nm: f64,
}

impl Units {
    /// N·m → 0x6071 target torque in ‰ of rated torque, saturated to i16.
    pub fn torque_permille(&self, torque_nm: f64) -> i16 {
        let v = (torque_nm / self.rated_torque_nm * 1000.0).round();
        if v.is_finite() {
            v.clamp(f64::from(i16::MIN), f64::from(i16::MAX)) as i16
        } else {
            0
        }
    }
}

/// A configuration that could not be loaded.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    /// The file could not be read.
    #[error("{file}: cannot read: {source}")]
    Read {
        /// The file.
        file: PathBuf,
        /// Why.
        source: std::io::Error,
    },
    /// The file is not TOML.
    #[error("{file}: not valid TOML: {message}")]
    Syntax {
        /// The file.
        file: PathBuf,
        /// The parser's message.
        message: String,
    },
    /// A field is unknown, missing, of the wrong type or out of range.
    #[error("{file}: field `{field}`: {message}")]
    Field {
        /// The file.
        file: PathBuf,
        /// Dotted path of the field.
        field: String,
        /// What was wrong and what was expected.
        message: String,
    },
}

impl ConfigError {
    /// The dotted path of the offending field, if any.
    pub fn field(&self) -> Option<&str> {
        match self {
            ConfigError::Field { field, .. } => Some(field),
            _ => None,
        }
    }
}

impl Config {
    /// Load `path`, or the built-in default when `None`.
    pub fn load(path: Option<&Path>) -> Result<Config, ConfigError> {
        match path {
            None => Config::parse(DEFAULT_TOML, Path::new("<built-in gateway default.toml>")),
            Some(p) => {
                let text = std::fs::read_to_string(p).map_err(|source| ConfigError::Read {
                    file: p.to_owned(),
                    source,
                })?;
                Config::parse(&text, p)
            }
        }
    }

    /// Parse and validate TOML text; `file` names it in errors.
    pub fn parse(text: &str, file: &Path) -> Result<Config, ConfigError> {
        let mut cfg: Config = parse_toml(text, file)?;
        exact_arrays(text, &cfg, file)?;
        cfg.validate(file)?;
        cfg.load_drive_dictionaries(file)?;
        cfg.identification
            .online
            .check()
            .map_err(|(f, message)| ConfigError::Field {
                file: file.to_owned(),
                field: format!("identification.online.{f}"),
                message,
            })?;
        if let Some(p) = &cfg.identification.online.persist {
            cfg.identification.online.persist = Some(crate::dictionary::eds_path(file, p));
        }
        Ok(cfg)
    }

    /// Replace the mechanical calibration data by the table in `path`: a TOML
    /// file with `[[calibration_data]]` entries (node, reference_index_length_m).
    pub fn load_calibration_data(&mut self, path: &Path) -> Result<(), ConfigError> {
        #[derive(Deserialize)]
        #[serde(deny_unknown_fields)]
        struct Table {
            /// `[[calibration_data]]`, or `[[drives]]` as drive-sim writes it.
            #[serde(alias = "drives")]
            calibration_data: Vec<CalibrationDatum>,
        }
        let text = std::fs::read_to_string(path).map_err(|source| ConfigError::Read {
            file: path.to_owned(),
            source,
        })?;
        let t: Table = parse_toml(&text, path)?;
        self.calibration_data = t.calibration_data;
        self.check_calibration_data(path)
    }

    /// Every `[[drives]]` entry's `eds` read and its `sdo` init list
    /// resolved ([`crate::dictionary`]); errors name the field.
    fn load_drive_dictionaries(&mut self, file: &Path) -> Result<(), ConfigError> {
        let bad = |field: String, message: String| ConfigError::Field {
            file: file.to_owned(),
            field,
            message,
        };
        for (i, d) in self.drives.iter_mut().enumerate() {
            if let Some(eds) = &d.eds {
                let path = crate::dictionary::eds_path(file, eds);
                let parsed = crate::dictionary::load_eds(&path)
                    .map_err(|m| bad(format!("drives[{i}].eds"), m))?;
                d.dictionary = Some(std::sync::Arc::new(parsed));
            }
            d.init = crate::dictionary::resolve_init(&d.sdo, d.dictionary.as_deref())
                .map_err(|(f, m)| bad(format!("drives[{i}].{f}"), m))?;
        }
        Ok(())
    }

    /// Unit conversions of the nominal robot.
    pub fn units(&self) -> Units {
        let d = &self.robot.dynamics;
        let lead = self.robot.geometry.screw_lead_m;
        Units {
            m_per_count: lead / f64::from(d.encoder_counts_per_rev),
            counts_per_rev: d.encoder_counts_per_rev,
            lead_m: lead,
            rated_torque_nm: d.rated_torque_nm,
        }
    }

    /// The drive profile of leg `leg` (0-based, `bus.node_ids` order) and
    /// the index of its `[[drives]]` entry (`None`: the built-in simulated
    /// one); `leg` < [`DRIVES`].
    pub fn drive_profile(&self, leg: usize) -> (crate::profile::DriveProfile, Option<usize>) {
        let node = self.bus.node_ids[leg];
        match self.drives.iter().position(|d| d.node == node) {
            Some(i) => (self.drives[i].clone(), Some(i)),
            None => (
                crate::profile::DriveProfile::simulated(node, &self.robot),
                None,
            ),
        }
    }

    /// The unit conversions of leg `leg`: the model's, with the rated torque
    /// of its profile (bring-up sets it to the drive's 0x6076).
    pub fn node_units(&self, leg: usize) -> Units {
        let mut u = self.units();
        if let Some(t) = self.drive_profile(leg).0.rated_torque_nm {
            u.rated_torque_nm = t;
        }
        u
    }

    /// Record the rated torque bring-up read from leg `leg`'s 0x6076, so that
    /// [`Config::node_units`] scales 0x6071 / 0x6072 by it.
    pub fn set_rated_torque(&mut self, leg: usize, rated_torque_nm: f64) {
        let (mut p, at) = self.drive_profile(leg);
        p.rated_torque_nm = Some(rated_torque_nm);
        match at {
            Some(i) => self.drives[i] = p,
            None => self.drives.push(p),
        }
    }

    /// The communication cycle period, s.
    pub fn cycle_period_s(&self) -> f64 {
        f64::from(self.bus.sync_period_us) * 1e-6
    }

    /// The reference leg lengths per leg from the calibration data, m (NaN
    /// where a drive has no entry; [`Config::check_calibration_data`] refuses that).
    pub fn reference_lengths_m(&self) -> [f64; DRIVES] {
        std::array::from_fn(|i| {
            let node = self.bus.node_ids[i];
            self.calibration_data
                .iter()
                .find(|d| d.node == node)
                .map(|d| d.reference_index_length_m)
                .unwrap_or(f64::NAN)
        })
    }

    /// The bus-load budget of the configured cycle (BENCHMARKS.md): per SYNC
    /// period the SYNC (no counter), each drive's TPDO1 and RPDO1 with the
    /// gateway's mappings (synchronous, transmission type 1), and TPDO2:
    /// synchronous too, or event-driven at its fastest, once per inhibit time
    /// `bus.tpdo2_inhibit_us`; plus each drive's heartbeat every
    /// `bus.heartbeat_producer_ms`, at `bus.bitrate_bps`. Touch-probe SDO
    /// reads (a few frames per homing mark) and bring-up are not part of the
    /// cycle.
    pub fn bus_load(
        &self,
    ) -> Result<protocol::busload::CycleLoad, protocol::busload::BusLoadError> {
        use protocol::busload::{CycleTraffic, EventPdo, cycle_load, mapped_bytes};
        use protocol::process_data::{Rpdo1, Tpdo1, Tpdo2};
        let tpdo2 = mapped_bytes(&Tpdo2::MAPPING)?;
        let mut per_drive = vec![
            mapped_bytes(&Tpdo1::MAPPING)?,
            mapped_bytes(&Rpdo1::MAPPING)?,
        ];
        let mut events = Vec::new();
        if self.bus.tpdo2_event_driven() {
            events = vec![
                EventPdo {
                    data_bytes: tpdo2,
                    inhibit: self.bus.tpdo2_inhibit(),
                };
                DRIVES
            ];
        } else {
            per_drive.push(tpdo2);
        }
        let per_sync: Vec<u8> = (0..DRIVES).flat_map(|_| per_drive.clone()).collect();
        let mut heartbeats = vec![self.bus.heartbeat_producer(); DRIVES];
        if self.bus.master_heartbeat_ms > 0 {
            heartbeats.push(Duration::from_millis(u64::from(
                self.bus.master_heartbeat_ms,
            )));
        }
        cycle_load(
            &CycleTraffic {
                sync_period: self.bus.sync_period(),
                sync_data_bytes: 0,
                per_sync_data_bytes: &per_sync,
                heartbeat_periods: &heartbeats,
                event_pdos: &events,
            },
            self.bus.bitrate_bps,
        )
    }

    /// Log the bus-load budget before bring-up: a warning above
    /// [`BUS_LOAD_WARN`] (a configuration above [`BUS_LOAD_REFUSE`] does not
    /// load at all).
    pub fn log_bus_load(&self) {
        let Ok(l) = self.bus_load() else {
            return;
        };
        let text = bus_load_text(&l, &self.bus);
        if l.worst_case() > BUS_LOAD_WARN {
            tracing::warn!(
                "bus load {text}: above {:.0} %; little room for SDO, EMCY and retransmissions",
                BUS_LOAD_WARN * 100.0
            );
        } else {
            tracing::info!("bus load {text}");
        }
    }

    /// Every drive has exactly one finite calibration datum inside its stroke.
    pub fn check_calibration_data(&self, file: &Path) -> Result<(), ConfigError> {
        let bad = |message: String| ConfigError::Field {
            file: file.to_owned(),
            field: "calibration_data".to_owned(),
            message,
        };
        for (i, node) in self.bus.node_ids.iter().enumerate() {
            let n = self
                .calibration_data
                .iter()
                .filter(|d| d.node == *node)
                .count();
            if n != 1 {
                return Err(bad(format!(
                    "expected exactly one entry for node {node}, found {n}"
                )));
            }
            let l = self.reference_lengths_m()[i];
            let g = &self.robot.geometry;
            if !(l.is_finite() && l >= g.stroke_min_m[i] && l <= g.stroke_max_m[i]) {
                return Err(bad(format!(
                    "node {node}: reference_index_length_m {l} is not a leg length inside the stroke [{}, {}] m",
                    g.stroke_min_m[i], g.stroke_max_m[i]
                )));
            }
        }
        Ok(())
    }

    fn validate(&self, file: &Path) -> Result<(), ConfigError> {
        let bad = |field: &str, message: &str| ConfigError::Field {
            file: file.to_owned(),
            field: field.to_owned(),
            message: message.to_owned(),
        };
        self.robot
            .validate()
            .map_err(|e| bad(&format!("robot.{}", e.field()), &e.problem()))?;
        // A duration (a field in seconds, `_s`) must also be one the clocks
        // can hold: at most MAX_SECONDS.
        let seconds = |field: &str, v: f64| {
            if field.ends_with("_s") && v > MAX_SECONDS {
                Err(bad(
                    field,
                    &format!("expected at most {MAX_SECONDS:e} s (a day)"),
                ))
            } else {
                Ok(())
            }
        };
        let positive = |field: &str, v: f64| {
            if v.is_finite() && v > 0.0 {
                seconds(field, v)
            } else {
                Err(bad(field, "expected a finite number > 0"))
            }
        };
        let non_neg = |field: &str, v: f64| {
            if v.is_finite() && v >= 0.0 {
                seconds(field, v)
            } else {
                Err(bad(field, "expected a finite number ≥ 0"))
            }
        };
        // Each is in 1..=127 (NodeId's deserializer); they must differ.
        let mut ids = self.bus.node_ids;
        ids.sort_unstable();
        if ids.windows(2).any(|w| w[0] == w[1]) {
            return Err(bad(
                "bus.node_ids",
                "expected four distinct node-IDs in 1..=127",
            ));
        }
        if self.bus.sync_period_us < 500 {
            return Err(bad("bus.sync_period_us", "expected at least 500 µs"));
        }
        if self.bus.heartbeat_producer_ms == 0 {
            return Err(bad("bus.heartbeat_producer_ms", "expected at least 1 ms"));
        }
        if u64::from(self.bus.heartbeat_timeout_ms) <= u64::from(self.bus.heartbeat_producer_ms)
            || self.bus.heartbeat_timeout_ms > u32::from(u16::MAX)
        {
            return Err(bad(
                "bus.heartbeat_timeout_ms",
                "expected more than bus.heartbeat_producer_ms and at most 65535 ms",
            ));
        }
        if self.bus.rpdo_event_timer_ms != 0
            && u64::from(self.bus.rpdo_event_timer_ms) <= self.bus.tpdo_timeout_ms
        {
            return Err(bad(
                "bus.rpdo_event_timer_ms",
                "expected 0 (off) or more than bus.tpdo_timeout_ms",
            ));
        }
        if self.bus.tpdo_timeout_ms == 0 {
            return Err(bad("bus.tpdo_timeout_ms", "expected at least 1 ms"));
        }
        if self.bus.tpdo_grace_ms == 0 || self.bus.tpdo_grace_ms > self.bus.tpdo_timeout_ms {
            return Err(bad(
                "bus.tpdo_grace_ms",
                "expected at least 1 ms and at most bus.tpdo_timeout_ms",
            ));
        }
        if !(1..=127).contains(&self.bus.master_node_id)
            || self
                .bus
                .node_ids
                .iter()
                .any(|n| n.get() == self.bus.master_node_id)
        {
            return Err(bad(
                "bus.master_node_id",
                "expected a node-ID in 1..=127 that is none of bus.node_ids",
            ));
        }
        if self.bus.master_heartbeat_ms != 0
            && self.bus.master_heartbeat_consumer_ms <= self.bus.master_heartbeat_ms
        {
            return Err(bad(
                "bus.master_heartbeat_consumer_ms",
                "expected more than bus.master_heartbeat_ms",
            ));
        }
        match self.bus.tpdo2_transmission_type {
            1 | 254 | 255 => {}
            _ => {
                return Err(bad(
                    "bus.tpdo2_transmission_type",
                    "expected 1 (every SYNC), 254 or 255 (event-driven)",
                ));
            }
        }
        if self.bus.tpdo2_event_driven() {
            let us = self.bus.tpdo2_inhibit_us;
            if us == 0 || !us.is_multiple_of(100) || us / 100 > u32::from(u16::MAX) {
                return Err(bad(
                    "bus.tpdo2_inhibit_us",
                    "expected a multiple of 100 µs in 100..=6553500 (0x1801:3 counts 100 µs; \
                     an event-driven TPDO2 needs one to bound its bus load)",
                ));
            }
            let timer_us = u64::from(self.bus.tpdo2_event_timer_ms) * 1000;
            if timer_us < u64::from(us) {
                return Err(bad(
                    "bus.tpdo2_event_timer_ms",
                    "expected at least bus.tpdo2_inhibit_us: the event timer refreshes an \
                     unchanged TPDO2, which tells the gateway its held values are current",
                ));
            }
        }
        if !(10_000..=1_000_000).contains(&self.bus.bitrate_bps) {
            return Err(bad(
                "bus.bitrate_bps",
                "expected a classic CAN bit rate in 10000..=1000000 bit/s",
            ));
        }
        let load = self
            .bus_load()
            .map_err(|e| bad("bus", &format!("bus load not computable: {e}")))?;
        if load.worst_case() > BUS_LOAD_REFUSE {
            let text = bus_load_text(&load, &self.bus);
            // The shortest period within the limit: bits/T + heartbeats and
            // event PDOs ≤ 90 % of the rate.
            let heartbeat_bits_per_s = load.bits_per_s_worst_case
                - f64::from(load.sync_cycle_bits_worst_case) * 1e6
                    / f64::from(self.bus.sync_period_us);
            let room = BUS_LOAD_REFUSE * f64::from(self.bus.bitrate_bps) - heartbeat_bits_per_s;
            let hint = if room > 0.0 {
                format!(
                    "a bus.sync_period_us of at least {:.0} µs",
                    (f64::from(load.sync_cycle_bits_worst_case) * 1e6 / room).ceil()
                )
            } else {
                "longer heartbeat periods".to_owned()
            };
            return Err(bad(
                "bus.sync_period_us",
                &format!(
                    "the configured cycle needs {text}; at most {:.0} % is accepted: \
                     raise bus.bitrate_bps or choose {hint}",
                    BUS_LOAD_REFUSE * 100.0
                ),
            ));
        }
        for (f, v) in [
            ("bus.boot_attempts", self.bus.boot_attempts),
            ("bus.sdo_attempts", self.bus.sdo_attempts),
        ] {
            if v == 0 {
                return Err(bad(f, "expected at least 1"));
            }
        }
        for (f, v) in [
            ("bus.boot_timeout_ms", self.bus.boot_timeout_ms),
            ("bus.sdo_timeout_ms", self.bus.sdo_timeout_ms),
            ("bus.store_timeout_ms", self.bus.store_timeout_ms),
            ("bus.enable_timeout_ms", self.bus.enable_timeout_ms),
            ("bus.tpdo_timeout_ms", self.bus.tpdo_timeout_ms),
        ] {
            if v == 0 || v as f64 > MAX_SECONDS * 1e3 {
                return Err(bad(
                    f,
                    &format!("expected 1 ms to {:e} ms", MAX_SECONDS * 1e3),
                ));
            }
        }
        if self.bus.store_timeout_ms < self.bus.sdo_timeout_ms {
            return Err(bad(
                "bus.store_timeout_ms",
                "expected at least bus.sdo_timeout_ms (a save answers no sooner than an \
                 ordinary SDO exchange)",
            ));
        }
        positive("limits.torque_limit_nm", self.limits.torque_limit_nm)?;
        if self.limits.torque_limit_nm > self.robot.dynamics.peak_torque_nm {
            return Err(bad(
                "limits.torque_limit_nm",
                "expected at most robot.dynamics.peak_torque_nm",
            ));
        }
        positive(
            "limits.speed_limit_m_per_s",
            self.limits.speed_limit_m_per_s,
        )?;
        let h = &self.homing;
        positive("homing.speed_m_per_s", h.speed_m_per_s)?;
        if !(h.stall_time_s.is_finite() && h.stall_time_s >= 0.0) {
            return Err(bad(
                "homing.stall_time_s",
                "expected a finite number of seconds, 0 or more (0: off)",
            ));
        }
        seconds("homing.stall_time_s", h.stall_time_s)?;
        if !(h.settle_timeout_s.is_finite() && h.settle_timeout_s >= 0.0) {
            return Err(bad(
                "homing.settle_timeout_s",
                "expected a finite number of seconds, 0 or more (0: off)",
            ));
        }
        seconds("homing.settle_timeout_s", h.settle_timeout_s)?;
        if h.settle_timeout_s > 0.0 && h.settle_timeout_s <= h.settle_time_s {
            return Err(bad(
                "homing.settle_timeout_s",
                "expected more than homing.settle_time_s (or 0: off)",
            ));
        }
        positive("homing.stall_speed_m_per_s", h.stall_speed_m_per_s)?;
        if h.stall_time_s > 0.0 && h.stall_speed_m_per_s >= 0.5 * h.speed_m_per_s {
            return Err(bad(
                "homing.stall_speed_m_per_s",
                "expected less than half of homing.speed_m_per_s",
            ));
        }
        if h.speed_m_per_s >= self.limits.speed_limit_m_per_s {
            return Err(bad(
                "homing.speed_m_per_s",
                "expected below limits.speed_limit_m_per_s",
            ));
        }
        positive("homing.acceleration_m_per_s2", h.acceleration_m_per_s2)?;
        velocity_gains("homing.velocity", &h.velocity, &bad)?;
        non_neg("homing.friction_feedforward_nm", h.friction_feedforward_nm)?;
        if h.friction_feedforward_nm > h.velocity.torque_cap_nm {
            return Err(bad(
                "homing.friction_feedforward_nm",
                "expected at most homing.velocity.torque_cap_nm (the seekers' limited effort)",
            ));
        }
        position_gains("homing.hold", &h.hold, &bad)?;
        if h.hold.integrator_limit_nm >= h.velocity.torque_cap_nm {
            return Err(bad(
                "homing.hold.integrator_limit_nm",
                "expected below homing.velocity.torque_cap_nm (a hold must not stop the seekers)",
            ));
        }
        positive("homing.settle_speed_m_per_s", h.settle_speed_m_per_s)?;
        positive("homing.settle_time_s", h.settle_time_s)?;
        non_neg("homing.observe_s", h.observe_s)?;
        positive("homing.timeout_s", h.timeout_s)?;
        let c = &self.calibration;
        positive(
            "calibration.approach_speed_m_per_s",
            c.approach_speed_m_per_s,
        )?;
        positive("calibration.index_speed_m_per_s", c.index_speed_m_per_s)?;
        velocity_gains("calibration.approach_velocity", &c.approach_velocity, &bad)?;
        positive("calibration.margin_m", c.margin_m)?;
        non_neg("calibration.extra_travel_m", c.extra_travel_m)?;
        positive("calibration.step_timeout_s", c.step_timeout_s)?;
        position_gains("calibration.tracking", &c.tracking, &bad)?;
        let v = &self.verification;
        positive("verification.move_speed_m_per_s", v.move_speed_m_per_s)?;
        positive("verification.speed_factor", v.speed_factor)?;
        positive("verification.settle_s", v.settle_s)?;
        positive("verification.settle_speed_m_per_s", v.settle_speed_m_per_s)?;
        positive(
            "verification.final_tolerance_counts",
            v.final_tolerance_counts,
        )?;
        positive(
            "verification.max_inconsistency_counts",
            v.max_inconsistency_counts,
        )?;
        positive("verification.timeout_s", v.timeout_s)?;
        position_gains("verification.tracking", &v.tracking, &bad)?;
        let id = &self.identification;
        positive("identification.move_speed_m_per_s", id.move_speed_m_per_s)?;
        if id.move_speed_m_per_s >= self.limits.speed_limit_m_per_s {
            return Err(bad(
                "identification.move_speed_m_per_s",
                "expected below limits.speed_limit_m_per_s",
            ));
        }
        positive("identification.settle_s", id.settle_s)?;
        positive(
            "identification.settle_speed_m_per_s",
            id.settle_speed_m_per_s,
        )?;
        positive("identification.sample_s", id.sample_s)?;
        positive("identification.timeout_s", id.timeout_s)?;
        if !(16..=200).contains(&id.poses) {
            return Err(bad(
                "identification.poses",
                "expected 16..=200 excitation poses (at least one more than the identified parameters)",
            ));
        }
        if !(id.workspace_fraction > 0.0 && id.workspace_fraction <= 1.0) {
            return Err(bad(
                "identification.workspace_fraction",
                "expected a number in (0, 1]",
            ));
        }
        position_gains("identification.tracking", &id.tracking, &bad)?;
        let t = &self.tracking;
        if !(t.fallback_budget_share.is_finite()
            && t.fallback_budget_share > 0.0
            && t.fallback_budget_share <= 1.0)
        {
            return Err(bad(
                "tracking.fallback_budget_share",
                "expected a share of Ts in (0, 1]",
            ));
        }
        positive("tracking.move_speed_m_per_s", t.move_speed_m_per_s)?;
        positive("tracking.settle_s", t.settle_s)?;
        positive("tracking.settle_speed_m_per_s", t.settle_speed_m_per_s)?;
        positive("tracking.settle_tolerance_m", t.settle_tolerance_m)?;
        positive("tracking.timeout_s", t.timeout_s)?;
        positive("tracking.speed_limit_m_per_s", t.speed_limit_m_per_s)?;
        non_neg("tracking.workspace_margin_m", t.workspace_margin_m)?;
        non_neg(
            "tracking.workspace_margin_phi_rad",
            t.workspace_margin_phi_rad,
        )?;
        position_gains("tracking.hold", &t.hold, &bad)?;
        positive("tracking.path.accel_m_per_s2", t.path.accel_m_per_s2)?;
        positive("tracking.path.jerk_m_per_s3", t.path.jerk_m_per_s3)?;
        non_neg("tracking.path.dwell_s", t.path.dwell_s)?;
        non_neg("tracking.row_abort_error_m", t.row_abort_error_m)?;
        let model =
            robot::Mechanism::new(self.robot.clone()).map_err(|e| bad("robot", &e.to_string()))?;
        let lim = self.limits.torque_limit_nm;
        let fb = &t.fallback_pi;
        for (f, v) in [
            ("tracking.fallback_pi.kp_nm_per_m", fb.kp_nm_per_m),
            ("tracking.fallback_pi.ki_nm_per_m_s", fb.ki_nm_per_m_s),
            ("tracking.fallback_pi.kd_nm_s_per_m", fb.kd_nm_s_per_m),
            (
                "tracking.fallback_pi.integrator_limit_nm",
                fb.integrator_limit_nm,
            ),
        ] {
            non_neg(f, v)?;
        }
        for name in DEFAULT_ROWS {
            if !t.rows.contains_key(name) {
                return Err(bad(
                    &format!("tracking.rows.{name}"),
                    &format!(
                        "missing: the rows {} must be configured",
                        DEFAULT_ROWS.join(", ")
                    ),
                ));
            }
        }
        for (name, row) in &t.rows {
            t.check_row(name, row, self.bus.sync_period_us, &model, lim)
                .map_err(|(f, m)| bad(&f, &m))?;
        }
        if !self.calibration_data.is_empty() {
            self.check_calibration_data(file)?;
        }
        let leg_speed = self
            .limits
            .speed_limit_m_per_s
            .max(self.tracking.speed_limit_m_per_s);
        for (i, d) in self.drives.iter().enumerate() {
            let at = format!("drives[{i}]");
            if !self.bus.node_ids.contains(&d.node) {
                return Err(bad(
                    &format!("{at}.node"),
                    &format!(
                        "node {} is not one of bus.node_ids {:?}",
                        d.node, self.bus.node_ids
                    ),
                ));
            }
            if self.drives[..i].iter().any(|e| e.node == d.node) {
                return Err(bad(
                    &format!("{at}.node"),
                    &format!("a second profile for node {}", d.node),
                ));
            }
            d.validate(&at, &self.robot, self.limits.torque_limit_nm, leg_speed)
                .map_err(|(f, m)| bad(&f, &m))?;
        }
        Ok(())
    }
}

/// The longest duration a configuration may give, s: one day. Longer ones
/// are typing errors (and `1e300` s fits no clock).
pub const MAX_SECONDS: f64 = 86_400.0;

/// Fixed-length arrays must have exactly their length: serde fills an
/// `[f64; 3]` from the first three elements of a longer TOML array and
/// drops the rest without a word. Compares every array of the file with the
/// same array of the parsed configuration serialised back (where the file
/// has a key the serialised form lacks, e.g. an alias, nothing is compared).
fn exact_arrays(text: &str, cfg: &Config, file: &Path) -> Result<(), ConfigError> {
    let (Ok(input), Ok(back)) = (
        toml::from_str::<toml::Value>(text),
        toml::Value::try_from(cfg),
    ) else {
        return Ok(());
    };
    fn walk(a: &toml::Value, b: &toml::Value, at: &str) -> Option<(String, String)> {
        match (a, b) {
            (toml::Value::Table(x), toml::Value::Table(y)) => x.iter().find_map(|(k, v)| {
                let here = if at.is_empty() {
                    k.clone()
                } else {
                    format!("{at}.{k}")
                };
                y.get(k).and_then(|w| walk(v, w, &here))
            }),
            (toml::Value::Array(x), toml::Value::Array(y)) => {
                if x.len() != y.len() {
                    return Some((
                        at.to_owned(),
                        format!("expected exactly {} elements, got {}", y.len(), x.len()),
                    ));
                }
                x.iter()
                    .zip(y)
                    .enumerate()
                    .find_map(|(i, (v, w))| walk(v, w, &format!("{at}[{i}]")))
            }
            _ => None,
        }
    }
    match walk(&input, &back, "") {
        Some((field, message)) => Err(ConfigError::Field {
            file: file.to_owned(),
            field,
            message,
        }),
        None => Ok(()),
    }
}

fn velocity_gains(
    at: &str,
    g: &VelocityGains,
    bad: &dyn Fn(&str, &str) -> ConfigError,
) -> Result<(), ConfigError> {
    for (name, v) in [
        ("kp_nm_per_m_per_s", g.kp_nm_per_m_per_s),
        ("ki_nm_per_m", g.ki_nm_per_m),
        ("torque_cap_nm", g.torque_cap_nm),
    ] {
        if !(v.is_finite() && v >= 0.0) {
            return Err(bad(&format!("{at}.{name}"), "expected a finite number ≥ 0"));
        }
    }
    Ok(())
}

fn position_gains(
    at: &str,
    g: &PositionGains,
    bad: &dyn Fn(&str, &str) -> ConfigError,
) -> Result<(), ConfigError> {
    for (name, v) in [
        ("kp_nm_per_m", g.kp_nm_per_m),
        ("ki_nm_per_m_s", g.ki_nm_per_m_s),
        ("kd_nm_per_m_per_s", g.kd_nm_per_m_per_s),
        ("integrator_limit_nm", g.integrator_limit_nm),
        ("torque_cap_nm", g.torque_cap_nm),
    ] {
        if !(v.is_finite() && v >= 0.0) {
            return Err(bad(&format!("{at}.{name}"), "expected a finite number ≥ 0"));
        }
    }
    Ok(())
}

fn parse_toml<T: for<'de> Deserialize<'de>>(text: &str, file: &Path) -> Result<T, ConfigError> {
    let de = toml::Deserializer::parse(text).map_err(|e| ConfigError::Syntax {
        file: file.to_owned(),
        message: one_line(&e.to_string()),
    })?;
    serde_path_to_error::deserialize(de).map_err(|e| {
        let mut field = e.path().to_string();
        let message = one_line(&e.inner().to_string());
        let named = message.contains("unknown field") || message.contains("missing field");
        if let Some(name) = backticked(&message).filter(|_| named) {
            field = if field == "." || field.is_empty() {
                name.to_owned()
            } else if field == name || field.ends_with(&format!(".{name}")) {
                field
            } else {
                format!("{field}.{name}")
            };
        }
        ConfigError::Field {
            file: file.to_owned(),
            field,
            message,
        }
    })
}

fn one_line(s: &str) -> String {
    s.lines()
        .map(str::trim)
        .filter(|l| !l.is_empty())
        .collect::<Vec<_>>()
        .join(" ")
}

fn backticked(s: &str) -> Option<&str> {
    let at = s
        .find("unknown field")
        .or_else(|| s.find("missing field"))
        .unwrap_or(0);
    let s = &s[at..];
    let start = s.find('`')? + 1;
    let end = s[start..].find('`')? + start;
    Some(&s[start..end])
}

/// The numbers of a bus-load budget, for messages.
fn bus_load_text(l: &protocol::busload::CycleLoad, bus: &BusConfig) -> String {
    let events = if l.event_frames_per_s > 0.0 {
        format!(
            ", plus event-driven PDOs at most {:.0} frames/s",
            l.event_frames_per_s
        )
    } else {
        String::new()
    };
    let master = if bus.master_heartbeat_ms > 0 {
        format!(" and the gateway's every {} ms", bus.master_heartbeat_ms)
    } else {
        String::new()
    };
    format!(
        "{:.1} % of {} kbit/s worst case ({:.1} % without stuff bits): {} frames of {} bits \
         (worst-case stuffing; {} unstuffed) per {} µs SYNC period{events}, plus {} heartbeats \
         every {} ms{master}",
        l.worst_case() * 100.0,
        l.bitrate_bps / 1000,
        l.unstuffed() * 100.0,
        l.frames_per_sync,
        l.sync_cycle_bits_worst_case,
        l.sync_cycle_bits_unstuffed,
        bus.sync_period_us,
        DRIVES,
        bus.heartbeat_producer_ms
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    fn parse(text: &str) -> Result<Config, ConfigError> {
        Config::parse(text, Path::new("gw.toml"))
    }

    #[test]
    fn default_loads_and_mirrors_the_robot_crate() {
        let c = parse(DEFAULT_TOML).unwrap();
        assert_eq!(c.robot, robot::RobotParams::default());
        assert!(c.calibration_data.is_empty());
        let u = c.units();
        assert!((u.m_per_count - 0.01 / 8192.0).abs() < 1e-18);
        assert_eq!(u.torque_permille(0.25), 250);
        assert_eq!(u.torque_permille(f64::NAN), 0);
        assert_eq!(u.torque_permille(1e9), i16::MAX);
    }

    #[test]
    fn the_reliability_fields_are_checked_against_each_other() {
        let with = |from: &str, to: &str| {
            assert!(DEFAULT_TOML.contains(from), "{from}");
            parse(&DEFAULT_TOML.replace(from, to))
        };
        let field = |r: Result<Config, ConfigError>| r.unwrap_err().field().map(str::to_owned);
        assert_eq!(
            field(with(
                "heartbeat_timeout_ms = 250",
                "heartbeat_timeout_ms = 100"
            )),
            Some("bus.heartbeat_timeout_ms".into()),
            "not more than the producer period"
        );
        assert_eq!(
            field(with(
                "heartbeat_timeout_ms = 250",
                "heartbeat_timeout_ms = 70000"
            )),
            Some("bus.heartbeat_timeout_ms".into()),
            "beyond the 16-bit consumer time"
        );
        assert_eq!(
            field(with("tpdo_grace_ms = 20", "tpdo_grace_ms = 300")),
            Some("bus.tpdo_grace_ms".into())
        );
        assert_eq!(
            field(with(
                "rpdo_event_timer_ms = 1000",
                "rpdo_event_timer_ms = 200"
            )),
            Some("bus.rpdo_event_timer_ms".into()),
            "the cycle may go tpdo_timeout_ms without an RPDO"
        );
        assert!(with("rpdo_event_timer_ms = 1000", "rpdo_event_timer_ms = 0").is_ok());
        for (value, why) in [
            (
                "tpdo2_transmission_type = 2",
                "every second SYNC: the cycle needs each",
            ),
            ("tpdo2_transmission_type = 0", "acyclic synchronous"),
        ] {
            assert_eq!(
                field(with("tpdo2_transmission_type = 255", value)),
                Some("bus.tpdo2_transmission_type".into()),
                "{why}"
            );
        }
        for value in [
            "tpdo2_inhibit_us = 0",
            "tpdo2_inhibit_us = 150",
            "tpdo2_inhibit_us = 7000000",
        ] {
            assert_eq!(
                field(with("tpdo2_inhibit_us = 10000", value)),
                Some("bus.tpdo2_inhibit_us".into()),
                "{value}"
            );
        }
        assert_eq!(
            field(with(
                "tpdo2_event_timer_ms = 100",
                "tpdo2_event_timer_ms = 5"
            )),
            Some("bus.tpdo2_event_timer_ms".into()),
            "an event timer shorter than the inhibit time"
        );
        assert_eq!(
            field(with(
                "tpdo2_event_timer_ms = 100",
                "tpdo2_event_timer_ms = 0"
            )),
            Some("bus.tpdo2_event_timer_ms".into()),
            "an event-driven TPDO2 needs its event timer"
        );
        // a synchronous TPDO2 ignores the event settings
        assert!(
            parse(
                &DEFAULT_TOML
                    .replace(
                        "tpdo2_transmission_type = 255",
                        "tpdo2_transmission_type = 1"
                    )
                    .replace("tpdo2_inhibit_us = 10000", "tpdo2_inhibit_us = 0")
            )
            .is_ok()
        );
        // the stall check is on by default
        assert!(DEFAULT_TOML.contains("\nstall_time_s = 1.0\n"));
        assert_eq!(
            field(with(
                "stall_speed_m_per_s = 0.002",
                "stall_speed_m_per_s = 0.015"
            )),
            Some("homing.stall_speed_m_per_s".into()),
            "a stall speed of half the homing speed or more is refused when the check is on"
        );
        let stall_off = DEFAULT_TOML.replace("stall_time_s = 1.0", "stall_time_s = 0.0");
        assert!(
            parse(&stall_off.replace("stall_speed_m_per_s = 0.002", "stall_speed_m_per_s = 0.015"))
                .is_ok(),
            "the stall speed does not matter while the check is off"
        );
        assert_eq!(
            field(with("stall_time_s = 1.0", "stall_time_s = -1.0")),
            Some("homing.stall_time_s".into())
        );
        assert_eq!(
            field(with("settle_timeout_s = 5.0", "settle_timeout_s = 0.2")),
            Some("homing.settle_timeout_s".into()),
            "not more than homing.settle_time_s"
        );
        assert_eq!(
            field(with("settle_timeout_s = 5.0", "settle_timeout_s = nan")),
            Some("homing.settle_timeout_s".into())
        );
        assert!(with("settle_timeout_s = 5.0", "settle_timeout_s = 0.0").is_ok());
        let c = with("max_missed_tpdo_cycles = 3", "max_missed_tpdo_cycles = 0").unwrap();
        assert_eq!(c.bus.max_missed_tpdo_cycles, 0);
    }

    #[test]
    fn what_config_check_accepts_every_command_can_use() {
        let field = |from: &str, to: &str| {
            assert!(DEFAULT_TOML.contains(from), "{from}");
            parse(&DEFAULT_TOML.replacen(from, to, 1))
                .unwrap_err()
                .field()
                .map(str::to_owned)
        };
        // Fixed-length arrays are exact (serde would drop the extra ones).
        assert_eq!(
            field("node_ids = [1, 2, 3, 4]", "node_ids = [1, 2, 3, 4, 5]"),
            Some("bus.node_ids".into())
        );
        // A node-ID outside 1..=127 names its element; equal ones the list.
        for bad in ["node_ids = [1, 2, 0, 4]", "node_ids = [1, 2, 128, 4]"] {
            let e = parse(&DEFAULT_TOML.replacen("node_ids = [1, 2, 3, 4]", bad, 1)).unwrap_err();
            assert_eq!(e.field(), Some("bus.node_ids[2]"), "{e}");
            assert!(e.to_string().contains("outside 1..=127"), "{e}");
        }
        assert_eq!(
            field("node_ids = [1, 2, 3, 4]", "node_ids = [1, 2, 3, 3]"),
            Some("bus.node_ids".into())
        );
        assert_eq!(
            field(
                "qu = [1.0, 1.0, 1.0, 1.0]",
                "qu = [1.0, 1.0, 1.0, 1.0, 1.0, 1.0]"
            ),
            Some("tracking.mpc.qu".into())
        );
        assert_eq!(
            field("[[0.5, 0.5], [-0.5, 0.5]", "[[0.5, 0.5, 0.1], [-0.5, 0.5]"),
            Some("robot.geometry.base_anchors_m[0]".into())
        );
        // Four coincident base anchors.
        assert_eq!(
            field(
                "base_anchors_m = [[0.5, 0.5], [-0.5, 0.5], [-0.5, -0.5], [0.5, -0.5]]",
                "base_anchors_m = [[0.5, 0.5], [0.5, 0.5], [0.5, 0.5], [0.5, 0.5]]"
            ),
            Some("robot.geometry.base_anchors_m".into())
        );
        // Durations a clock can hold (1e300 s panicked in the path profile).
        assert_eq!(
            field("dwell_s = 0.2", "dwell_s = 1e300"),
            Some("tracking.path.dwell_s".into())
        );
        assert_eq!(
            field("observe_s = 2.0", "observe_s = 1e300"),
            Some("homing.observe_s".into())
        );
        for t in [
            "boot_timeout_ms = 3000",
            "sdo_timeout_ms = 300",
            "store_timeout_ms = 5000",
            "enable_timeout_ms = 2000",
        ] {
            let f = t.split(' ').next().unwrap();
            assert_eq!(field(t, &format!("{f} = 0")), Some(format!("bus.{f}")));
        }
        // a save waited for less than an ordinary SDO answer
        assert_eq!(
            field("store_timeout_ms = 5000", "store_timeout_ms = 299"),
            Some("bus.store_timeout_ms".into())
        );
        assert_eq!(
            field(
                "friction_feedforward_nm = 0.035",
                "friction_feedforward_nm = 50.0"
            ),
            Some("homing.friction_feedforward_nm".into())
        );
        // The path profile of the accepted default builds.
        let c = parse(DEFAULT_TOML).unwrap();
        let _ = c.tracking.profile_limits();
    }

    #[test]
    fn unknown_missing_wrong_and_out_of_range_fields_are_named() {
        let e = parse(&DEFAULT_TOML.replace("[homing]", "[homing]\nwarp = 9")).unwrap_err();
        assert_eq!(e.field(), Some("homing.warp"), "{e}");
        assert!(
            e.to_string().starts_with("gw.toml: field `homing.warp`"),
            "{e}"
        );
        let text: String = DEFAULT_TOML
            .lines()
            .filter(|l| !l.starts_with("observe_s"))
            .collect::<Vec<_>>()
            .join("\n");
        let e = parse(&text).unwrap_err();
        assert_eq!(e.field(), Some("homing.observe_s"), "{e}");
        let e = parse(&DEFAULT_TOML.replace("sync_period_us = 2000", "sync_period_us = \"fast\""))
            .unwrap_err();
        assert_eq!(e.field(), Some("bus.sync_period_us"), "{e}");
        assert!(e.to_string().contains("expected"), "{e}");
        let e = parse(&DEFAULT_TOML.replace("speed_m_per_s = 0.02", "speed_m_per_s = -1.0"))
            .unwrap_err();
        assert_eq!(e.field(), Some("homing.speed_m_per_s"), "{e}");
        let e = parse("bus = [").unwrap_err();
        assert!(matches!(e, ConfigError::Syntax { .. }), "{e}");
    }

    #[test]
    fn tracking_rows_are_checked_and_errors_name_the_field() {
        let c = parse(DEFAULT_TOML).unwrap();
        let names: Vec<&str> = c.tracking.rows.keys().map(String::as_str).collect();
        for r in DEFAULT_ROWS {
            assert!(names.contains(&r), "{r}");
        }
        let row = |n: &str| c.tracking.row(n).unwrap();
        assert_eq!(row("mpc").cycles_per_period(c.bus.sync_period_us), 10);
        assert_eq!(row("mpc").sample_period(), Duration::from_millis(20));
        assert_eq!(row("mpc").horizon, Some(10));
        assert_eq!(row("mpc_fast").cycles_per_period(c.bus.sync_period_us), 2);
        assert_eq!(row("mpc_fast").horizon, Some(25));
        for r in ["pi_projected", "pi_raw"] {
            assert_eq!(row(r).cycles_per_period(c.bus.sync_period_us), 1, "{r}");
            assert_eq!(row(r).feedforward, FeedforwardSetting::Model, "{r}");
        }
        assert_eq!(row("pi_raw").law, Law::PiRaw);
        assert_eq!(
            row("pi_projected_ts20").sample_period(),
            Duration::from_millis(20)
        );
        assert_eq!(
            row("pi_projected_ts20").feedforward,
            FeedforwardSetting::None
        );
        assert_eq!(
            row("pi_projected").pi_config(1.0).feedforward,
            control::Feedforward::Model
        );
        // Each row's own table: the error names the row and the field.
        let in_row = |name: &str, from: &str, to: &str| {
            let head = format!("[tracking.rows.{name}]");
            let i = DEFAULT_TOML.find(&head).unwrap();
            let (a, b) = DEFAULT_TOML.split_at(i);
            let j = b.find(from).unwrap();
            parse(&format!("{a}{}{to}{}", &b[..j], &b[j + from.len()..]))
        };
        let e = in_row(
            "mpc_fast",
            "sample_period_us = 4000",
            "sample_period_us = 5000",
        )
        .unwrap_err();
        assert_eq!(
            e.field(),
            Some("tracking.rows.mpc_fast.sample_period_us"),
            "{e}"
        );
        assert!(
            e.to_string()
                .contains("multiple of bus.sync_period_us (2000 µs)"),
            "{e}"
        );
        let e = in_row("pi_raw", "sample_period_us = 2000", "sample_period_us = 0").unwrap_err();
        assert_eq!(
            e.field(),
            Some("tracking.rows.pi_raw.sample_period_us"),
            "{e}"
        );
        let e = in_row("mpc", "horizon = 10", "horizon = 0").unwrap_err();
        assert_eq!(e.field(), Some("tracking.rows.mpc.horizon"), "{e}");
        let e = in_row("mpc", "horizon = 10", "").unwrap_err();
        assert_eq!(e.field(), Some("tracking.rows.mpc.horizon"), "{e}");
        let e = in_row("mpc", "horizon = 10", "horizon = 10\nkp_nm_per_m = 1.0").unwrap_err();
        assert_eq!(e.field(), Some("tracking.rows.mpc.kp_nm_per_m"), "{e}");
        let e = in_row(
            "mpc",
            "horizon = 10",
            "horizon = 10\nfeedforward = \"model\"",
        )
        .unwrap_err();
        assert_eq!(e.field(), Some("tracking.rows.mpc.feedforward"), "{e}");
        let e = in_row("pi_projected", "kd_nm_s_per_m = ", "kd_nm_s_per_m = -").unwrap_err();
        assert_eq!(
            e.field(),
            Some("tracking.rows.pi_projected.kd_nm_s_per_m"),
            "{e}"
        );
        let e = in_row("pi_projected", "ki_nm_per_m_s = ", "# ki_nm_per_m_s = ").unwrap_err();
        assert_eq!(
            e.field(),
            Some("tracking.rows.pi_projected.ki_nm_per_m_s"),
            "{e}"
        );
        let e = in_row("pi_raw", "law = \"pi_raw\"", "law = \"lqr\"").unwrap_err();
        assert!(
            e.field().is_some_and(|f| f.starts_with("tracking.rows")),
            "{e}"
        );
        let e = in_row(
            "pi_raw",
            "feedforward = \"model\"",
            "feedforward = \"magic\"",
        )
        .unwrap_err();
        assert!(
            e.field().is_some_and(|f| f.starts_with("tracking.rows")),
            "{e}"
        );
        let e = in_row(
            "pi_raw",
            "law = \"pi_raw\"",
            "law = \"pi_raw\"\nhorizon = 3",
        )
        .unwrap_err();
        assert_eq!(e.field(), Some("tracking.rows.pi_raw.horizon"), "{e}");
        // A default row missing.
        let e =
            parse(&DEFAULT_TOML.replace("[tracking.rows.mpc_fast]", "[tracking.rows.mpc_quick]"))
                .unwrap_err();
        assert_eq!(e.field(), Some("tracking.rows.mpc_fast"), "{e}");
        // Extra rows are allowed and checked the same way.
        let c = parse(&format!(
            "{DEFAULT_TOML}\n[tracking.rows.slow]\nlaw = \"pi_raw\"\nsample_period_us = 10000\n\
             kp_nm_per_m = 1.0\nki_nm_per_m_s = 0.0\nkd_nm_s_per_m = 0.1\nintegrator_limit_nm = 1.0\n"
        ))
        .unwrap();
        assert_eq!(c.tracking.row("slow").unwrap().cycles_per_period(2000), 5);
        let e = parse(
            &DEFAULT_TOML.replace("fallback_budget_share = 0.5", "fallback_budget_share = 1.5"),
        )
        .unwrap_err();
        assert_eq!(e.field(), Some("tracking.fallback_budget_share"), "{e}");
        let e = parse(&DEFAULT_TOML.replace("row_abort_error_m = 0.0", "row_abort_error_m = -1.0"))
            .unwrap_err();
        assert_eq!(e.field(), Some("tracking.row_abort_error_m"), "{e}");
    }

    #[test]
    fn the_default_bus_load_is_below_the_warning() {
        let c = parse(DEFAULT_TOML).unwrap();
        assert_eq!(c.bus.bitrate_bps, 1_000_000);
        assert!(c.bus.tpdo2_event_driven());
        let l = c.bus_load().unwrap();
        // SYNC (55 bits worst case) + 4 × (TPDO1 8 bytes 135 + RPDO1 6 bytes
        // 115) per 2 ms; 4 event-driven TPDO2s of 8 bytes (135 bits) at most
        // once per 10 ms inhibit time; 4 heartbeats of 65 bits per 100 ms and
        // the gateway's own.
        assert_eq!(l.frames_per_sync, 9);
        assert_eq!(l.sync_cycle_bits_worst_case, 55 + 4 * (135 + 115));
        assert_eq!(l.sync_cycle_bits_unstuffed, 47 + 4 * (111 + 95));
        assert!((l.event_frames_per_s - 400.0).abs() < 1e-9);
        let expect = (1055.0 * 500.0 + 400.0 * 135.0 + 5.0 * 10.0 * 65.0) / 1e6;
        assert!(
            (l.worst_case() - expect).abs() < 1e-12,
            "{}",
            l.worst_case()
        );
        assert!(l.worst_case() < BUS_LOAD_WARN, "58.5 %: no warning");
        // TPDO2 on every SYNC, as before: 13 frames, 80 %, warned.
        let c = parse(&DEFAULT_TOML.replace(
            "tpdo2_transmission_type = 255",
            "tpdo2_transmission_type = 1",
        ))
        .unwrap();
        let l = c.bus_load().unwrap();
        assert_eq!(l.frames_per_sync, 13);
        assert_eq!(l.sync_cycle_bits_worst_case, 55 + 4 * (135 + 135 + 115));
        let expect = (1595.0 * 500.0 + 5.0 * 10.0 * 65.0) / 1e6;
        assert!((l.worst_case() - expect).abs() < 1e-12);
        assert!(l.worst_case() > BUS_LOAD_WARN && l.worst_case() < BUS_LOAD_REFUSE);
        // Without the field the default bit rate applies.
        let c = parse(&DEFAULT_TOML.replace("bitrate_bps = 1000000\n", "")).unwrap();
        assert_eq!(c.bus.bitrate_bps, DEFAULT_BITRATE_BPS);
        // 4 ms at 1 Mbit/s: 40 % (the rows computing every SYNC follow).
        let c = parse(
            &DEFAULT_TOML
                .replace("sync_period_us = 2000", "sync_period_us = 4000")
                .replace("sample_period_us = 2000", "sample_period_us = 4000"),
        )
        .unwrap();
        assert!(c.bus_load().unwrap().worst_case() < BUS_LOAD_WARN);
    }

    #[test]
    fn an_overloaded_bus_is_refused_with_the_numbers() {
        // 125 kbit/s at 2 ms: (1055 · 500 + 400 · 135 + 5 · 10 · 65) bit/s of
        // 125 000: 467.8 % (four drives' heartbeats and the gateway's).
        let e = parse(&DEFAULT_TOML.replace("bitrate_bps = 1000000", "bitrate_bps = 125000"))
            .unwrap_err();
        assert_eq!(e.field(), Some("bus.sync_period_us"), "{e}");
        let m = e.to_string();
        assert!(m.contains("467.8 % of 125 kbit/s"), "{m}");
        assert!(m.contains("9 frames of 1055 bits"), "{m}");
        assert!(m.contains("event-driven PDOs at most 400 frames/s"), "{m}");
        assert!(m.contains("at most 90 %"), "{m}");
        assert!(m.contains("and the gateway's every 100 ms"), "{m}");
        // 1055 / (0.9 × 125000 − 400 × 135 − 5 × 10 × 65) s = 19 095.0 µs.
        assert!(m.contains("at least 19096 µs"), "{m}");
        // With TPDO2 on every SYNC: (1595 · 500 + 5 · 10 · 65) / 125 000 =
        // 640.6 %, 1595 / (0.9 × 125000 − 5 × 10 × 65) s = 14 599.5 µs.
        let e = parse(
            &DEFAULT_TOML
                .replace("bitrate_bps = 1000000", "bitrate_bps = 125000")
                .replace(
                    "tpdo2_transmission_type = 255",
                    "tpdo2_transmission_type = 1",
                ),
        )
        .unwrap_err();
        let m = e.to_string();
        assert!(m.contains("640.6 % of 125 kbit/s"), "{m}");
        assert!(m.contains("13 frames of 1595 bits"), "{m}");
        assert!(m.contains("at least 14600 µs"), "{m}");
        // 500 µs at 1 Mbit/s: 1055 / (900 000 − 54 000 − 3250) s = 1251.9 µs.
        let e = parse(&DEFAULT_TOML.replace("sync_period_us = 2000", "sync_period_us = 500"))
            .unwrap_err();
        assert!(e.to_string().contains("at least 1252 µs"), "{e}");
        let e = parse(&DEFAULT_TOML.replace("bitrate_bps = 1000000", "bitrate_bps = 2000000"))
            .unwrap_err();
        assert_eq!(e.field(), Some("bus.bitrate_bps"), "{e}");
        let e =
            parse(&DEFAULT_TOML.replace("bitrate_bps = 1000000", "bitrate_bps = 0")).unwrap_err();
        assert_eq!(e.field(), Some("bus.bitrate_bps"), "{e}");
    }

    #[test]
    fn calibration_data_is_checked_per_node() {
        let mut c = parse(DEFAULT_TOML).unwrap();
        let dir = std::env::temp_dir().join(format!("gw-cal-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let f = dir.join("cal.toml");
        let mut text = String::new();
        for n in 1..=3 {
            text += &format!("[[calibration_data]]\nnode = {n}\nreference_index_length_m = 0.72\n");
        }
        std::fs::write(&f, &text).unwrap();
        let e = c.load_calibration_data(&f).unwrap_err();
        assert!(e.to_string().contains("node 4"), "{e}");
        text += "[[calibration_data]]\nnode = 4\nreference_index_length_m = 0.7205\n";
        std::fs::write(&f, text.replace("calibration_data", "drives")).unwrap();
        c.load_calibration_data(&f).unwrap();
        std::fs::write(&f, &text).unwrap();
        c.load_calibration_data(&f).unwrap();
        assert_eq!(c.reference_lengths_m()[3], 0.7205);
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn drive_profiles_default_to_the_simulated_drive_and_name_their_field() {
        let mut c = parse(DEFAULT_TOML).unwrap();
        assert!(c.drives.is_empty());
        let (p, at) = c.drive_profile(1);
        assert_eq!((p.node, at), (NodeId::new(2).unwrap(), None));
        assert_eq!(p.product_code, Some(crate::profile::SIM_PRODUCT_CODE));
        assert_eq!(c.node_units(1).torque_permille(0.5), 500);
        c.set_rated_torque(1, 0.8);
        assert_eq!(c.node_units(1).torque_permille(0.5), 625);
        assert_eq!(c.node_units(0).torque_permille(0.5), 500);
        let with = |extra: &str| parse(&format!("{DEFAULT_TOML}\n{extra}"));
        let c = with("[[drives]]\nnode = 4\nproduct_code = 0x403\n").unwrap();
        assert_eq!(c.drive_profile(3).0.product_code, Some(0x403));
        assert_eq!(c.drive_profile(3).1, Some(0));
        let e = with("[[drives]]\nnode = 9\n").unwrap_err();
        assert_eq!(e.field(), Some("drives[0].node"), "{e}");
        let e = with("[[drives]]\nnode = 1\n[[drives]]\nnode = 3\nvendor_id = -1\n").unwrap_err();
        assert!(
            e.field()
                .is_some_and(|f| f.starts_with("drives[1].vendor_id")),
            "{e}"
        );
        let e =
            with("[[drives]]\nnode = 1\n[[drives]]\nnode = 3\nmax_torque_nm = 0.5\n").unwrap_err();
        assert_eq!(e.field(), Some("drives[1].max_torque_nm"), "{e}");
        assert!(e.to_string().contains("0.5 N·m"), "{e}");
        let e = with("[[drives]]\nnode = 2\n[[drives]]\nnode = 2\n").unwrap_err();
        assert_eq!(e.field(), Some("drives[1].node"), "{e}");
    }

    #[test]
    fn a_drives_eds_is_read_beside_the_configuration_and_its_init_list_resolved() {
        let dir = std::env::temp_dir().join(format!("gw-eds-cfg-{}", std::process::id()));
        std::fs::create_dir_all(dir.join("eds")).unwrap();
        let eds = "[OptionalObjects]\nSupportedObjects=1\n1=0x2004\n\
                   [2004]\nParameterName=Home switch polarity\nObjectType=0x7\n\
                   DataType=0x0005\nAccessType=rw\nDefaultValue=0\n\
                   [1000]\nParameterName=broken\n";
        std::fs::write(
            dir.join("eds/drive.eds"),
            eds.replace("[1000]\nParameterName=broken\n", ""),
        )
        .unwrap();
        std::fs::write(dir.join("eds/broken.eds"), eds).unwrap();
        let file = dir.join("gateway.toml");
        let with = |extra: &str| Config::parse(&format!("{DEFAULT_TOML}\n{extra}"), &file);
        let c = with(
            "[[drives]]\nnode = 3\neds = \"eds/drive.eds\"\n\
             sdo = [ { object = \"0x2004\", value = \"1\" }, \
             { object = \"0x2100:2\", value = \"-3\", type = \"i16\" } ]\n",
        );
        // 0x2100 is not in that EDS: refused, naming the entry
        let e = c.unwrap_err();
        assert_eq!(e.field(), Some("drives[0].sdo[1].object"), "{e}");
        let c = with(
            "[[drives]]\nnode = 3\neds = \"eds/drive.eds\"\n\
             sdo = [ { object = \"0x2004\", value = \"1\" } ]\n",
        )
        .unwrap();
        let p = c.drive_profile(2).0;
        assert!(p.dictionary.is_some());
        assert_eq!(p.init[0].bytes, vec![1]);
        assert_eq!(p.init[0].name, "Home switch polarity");
        let e = with("[[drives]]\nnode = 3\neds = \"eds/broken.eds\"\n").unwrap_err();
        assert_eq!(e.field(), Some("drives[0].eds"), "{e}");
        let text = e.to_string();
        assert!(
            text.contains("broken.eds: line ") && text.contains("[1000]"),
            "{text}"
        );
        let e = with("[[drives]]\nnode = 3\neds = \"eds/none.eds\"\n").unwrap_err();
        assert!(e.to_string().contains("none.eds: cannot read"), "{e}");
        let e = with("[[drives]]\nnode = 3\nsdo = [ { object = \"0x2004\", value = \"1\" } ]\n")
            .unwrap_err();
        assert_eq!(e.field(), Some("drives[0].sdo[0].type"), "{e}");
        let _ = std::fs::remove_dir_all(&dir);
    }
}
