//! One simulated CiA 402 servo drive as a sans-IO CANopen node (docs/ARCHITECTURE.md, "Processes"):
//! NMT slave, heartbeat producer, SDO server, EMCY producer, two RPDOs and two
//! TPDOs (synchronous), the CiA 402 power state machine, the modes CST (10),
//! CSV (9), CSP (8) with the drive's own velocity and position loops, homing
//! (6, methods 19–22, 33, 34, 35, 37), the touch probe, limit switches,
//! following error and the RPDO watchdog as faults with EMCY.
//!
//! The dictionary is the built-in one of a profile ([`od`], [`profile`]),
//! or one read from an EDS or DCF ([`from_eds`], `drive --eds FILE`,
//! [`Drive::with_dictionary`]); the drive's code reads every object it uses
//! with a fallback, so a dictionary without one does not stop it.
//!
//! The protocol logic is the `protocol` crate's state machines; this type
//! glues them to the drive's application and the plant's sensors. The tokio
//! driver ([`run`]) only moves frames, link messages and time.
//!
//! Time and lockstep: [`Drive::handle_frame`] returns a [`SyncReport`] on
//! every SYNC: the torque this drive applies over [k, k+1], computed from the
//! sensors at k ([`Drive::handle_sensors`]) and the set-points received before
//! the SYNC. TPDOs of SYNC k carry the values at k.
//!
//! Units (CiA 402): positions in encoder increments, velocities in
//! increments/s, torques in ‰ of the rated torque 0x6076.
//!
//! Documented behaviours:
//! - Home switch = homing mark, active above its edge (a "positive home
//!   switch"); 0x2004 = 1 inverts it. Methods 19/20 latch its edge with the
//!   final approach negative/positive; 21/22 treat it as a negative home switch
//!   (final approach positive/negative); 33/34 the next index pulse moving
//!   negative/positive; 35/37 the current position. After homing, the position
//!   actual value at the home point equals 0x607C home offset.
//! - Limit switch: fault 0x8612 (manufacturer byte 0 = 1 negative, 2 positive),
//!   latched on the switch's rising edge; while a limit switch is active the
//!   drive refuses torque towards it.
//! - Following error (CSP): |0x607A − 0x6064| > 0x6065 for longer than 0x6066 →
//!   fault 0x8611. RPDO watchdog: Operation enabled in NMT operational and no
//!   RPDO before each of three SYNCs in a row → fault 0x8250 at the third;
//!   with an RPDO event timer (0x1400/0x1401 sub 5, CiA 301 deadline
//!   monitoring) of T ms, no RPDO for more than T ms → fault 0x8250, found
//!   at the next SYNC or timeout after the deadline, whichever comes first.
//!   A fault found by the control loop reacts in the SYNC it is found in.
//!   Fault reaction = quick stop ramp (0x6085), then Fault. A fault reset
//!   (bit 7 rising) clears limit, following-error and watchdog faults (events,
//!   latched); a lost plant stays and keeps the drive in Fault.
//! - Leaving NMT operational (stop, pre-operational) or an NMT reset while
//!   the drive function is enabled: the reaction of 0x6007 abort connection
//!   option code (CiA 402): 0 none, 1 fault (EMCY 0x8100, then the fault
//!   reaction), 2 disable voltage (torque off at once), 3 quick stop
//!   (default; then 0x605A decides where it ends, or the master's next
//!   controlword written by SDO: Disable voltage ends it at once).
//! - Own clock: without SYNC the world stands still, except while a stop
//!   is under way ([`Drive::own_clock`]): then the plant ticks the drive
//!   ([`Drive::handle_tick`]) until the stop has ended (docs/ARCHITECTURE.md,
//!   "Time model").
//! - Torque: every demand, in every mode, is clamped to 0x6072 max torque
//!   (and the power stage's peak torque); statusword bit 11 shows it.
//! - Injected faults ([`faults`]): [`Drive::inject_fault`] is a fault like any
//!   other (EMCY, fault reaction, cleared by a fault reset);
//!   [`Drive::stop_heartbeat`] silences the heartbeat producer.
//! - Plant link lost → fault 0x5000; the node stays on the bus.

pub mod faults;
pub mod from_eds;
pub mod od;
pub mod profile;
pub mod run;

use crate::config::Config;
use crate::link::{OwnClock, Sensors};
use crate::sensor::{Edge, EdgeKind, Encoder, TouchProbe};
use od::idx;
use profile::DriveProfile;
use protocol::cia402::{
    Action, Controlword, DriveInputs, PowerState, QuickStopOption, StatusFlags, Statusword,
    TransitionId, transition_with,
};
use protocol::emcy::{Emcy, EmcyProducer, ErrorCode, ErrorRegister};
use protocol::heartbeat::{ConsumerEntry, HeartbeatConsumer, HeartbeatEvent, HeartbeatProducer};
use protocol::nmt::{NmtEvent, NmtSlave, NodeState};
use protocol::od::ObjectDictionary;
use protocol::pdo::{
    CommParams, EventTpdoSchedule, PdoCobId, PdoKind, PdoMapping, SyncTpdoSchedule,
    TransmissionType,
};
use protocol::sdo::SdoServer;
use protocol::sync::SyncMessage;
use protocol::{CanId, CobId, Frame, Index, NodeId, SubIndex, Timestamp};
use std::collections::{BTreeSet, VecDeque};
use std::f64::consts::TAU;
use std::time::Duration;

/// What the drive reports to the plant on a SYNC.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SyncReport {
    /// Torque over [k, k+1], N·m.
    pub torque_nm: f64,
    /// 0x1006, µs.
    pub period_us: u32,
}

/// Latched fault causes.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
struct Faults {
    limit: bool,
    following: bool,
    watchdog: bool,
    plant: bool,
    /// 0x6007 = 1: the connection was aborted while enabled.
    connection: bool,
    /// An injected fault ([`Drive::inject_fault`]).
    injected: bool,
}

impl Faults {
    fn any(self) -> bool {
        self.limit
            || self.following
            || self.watchdog
            || self.plant
            || self.connection
            || self.injected
    }
}

#[derive(Debug, Clone, Copy, PartialEq)]
enum Homing {
    Idle,
    /// Moving towards the reference; `slow` in the final approach.
    Searching {
        dir: f64,
        slow: bool,
    },
    /// Home found; stopping.
    Stopping,
    Attained,
    Error,
}

#[derive(Debug, Clone)]
struct Tpdo {
    cob: CanId,
    mapping: PdoMapping,
    trigger: TpdoTrigger,
}

/// When a TPDO is sent: on SYNC (types 0..=240), or on a change of its
/// mapped values (types 254/255) with its inhibit time and event timer on
/// the drive's clock. The drive evaluates its event TPDOs whenever it has
/// updated its objects (its cycle, an SDO-written controlword, a fault
/// between cycles), so an inhibited change goes out in the first cycle
/// after the inhibit time (docs/ARCHITECTURE.md, "Time model").
#[derive(Debug, Clone)]
enum TpdoTrigger {
    Sync(SyncTpdoSchedule),
    Event(EventTpdoSchedule),
}

#[derive(Debug, Clone)]
struct Rpdo {
    cob: CanId,
    mapping: PdoMapping,
    /// Sub 5 event timer: deadline monitoring, ms (0 = off).
    event_timer_ms: u16,
}

/// Fixed physical parameters of the drive.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DriveParams {
    /// Encoder counts per motor revolution.
    pub counts_per_rev: u32,
    /// Rated torque, N·m (the unit of ‰ torques).
    pub rated_torque_nm: f64,
    /// Peak torque the power stage can deliver, N·m.
    pub peak_torque_nm: f64,
}

/// One CiA 402 servo drive.
#[derive(Debug)]
pub struct Drive {
    node: NodeId,
    params: DriveParams,
    nmt: NmtSlave,
    hb: HeartbeatProducer,
    /// The master's heartbeat, as 0x1016:1 configures it (none by default).
    master_hb: HeartbeatConsumer,
    sdo: SdoServer<od::Validator>,
    emcy: EmcyProducer,
    tx: VecDeque<Frame>,
    tpdo: [Option<Tpdo>; 2],
    rpdo: [Option<Rpdo>; 2],
    /// The identifiers last given out by [`Drive::poll_receive_filter`].
    receive_filter: Option<BTreeSet<CanId>>,
    /// Whether the dictionary may have changed them since.
    filter_dirty: bool,
    power: PowerState,
    prev_cw: Controlword,
    mode: i8,
    faults: Faults,
    error_code: u16,
    forced_quick_stop: bool,
    stop_ramp_v: f64,
    stopped_for: u32,
    encoder: Option<Encoder>,
    raw_counts: i64,
    offset: i64,
    velocity_cps: f64,
    mark: bool,
    limits: (bool, bool),
    edges: Vec<Edge>,
    touch: TouchProbe,
    vel_integral: f64,
    torque_nm: f64,
    limited: bool,
    prev_target_position: i32,
    following_cycles: u32,
    /// An RPDO arrived since the last SYNC.
    rpdo_seen: bool,
    /// Consecutive SYNCs in Operation enabled without an RPDO before them.
    missed_rpdo: u32,
    homing: Homing,
    homing_cmd_v: f64,
    /// Profile velocity (mode 3): the ramped velocity demand, counts/s.
    pv_cmd_v: f64,
    hold_position: i64,
    /// When the last RPDO arrived (or the drive was enabled).
    last_rpdo: Option<Timestamp>,
    /// 0x6007 = 2 forces Disable voltage.
    forced_disable: bool,
    /// An injected fault stopped the heartbeat.
    hb_stopped: bool,
    /// Encoder counts lost by injection (the count is this much short of
    /// the lines passed), counts.
    lost_counts: i64,
    /// Sum of the cycle periods of the SYNCs processed.
    sim_time: Duration,
    /// The cycle period of a drive without 0x1006 (quirky profile), µs.
    fixed_period_us: u32,
}

impl Drive {
    /// A default drive for `node`, still initialising (call [`Drive::boot`]).
    pub fn new(node: NodeId, cfg: &Config, now: Timestamp) -> Drive {
        Drive::with_profile(node, cfg, DriveProfile::Default, now)
    }

    /// A drive of `profile` ([`profile`]) for `node`, still initialising.
    pub fn with_profile(
        node: NodeId,
        cfg: &Config,
        profile: DriveProfile,
        now: Timestamp,
    ) -> Drive {
        let sdo = od::sdo_server_profile(node, cfg, profile);
        let rated_torque_nm = profile.rated_torque_nm(cfg.robot.dynamics.rated_torque_nm);
        Drive::assemble(node, cfg, sdo, rated_torque_nm, now)
    }

    /// A drive for `node` that presents `od`, a dictionary read from an EDS
    /// or DCF ([`from_eds`]), still initialising. Its rated torque (the
    /// unit of the ‰ torques) is `od`'s 0x6076 (mN·m) when it has one, else
    /// the configuration's; the rest of the physics is the configuration's.
    pub fn with_dictionary(
        node: NodeId,
        cfg: &Config,
        od: ObjectDictionary,
        now: Timestamp,
    ) -> Drive {
        let rated_torque_nm = od
            .get_u32(Index(idx::RATED_TORQUE), SubIndex(0))
            .ok()
            .filter(|mnm| *mnm > 0)
            .map_or(cfg.robot.dynamics.rated_torque_nm, |mnm| {
                f64::from(mnm) / 1000.0
            });
        let sdo = od::sdo_server_with(node, od);
        Drive::assemble(node, cfg, sdo, rated_torque_nm, now)
    }

    fn assemble(
        node: NodeId,
        cfg: &Config,
        sdo: SdoServer<od::Validator>,
        rated_torque_nm: f64,
        now: Timestamp,
    ) -> Drive {
        let hb_ms = sdo
            .od()
            .get_u16(Index(idx::HEARTBEAT), SubIndex(0))
            .unwrap_or(0);
        let dy = &cfg.robot.dynamics;
        let mut d = Drive {
            node,
            params: DriveParams {
                counts_per_rev: dy.encoder_counts_per_rev.max(1),
                rated_torque_nm,
                peak_torque_nm: dy.peak_torque_nm,
            },
            nmt: NmtSlave::new(node),
            hb: HeartbeatProducer::new(node, hb_ms, now),
            master_hb: HeartbeatConsumer::new(),
            sdo,
            emcy: EmcyProducer::new(node, 0),
            tx: VecDeque::new(),
            tpdo: [None, None],
            rpdo: [None, None],
            receive_filter: None,
            filter_dirty: true,
            power: PowerState::NotReadyToSwitchOn,
            prev_cw: Controlword(0),
            mode: 0,
            faults: Faults::default(),
            error_code: 0,
            forced_quick_stop: false,
            stop_ramp_v: 0.0,
            stopped_for: 0,
            encoder: None,
            raw_counts: 0,
            offset: 0,
            velocity_cps: 0.0,
            mark: false,
            limits: (false, false),
            edges: Vec::new(),
            touch: TouchProbe::new(),
            vel_integral: 0.0,
            torque_nm: 0.0,
            limited: false,
            prev_target_position: 0,
            following_cycles: 0,
            rpdo_seen: false,
            missed_rpdo: 0,
            homing: Homing::Idle,
            homing_cmd_v: 0.0,
            pv_cmd_v: 0.0,
            hold_position: 0,
            last_rpdo: None,
            forced_disable: false,
            hb_stopped: false,
            lost_counts: 0,
            sim_time: Duration::ZERO,
            fixed_period_us: cfg.drive.cycle_period_us,
        };
        d.reload_pdos();
        d
    }

    /// This drive's node-ID.
    pub fn node(&self) -> NodeId {
        self.node
    }

    /// The object dictionary (for tests and the EDS).
    pub fn od(&self) -> &ObjectDictionary {
        self.sdo.od()
    }

    /// The CiA 402 power state.
    pub fn power_state(&self) -> PowerState {
        self.power
    }

    /// The NMT state.
    pub fn nmt_state(&self) -> NodeState {
        self.nmt.state()
    }

    /// End initialisation: boot-up message, enter pre-operational, leave
    /// "Not ready to switch on".
    pub fn boot(&mut self, now: Timestamp) {
        self.nmt.boot_up();
        self.drain_nmt(now);
        self.evaluate(now);
        self.publish();
    }

    /// The first sensors from the plant (power-on): the encoder's zero.
    pub fn power_on(&mut self, sensors: &Sensors) {
        self.encoder = Some(Encoder {
            counts_per_rev: self.params.counts_per_rev,
            power_on_angle_rad: sensors.motor_angle_rad,
        });
        self.apply_sensors(sensors);
        self.edges.clear();
        self.hold_position = self.raw_counts;
        self.publish();
    }

    /// The plant's answer for the cycle that just ended.
    pub fn handle_sensors(&mut self, now: Timestamp, sensors: &Sensors) {
        if self.encoder.is_none() {
            self.power_on(sensors);
            return;
        }
        self.apply_sensors(sensors);
        let (neg, pos) = (sensors.limit_negative, sensors.limit_positive);
        if (neg && !self.limits.0) || (pos && !self.limits.1) {
            self.raise(
                now,
                Fault::Limit {
                    positive: pos && !self.limits.1,
                },
            );
        }
        self.limits = (neg, pos);
        // The objects now (an SDO read sees them), the event-driven TPDOs
        // on the next SYNC, before its TPDO1: a change of sample k+1 then
        // reaches the master with TPDO1 of k+1 whatever the order of the
        // plant's answer and the master's cycle in wall time
        // (docs/ARCHITECTURE.md, "Time model").
        self.publish_objects();
    }

    /// Simulated time: the sum of the 0x1006 periods of the SYNCs processed.
    pub fn sim_time(&self) -> Duration {
        self.sim_time
    }

    /// Raise a fault with EMCY `code` (fault injection): the same reaction as
    /// any other fault (quick-stop ramp, then Fault); a fault reset clears it.
    pub fn inject_fault(&mut self, now: Timestamp, code: u16) {
        self.raise(now, Fault::Injected(code));
        self.evaluate(now);
        self.publish();
    }

    /// Stop producing heartbeats (fault injection); nothing else changes.
    pub fn stop_heartbeat(&mut self) {
        self.hb_stopped = true;
    }

    /// The encoder loses `counts` counts (fault injection: noise on the A/B
    /// lines or a count rate above the interface's limit). From now on the
    /// position, the touch-probe values and the homing captures are that
    /// many counts short; nothing in the drive notices.
    pub fn lose_counts(&mut self, counts: i32) {
        self.lost_counts += i64::from(counts);
    }

    /// The plant link is lost: fault, and go on without sensors.
    pub fn plant_lost(&mut self, now: Timestamp) {
        self.raise(now, Fault::Plant);
        self.evaluate(now);
        self.publish();
    }

    /// Feed one frame from the bus; on a SYNC returns the torque to report.
    pub fn handle_frame(&mut self, now: Timestamp, frame: &Frame) -> Option<SyncReport> {
        let id = frame.standard_id()?;
        let state = self.nmt.state();
        if id == CobId::NMT.raw() {
            let _ = self.nmt.handle_frame(now, frame);
            self.drain_nmt(now);
            return None;
        }
        if state == NodeState::Initialising {
            return None;
        }
        if (0x701..=0x77F).contains(&id) {
            let _ = self.master_hb.handle_frame(now, frame);
            self.drain_master_hb(now);
            return None;
        }
        let sync_cob = self
            .sdo
            .od()
            .get_u32(Index(idx::COB_ID_SYNC), SubIndex(0))
            .unwrap_or(0x80)
            & 0x7FF;
        if u32::from(id) == sync_cob && !frame.is_remote() {
            let counter = match *frame.data() {
                [] => None,
                [c] => SyncMessage::with_counter(c).ok().and_then(|m| m.counter()),
                _ => None,
            };
            return Some(self.on_sync(now, counter));
        }
        if id == CobId::sdo_rx(self.node).raw() {
            if state != NodeState::Stopped {
                self.sdo.handle_frame(now, frame);
                self.drain_sdo(now);
            }
            return None;
        }
        if state == NodeState::Operational {
            for k in 0..2 {
                let hit = self.rpdo[k].as_ref().is_some_and(|r| r.cob == frame.id());
                if hit
                    && let Some(r) = self.rpdo[k].clone()
                    && frame.data().len() >= r.mapping.byte_len()
                    && r.mapping.unpack(self.sdo.od_mut(), frame.data()).is_ok()
                {
                    self.rpdo_seen = true;
                    self.last_rpdo = Some(now);
                    self.after_od_change(now);
                }
            }
        }
        None
    }

    /// Let time pass.
    pub fn handle_timeout(&mut self, now: Timestamp) {
        self.hb.handle_timeout(now);
        if self.master_hb.poll_timeout().is_some_and(|t| t <= now) {
            self.master_hb.handle_timeout(now);
        }
        self.drain_master_hb(now);
        self.sdo.handle_timeout(now);
        self.emcy.handle_timeout(now);
        if self.rpdo_deadline().is_some_and(|d| now > d) {
            self.raise(now, Fault::Watchdog);
            self.evaluate(now);
            self.publish();
        }
    }

    /// When [`Drive::handle_timeout`] is due.
    pub fn poll_timeout(&self) -> Option<Timestamp> {
        [
            self.hb.poll_timeout(),
            self.master_hb.poll_timeout(),
            self.sdo.poll_timeout(),
            self.emcy.poll_timeout(),
            // the first instant past the deadline
            self.rpdo_deadline().map(|d| d + Duration::from_micros(1)),
        ]
        .into_iter()
        .flatten()
        .min()
    }

    /// The identifiers this drive takes from the bus, when they differ from
    /// what it said last (the acceptance filter of its CAN controller):
    /// NMT, its SYNC (0x1005), its SDO requests, its valid RPDOs (0x1400,
    /// 0x1401 :1, whatever the NMT state, so that they are in place before
    /// the master starts the node) and the heartbeat 0x1016:1 consumes.
    /// Changes come from the dictionary (an SDO download, an NMT reset):
    /// ask after every input and apply the answer before sending what
    /// [`Drive::poll_transmit`] gives, so that the filter is in place before
    /// the SDO response that confirms the write.
    pub fn poll_receive_filter(&mut self) -> Option<BTreeSet<CanId>> {
        if !std::mem::take(&mut self.filter_dirty) {
            return None;
        }
        let od = self.sdo.od();
        let sync = od
            .get_u32(Index(idx::COB_ID_SYNC), SubIndex(0))
            .unwrap_or(0x80)
            & 0x7FF;
        let mut ids = BTreeSet::from([
            CanId::Standard(CobId::NMT.raw()),
            CanId::Standard(sync as u16),
            CanId::Standard(CobId::sdo_rx(self.node).raw()),
        ]);
        ids.extend(self.rpdo.iter().flatten().map(|r| r.cob));
        let master = od
            .get_u32(Index(idx::CONSUMER_HEARTBEAT), SubIndex(1))
            .ok()
            .and_then(ConsumerEntry::from_raw);
        if let Some(e) = master {
            ids.insert(CanId::Standard(CobId::heartbeat(e.node).raw()));
        }
        if self.receive_filter.as_ref() == Some(&ids) {
            return None;
        }
        self.receive_filter = Some(ids.clone());
        Some(ids)
    }

    /// The next frame to send.
    pub fn poll_transmit(&mut self) -> Option<Frame> {
        self.nmt
            .poll_transmit()
            .or_else(|| self.sdo.poll_transmit())
            .or_else(|| self.emcy.poll_transmit())
            .or_else(|| self.tx.pop_front())
            .or_else(|| self.hb.poll_transmit().filter(|_| !self.hb_stopped))
    }

    /// Position actual value 0x6064, counts.
    pub fn position(&self) -> i32 {
        wrap_i32(self.raw_counts + self.offset)
    }

    // ---- SYNC: the cycle of the drive ----

    fn on_sync(&mut self, now: Timestamp, counter: Option<u8>) -> SyncReport {
        let nmt_op = self.nmt.state() == NodeState::Operational;
        self.sim_time += Duration::from_micros(u64::from(self.period_us()));
        // RPDO watchdog: past the event-timer deadline, or (without event
        // timer) the third SYNC in a row without an RPDO before it
        if self.rpdo_deadline().is_some_and(|d| now > d) {
            self.raise(now, Fault::Watchdog);
        }
        if self.rpdo_timer_ms().is_some() {
            self.missed_rpdo = 0;
        } else if nmt_op
            && self.power == PowerState::OperationEnabled
            && self.rpdo.iter().any(Option::is_some)
        {
            if self.rpdo_seen {
                self.missed_rpdo = 0;
            } else {
                self.missed_rpdo = self.missed_rpdo.saturating_add(1);
                if self.missed_rpdo >= 3 && !self.faults.watchdog {
                    self.raise(now, Fault::Watchdog);
                }
            }
        } else {
            self.missed_rpdo = 0;
        }
        self.rpdo_seen = false;
        self.run_cycle(now);
        if nmt_op {
            for k in 0..2 {
                if let Some(t) = self.tpdo[k].as_mut()
                    && let TpdoTrigger::Sync(schedule) = &mut t.trigger
                    && schedule.on_sync(counter)
                {
                    let mut buf = [0u8; 8];
                    if let Ok(n) = t.mapping.pack(self.sdo.od(), &mut buf)
                        && let Ok(f) = Frame::new(t.cob, &buf[..n])
                    {
                        self.tx.push_back(f);
                    }
                }
            }
        }
        SyncReport {
            torque_nm: self.torque_nm,
            period_us: self.period_us(),
        }
    }

    /// One cycle of the drive's application: the state machine, the motion
    /// control (the torque over [k, k+1]), the published objects.
    fn run_cycle(&mut self, now: Timestamp) {
        self.evaluate(now);
        let period = self.period();
        let before = self.faults;
        self.torque_nm = self.control(now, period);
        if self.faults != before {
            // a fault found by the control loop (following error) reacts in
            // this cycle, not one cycle later
            self.evaluate(now);
            self.torque_nm = self.control(now, period);
        }
        self.edges.clear();
        self.publish();
    }

    /// One cycle on the world's own clock, when no master sends SYNC
    /// (docs/ARCHITECTURE.md, "Time model"): the application runs as on a
    /// SYNC, but no PDO is sent or applied and the RPDO watchdog does not
    /// count it. Returns the torque to report for the plant's cycle.
    pub fn handle_tick(&mut self, now: Timestamp) -> SyncReport {
        self.sim_time += Duration::from_micros(u64::from(self.period_us()));
        self.run_cycle(now);
        SyncReport {
            torque_nm: self.torque_nm,
            period_us: self.period_us(),
        }
    }

    /// Which clock the drive can run on now: following the master's SYNC
    /// in Operation enabled; stopping in Fault reaction active and in Quick
    /// stop active until the state machine leaves them by itself (or, for
    /// 0x605A codes 5–8, which stay, until the motion has stopped); idle
    /// otherwise.
    pub fn own_clock(&self) -> OwnClock {
        let stays = || {
            let code = self
                .sdo
                .od()
                .get_i16(Index(idx::QUICK_STOP_OPTION), SubIndex(0))
                .unwrap_or(2);
            QuickStopOption::from_code(code) == QuickStopOption::StopAndStay
        };
        match self.power {
            PowerState::OperationEnabled => OwnClock::Following,
            PowerState::FaultReactionActive => OwnClock::Stopping,
            PowerState::QuickStopActive if !(stays() && self.motion_stopped()) => {
                OwnClock::Stopping
            }
            _ => OwnClock::Idle,
        }
    }

    /// The stop ramp is done and the motor is at rest (or has been held at
    /// the end of the ramp for 250 cycles, against a load that creeps).
    fn motion_stopped(&self) -> bool {
        self.stop_ramp_v == 0.0 && (self.velocity_cps.abs() < 50.0 || self.stopped_for > 250)
    }

    fn period_us(&self) -> u32 {
        self.sdo
            .od()
            .get_u32(Index(idx::CYCLE_PERIOD), SubIndex(0))
            .unwrap_or(self.fixed_period_us)
    }

    fn period(&self) -> f64 {
        let us = self.period_us();
        if us == 0 { 0.002 } else { f64::from(us) * 1e-6 }
    }

    /// The motion control of one cycle: the torque over [k, k+1], N·m.
    fn control(&mut self, now: Timestamp, dt: f64) -> f64 {
        self.limited = false;
        let od = self.sdo.od();
        let get_i32 = |i: u16| od.get_i32(Index(i), SubIndex(0)).unwrap_or(0);
        let max_permille = f64::from(od.get_u16(Index(idx::MAX_TORQUE), SubIndex(0)).unwrap_or(0));
        let limit_nm =
            (max_permille * 1e-3 * self.params.rated_torque_nm).min(self.params.peak_torque_nm);
        let demand_nm = match self.power {
            PowerState::OperationEnabled => match self.mode {
                10 => {
                    f64::from(
                        od.get_i16(Index(idx::TARGET_TORQUE), SubIndex(0))
                            .unwrap_or(0),
                    ) * 1e-3
                        * self.params.rated_torque_nm
                }
                9 => {
                    let v = f64::from(get_i32(idx::TARGET_VELOCITY));
                    self.velocity_loop(v, dt, limit_nm)
                }
                8 => {
                    let target = get_i32(idx::TARGET_POSITION);
                    let kp = f64::from(
                        od.get_f32(Index(idx::POSITION_KP), SubIndex(0))
                            .unwrap_or(0.0),
                    );
                    let window = od
                        .get_u32(Index(idx::FOLLOWING_WINDOW), SubIndex(0))
                        .unwrap_or(u32::MAX);
                    let timeout_ms = od
                        .get_u16(Index(idx::FOLLOWING_TIMEOUT), SubIndex(0))
                        .unwrap_or(0);
                    let err = i64::from(target) - (self.raw_counts + self.offset);
                    let ff = f64::from(target.wrapping_sub(self.prev_target_position)) / dt;
                    self.prev_target_position = target;
                    if window != u32::MAX && err.unsigned_abs() > u64::from(window) {
                        self.following_cycles += 1;
                        if f64::from(self.following_cycles) * dt * 1000.0 > f64::from(timeout_ms) {
                            self.raise(now, Fault::Following);
                        }
                    } else {
                        self.following_cycles = 0;
                    }
                    self.velocity_loop(ff + kp * err as f64, dt, limit_nm)
                }
                6 => self.homing_control(now, dt, limit_nm),
                3 => {
                    // Profile velocity (CiA 402-2 §6.5): the demand ramps
                    // to 0x60FF at 0x6083 (speeding up) or 0x6084 (slowing
                    // down), then the velocity loop follows it.
                    let target = f64::from(get_i32(idx::TARGET_VELOCITY));
                    let slowing = target.abs() < self.pv_cmd_v.abs()
                        || target.signum() != self.pv_cmd_v.signum();
                    let rate = od
                        .get_u32(
                            Index(if slowing {
                                idx::PROFILE_DECELERATION
                            } else {
                                idx::PROFILE_ACCELERATION
                            }),
                            SubIndex(0),
                        )
                        .unwrap_or(0)
                        .max(1);
                    self.pv_cmd_v = ramp(self.pv_cmd_v, target, f64::from(rate) * dt);
                    let v = self.pv_cmd_v;
                    self.velocity_loop(v, dt, limit_nm)
                }
                _ => 0.0,
            },
            PowerState::QuickStopActive | PowerState::FaultReactionActive => {
                let decel = f64::from(
                    od.get_u32(Index(idx::QUICK_STOP_DECELERATION), SubIndex(0))
                        .unwrap_or(0),
                )
                .max(1.0);
                self.stop_ramp_v = ramp(self.stop_ramp_v, 0.0, decel * dt);
                let v = self.stop_ramp_v;
                self.velocity_loop(v, dt, limit_nm)
            }
            _ => {
                self.vel_integral = 0.0;
                0.0
            }
        };
        let mut tau = demand_nm;
        if tau.abs() > limit_nm {
            tau = tau.signum() * limit_nm;
            self.limited = true;
        }
        if (self.limits.1 && tau > 0.0) || (self.limits.0 && tau < 0.0) {
            tau = 0.0;
            self.limited = true;
        }
        if !tau.is_finite() {
            tau = 0.0;
        }
        tau
    }

    /// PI velocity loop at the motor; `v_cmd` in counts/s. Anti-windup: the
    /// integral is clamped to the torque limit.
    fn velocity_loop(&mut self, v_cmd_cps: f64, dt: f64, limit_nm: f64) -> f64 {
        let od = self.sdo.od();
        let kp = f64::from(
            od.get_f32(Index(idx::VELOCITY_KP), SubIndex(0))
                .unwrap_or(0.0),
        );
        let ki = f64::from(
            od.get_f32(Index(idx::VELOCITY_KI), SubIndex(0))
                .unwrap_or(0.0),
        );
        let to_rad = TAU / f64::from(self.params.counts_per_rev);
        let e = (v_cmd_cps - self.velocity_cps) * to_rad;
        self.vel_integral += e * dt;
        if ki > 0.0 {
            let cap = limit_nm / ki;
            self.vel_integral = self.vel_integral.clamp(-cap, cap);
        }
        kp * e + ki * self.vel_integral
    }

    fn homing_control(&mut self, now: Timestamp, dt: f64, limit_nm: f64) -> f64 {
        let od = self.sdo.od();
        let method = od
            .get_i8(Index(idx::HOMING_METHOD), SubIndex(0))
            .unwrap_or(0);
        let fast = f64::from(
            od.get_u32(Index(idx::HOMING_SPEEDS), SubIndex(1))
                .unwrap_or(0),
        );
        let slow = f64::from(
            od.get_u32(Index(idx::HOMING_SPEEDS), SubIndex(2))
                .unwrap_or(0),
        );
        let accel = f64::from(
            od.get_u32(Index(idx::HOMING_ACCELERATION), SubIndex(0))
                .unwrap_or(0),
        )
        .max(1.0);
        let home_offset = i64::from(
            od.get_i32(Index(idx::HOME_OFFSET), SubIndex(0))
                .unwrap_or(0),
        );
        let inverted = od
            .get_u8(Index(idx::HOME_SWITCH_POLARITY), SubIndex(0))
            .unwrap_or(0)
            == 1;
        let enc = self.encoder;
        let lost = self.lost_counts;
        let counts_at = |a: f64| enc.map_or(0, |e| e.counts(a) - lost);
        let edges = std::mem::take(&mut self.edges);
        // (switch active above the edge?, final approach direction)
        let switch = |m: i8| match m {
            19 => Some((true, -1.0)),
            20 => Some((true, 1.0)),
            21 => Some((false, 1.0)),
            22 => Some((false, -1.0)),
            _ => None,
        };
        let mut found: Option<i64> = None;
        if let Homing::Searching { dir, slow: is_slow } = self.homing {
            match method {
                33 | 34 => {
                    // the index pulse met moving in the method's direction
                    let kind = if method == 33 {
                        EdgeKind::IndexNegative
                    } else {
                        EdgeKind::IndexPositive
                    };
                    if let Some(e) = edges.iter().find(|e| e.kind == kind) {
                        found = Some(counts_at(e.angle_rad));
                    }
                }
                m => {
                    if let Some((_, final_dir)) = switch(m)
                        && let Some(e) = edges.iter().find(|e| e.kind.is_mark())
                    {
                        if is_slow {
                            found = Some(counts_at(e.angle_rad));
                        } else {
                            self.homing = Homing::Searching {
                                dir: final_dir,
                                slow: true,
                            };
                        }
                    }
                    let _ = dir;
                }
            }
        }
        self.edges = edges;
        if let Some(home_raw) = found {
            self.offset = home_offset - home_raw;
            self.homing = Homing::Stopping;
        }
        if (self.limits.0 || self.limits.1) && matches!(self.homing, Homing::Searching { .. }) {
            self.homing = Homing::Error;
        }
        let _ = (now, inverted);
        let target_v = match self.homing {
            Homing::Searching { dir, slow: s } => dir * if s { slow } else { fast },
            Homing::Stopping | Homing::Idle | Homing::Error => 0.0,
            Homing::Attained => {
                let err = (self.hold_position - self.raw_counts) as f64;
                let kp = f64::from(
                    self.sdo
                        .od()
                        .get_f32(Index(idx::POSITION_KP), SubIndex(0))
                        .unwrap_or(0.0),
                );
                return self.velocity_loop(kp * err, dt, limit_nm);
            }
        };
        self.homing_cmd_v = ramp(self.homing_cmd_v, target_v, accel * dt);
        if self.homing == Homing::Stopping
            && self.homing_cmd_v == 0.0
            && self.velocity_cps.abs() < 50.0
        {
            self.homing = Homing::Attained;
            self.hold_position = self.raw_counts;
        }
        if matches!(self.homing, Homing::Idle | Homing::Error) && self.homing_cmd_v == 0.0 {
            let err = (self.hold_position - self.raw_counts) as f64;
            let kp = f64::from(
                self.sdo
                    .od()
                    .get_f32(Index(idx::POSITION_KP), SubIndex(0))
                    .unwrap_or(0.0),
            );
            return self.velocity_loop(kp * err, dt, limit_nm);
        }
        self.hold_position = self.raw_counts;
        let v = self.homing_cmd_v;
        self.velocity_loop(v, dt, limit_nm)
    }

    fn start_homing(&mut self) {
        let od = self.sdo.od();
        let method = od
            .get_i8(Index(idx::HOMING_METHOD), SubIndex(0))
            .unwrap_or(0);
        let home_offset = i64::from(
            od.get_i32(Index(idx::HOME_OFFSET), SubIndex(0))
                .unwrap_or(0),
        );
        let active = self.home_switch();
        self.homing_cmd_v = self.velocity_cps;
        self.homing = match method {
            35 | 37 => {
                self.offset = home_offset - self.raw_counts;
                self.hold_position = self.raw_counts;
                Homing::Attained
            }
            33 => Homing::Searching {
                dir: -1.0,
                slow: true,
            },
            34 => Homing::Searching {
                dir: 1.0,
                slow: true,
            },
            19..=22 => {
                let (active_above, final_dir) = match method {
                    19 => (true, -1.0),
                    20 => (true, 1.0),
                    21 => (false, 1.0),
                    _ => (false, -1.0),
                };
                // which side of the edge the switch says we are on
                let above = active == active_above;
                // the final approach must start on the side opposite its direction
                let correct_side = if final_dir < 0.0 { above } else { !above };
                if correct_side {
                    Homing::Searching {
                        dir: final_dir,
                        slow: true,
                    }
                } else {
                    Homing::Searching {
                        dir: -final_dir,
                        slow: false,
                    }
                }
            }
            _ => Homing::Error,
        };
    }

    /// The home switch as the drive reads it (0x60FD bit 2, with 0x2004).
    fn home_switch(&self) -> bool {
        let inverted = self
            .sdo
            .od()
            .get_u8(Index(idx::HOME_SWITCH_POLARITY), SubIndex(0))
            .unwrap_or(0)
            == 1;
        self.mark != inverted
    }

    // ---- CiA 402 power state machine ----

    fn evaluate(&mut self, now: Timestamp) {
        let od = self.sdo.od();
        let mut cw = Controlword(
            od.get_u16(Index(idx::CONTROLWORD), SubIndex(0))
                .unwrap_or(0),
        );
        let qs_code = od
            .get_i16(Index(idx::QUICK_STOP_OPTION), SubIndex(0))
            .unwrap_or(2);
        let requested_mode = od.get_i8(Index(idx::MODES), SubIndex(0)).unwrap_or(0);
        if self.forced_quick_stop {
            if matches!(
                self.power,
                PowerState::OperationEnabled | PowerState::QuickStopActive
            ) {
                cw = Controlword(0x0002);
            } else {
                self.forced_quick_stop = false;
            }
        }
        if self.forced_disable {
            if matches!(
                self.power,
                PowerState::OperationEnabled
                    | PowerState::QuickStopActive
                    | PowerState::SwitchedOn
                    | PowerState::ReadyToSwitchOn
            ) {
                cw = Controlword(0x0000);
            } else {
                self.forced_disable = false;
            }
        }
        let motion_stopped = self.motion_stopped();
        // Limit, following error and watchdog are events, latched until a
        // fault reset; a lost plant is a condition that stays: only it keeps
        // the drive in Fault against a reset.
        let fault = if self.power == PowerState::Fault {
            self.faults.plant
        } else {
            self.faults.any()
        };
        let inputs = DriveInputs {
            controlword: cw,
            previous: self.prev_cw,
            fault,
            motion_stopped,
        };
        let step = transition_with(self.power, &inputs, QuickStopOption::from_code(qs_code));
        if matches!(
            self.power,
            PowerState::QuickStopActive | PowerState::FaultReactionActive
        ) && self.stop_ramp_v == 0.0
        {
            self.stopped_for = self.stopped_for.saturating_add(1);
        }
        for a in step.actions {
            match a {
                Action::EnableDriveFunction => {
                    self.last_rpdo = Some(now);
                    self.vel_integral = 0.0;
                    self.prev_target_position = self.position();
                    self.hold_position = self.raw_counts;
                    self.homing = Homing::Idle;
                    self.missed_rpdo = 0;
                }
                Action::StartQuickStop | Action::StartFaultReaction => {
                    self.stop_ramp_v = self.velocity_cps;
                    self.stopped_for = 0;
                }
                Action::ResetFault => {
                    self.faults = Faults {
                        plant: self.faults.plant,
                        ..Faults::default()
                    };
                    self.error_code = 0;
                    self.emcy.report(now, Emcy::reset());
                }
                Action::DisableDriveFunction => {
                    self.vel_integral = 0.0;
                    self.homing = Homing::Idle;
                    self.pv_cmd_v = 0.0;
                }
                Action::SwitchOnPower | Action::SwitchOffPower => {}
            }
        }
        let _: Option<TransitionId> = step.transition;
        self.power = step.state;
        // mode changes take effect at the evaluation
        if requested_mode != self.mode {
            self.mode = requested_mode;
            self.vel_integral = 0.0;
            self.prev_target_position = self.position();
            self.homing = Homing::Idle;
            self.hold_position = self.raw_counts;
            self.pv_cmd_v = self.velocity_cps;
        }
        // homing start: rising edge of bit 4 in mode 6 while enabled
        if self.mode == 6 && self.power == PowerState::OperationEnabled {
            let now_on = cw.has(Controlword::HOMING_START);
            let was_on = self.prev_cw.has(Controlword::HOMING_START);
            if now_on && !was_on {
                self.start_homing();
            } else if !now_on && matches!(self.homing, Homing::Searching { .. }) {
                self.homing = Homing::Idle;
            }
        }
        self.prev_cw = cw;
    }

    // ---- faults ----

    /// 0x1016:1 into the consumer of the master's heartbeat (an entry with
    /// node-ID or time 0 monitors nothing).
    fn configure_master_hb(&mut self) {
        self.filter_dirty = true;
        let raw = self
            .sdo
            .od()
            .get_u32(Index(idx::CONSUMER_HEARTBEAT), SubIndex(1))
            .unwrap_or(0);
        self.master_hb = HeartbeatConsumer::new();
        if let Some(e) = ConsumerEntry::from_raw(raw) {
            let _ = self.master_hb.add(e);
        }
    }

    /// The master's heartbeat lost (CiA 301 §7.2.8.3.2.2): EMCY 0x8130 and,
    /// while the drive function is enabled, the abort-connection reaction
    /// of 0x6007 (a quick stop by default), as for a lost RPDO stream.
    fn drain_master_hb(&mut self, now: Timestamp) {
        while let Some(ev) = self.master_hb.poll_event() {
            if let HeartbeatEvent::HeartbeatLost(_) = ev {
                self.emcy.report(
                    now,
                    Emcy {
                        code: ErrorCode::HEARTBEAT_ERROR,
                        register: ErrorRegister(
                            ErrorRegister::GENERIC | ErrorRegister::COMMUNICATION,
                        ),
                        manufacturer: [0; 5],
                    },
                );
                if self.power.drive_function_enabled() {
                    self.abort_connection(now);
                    self.evaluate(now);
                    self.publish();
                }
            }
        }
    }

    /// The shortest RPDO event timer in force, ms (None = SYNC-counting watchdog).
    fn rpdo_timer_ms(&self) -> Option<u16> {
        self.rpdo
            .iter()
            .flatten()
            .map(|r| r.event_timer_ms)
            .filter(|t| *t > 0)
            .min()
    }

    /// The RPDO deadline while it is monitored: Operation enabled in NMT
    /// operational, an event timer set, no watchdog fault yet.
    fn rpdo_deadline(&self) -> Option<Timestamp> {
        if self.nmt.state() != NodeState::Operational
            || self.power != PowerState::OperationEnabled
            || self.faults.watchdog
        {
            return None;
        }
        let t = self.rpdo_timer_ms()?;
        Some(self.last_rpdo? + Duration::from_millis(u64::from(t)))
    }

    /// 0x6007 abort connection option code (CiA 402): what the drive does
    /// when the connection is aborted while the drive function is enabled.
    fn abort_connection(&mut self, now: Timestamp) {
        let code = self
            .sdo
            .od()
            .get_i16(Index(idx::ABORT_CONNECTION), SubIndex(0))
            .unwrap_or(3);
        match code {
            0 => {}
            1 => self.raise(now, Fault::Connection),
            2 => self.forced_disable = true,
            _ => self.forced_quick_stop = true,
        }
    }

    fn raise(&mut self, now: Timestamp, f: Fault) {
        let (code, reg, manu) = match f {
            Fault::Limit { positive } => {
                self.faults.limit = true;
                (
                    ErrorCode::REFERENCE_LIMIT,
                    ErrorRegister::GENERIC | ErrorRegister::DEVICE_PROFILE,
                    if positive { 2 } else { 1 },
                )
            }
            Fault::Following => {
                self.faults.following = true;
                (
                    ErrorCode::FOLLOWING_ERROR,
                    ErrorRegister::GENERIC | ErrorRegister::DEVICE_PROFILE,
                    0,
                )
            }
            Fault::Watchdog => {
                self.faults.watchdog = true;
                (
                    ErrorCode::RPDO_TIMEOUT,
                    ErrorRegister::GENERIC | ErrorRegister::COMMUNICATION,
                    0,
                )
            }
            Fault::Plant => {
                self.faults.plant = true;
                (ErrorCode::DEVICE_HARDWARE, ErrorRegister::GENERIC, 0)
            }
            Fault::Connection => {
                self.faults.connection = true;
                (
                    ErrorCode::COMMUNICATION,
                    ErrorRegister::GENERIC | ErrorRegister::COMMUNICATION,
                    0,
                )
            }
            Fault::Injected(code) => {
                self.faults.injected = true;
                (ErrorCode(code), ErrorRegister::GENERIC, INJECTED_FAULT_MARK)
            }
        };
        self.error_code = code.0;
        self.emcy.report(
            now,
            Emcy {
                code,
                register: ErrorRegister(reg),
                manufacturer: [manu, 0, 0, 0, 0],
            },
        );
    }

    // ---- sensors and the dictionary ----

    fn apply_sensors(&mut self, s: &Sensors) {
        let Some(enc) = self.encoder else { return };
        self.raw_counts = enc.counts(s.motor_angle_rad) - self.lost_counts;
        self.velocity_cps = enc.counts_per_s(s.motor_velocity_rad_s);
        self.mark = s.mark;
        let inverted = self
            .sdo
            .od()
            .get_u8(Index(idx::HOME_SWITCH_POLARITY), SubIndex(0))
            .unwrap_or(0)
            == 1;
        for e in &s.edges {
            let pos = wrap_i32(enc.counts(e.angle_rad) - self.lost_counts + self.offset);
            let kind = match (e.kind, inverted) {
                (EdgeKind::MarkRising, true) => EdgeKind::MarkFalling,
                (EdgeKind::MarkFalling, true) => EdgeKind::MarkRising,
                (k, _) => k,
            };
            self.touch.on_edge(kind, pos);
        }
        self.edges.extend(s.edges.iter().copied());
    }

    /// Write the drive's outputs into its dictionary.
    /// The published objects and the event-driven TPDOs whose values changed.
    fn publish(&mut self) {
        self.publish_objects();
        self.offer_event_tpdos();
    }

    /// The objects the drive publishes (statusword, position, inputs, touch
    /// probes, …), from its state now.
    fn publish_objects(&mut self) {
        let pos = self.position();
        let mark = self.home_switch();
        let (neg, posl) = self.limits;
        let vel = self
            .velocity_cps
            .round()
            .clamp(f64::from(i32::MIN), f64::from(i32::MAX)) as i32;
        let torque_permille = (self.torque_nm / self.params.rated_torque_nm * 1000.0)
            .round()
            .clamp(-32768.0, 32767.0) as i16;
        let target = self
            .sdo
            .od()
            .get_i32(Index(idx::TARGET_POSITION), SubIndex(0))
            .unwrap_or(0);
        let sw = self.statusword();
        let reg = if self.faults.any() {
            ErrorRegister::GENERIC
                | if self.faults.watchdog || self.faults.connection {
                    ErrorRegister::COMMUNICATION
                } else {
                    0
                }
                | if self.faults.limit || self.faults.following {
                    ErrorRegister::DEVICE_PROFILE
                } else {
                    0
                }
        } else {
            0
        };
        let inputs = u32::from(neg) | (u32::from(posl) << 1) | (u32::from(mark) << 2);
        let od = self.sdo.od_mut();
        let set = |od: &mut ObjectDictionary, i: u16, v: protocol::od::Value| {
            let _ = od.set(Index(i), SubIndex(0), v);
        };
        set(od, idx::POSITION_ACTUAL, pos.into());
        set(od, idx::VELOCITY_ACTUAL, vel.into());
        set(od, idx::TORQUE_ACTUAL, torque_permille.into());
        set(od, idx::DIGITAL_INPUTS, inputs.into());
        set(od, idx::STATUSWORD, sw.into());
        set(od, idx::MODES_DISPLAY, self.mode.into());
        set(od, idx::ERROR_REGISTER, reg.into());
        set(od, idx::ERROR_CODE, self.error_code.into());
        set(
            od,
            idx::FOLLOWING_ERROR_ACTUAL,
            target.wrapping_sub(pos).into(),
        );
        set(od, idx::TOUCH_PROBE_STATUS, self.touch.status(mark).into());
        for k in 0..4u16 {
            set(
                od,
                idx::TOUCH_PROBE_1_POS + k,
                self.touch.value(usize::from(k)).into(),
            );
        }
    }

    /// Event-driven TPDOs (types 254/255) whose mapped values changed, in
    /// NMT operational: queued now, so that on a SYNC they go before the
    /// synchronous TPDOs of the same cycle.
    fn offer_event_tpdos(&mut self) {
        if self.nmt.state() != NodeState::Operational {
            return;
        }
        let now = Timestamp::ZERO + self.sim_time;
        for k in 0..2 {
            let Some(t) = self.tpdo[k].as_mut() else {
                continue;
            };
            let TpdoTrigger::Event(schedule) = &mut t.trigger else {
                continue;
            };
            let mut buf = [0u8; 8];
            if let Ok(n) = t.mapping.pack(self.sdo.od(), &mut buf)
                && schedule.offer(now, &buf[..n])
                && let Ok(f) = Frame::new(t.cob, &buf[..n])
            {
                self.tx.push_back(f);
            }
        }
    }

    fn statusword(&self) -> u16 {
        let mut f = StatusFlags {
            voltage_enabled: matches!(
                self.power,
                PowerState::SwitchedOn
                    | PowerState::OperationEnabled
                    | PowerState::QuickStopActive
                    | PowerState::FaultReactionActive
                    | PowerState::ReadyToSwitchOn
            ),
            warning: false,
            remote: true,
            target_reached: false,
            internal_limit_active: self.limited || self.limits.0 || self.limits.1,
            mode_bit_12: false,
            mode_bit_13: false,
            manufacturer: 0,
        };
        let enabled = self.power == PowerState::OperationEnabled;
        match self.mode {
            6 => {
                f.mode_bit_12 = self.homing == Homing::Attained;
                f.mode_bit_13 = self.homing == Homing::Error;
                // CiA 402 homing: 13/12/10 = 000 in progress, 001 not
                // started or interrupted, 011 attained, 10x error (bit 10
                // = at rest)
                f.target_reached = match self.homing {
                    Homing::Attained | Homing::Idle => true,
                    Homing::Error => self.velocity_cps.abs() < 50.0,
                    Homing::Searching { .. } | Homing::Stopping => false,
                };
            }
            8 => {
                f.mode_bit_12 = enabled;
                f.mode_bit_13 = self.faults.following;
            }
            9 | 10 => f.mode_bit_12 = enabled,
            3 => {
                // Profile velocity: bit 10 target reached (the demand at
                // 0x60FF and the motor within 50 counts/s of it), bit 12
                // speed is zero.
                let target = f64::from(
                    self.sdo
                        .od()
                        .get_i32(Index(idx::TARGET_VELOCITY), SubIndex(0))
                        .unwrap_or(0),
                );
                f.target_reached =
                    self.pv_cmd_v == target && (self.velocity_cps - target).abs() < 50.0;
                f.mode_bit_12 = self.velocity_cps.abs() < 50.0;
            }
            _ => {}
        }
        Statusword::encode(self.power, f).0
    }

    // ---- NMT, SDO and PDO bookkeeping ----

    fn drain_nmt(&mut self, now: Timestamp) {
        while let Some(ev) = self.nmt.poll_event() {
            match ev {
                NmtEvent::StateChanged { to, from } => {
                    self.hb.set_state(to);
                    if to == NodeState::Operational {
                        self.reload_pdos();
                    }
                    let left_operational = (to == NodeState::Stopped && from != NodeState::Stopped)
                        || (from == NodeState::Operational && to == NodeState::PreOperational);
                    if left_operational && self.power.drive_function_enabled() {
                        self.abort_connection(now);
                        self.evaluate(now);
                    }
                }
                NmtEvent::ResetApplication | NmtEvent::ResetCommunication => {
                    let app = ev == NmtEvent::ResetApplication;
                    if self.power.drive_function_enabled() {
                        // the option in force before the reset decides
                        self.abort_connection(now);
                    }
                    self.reset_od(app);
                    if app {
                        self.offset = 0;
                        self.touch = TouchProbe::new();
                    }
                    let hb_ms = self
                        .sdo
                        .od()
                        .get_u16(Index(idx::HEARTBEAT), SubIndex(0))
                        .unwrap_or(0);
                    self.hb.set_producer_time_ms(now, hb_ms);
                    self.configure_master_hb();
                    self.emcy.set_inhibit_100us(
                        self.sdo
                            .od()
                            .get_u16(Index(idx::EMCY_INHIBIT), SubIndex(0))
                            .unwrap_or(0),
                    );
                    self.reload_pdos();
                    self.evaluate(now);
                }
            }
        }
    }

    fn reset_od(&mut self, application: bool) {
        let od = self.sdo.od_mut();
        let defaults: Vec<(Index, SubIndex, protocol::od::Value)> = od
            .objects()
            .filter(|o| application || (0x1000..=0x1FFF).contains(&o.index().0))
            .flat_map(|o| {
                let index = o.index();
                o.entries()
                    .map(move |(s, e)| (index, s, e.default_value().clone()))
                    .collect::<Vec<_>>()
            })
            .collect();
        for (i, s, v) in defaults {
            let _ = od.set(i, s, v);
        }
    }

    fn drain_sdo(&mut self, now: Timestamp) {
        let mut cw_written = false;
        while let Some(w) = self.sdo.poll_event() {
            if w.index.0 == idx::COB_ID_SYNC {
                self.filter_dirty = true;
            }
            match w.index.0 {
                idx::HEARTBEAT => {
                    let ms = self.sdo.od().get_u16(w.index, w.sub).unwrap_or(0);
                    self.hb.set_producer_time_ms(now, ms);
                }
                idx::EMCY_INHIBIT => {
                    self.emcy
                        .set_inhibit_100us(self.sdo.od().get_u16(w.index, w.sub).unwrap_or(0));
                }
                idx::CONSUMER_HEARTBEAT => self.configure_master_hb(),
                idx::CONTROLWORD => {
                    cw_written = true;
                    // a quick stop forced by 0x6007 has done its part once the
                    // drive is in Quick stop active: the master's next command
                    // decides from there (transition 12 or 16)
                    if self.power == PowerState::QuickStopActive {
                        self.forced_quick_stop = false;
                    }
                }
                idx::MODES => cw_written = true,
                0x1400..=0x1BFF => self.reload_pdos(),
                _ => {}
            }
        }
        self.after_od_change(now);
        if cw_written {
            self.evaluate(now);
            self.publish();
        }
    }

    fn after_od_change(&mut self, _now: Timestamp) {
        let f = self
            .sdo
            .od()
            .get_u16(Index(idx::TOUCH_PROBE_FUNCTION), SubIndex(0))
            .unwrap_or(0);
        if f != self.touch.function() {
            self.touch.set_function(f);
            self.publish();
        }
    }

    fn reload_pdos(&mut self) {
        self.filter_dirty = true;
        let od = self.sdo.od();
        for k in 0..2u16 {
            let n = k + 1;
            self.tpdo[usize::from(k)] =
                CommParams::read(od, PdoKind::Transmit, n)
                    .ok()
                    .and_then(|c| {
                        let cob = valid_cob(c.cob_id)?;
                        let mapping = PdoMapping::read(od, PdoKind::Transmit, n).ok()?;
                        let trigger = match c.transmission {
                            TransmissionType::EventManufacturer
                            | TransmissionType::EventProfile => {
                                TpdoTrigger::Event(EventTpdoSchedule::from_params(&c))
                            }
                            t if t.is_synchronous() => {
                                TpdoTrigger::Sync(SyncTpdoSchedule::from_params(&c))
                            }
                            _ => return None,
                        };
                        (mapping.byte_len() > 0).then_some(Tpdo {
                            cob,
                            mapping,
                            trigger,
                        })
                    });
            self.rpdo[usize::from(k)] =
                CommParams::read(od, PdoKind::Receive, n)
                    .ok()
                    .and_then(|c| {
                        let cob = valid_cob(c.cob_id)?;
                        let mapping = PdoMapping::read(od, PdoKind::Receive, n).ok()?;
                        (mapping.byte_len() > 0).then_some(Rpdo {
                            cob,
                            mapping,
                            event_timer_ms: c.event_timer_ms,
                        })
                    });
        }
    }
}

#[derive(Debug, Clone, Copy)]
enum Fault {
    Limit { positive: bool },
    Following,
    Watchdog,
    Plant,
    Connection,
    Injected(u16),
}

/// Manufacturer byte 0 of the EMCY of an injected fault.
pub const INJECTED_FAULT_MARK: u8 = 0xFE;

fn valid_cob(c: PdoCobId) -> Option<CanId> {
    c.valid.then_some(c.can_id)
}

fn ramp(from: f64, to: f64, step: f64) -> f64 {
    if (to - from).abs() <= step {
        to
    } else {
        from + step * (to - from).signum()
    }
}

fn wrap_i32(v: i64) -> i32 {
    v as i32
}

/// Parameters of a drive from the configuration (for the EDS and tools).
pub fn params(cfg: &Config) -> DriveParams {
    let dy = &cfg.robot.dynamics;
    DriveParams {
        counts_per_rev: dy.encoder_counts_per_rev,
        rated_torque_nm: dy.rated_torque_nm,
        peak_torque_nm: dy.peak_torque_nm,
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)] // tests: a failed unwrap is a failed test

    use super::*;
    use std::time::Duration;

    fn at_ms(ms: u64) -> Timestamp {
        Timestamp::from_duration(Duration::from_millis(ms))
    }

    fn frame(id: u16, data: &[u8]) -> Frame {
        Frame::new(CanId::Standard(id), data).unwrap()
    }

    fn drain(d: &mut Drive) -> Vec<Frame> {
        std::iter::from_fn(|| d.poll_transmit()).collect()
    }

    fn heartbeats(frames: &[Frame]) -> Vec<u8> {
        frames
            .iter()
            .filter(|f| f.standard_id() == Some(0x701))
            .map(|f| f.data()[0])
            .collect()
    }

    /// Let time pass the way the driver does: wake at `poll_timeout`.
    fn run_until(d: &mut Drive, end: Timestamp) -> Vec<(Timestamp, Frame)> {
        let mut out = Vec::new();
        while let Some(t) = d.poll_timeout().filter(|t| *t <= end) {
            d.handle_timeout(t);
            out.extend(drain(d).into_iter().map(|f| (t, f)));
        }
        out
    }

    #[test]
    fn a_sensor_change_goes_in_the_event_tpdo2_of_the_next_sync_before_tpdo1() {
        let node = NodeId::new(1).unwrap();
        let cfg = Config::default_config();
        let mut d = Drive::new(node, &cfg, at_ms(0));
        let mut sensors = Sensors {
            cycle: 0,
            motor_angle_rad: 0.0,
            motor_velocity_rad_s: 0.0,
            mark: false,
            limit_negative: false,
            limit_positive: false,
            edges: Vec::new(),
        };
        d.power_on(&sensors);
        d.boot(at_ms(0));
        // TPDO2 event-driven (0x1801:2 := 255), then NMT start
        d.handle_frame(
            at_ms(1),
            &frame(0x601, &[0x2F, 0x01, 0x18, 2, 0xFF, 0, 0, 0]),
        );
        assert_eq!(
            drain(&mut d).last().map(|f| f.data()[0]),
            Some(0x60),
            "download confirmed"
        );
        d.handle_frame(at_ms(2), &frame(0x000, &[0x01, 0x01]));
        let sync = |d: &mut Drive, ms: u64| {
            d.handle_frame(at_ms(ms), &frame(0x080, &[]));
            drain(d)
        };
        for k in 0..10 {
            sync(&mut d, 4 + 2 * k);
        }
        // the mark goes high in sample k+1: nothing is sent on the sensors
        sensors.cycle = 11;
        sensors.mark = true;
        d.handle_sensors(at_ms(23), &sensors);
        assert!(drain(&mut d).is_empty(), "no TPDO2 between SYNCs");
        // on SYNC k+1: TPDO2 with the mark, then TPDO1
        let ids: Vec<u16> = sync(&mut d, 24)
            .iter()
            .filter_map(Frame::standard_id)
            .collect();
        assert_eq!(ids, [0x281, 0x181], "{ids:x?}");
    }

    #[test]
    fn the_receive_filter_follows_the_dictionary_and_changes_before_the_sdo_answer() {
        let node = NodeId::new(1).unwrap();
        let mut d = Drive::new(node, &Config::default_config(), at_ms(0));
        let ids = |v: &[u16]| {
            v.iter()
                .map(|i| CanId::Standard(*i))
                .collect::<BTreeSet<_>>()
        };
        let sdo = |d: &mut Drive, t: u64, index: u16, sub: u8, value: u32| {
            let [i0, i1] = index.to_le_bytes();
            let [v0, v1, v2, v3] = value.to_le_bytes();
            d.handle_frame(
                at_ms(t),
                &frame(0x601, &[0x23, i0, i1, sub, v0, v1, v2, v3]),
            );
        };
        // NMT, SYNC, SDO requests and the two default RPDOs, before boot-up
        assert_eq!(
            d.poll_receive_filter(),
            Some(ids(&[0x000, 0x080, 0x201, 0x301, 0x601]))
        );
        d.boot(at_ms(0));
        drain(&mut d);
        assert_eq!(d.poll_receive_filter(), None, "nothing changed");
        // the master's heartbeat once 0x1016:1 watches node 127
        sdo(&mut d, 10, 0x1016, 1, 0x007F_012C);
        assert_eq!(
            d.poll_receive_filter(),
            Some(ids(&[0x000, 0x080, 0x201, 0x301, 0x601, 0x77F]))
        );
        assert_eq!(
            drain(&mut d).len(),
            1,
            "the SDO answer, sent after the filter"
        );
        // RPDO1 invalid, then moved to 0x211
        sdo(&mut d, 20, 0x1400, 1, 0x8000_0201);
        assert_eq!(
            d.poll_receive_filter(),
            Some(ids(&[0x000, 0x080, 0x301, 0x601, 0x77F]))
        );
        sdo(&mut d, 30, 0x1400, 1, 0x0000_0211);
        assert_eq!(
            d.poll_receive_filter(),
            Some(ids(&[0x000, 0x080, 0x211, 0x301, 0x601, 0x77F]))
        );
        // a write elsewhere in the dictionary changes nothing
        sdo(&mut d, 40, 0x1017, 0, 100);
        assert_eq!(d.poll_receive_filter(), None);
        drain(&mut d);
        // reset communication: the defaults again
        d.handle_frame(at_ms(50), &frame(0x000, &[0x82, 0x01]));
        assert_eq!(
            d.poll_receive_filter(),
            Some(ids(&[0x000, 0x080, 0x201, 0x301, 0x601]))
        );
    }

    #[test]
    fn a_lost_master_heartbeat_is_emcy_0x8130_once_0x1016_watches_it() {
        let node = NodeId::new(1).unwrap();
        let mut d = Drive::new(node, &Config::default_config(), at_ms(0));
        d.boot(at_ms(0));
        drain(&mut d);
        // no entry: a silent master is nobody's business
        d.handle_frame(at_ms(10), &frame(0x77F, &[0x05]));
        assert!(run_until(&mut d, at_ms(2000)).is_empty());
        // 0x1016:1 := node 127, 300 ms
        d.handle_frame(
            at_ms(2000),
            &frame(0x601, &[0x23, 0x16, 0x10, 1, 0x2C, 0x01, 0x7F, 0x00]),
        );
        assert_eq!(
            drain(&mut d),
            [frame(0x581, &[0x60, 0x16, 0x10, 1, 0, 0, 0, 0])]
        );
        // armed by the first heartbeat; kept alive by the next ones
        for t in [2100, 2350, 2600] {
            d.handle_frame(at_ms(t), &frame(0x77F, &[0x05]));
            assert!(
                run_until(&mut d, at_ms(t + 240)).is_empty(),
                "alive at {t} ms"
            );
        }
        // the heartbeat of another node does not feed it
        d.handle_frame(at_ms(2800), &frame(0x702, &[0x05]));
        let got = run_until(&mut d, at_ms(3000));
        let emcy: Vec<(u64, Frame)> = got
            .iter()
            .filter(|(_, f)| f.standard_id() == Some(0x081))
            .map(|(t, f)| (t.since_epoch().as_millis() as u64, *f))
            .collect();
        assert_eq!(emcy.len(), 1, "{got:?}");
        assert_eq!(emcy[0].0, 2900, "300 ms after the last heartbeat");
        assert_eq!(
            &emcy[0].1.data()[..3],
            [0x30, 0x81, 0x11],
            "0x8130, generic + communication"
        );
    }

    #[test]
    fn heartbeat_exactly_every_0x1017_ms_with_the_nmt_state() {
        let node = NodeId::new(1).unwrap();
        let mut d = Drive::new(node, &Config::default_config(), at_ms(0));
        d.boot(at_ms(0));
        assert_eq!(drain(&mut d), [frame(0x701, &[0x00])], "boot-up only");
        assert_eq!(d.poll_timeout(), None, "0x1017 = 0: no heartbeat");
        // 0x1017 = 40 ms by expedited SDO download at t = 1000 ms
        d.handle_frame(
            at_ms(1000),
            &frame(0x601, &[0x2B, 0x17, 0x10, 0, 40, 0, 0, 0]),
        );
        assert_eq!(
            drain(&mut d),
            [frame(0x581, &[0x60, 0x17, 0x10, 0, 0, 0, 0, 0])]
        );
        let got = run_until(&mut d, at_ms(1119));
        let times: Vec<u64> = got
            .iter()
            .map(|(t, _)| t.since_epoch().as_millis() as u64)
            .collect();
        assert_eq!(times, [1040, 1080]);
        assert_eq!(
            heartbeats(&got.iter().map(|(_, f)| *f).collect::<Vec<_>>()),
            [0x7F, 0x7F]
        );
        // NMT start: the next heartbeat, on schedule, says operational
        d.handle_frame(at_ms(1100), &frame(0x000, &[0x01, 0x01]));
        let got = run_until(&mut d, at_ms(1200));
        let got: Vec<(u64, u8)> = got
            .iter()
            .map(|(t, f)| (t.since_epoch().as_millis() as u64, f.data()[0]))
            .collect();
        assert_eq!(got, [(1120, 0x05), (1160, 0x05), (1200, 0x05)]);
        // NMT stop: 0x04; 0x1017 = 0 stops them (SDO is not served when
        // stopped, so go to pre-operational first)
        d.handle_frame(at_ms(1210), &frame(0x000, &[0x02, 0x01]));
        let got = run_until(&mut d, at_ms(1240));
        assert_eq!(got.len(), 1);
        assert_eq!(got[0].1.data(), [0x04]);
        d.handle_frame(at_ms(1250), &frame(0x000, &[0x80, 0x01]));
        d.handle_frame(
            at_ms(1250),
            &frame(0x601, &[0x2B, 0x17, 0x10, 0, 0, 0, 0, 0]),
        );
        drain(&mut d);
        assert!(run_until(&mut d, at_ms(5000)).is_empty());
    }

    /// A drive presenting its own committed EDS ([`from_eds`]) answers SDO
    /// as the built-in one: 0x1018:2 uploads the product code, and modes of
    /// operation the drive does not run are refused.
    #[test]
    fn a_drive_from_its_own_eds_answers_sdo() {
        let node = NodeId::new(2).unwrap();
        let cfg = Config::default_config();
        let path = concat!(env!("CARGO_MANIFEST_DIR"), "/eds/drive-sim.eds");
        let loaded = from_eds::load(std::path::Path::new(path), node).unwrap();
        assert_eq!(loaded.skipped, []);
        let mut d = Drive::with_dictionary(node, &cfg, loaded.od, at_ms(0));
        d.boot(at_ms(0));
        assert_eq!(drain(&mut d), [frame(0x702, &[0x00])], "boot-up");
        // upload 0x1018:2: expedited, 4 bytes (0x43)
        d.handle_frame(at_ms(1), &frame(0x602, &[0x40, 0x18, 0x10, 2, 0, 0, 0, 0]));
        let pc = cfg.drive.product_code.to_le_bytes();
        assert_eq!(
            drain(&mut d),
            [frame(
                0x582,
                &[0x43, 0x18, 0x10, 2, pc[0], pc[1], pc[2], pc[3]]
            )]
        );
        // 0x6060 := 1 (profile position, not run): abort 0x06090030
        d.handle_frame(at_ms(2), &frame(0x602, &[0x2F, 0x60, 0x60, 0, 1, 0, 0, 0]));
        assert_eq!(
            drain(&mut d),
            [frame(0x582, &[0x80, 0x60, 0x60, 0, 0x30, 0x00, 0x09, 0x06])]
        );
        // 0x6060 := 10 (CST)
        d.handle_frame(at_ms(3), &frame(0x602, &[0x2F, 0x60, 0x60, 0, 10, 0, 0, 0]));
        assert_eq!(
            drain(&mut d),
            [frame(0x582, &[0x60, 0x60, 0x60, 0, 0, 0, 0, 0])]
        );
        assert_eq!(d.od().get_i8(Index(0x6060), SubIndex(0)), Ok(10));
    }

    #[test]
    fn a_lost_plant_keeps_the_drive_in_fault_against_a_reset() {
        let node = NodeId::new(1).unwrap();
        let mut d = Drive::new(node, &Config::default_config(), at_ms(0));
        d.boot(at_ms(0));
        d.plant_lost(at_ms(1));
        let emcy: Vec<Frame> = drain(&mut d)
            .into_iter()
            .filter(|f| f.standard_id() == Some(0x81))
            .collect();
        assert_eq!(emcy.len(), 1);
        assert_eq!(&emcy[0].data()[..2], [0x00, 0x50], "0x5000 device hardware");
        // fault reaction → Fault at the next evaluations (no motion)
        for k in 0..3 {
            d.handle_frame(at_ms(2 + k), &frame(0x080, &[]));
        }
        assert_eq!(d.power_state(), PowerState::Fault);
        // fault reset by SDO (rising edge of bit 7): refused, still Fault
        d.handle_frame(
            at_ms(10),
            &frame(0x601, &[0x2B, 0x40, 0x60, 0, 0x80, 0, 0, 0]),
        );
        d.handle_frame(at_ms(11), &frame(0x080, &[]));
        assert_eq!(d.power_state(), PowerState::Fault);
        assert!(
            !drain(&mut d)
                .iter()
                .any(|f| f.standard_id() == Some(0x81) && f.data()[..2] == [0, 0]),
            "no error-reset EMCY"
        );
    }
}
