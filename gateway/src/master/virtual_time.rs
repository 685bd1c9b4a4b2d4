//! The master against four simulated drives and the plant in one process,
//! in virtual time (docs/ARCHITECTURE.md, "The master"): like quinn-proto's
//! test `Pair`, the clock jumps to the earliest timer of any party once no
//! frame is in flight, so seconds of bus time run in milliseconds and every
//! run is the same. A filter between the master and each drive drops or
//! answers frames in the drive's place, to make the faults a real bus has.

use std::collections::VecDeque;
use std::time::Duration;

use drive_sim::drive::Drive;
use drive_sim::drive::profile::DriveProfile;
use drive_sim::world::{InitialPose, World};
use protocol::cia402::PowerState;
use protocol::nmt::NodeState;
use protocol::sdo::SdoAbort;
use protocol::{CobId, Frame, NodeId, Timestamp};

use super::MasterError;
use super::bringup::{BringupOptions, Identity};
use super::machine::{Alarm, Master, MasterEvent};
use crate::config::Config;

/// What the filter does with a frame from the master to a drive.
enum Action {
    /// Deliver it.
    Pass,
    /// Lose it.
    Drop,
    /// Do not deliver it; the master receives this instead (an answer in
    /// the drive's place).
    Answer(Frame),
}

type Filter = Box<dyn FnMut(NodeId, &Frame) -> Action>;

/// The master, the drives (a `None` never boots), the plant, one clock.
struct Pair {
    master: Master,
    drives: Vec<Option<Drive>>,
    world: World,
    now: Timestamp,
    period: Duration,
    filter: Filter,
    /// Frames from the drives to the master, in order.
    to_master: VecDeque<Frame>,
    /// Per drive, the torque reported for the SYNC being stepped.
    reports: Vec<Option<f64>>,
    /// Every frame the master sent.
    sent: Vec<Frame>,
    /// Every frame the master received.
    delivered: Vec<Frame>,
    /// Frames from the drives that reach the master (false: lost).
    uplink: Box<dyn FnMut(&Frame) -> bool>,
}

const NODES: [u8; 4] = [1, 2, 3, 4];

/// The virtual time a round of frames takes: a request and its answer of
/// 8 data bytes at 1 Mbit/s (about 2 × 130 bit times, ISO 11898-1 stuffing).
const HOP: Duration = Duration::from_micros(260);

fn node(k: u8) -> NodeId {
    NodeId::new(k).unwrap()
}

fn gateway_config() -> Config {
    Config::load(None).expect("the built-in configuration")
}

impl Pair {
    /// Drives of `profiles` at nodes 1..=4 (`None`: absent), seed 7.
    fn new(profiles: [Option<DriveProfile>; 4], cfg: &Config) -> Pair {
        let sim = drive_sim::config::Config::default_config();
        let world = World::new(&sim, 7, InitialPose::Random).expect("world");
        let now = Timestamp::from_micros(1_000);
        let drives = profiles
            .iter()
            .enumerate()
            .map(|(i, p)| {
                p.map(|p| {
                    let mut d = Drive::with_profile(node(NODES[i]), &sim, p, now);
                    d.power_on(&world.sensors(i));
                    d.boot(now);
                    d
                })
            })
            .collect();
        let nodes: Vec<NodeId> = NODES.iter().map(|n| node(*n)).collect();
        let mut p = Pair {
            master: Master::new(&nodes, cfg.bus.sdo_timeout()),
            drives,
            world,
            now,
            period: cfg.bus.sync_period(),
            filter: Box::new(|_, _| Action::Pass),
            to_master: VecDeque::new(),
            reports: vec![None; 4],
            sent: Vec::new(),
            delivered: Vec::new(),
            uplink: Box::new(|_| true),
        };
        // the drives' boot-ups, before the master begins
        while p.exchange() {}
        p
    }

    fn all_default(cfg: &Config) -> Pair {
        Pair::new([Some(DriveProfile::Default); 4], cfg)
    }

    fn with_filter(mut self, f: impl FnMut(NodeId, &Frame) -> Action + 'static) -> Pair {
        self.filter = Box::new(f);
        self
    }

    /// Move every frame in flight, step the plant when every drive has
    /// reported its SYNC; true when anything moved.
    fn exchange(&mut self) -> bool {
        let mut moved = false;
        while let Some(f) = self.master.poll_transmit(self.now) {
            moved = true;
            self.sent.push(f);
            for (i, d) in self.drives.iter_mut().enumerate() {
                let Some(d) = d else { continue };
                match (self.filter)(d.node(), &f) {
                    Action::Pass => {
                        if let Some(r) = d.handle_frame(self.now, &f) {
                            self.reports[i] = Some(r.torque_nm);
                        }
                    }
                    Action::Drop => {}
                    Action::Answer(a) => self.to_master.push_back(a),
                }
            }
        }
        let live: Vec<usize> = (0..4).filter(|i| self.drives[*i].is_some()).collect();
        if !live.is_empty() && live.iter().all(|i| self.reports[*i].is_some()) {
            let torques: [f64; 4] = std::array::from_fn(|i| self.reports[i].unwrap_or(0.0));
            let sensors = self.world.step(torques, self.period);
            for i in &live {
                if let Some(d) = self.drives[*i].as_mut() {
                    d.handle_sensors(self.now, &sensors[*i]);
                }
                self.reports[*i] = None;
            }
            moved = true;
        }
        for d in self.drives.iter_mut().flatten() {
            while let Some(f) = d.poll_transmit() {
                if (self.uplink)(&f) {
                    self.to_master.push_back(f);
                }
            }
        }
        while let Some(f) = self.to_master.pop_front() {
            moved = true;
            let _ = self.master.handle_frame(self.now, &f);
            self.delivered.push(f);
        }
        moved
    }

    /// Run the timers due now.
    fn run_timers(&mut self) {
        for d in self.drives.iter_mut().flatten() {
            if d.poll_timeout().is_some_and(|t| t <= self.now) {
                d.handle_timeout(self.now);
            }
        }
        if self.master.poll_timeout().is_some_and(|t| t <= self.now) {
            self.master.handle_timeout(self.now);
        }
    }

    /// Advance the clock to the earliest timer (at most to `limit`) and run
    /// the timers due.
    fn tick(&mut self, limit: Timestamp) {
        let next = self
            .drives
            .iter()
            .flatten()
            .filter_map(Drive::poll_timeout)
            .chain(self.master.poll_timeout())
            .min()
            .unwrap_or(limit)
            .min(limit);
        self.now = self.now.max(next);
        self.run_timers();
    }

    /// Run until `done` says so or `limit` of virtual time has passed.
    fn run_until(&mut self, limit: Duration, mut done: impl FnMut(&mut Pair) -> bool) -> bool {
        let end = self.now + limit;
        loop {
            let moved = self.exchange();
            if done(self) {
                return true;
            }
            if self.now >= end {
                return false;
            }
            if moved {
                // a round of frames takes bus time: an exchange that never
                // ends (a drive that never takes a command) meets its
                // deadline as on a real bus
                self.now += HOP;
                self.run_timers();
            } else {
                self.tick(end);
            }
        }
    }

    /// Bring-up to its end; its result and the virtual time it took.
    fn bring_up(
        &mut self,
        cfg: &Config,
        opts: BringupOptions,
    ) -> (Result<Vec<Identity>, MasterError>, Duration) {
        let start = self.now;
        self.master.start_bringup(self.now, cfg, opts);
        let mut result = None;
        let finished = self.run_until(Duration::from_secs(120), |p| {
            match p.master.poll_event() {
                Some(MasterEvent::BroughtUp(ids)) => result = Some(Ok(ids)),
                Some(MasterEvent::BringupFailed(e)) => result = Some(Err(e)),
                Some(MasterEvent::CycleInputs { .. }) | None => {}
            }
            result.is_some()
        });
        assert!(finished, "bring-up did not end in 120 s of virtual time");
        let took = self.now.since_epoch() - start.since_epoch();
        (result.expect("an end"), took)
    }

    fn drive(&self, k: usize) -> &Drive {
        self.drives[k].as_ref().expect("drive")
    }

    /// SDO requests the master sent to `node` for `index` (CiA 301 §7.2.4.3:
    /// index at bytes 1..3 of the request).
    fn requests(&self, n: u8, index: u16) -> usize {
        let cob = CobId::sdo_rx(node(n)).raw();
        self.sent
            .iter()
            .filter(|f| f.standard_id() == Some(cob))
            .filter(|f| is_request(f, node(n), index))
            .count()
    }
}

fn opts() -> BringupOptions {
    BringupOptions::default()
}

/// An SDO request for `index` to `n` (a client-to-server frame).
fn is_request(f: &Frame, n: NodeId, index: u16) -> bool {
    f.standard_id() == Some(CobId::sdo_rx(n).raw())
        && f.data().len() == 8
        && u16::from_le_bytes([f.data()[1], f.data()[2]]) == index
        && f.data()[0] & 0xE0 != 0x80
}

/// The server's abort of the request `req` (CiA 301 §7.2.4.3.17).
fn abort_of(n: NodeId, req: &Frame, abort: SdoAbort) -> Frame {
    let d = req.data();
    let mut b = [0x80, d[1], d[2], d[3], 0, 0, 0, 0];
    b[4..].copy_from_slice(&abort.code().to_le_bytes());
    Frame::new(CobId::sdo_tx(n), &b).unwrap()
}

/// The server's confirmation of the expedited download `req`.
fn download_ok(n: NodeId, req: &Frame) -> Frame {
    let d = req.data();
    Frame::new(CobId::sdo_tx(n), &[0x60, d[1], d[2], d[3], 0, 0, 0, 0]).unwrap()
}

/// An NMT command frame (COB-ID 0) for `n` or for all nodes.
fn is_nmt(f: &Frame, command: u8, n: NodeId) -> bool {
    f.standard_id() == Some(0)
        && f.data().len() == 2
        && f.data()[0] == command
        && (f.data()[1] == 0 || f.data()[1] == n.get())
}

#[test]
fn bring_up_identifies_configures_starts_and_enables_every_drive() {
    let cfg = gateway_config();
    let mut p = Pair::all_default(&cfg);
    let (r, took) = p.bring_up(&cfg, opts());
    let ids = r.expect("bring-up");
    assert_eq!(ids.len(), 4);
    for (k, id) in ids.iter().enumerate() {
        assert_eq!(id.node, NODES[k]);
        assert_eq!(id.device_type & 0xFFFF, 0x0192);
        assert_eq!(id.bringup.mode.name(), "CST");
        // the simulated drive boots with its heartbeat off (0x1017 = 0)
        let w = &id.bringup.workarounds;
        assert!(w.len() == 1 && w[0].starts_with("0x1017: "), "{w:?}");
        assert_eq!(p.drive(k).power_state(), PowerState::OperationEnabled);
        assert_eq!(p.drive(k).nmt_state(), NodeState::Operational);
        assert_eq!(
            p.master.node_state(node(NODES[k])),
            Some(NodeState::Operational)
        );
    }
    // no SYNC during bring-up: the lockstep world has not moved
    assert_eq!(p.master.counts().syncs, 0);
    assert_eq!(p.world.cycle(), 0);
    assert!(p.master.alarms().is_empty(), "{:?}", p.master.alarms());
    assert!(!p.master.bringing_up());
    assert!(took < Duration::from_secs(2), "{took:?}");
}

#[test]
fn a_node_that_never_boots_fails_after_the_configured_attempts() {
    let cfg = gateway_config();
    let d = Some(DriveProfile::Default);
    let mut p = Pair::new([d, d, d, None], &cfg);
    let (r, took) = p.bring_up(&cfg, opts());
    match r {
        Err(MasterError::NoBootUp { node: 4, attempts }) => {
            assert_eq!(attempts, cfg.bus.boot_attempts);
        }
        other => panic!("{other:?}"),
    }
    let each = cfg.bus.boot_timeout();
    assert!(took >= each * cfg.bus.boot_attempts, "{took:?}");
    assert!(took < each * (cfg.bus.boot_attempts + 1), "{took:?}");
    // every attempt resets only the silent node once the others answered
    let resets = p.sent.iter().filter(|f| is_nmt(f, 0x82, node(4))).count();
    assert_eq!(resets, cfg.bus.boot_attempts as usize);
    assert_eq!(
        p.requests(1, 0x1000),
        0,
        "no identification before every node booted"
    );
}

#[test]
fn a_node_booted_late_is_found_by_the_next_reset() {
    let cfg = gateway_config();
    // node 3 loses the first reset communication: the second attempt finds it
    let mut lost = false;
    let mut p = Pair::all_default(&cfg).with_filter(move |n, f| {
        if n.get() == 3 && is_nmt(f, 0x82, n) && !lost {
            lost = true;
            return Action::Drop;
        }
        Action::Pass
    });
    let (r, took) = p.bring_up(&cfg, opts());
    r.expect("bring-up");
    assert!(took >= cfg.bus.boot_timeout(), "{took:?}");
}

#[test]
fn a_node_not_operational_after_every_nmt_start_fails_naming_it() {
    let cfg = gateway_config();
    let mut p =
        Pair::all_default(&cfg).with_filter(|n, f| match n.get() == 2 && is_nmt(f, 0x01, n) {
            true => Action::Drop,
            false => Action::Pass,
        });
    let (r, _) = p.bring_up(&cfg, opts());
    match r {
        Err(MasterError::NotOperational { node: 2, attempts }) => {
            assert_eq!(attempts, cfg.bus.boot_attempts);
        }
        other => panic!("{other:?}"),
    }
    // one start to all, then one to node 2 per further attempt
    let starts = p.sent.iter().filter(|f| is_nmt(f, 0x01, node(2))).count();
    assert_eq!(starts, cfg.bus.boot_attempts as usize);
    assert_ne!(p.drive(1).nmt_state(), NodeState::Operational);
}

#[test]
fn a_lost_nmt_start_is_sent_again() {
    let cfg = gateway_config();
    let mut lost = false;
    let mut p = Pair::all_default(&cfg).with_filter(move |n, f| {
        if n.get() == 1 && is_nmt(f, 0x01, n) && !lost {
            lost = true;
            return Action::Drop;
        }
        Action::Pass
    });
    let (r, _) = p.bring_up(&cfg, opts());
    r.expect("bring-up");
    let to_one = p
        .sent
        .iter()
        .filter(|f| f.standard_id() == Some(0) && f.data() == [0x01, 1])
        .count();
    assert_eq!(to_one, 1, "NMT start again to node 1 only");
}

#[test]
fn a_drive_that_never_enables_fails_after_the_enable_timeout() {
    let cfg = gateway_config();
    // node 3's controlword writes are confirmed but never reach the drive
    let mut p = Pair::all_default(&cfg).with_filter(|n, f| {
        if n.get() == 3 && is_request(f, n, 0x6040) {
            return Action::Answer(download_ok(n, f));
        }
        Action::Pass
    });
    let (r, took) = p.bring_up(&cfg, opts());
    match r {
        Err(e @ MasterError::NotEnabled { node: 3, .. }) => {
            let text = e.to_string();
            assert!(text.contains("switch on disabled"), "{text}");
            assert!(
                text.contains("did not take the walk's next command"),
                "{text}"
            );
        }
        other => panic!("{other:?}"),
    }
    assert!(took >= cfg.bus.enable_timeout(), "{took:?}");
    // (node 1, enabled first, has meanwhile faulted on its own RPDO
    // watchdog: no RPDO comes during bring-up; the stop follows)
    assert_ne!(p.drive(2).power_state(), PowerState::OperationEnabled);
}

#[test]
fn an_absent_optional_object_is_worked_around_and_recorded() {
    let cfg = gateway_config();
    let mut p = Pair::all_default(&cfg).with_filter(|n, f| {
        if n.get() == 2 && is_request(f, n, 0x607C) {
            return Action::Answer(abort_of(n, f, SdoAbort::ObjectDoesNotExist));
        }
        Action::Pass
    });
    let (r, _) = p.bring_up(&cfg, opts());
    let ids = r.expect("bring-up");
    let w = &ids[1].bringup.workarounds;
    assert!(w.iter().any(|x| x.starts_with("0x607C: ")), "{w:?}");
    assert!(
        !ids[0]
            .bringup
            .workarounds
            .iter()
            .any(|x| x.starts_with("0x607C"))
    );
}

#[test]
fn a_drive_without_rpdo1s_event_timer_is_brought_up_without_writing_it() {
    let cfg = gateway_config();
    // node 3's 0x1400 ends at sub-index 2: its answer to the upload of
    // 0x1400:0 says so (expedited, one byte)
    let mut p = Pair::all_default(&cfg).with_filter(|n, f| {
        if n.get() == 3 && is_request(f, n, 0x1400) && f.data()[0] == 0x40 && f.data()[3] == 0 {
            let d = [0x4F, 0x00, 0x14, 0x00, 2, 0, 0, 0];
            return Action::Answer(Frame::new(CobId::sdo_tx(n), &d).unwrap());
        }
        if n.get() == 3 && is_request(f, n, 0x1400) && f.data()[3] == 5 {
            return Action::Answer(abort_of(n, f, SdoAbort::SubIndexDoesNotExist));
        }
        Action::Pass
    });
    let (r, _) = p.bring_up(&cfg, opts());
    let ids = r.expect("bring-up succeeds without the event timer");
    let w = &ids[2].bringup.workarounds;
    assert!(
        w.iter().any(|x| x.starts_with("0x1400:5: 0x1400:0 = 2")),
        "{w:?}"
    );
    let writes_of = |n: u8| {
        p.sent
            .iter()
            .filter(|f| {
                is_request(f, node(n), 0x1400) && f.data()[0] & 0xE0 == 0x20 && f.data()[3] == 5
            })
            .count()
    };
    assert_eq!(writes_of(3), 0, "no write of 0x1400:5 to node 3");
    assert_eq!(writes_of(1), 1, "the others get theirs");
    // the report says which watchdog guards each node
    let guard = |k: usize| {
        ids[k]
            .bringup
            .objects
            .iter()
            .find(|c| c.object == "lost master")
            .map(|c| c.found.clone())
            .unwrap_or_default()
    };
    assert!(
        guard(2).starts_with("heartbeat consumer only ("),
        "{}",
        guard(2)
    );
    assert!(guard(0).starts_with("RPDO1 event timer ("), "{}", guard(0));
    assert!(guard(0).contains("and heartbeat consumer"), "{}", guard(0));
    assert!(
        !ids[0]
            .bringup
            .workarounds
            .iter()
            .any(|x| x.starts_with("0x1400"))
    );
}

#[test]
fn an_abort_connection_code_of_no_action_is_set_to_quick_stop() {
    let cfg = gateway_config();
    // 0x6007:0 uploads (CiA 402-2, INTEGER16): node 2 says 0 (no action),
    // node 3 says 1 (fault signal), node 4 has no such object; node 1 is
    // the simulated drive as it is (3, quick stop)
    let mut p = Pair::all_default(&cfg).with_filter(|n, f| {
        if !(is_request(f, n, 0x6007) && f.data()[0] == 0x40) {
            return Action::Pass;
        }
        match n.get() {
            2 | 3 => {
                let code = if n.get() == 2 { 0 } else { 1 };
                let d = [0x4B, 0x07, 0x60, 0x00, code, 0, 0, 0];
                Action::Answer(Frame::new(CobId::sdo_tx(n), &d).unwrap())
            }
            4 => Action::Answer(abort_of(n, f, SdoAbort::ObjectDoesNotExist)),
            _ => Action::Pass,
        }
    });
    let (r, _) = p.bring_up(&cfg, opts());
    let ids = r.expect("bring-up succeeds");
    let downloads = |n: u8| -> Vec<Vec<u8>> {
        p.sent
            .iter()
            .filter(|f| is_request(f, node(n), 0x6007) && f.data()[0] & 0xE0 == 0x20)
            .map(|f| f.data().to_vec())
            .collect()
    };
    assert_eq!(
        downloads(2),
        vec![vec![0x2B, 0x07, 0x60, 0x00, 3, 0, 0, 0]],
        "node 2's no action becomes a quick stop"
    );
    for n in [1, 3, 4] {
        assert!(downloads(n).is_empty(), "node {n}'s 0x6007 is kept");
    }
    let record = |k: usize| {
        ids[k]
            .bringup
            .objects
            .iter()
            .find(|c| c.object == "0x6007")
            .map(|c| (c.found.clone(), c.handling.clone()))
            .unwrap_or_default()
    };
    assert_eq!(record(0).0, "3");
    assert!(record(0).1.starts_with("quick stop"), "{:?}", record(0));
    assert_eq!(record(1).0, "0");
    assert!(
        record(1).1.starts_with("no action: set to 3"),
        "{:?}",
        record(1)
    );
    assert_eq!(record(2).0, "1");
    assert!(record(2).1.starts_with("fault signal"), "{:?}", record(2));
    assert!(
        ids[3]
            .bringup
            .workarounds
            .iter()
            .any(|w| w.starts_with("0x6007: no abort connection option code")),
        "{:?}",
        ids[3].bringup.workarounds
    );
    assert!(
        !ids[0]
            .bringup
            .workarounds
            .iter()
            .any(|w| w.starts_with("0x6007")),
        "{:?}",
        ids[0].bringup.workarounds
    );
}

#[test]
fn the_quirky_drive_is_brought_up_with_its_workarounds() {
    let mut cfg = gateway_config();
    // the profiles of the quirky family, as docs/REAL-DRIVES.md writes them
    for leg in [1, 3] {
        let (mut profile, _) = cfg.drive_profile(leg);
        profile.product_code = Some(drive_sim::drive::profile::QUIRKY_PRODUCT_CODE);
        profile.rated_torque_nm = Some(drive_sim::drive::profile::QUIRKY_RATED_TORQUE_NM);
        cfg.drives.push(profile);
    }
    let (d, q) = (Some(DriveProfile::Default), Some(DriveProfile::Quirky));
    let mut p = Pair::new([d, q, d, q], &cfg);
    let (r, _) = p.bring_up(&cfg, opts());
    let ids = r.expect("bring-up");
    for k in [1, 3] {
        let b = &ids[k].bringup;
        assert!((b.rated_torque_nm - 0.8).abs() < 1e-9, "{b:?}");
        let w = &b.workarounds;
        for obj in ["0x607C", "0x1006", "0x1017"] {
            assert!(
                w.iter().any(|x| x.starts_with(obj)),
                "node {}: {obj} in {w:?}",
                k + 1
            );
        }
        assert_eq!(p.drive(k).power_state(), PowerState::OperationEnabled);
    }
}

#[test]
fn an_abort_on_a_required_object_stops_bring_up_with_the_typed_code() {
    let cfg = gateway_config();
    let mut p = Pair::all_default(&cfg).with_filter(|n, f| {
        if n.get() == 4 && is_request(f, n, 0x6502) {
            return Action::Answer(abort_of(n, f, SdoAbort::UnsupportedAccess));
        }
        Action::Pass
    });
    let (r, _) = p.bring_up(&cfg, opts());
    match r {
        Err(MasterError::SdoAbort {
            node: 4,
            index: 0x6502,
            sub: 0,
            abort: SdoAbort::UnsupportedAccess,
        }) => {}
        other => panic!("{other:?}"),
    }
    // an abort is the drive's refusal: not retried
    assert_eq!(p.requests(4, 0x6502), 1);
    // nothing was configured: no download and no NMT start went out
    assert_eq!(p.requests(1, 0x1A00), 0);
    assert!(!p.sent.iter().any(|f| is_nmt(f, 0x01, node(1))));
}

#[test]
fn an_absent_required_object_is_not_worked_around() {
    let cfg = gateway_config();
    let mut p = Pair::all_default(&cfg).with_filter(|n, f| {
        if n.get() == 1 && is_request(f, n, 0x1801) {
            return Action::Answer(abort_of(n, f, SdoAbort::ObjectDoesNotExist));
        }
        Action::Pass
    });
    let (r, _) = p.bring_up(&cfg, opts());
    assert!(
        matches!(
            r,
            Err(MasterError::SdoAbort {
                node: 1,
                index: 0x1801,
                abort: SdoAbort::ObjectDoesNotExist,
                ..
            })
        ),
        "{r:?}"
    );
}

#[test]
fn an_unanswered_sdo_is_retried_then_times_out() {
    let cfg = gateway_config();
    let mut p = Pair::all_default(&cfg).with_filter(|n, f| {
        match n.get() == 2 && is_request(f, n, 0x6076) {
            true => Action::Drop,
            false => Action::Pass,
        }
    });
    let (r, took) = p.bring_up(&cfg, opts());
    assert!(
        matches!(
            r,
            Err(MasterError::SdoTimeout {
                node: 2,
                index: 0x6076,
                sub: 0
            })
        ),
        "{r:?}"
    );
    assert_eq!(p.requests(2, 0x6076), cfg.bus.sdo_attempts as usize);
    let timeout = cfg.bus.sdo_timeout();
    assert!(took >= timeout * cfg.bus.sdo_attempts, "{took:?}");
}

#[test]
fn a_profile_refusal_stops_before_any_write() {
    let mut cfg = gateway_config();
    let (mut profile, _) = cfg.drive_profile(2);
    profile.vendor_id = Some(0x0000_00AB);
    cfg.drives.push(profile);
    let mut p = Pair::all_default(&cfg);
    let (r, _) = p.bring_up(&cfg, opts());
    match r {
        Err(MasterError::Profile(e)) => {
            let text = e.to_string();
            assert!(text.contains("node 3"), "{text}");
            assert!(text.contains("0xab"), "{text}");
        }
        other => panic!("{other:?}"),
    }
    assert_eq!(p.requests(1, 0x1A00), 0, "no PDO was remapped");
}

/// One-axis commissioning (crate::axis): every node is configured and
/// started, only the chosen one walked to Operation enabled.
#[test]
fn bring_up_can_enable_one_node_only() {
    let cfg = gateway_config();
    let mut p = Pair::all_default(&cfg);
    let only = BringupOptions {
        enable_only: Some(node(3)),
        ..BringupOptions::default()
    };
    let (r, _) = p.bring_up(&cfg, only);
    assert_eq!(r.expect("bring-up").len(), 4);
    for n in [1, 2, 4] {
        assert_eq!(p.requests(n, 0x6040), 0, "node {n}: no controlword written");
        assert!(
            p.requests(n, 0x1A00) > 0,
            "node {n}: configured all the same"
        );
    }
    assert!(
        p.requests(3, 0x6040) >= 3,
        "node 3 walked to Operation enabled"
    );
}

#[test]
fn a_dry_run_reads_and_plans_but_writes_nothing() {
    let cfg = gateway_config();
    let mut p = Pair::all_default(&cfg);
    let dry = BringupOptions {
        dry_run: true,
        ..BringupOptions::default()
    };
    let (r, _) = p.bring_up(&cfg, dry);
    let ids = r.expect("dry run");
    for id in &ids {
        assert!(
            id.bringup.planned_writes.len() > 20,
            "{}",
            id.bringup.planned_writes.len()
        );
    }
    for f in &p.sent {
        let id = f.standard_id().unwrap_or(0);
        assert!((0x601..=0x67F).contains(&id), "only SDO requests: {f:?}");
        // CiA 301 §7.2.4.3: client command specifier 2 = initiate upload,
        // 3 = upload segment (0x1008, the name, is segmented)
        assert!(matches!(f.data()[0] >> 5, 2 | 3), "an upload: {f:?}");
    }
    for k in 0..4 {
        assert_eq!(p.drive(k).power_state(), PowerState::SwitchOnDisabled);
    }
}

/// Bring-up, then SYNCs at the period: the cycle without the sequence.
fn running(cfg: &Config) -> Pair {
    let mut p = Pair::all_default(cfg);
    let (r, _) = p.bring_up(cfg, opts());
    r.expect("bring-up");
    p
}

/// One SYNC and its exchange (the drives step the plant and answer).
fn sync(p: &mut Pair) {
    p.master
        .transmit(protocol::sync::SyncMessage::without_counter().emit());
    let until = p.now + p.period;
    while p.exchange() {}
    p.run_until(until.since_epoch() - p.now.since_epoch(), |_| false);
}

#[test]
fn an_emcy_while_running_is_an_alarm() {
    let cfg = gateway_config();
    let mut p = running(&cfg);
    for _ in 0..10 {
        sync(&mut p);
    }
    assert!(p.master.alarms().is_empty());
    let now = p.now;
    p.drives[1].as_mut().unwrap().inject_fault(now, 0x5000);
    sync(&mut p);
    assert_eq!(p.master.alarms(), [Alarm::Emcy(node(2), 0x5000)]);
    assert!(matches!(
        p.master.alarms()[0].error(),
        MasterError::Emcy {
            node: 2,
            code: 0x5000
        }
    ));
}

#[test]
fn the_drives_watch_the_gateways_heartbeat_and_stop_on_its_loss() {
    let cfg = gateway_config();
    let entry = cfg.bus.master_consumer_entry().expect("on by default");
    let mut p = Pair::all_default(&cfg);
    let now = p.now;
    p.master
        .start_heartbeat(entry.node, cfg.bus.master_heartbeat_ms, now);
    let (r, _) = p.bring_up(&cfg, opts());
    let ids = r.expect("bring-up");
    // bring-up set every drive's 0x1016:1 to the gateway's entry
    for (k, id) in ids.iter().enumerate() {
        let d = p.drive(k);
        assert_eq!(
            d.od()
                .get_u32(protocol::Index(0x1016), protocol::SubIndex(1)),
            Ok(entry.to_raw()),
            "drive {}",
            k + 1
        );
        assert!(
            id.bringup
                .objects
                .iter()
                .any(|o| o.object == "0x1016:0" && o.handling.contains("gateway's heartbeat")),
            "drive {}: 0x1016 in the bring-up record",
            k + 1
        );
    }
    // cycling: the gateway's heartbeat every master_heartbeat_ms
    p.master.start_cycling(settings(&cfg, true));
    let from = p.sent.len();
    let t0 = p.now;
    for _ in 0..500 {
        paced_cycle(&mut p);
    }
    let elapsed_ms = (p.now.since_epoch() - t0.since_epoch()).as_millis() as usize;
    let hb = 0x700 + u16::from(entry.node.get());
    let n = p.sent[from..]
        .iter()
        .filter(|f| f.standard_id() == Some(hb) && f.data() == [0x05])
        .count();
    let expect = elapsed_ms / usize::from(cfg.bus.master_heartbeat_ms);
    assert!(
        n + 1 >= expect && n <= expect + 1,
        "{n} heartbeats in {elapsed_ms} ms"
    );
    assert!(p.master.alarms().is_empty());
    // the gateway's heartbeats lost on the way: every drive sends EMCY
    // 0x8130 after the consumer time and quick-stops (0x6007 = 3)
    p.filter = dropping(hb);
    let lost_at = p.now;
    let mut cycles = 0;
    while p.master.alarms().len() < 4 && cycles < 1000 {
        paced_cycle(&mut p);
        cycles += 1;
    }
    let took = p.now.since_epoch() - lost_at.since_epoch();
    let mut alarms = p.master.alarms().to_vec();
    alarms.sort_by_key(|a| format!("{a:?}"));
    assert_eq!(
        alarms,
        (1..=4)
            .map(|n| Alarm::Emcy(node(n), 0x8130))
            .collect::<Vec<_>>(),
        "after {took:?}"
    );
    assert!(
        // the consumer time runs from the last heartbeat that came, up to
        // one heartbeat period before the loss began; the drive notices it
        // at its next timer, within a SYNC period
        took + Duration::from_millis(u64::from(cfg.bus.master_heartbeat_ms)) >= entry.timeout()
            && took <= entry.timeout() + p.period * 2,
        "{took:?} for a consumer time of {:?}",
        entry.timeout()
    );
    eprintln!(
        "MEASURED master heartbeat lost: every drive's EMCY 0x8130 {took:?} ({cycles} SYNCs) \
         after the loss began, consumer time {:?}",
        entry.timeout()
    );
    assert_all_quick_stopped(&p);
}

/// Every drive in Quick stop active.
fn assert_all_quick_stopped(p: &Pair) {
    for k in 0..4 {
        assert_eq!(
            p.drive(k).power_state(),
            PowerState::QuickStopActive,
            "drive {}",
            k + 1
        );
    }
}

/// One cycle of the exchange a SYNC period long, as the realtime pace
/// would (the master's and the drives' timers see the time pass).
fn paced_cycle(p: &mut Pair) {
    let next = p.now + p.period;
    cycle(p);
    let left = next.since_epoch().saturating_sub(p.now.since_epoch());
    p.run_until(left, |_| false);
}

#[test]
fn a_lost_heartbeat_is_an_alarm_after_the_consumer_time() {
    let cfg = gateway_config();
    let mut p = running(&cfg);
    let stopped = p.now;
    p.drives[3].as_mut().unwrap().stop_heartbeat();
    let limit = cfg.bus.heartbeat_timeout() * 3;
    let lost = p.run_until(limit, |p| !p.master.alarms().is_empty());
    assert!(lost, "no alarm");
    assert_eq!(p.master.alarms(), [Alarm::HeartbeatLost(node(4))]);
    let after = p.now.since_epoch() - stopped.since_epoch();
    assert!(after <= cfg.bus.heartbeat_timeout(), "{after:?}");
}

#[test]
fn in_lockstep_a_lost_heartbeat_is_confirmed_by_syncs() {
    let cfg = gateway_config();
    let mut p = running(&cfg);
    p.master.set_lockstep_supervision(true);
    p.drives[0].as_mut().unwrap().stop_heartbeat();
    let hb = cfg.bus.heartbeat_timeout();
    p.run_until(hb * 2, |_| false);
    assert!(p.master.alarms().is_empty(), "overdue, not yet confirmed");
    let mut syncs = 0;
    while p.master.alarms().is_empty() && syncs < 100 {
        sync(&mut p);
        syncs += 1;
    }
    assert_eq!(p.master.alarms(), [Alarm::HeartbeatLost(node(1))]);
    assert!(
        syncs <= super::machine::LOCKSTEP_CONFIRM_SYNCS as usize,
        "{syncs}"
    );
}

#[test]
fn an_unexpected_boot_up_while_running_is_an_alarm() {
    let cfg = gateway_config();
    let mut p = running(&cfg);
    for _ in 0..5 {
        sync(&mut p);
    }
    // a reset of node 3 (by another tool, or its own watchdog)
    let now = p.now;
    let reset = protocol::nmt::NmtMessage::new(
        protocol::nmt::NmtCommand::ResetNode,
        protocol::nmt::NmtTarget::Node(node(3)),
    )
    .emit();
    let _ = p.drives[2].as_mut().unwrap().handle_frame(now, &reset);
    sync(&mut p);
    assert!(
        p.master.alarms().contains(&Alarm::BootUp(node(3))),
        "{:?}",
        p.master.alarms()
    );
}

/// One cycle of the exchange: the drives' RPDO1s (enabled, zero torque),
/// SYNC, and the measurements the master hands out.
fn cycle(p: &mut Pair) -> (crate::sequence::Inputs, u8) {
    for n in NODES {
        let rpdo = protocol::process_data::Rpdo1 {
            controlword: protocol::cia402::Controlword(0x000F),
            ..Default::default()
        };
        p.master.transmit(rpdo.frame(node(n)));
    }
    begin_and_await(p)
}

/// Begin a cycle and run until the master closes it: its inputs and the
/// TPDOs missing.
fn begin_and_await(p: &mut Pair) -> (crate::sequence::Inputs, u8) {
    let now = p.now;
    p.master.begin_cycle(now).expect("cycling");
    let mut got = None;
    let done = p.run_until(Duration::from_secs(2), |p| {
        if let Some(MasterEvent::CycleInputs {
            inputs,
            tpdo_missing,
        }) = p.master.poll_event()
        {
            got = Some((inputs, tpdo_missing));
        }
        got.is_some()
    });
    assert!(done, "the cycle did not close");
    got.expect("inputs")
}

/// The cyclic exchange's settings of `cfg` (lockstep: the first TPDO
/// awaited up to the TPDO timeout; otherwise 1 ms).
fn settings(cfg: &Config, lockstep: bool) -> super::machine::CycleSettings {
    super::machine::CycleSettings {
        lockstep,
        first_wait: Duration::from_millis(if lockstep { cfg.bus.tpdo_timeout_ms } else { 1 }),
        grace: cfg.bus.tpdo_grace(),
        max_missed_in_row: cfg.bus.max_missed_tpdo_cycles,
        tpdo2_every_sync: !cfg.bus.tpdo2_event_driven(),
        tpdo2_deadline_cycles: cfg.bus.tpdo2_deadline_cycles(),
    }
}

/// A filter losing every frame to the drives with CAN-ID `id`.
fn dropping(id: u16) -> Filter {
    Box::new(move |_, f| {
        if f.standard_id() == Some(id) {
            Action::Drop
        } else {
            Action::Pass
        }
    })
}

fn cycling(cfg: &Config, lockstep: bool) -> Pair {
    let mut p = running(cfg);
    p.master.start_cycling(settings(cfg, lockstep));
    p
}

#[test]
fn every_sync_gets_its_tpdos_and_the_numbers_of_the_syncs() {
    let cfg = gateway_config();
    let mut p = cycling(&cfg, true);
    for k in 0..20u64 {
        let (inputs, missing) = cycle(&mut p);
        assert_eq!(inputs.cycle, k, "the SYNC's number");
        assert_eq!(missing, 0);
        for d in &inputs.drives {
            let sw = protocol::cia402::Statusword(d.statusword);
            assert_eq!(sw.power_state(), Some(PowerState::OperationEnabled));
        }
    }
    assert_eq!(p.world.cycle(), 20, "the plant stepped once a SYNC");
    assert_eq!(p.master.tpdo_stats().cycles_with_missing, 0);
    assert!(p.master.take_overrun().is_none());
}

#[test]
fn tpdos_missing_in_more_cycles_in_a_row_than_allowed_stop_the_run() {
    let cfg = gateway_config();
    let mut p = cycling(&cfg, true);
    cycle(&mut p);
    // node 2's TPDOs are lost from now on (a crashed drive's world goes on)
    let tpdo1 = CobId::tpdo(1, node(2)).raw();
    let tpdo2 = CobId::tpdo(2, node(2)).raw();
    p.uplink =
        Box::new(move |f| !matches!(f.standard_id(), Some(id) if id == tpdo1 || id == tpdo2));
    let limit = cfg.bus.max_missed_tpdo_cycles;
    // TPDO1 is awaited every SYNC; the event-driven TPDO2 is not
    let expected = 1 + u8::from(!cfg.bus.tpdo2_event_driven());
    for k in 1..=limit {
        let (inputs, missing) = cycle(&mut p);
        assert_eq!(missing, expected, "cycle {k}");
        assert!(p.master.take_overrun().is_none(), "not yet at cycle {k}");
        // the last values are held
        assert_ne!(inputs.drives[1].statusword, 0);
    }
    cycle(&mut p);
    match p.master.take_overrun() {
        Some(MasterError::TpdosMissing {
            node: 2, cycles, ..
        }) => assert_eq!(cycles, limit + 1),
        other => panic!("{other:?}"),
    }
    let st = p.master.tpdo_stats();
    assert_eq!(
        st.missing_frames[1],
        u64::from(expected) * u64::from(limit + 1)
    );
    assert_eq!(st.longest_run_cycles, limit + 1);
}

/// Frames the drives send with `cob`, kept from the master (until
/// [`deliver`]): a TPDO that comes after its cycle's deadline.
fn hold_back(p: &mut Pair, cob: CobId) -> std::rc::Rc<std::cell::RefCell<Vec<Frame>>> {
    let held: std::rc::Rc<std::cell::RefCell<Vec<Frame>>> = Default::default();
    let keep = held.clone();
    let id = cob.raw();
    p.uplink = Box::new(move |f| {
        if f.standard_id() == Some(id) {
            keep.borrow_mut().push(*f);
            return false;
        }
        true
    });
    held
}

/// The frames held back, to the master now (late, before the next SYNC).
fn deliver(p: &mut Pair, held: &std::cell::RefCell<Vec<Frame>>) {
    let now = p.now;
    for f in held.borrow_mut().drain(..) {
        let _ = p.master.handle_frame(now, &f);
    }
}

#[test]
fn a_late_tpdo_in_lockstep_ends_its_nodes_run_of_missing_cycles() {
    let cfg = gateway_config();
    let mut p = cycling(&cfg, true);
    cycle(&mut p);
    // node 4's TPDO1 is held back past the deadline, then delivered before
    // the next SYNC: late, not lost
    let held = hold_back(&mut p, CobId::tpdo(1, node(4)));
    for _ in 0..(cfg.bus.max_missed_tpdo_cycles + 3) {
        let (_, missing) = cycle(&mut p);
        assert_eq!(missing, 1);
        deliver(&mut p, &held);
    }
    assert!(
        p.master.take_overrun().is_none(),
        "late is not lost in lockstep"
    );
    let st = p.master.tpdo_stats();
    assert_eq!(
        st.late_frames[3],
        u64::from(cfg.bus.max_missed_tpdo_cycles + 3)
    );
    assert_eq!(st.longest_run_cycles, 1);
}

#[test]
fn an_event_driven_tpdo2_comes_on_a_change_within_its_inhibit_time() {
    let cfg = gateway_config();
    assert!(cfg.bus.tpdo2_event_driven(), "the default configuration");
    let mut p = cycling(&cfg, true);
    let tpdo2s = |p: &Pair, from: usize| {
        p.delivered[from..]
            .iter()
            .filter(|f| matches!(f.standard_id(), Some(0x281..=0x284)))
            .count()
    };
    for _ in 0..10 {
        let (_, missing) = cycle(&mut p);
        assert_eq!(missing, 0, "cycles close on TPDO1 alone");
    }
    // unchanged values: no TPDO2 but the event timer's
    let from = p.delivered.len();
    let cycles = 200u32;
    for _ in 0..cycles {
        cycle(&mut p);
    }
    let per_drive =
        cycles * cfg.bus.sync_period_us / 1000 / u32::from(cfg.bus.tpdo2_event_timer_ms);
    let n = tpdo2s(&p, from);
    assert!(
        n <= 4 * (per_drive as usize + 1) && n >= 4 * (per_drive as usize - 1),
        "{n} TPDO2s in {cycles} SYNCs"
    );
    // a fault changes the statusword: the master sees it within the inhibit
    // time, held meanwhile
    let now = p.now;
    p.drives[2].as_mut().unwrap().inject_fault(now, 0x2310);
    cycles_until_state(&mut p, &cfg, 2, PowerState::Fault);
    assert!(p.master.take_overrun().is_none());
}

/// Cycles until leg `k`'s statusword shows `state`: within TPDO2's inhibit
/// time (and one cycle) of the change; the cycles taken.
fn cycles_until_state(p: &mut Pair, cfg: &Config, k: usize, state: PowerState) -> usize {
    let inhibit_cycles = (cfg.bus.tpdo2_inhibit().as_micros() / p.period.as_micros()) as usize;
    for n in 1..=inhibit_cycles + 1 {
        let (inputs, _) = cycle(p);
        let sw = protocol::cia402::Statusword(inputs.drives[k].statusword);
        if sw.power_state() == Some(state) {
            return n;
        }
    }
    panic!("leg {} not {state:?} within {inhibit_cycles} cycles", k + 1);
}

#[test]
fn a_silent_event_driven_tpdo2_stops_the_run_after_its_deadline() {
    let cfg = gateway_config();
    let limit = cfg.bus.tpdo2_deadline_cycles().expect("event-driven");
    let mut p = cycling(&cfg, true);
    cycle(&mut p);
    let tpdo2 = CobId::tpdo(2, node(3)).raw();
    p.uplink = Box::new(move |f| f.standard_id() != Some(tpdo2));
    let mut stopped = None;
    for k in 1..=limit + 60 {
        let (_, missing) = cycle(&mut p);
        assert_eq!(missing, 0, "TPDO1 still comes");
        if let Some(e) = p.master.take_overrun() {
            stopped = Some((k, e));
            break;
        }
    }
    match stopped {
        Some((
            k,
            MasterError::TpdosMissing {
                node: 3, cycles, ..
            },
        )) => {
            assert_eq!(cycles, limit + 1);
            // counted from the last TPDO2, which came up to one event
            // timer before the loss began
            let timer = cfg.bus.tpdo2_event_timer_ms as u32 * 1000 / cfg.bus.sync_period_us;
            assert!(k <= limit + 1 && k + timer >= limit, "after {k} cycles");
        }
        other => panic!("{other:?}"),
    }
}

#[test]
fn in_realtime_a_late_tpdo_counts_as_missing() {
    let cfg = gateway_config();
    let mut p = cycling(&cfg, false);
    cycle(&mut p);
    let held = hold_back(&mut p, CobId::tpdo(1, node(4)));
    for _ in 0..=cfg.bus.max_missed_tpdo_cycles {
        cycle(&mut p);
        deliver(&mut p, &held);
    }
    assert!(
        matches!(
            p.master.take_overrun(),
            Some(MasterError::TpdosMissing { node: 4, .. })
        ),
        "a late value is as good as none"
    );
}

/// The recovery's walk: cycles until [`Master::recovery_step`] ends it;
/// the steps taken and the end.
fn recover(p: &mut Pair, cfg: &Config) -> (usize, Result<(), MasterError>) {
    let now = p.now;
    p.master.start_recovery(
        now,
        super::machine::CycleSettings {
            tpdo2_deadline_cycles: None,
            ..settings(cfg, true)
        },
        cfg.bus.enable_timeout(),
    );
    // one step a SYNC period, as the realtime pace would
    for step in 1..=10_000 {
        let next = p.now + p.period;
        let (inputs, missing) = begin_and_await(p);
        let now = p.now;
        if let Some(end) = p.master.recovery_step(now, &inputs, missing) {
            return (step, end);
        }
        let left = next.since_epoch().saturating_sub(p.now.since_epoch());
        p.run_until(left, |_| false);
    }
    panic!("the recovery did not end");
}

#[test]
fn after_a_fault_the_recovery_walks_every_drive_back_to_operation_enabled() {
    let cfg = gateway_config();
    let mut p = cycling(&cfg, true);
    for _ in 0..5 {
        cycle(&mut p);
    }
    let now = p.now;
    p.drives[2].as_mut().unwrap().inject_fault(now, 0x2310);
    cycle(&mut p);
    assert_eq!(p.master.alarms(), [Alarm::Emcy(node(3), 0x2310)]);
    cycles_until_state(&mut p, &cfg, 2, PowerState::Fault);
    p.master.stop_cycling();
    p.master.clear_alarms();
    let (steps, end) = recover(&mut p, &cfg);
    end.expect("recovered");
    // fault reset (bit 7's rising edge), shutdown, switch on, enable: a
    // few cycles each, as long as TPDO2's inhibit time holds each new
    // statusword back; the drives that did not fault are enabled on their
    // first TPDO2 since the walk began, at the latest their event timer's.
    // Not the timeout's.
    let cycles_of = |d: Duration| (d.as_micros() / p.period.as_micros()) as usize;
    let bound = (cycles_of(cfg.bus.tpdo2_event_timer()) + 2)
        .max(4 * (cycles_of(cfg.bus.tpdo2_inhibit()) + 2));
    assert!(
        (2..=bound).contains(&steps),
        "{steps} steps, at most {bound}"
    );
    assert!(
        steps * p.period.as_micros() as usize <= cfg.bus.enable_timeout().as_micros() as usize / 4
    );
    for k in 0..4 {
        let d = p.drive(k);
        assert_eq!(
            d.power_state(),
            PowerState::OperationEnabled,
            "drive {}",
            k + 1
        );
    }
    let resets = p
        .sent
        .iter()
        .filter(|f| f.standard_id() == Some(CobId::rpdo(1, node(3)).raw()))
        .filter(|f| f.data()[0] & 0x80 != 0)
        .count();
    assert!(resets >= 1, "a fault reset went to node 3");
}

#[test]
fn a_drive_that_does_not_take_the_fault_reset_fails_the_recovery_naming_it() {
    let cfg = gateway_config();
    let mut p = cycling(&cfg, true);
    cycle(&mut p);
    let now = p.now;
    p.drives[1].as_mut().unwrap().inject_fault(now, 0x5000);
    cycle(&mut p);
    p.master.stop_cycling();
    p.master.clear_alarms();
    // node 2's RPDOs are lost: it stays in Fault
    p.filter = dropping(CobId::rpdo(1, node(2)).raw());
    let t0 = p.now;
    let (_, end) = recover(&mut p, &cfg);
    let took = p.now.since_epoch() - t0.since_epoch();
    match end {
        Err(MasterError::NotEnabled {
            node: 2,
            statusword,
            ..
        }) => assert_eq!(
            protocol::cia402::Statusword(statusword).power_state(),
            Some(PowerState::Fault)
        ),
        e => panic!("{e:?}"),
    }
    assert!(took >= cfg.bus.enable_timeout(), "{took:?}");
}

#[test]
fn the_quick_stop_reaches_every_drive_at_the_next_sync() {
    let cfg = gateway_config();
    let mut p = cycling(&cfg, true);
    cycle(&mut p);
    p.master.stop_cycling();
    let now = p.now;
    p.master.queue_quick_stop(now);
    let until = p.now + p.period;
    while p.exchange() {}
    p.run_until(until.since_epoch() - p.now.since_epoch(), |_| false);
    assert_all_quick_stopped(&p);
}

/// Node 2's profile with drive-sim's own EDS (as `drive-sim eds` writes
/// it) and `init` as its `[[drives]] sdo` list.
fn with_drive_sim_eds(edit: impl FnOnce(&mut protocol::eds::Eds), init: &[(&str, &str)]) -> Config {
    let mut cfg = gateway_config();
    let sim = drive_sim::config::Config::default_config();
    let mut eds = protocol::eds::parse(&drive_sim::eds::generate(&sim)).expect("drive-sim's EDS");
    edit(&mut eds);
    let (mut profile, _) = cfg.drive_profile(1);
    profile.eds = Some("drive-sim.eds".into());
    profile.sdo = init
        .iter()
        .map(|(o, v)| crate::dictionary::InitWrite {
            object: (*o).into(),
            value: (*v).into(),
            ty: None,
        })
        .collect();
    profile.init = crate::dictionary::resolve_init(&profile.sdo, Some(&eds)).expect("init list");
    profile.dictionary = Some(std::sync::Arc::new(eds));
    cfg.drives.push(profile);
    cfg
}

/// SDO downloads (initiate, CiA 301 §7.2.4.3.3: command specifier 1) the
/// master sent to node `n`, as (index, sub).
fn downloads(p: &Pair, n: u8) -> Vec<(u16, u8)> {
    p.sent
        .iter()
        .filter(|f| f.standard_id() == Some(CobId::sdo_rx(node(n)).raw()))
        .filter(|f| f.data().len() == 8 && f.data()[0] >> 5 == 1)
        .map(|f| (u16::from_le_bytes([f.data()[1], f.data()[2]]), f.data()[3]))
        .collect()
}

#[test]
fn bring_up_checks_its_writes_against_the_eds_and_writes_the_init_list_first() {
    let cfg = with_drive_sim_eds(|_| {}, &[("0x6065", "20000"), ("0x6066:0", "50")]);
    let mut p = Pair::all_default(&cfg);
    let (r, _) = p.bring_up(&cfg, opts());
    let ids = r.expect("bring-up with an EDS that fits");
    let b = &ids[1].bringup;
    let answers: Vec<(&str, &str, &str)> = b
        .init_list
        .iter()
        .map(|a| (a.field.as_str(), a.object.as_str(), a.answer.as_str()))
        .collect();
    assert_eq!(
        answers,
        [
            ("drives[0].sdo[0]", "0x6065:0", "written"),
            ("drives[0].sdo[1]", "0x6066:0", "written")
        ]
    );
    let eds = b
        .objects
        .iter()
        .find(|c| c.object == "EDS")
        .expect("the EDS check");
    assert!(
        eds.handling
            .starts_with(&format!("{n} of {n} planned", n = b.planned_writes.len())),
        "{eds:?}"
    );
    assert!(
        b.objects
            .iter()
            .any(|c| c.object == "0x1a00" && c.found.contains("0x6064:0")),
        "{:?}",
        b.objects
    );
    // in order: the init list, then the gateway's own writes
    let d = downloads(&p, 2);
    assert_eq!(&d[..3], &[(0x6065, 0), (0x6066, 0), (0x1800, 1)], "{d:x?}");
    assert_eq!(
        p.drive(1)
            .od()
            .get_u32(protocol::Index(0x6065), protocol::SubIndex(0)),
        Ok(20000)
    );
    // the other nodes have no EDS: no check recorded, no init list
    assert!(ids[0].bringup.init_list.is_empty());
    assert!(!ids[0].bringup.objects.iter().any(|c| c.object == "EDS"));
}

#[test]
fn an_eds_that_lacks_what_bring_up_writes_refuses_it_before_any_write() {
    // an EDS whose RPDO1 has no event timer and whose target torque is not
    // mappable (the drive itself has both)
    let cfg = with_drive_sim_eds(
        |e| {
            let o = e.objects.get_mut(&0x1400).unwrap();
            o.entries.retain(|s, _| *s <= 2);
            e.objects
                .get_mut(&0x6071)
                .unwrap()
                .entries
                .get_mut(&0)
                .unwrap()
                .pdo_mapping = false;
        },
        &[],
    );
    let mut p = Pair::all_default(&cfg);
    let (r, _) = p.bring_up(&cfg, opts());
    let e = r.expect_err("refused");
    let text = e.to_string();
    assert!(
        matches!(
            e,
            MasterError::Profile(crate::profile::ProfileRefusal::Eds { node: 2, .. })
        ),
        "{e}"
    );
    assert!(text.contains("0x1400:5 (RPDO1 event timer"), "{text}");
    assert!(text.contains("ends at sub-index 2"), "{text}");
    assert!(
        text.contains("maps 0x6071:0: the EDS's Target torque is not mappable"),
        "{text}"
    );
    for n in NODES {
        assert_eq!(downloads(&p, n), [], "nothing written to node {n}");
    }
}

#[test]
fn a_save_is_waited_for_bus_store_timeout_ms_once() {
    // node 1 never confirms its save: bring-up fails on it after
    // bus.store_timeout_ms, not bus.sdo_timeout_ms, with one request
    let store = BringupOptions {
        store: true,
        ..BringupOptions::default()
    };
    let run = |store_ms: u64| {
        let mut cfg = gateway_config();
        cfg.bus.store_timeout_ms = store_ms;
        let mut p = Pair::all_default(&cfg).with_filter(|n, f| {
            if is_request(f, n, 0x1010) {
                return Action::Drop;
            }
            Action::Pass
        });
        let (r, took) = p.bring_up(&cfg, store);
        let e = r.expect_err("no answer to the save");
        assert_eq!(
            e.to_string(),
            "--store: node 1: SDO 0x1010:1 timed out",
            "{e}"
        );
        assert_eq!(p.requests(1, 0x1010), 1, "saved once");
        took
    };
    let cfg = gateway_config();
    assert_eq!(cfg.bus.store_timeout_ms, 5000, "the default");
    let long = run(5000);
    let short = run(cfg.bus.sdo_timeout_ms);
    let waited_more = long - short;
    let expected = Duration::from_millis(5000 - cfg.bus.sdo_timeout_ms);
    assert!(
        waited_more >= expected && waited_more <= expected + HOP * 2,
        "the save waited {waited_more:?} longer, expected {expected:?}"
    );
}

#[test]
fn store_writes_save_last_and_a_drive_that_refuses_it_fails_bring_up() {
    let cfg = gateway_config();
    let store = BringupOptions {
        store: true,
        ..BringupOptions::default()
    };
    // drive-sim has no 0x1010: its abort is the error, named
    let mut p = Pair::all_default(&cfg);
    let (r, _) = p.bring_up(&cfg, store);
    let e = r.expect_err("no 0x1010");
    assert!(
        e.to_string()
            .starts_with("--store: node 1: SDO 0x1010:1 aborted"),
        "{e}"
    );
    // a drive that has it (its answer given in its place): saved, recorded,
    // after every other write, with the signature "save"
    let mut p = Pair::all_default(&cfg).with_filter(|n, f| {
        if is_request(f, n, 0x1010) {
            assert_eq!(&f.data()[4..], b"save", "{f:?}");
            let d = [0x60, 0x10, 0x10, 0x01, 0, 0, 0, 0];
            return Action::Answer(Frame::new(CobId::sdo_tx(n), &d).unwrap());
        }
        Action::Pass
    });
    let (r, _) = p.bring_up(&cfg, store);
    let ids = r.expect("stored");
    for (k, id) in ids.iter().enumerate() {
        assert!(
            id.bringup
                .stored
                .as_deref()
                .unwrap_or("")
                .starts_with("saved"),
            "{id:?}"
        );
        // after the configuration's last write (0x6060), before the CiA 402
        // walk (0x6040)
        let d = downloads(&p, NODES[k]);
        let at = d
            .iter()
            .position(|w| *w == (0x1010, 1))
            .expect("0x1010:1 written");
        assert_eq!(d[at - 1], (0x6060, 0), "{d:x?}");
        assert!(d[at + 1..].iter().all(|w| *w == (0x6040, 0)), "{d:x?}");
    }
    // never without the option
    let mut p = Pair::all_default(&cfg);
    let (r, _) = p.bring_up(&cfg, opts());
    assert!(r.is_ok());
    assert_eq!(p.requests(1, 0x1010), 0);
}

/// In lockstep a touch-probe value reaches the sequence in the cycle after
/// the one whose status showed it, however late in that cycle the drive's
/// SDO answer comes: the cycle waits for it as for a TPDO (up to its
/// deadline), so that the run does not depend on the wall clock.
#[test]
fn in_lockstep_a_cycle_waits_for_the_touch_probe_read_it_started() {
    use protocol::process_data::{TouchProbeStatus, Tpdo2};
    let cfg = gateway_config();
    let mut p = cycling(&cfg, true);
    let (first, _) = cycle(&mut p);
    // node 1's TPDO2 says: probe 1, positive edge stored (0x60B9 bits 0, 1)
    let stored = Tpdo2 {
        statusword: protocol::cia402::Statusword(first.drives[0].statusword),
        digital_inputs: 0,
        touch_probe_status: TouchProbeStatus(0x0003),
    };
    let now = p.now;
    p.master.begin_cycle(now).expect("cycling");
    let _ = p.master.handle_frame(now, &stored.frame(node(1)));
    let closed = |p: &mut Pair| loop {
        match p.master.poll_event() {
            Some(MasterEvent::CycleInputs { inputs, .. }) => break Some(inputs),
            Some(_) => {}
            None => break None,
        }
    };
    assert!(p.run_until(Duration::from_secs(1), |p| closed(p).is_some()));
    // the read of 0x60BA goes out with the next SYNC; its answer is held
    // back until after that cycle's TPDOs
    let held = hold_back(&mut p, CobId::sdo_tx(node(1)));
    let now = p.now;
    p.master.begin_cycle(now).expect("cycling");
    let early = p.run_until(Duration::from_millis(5), |p| closed(p).is_some());
    assert!(!early, "closed without the probe's answer");
    let read = |f: &Frame| f.standard_id() == Some(0x601) && f.data()[1..3] == [0xBA, 0x60];
    assert_eq!(
        p.sent.iter().filter(|f| read(f)).count(),
        1,
        "the read of 0x60BA"
    );
    assert_eq!(held.borrow().len(), 1, "the answer, held");
    p.uplink = Box::new(|_| true);
    deliver(&mut p, &held);
    let inputs = closed(&mut p).expect("the answer closes the cycle");
    assert!(
        inputs.drives[0].probe_values[0].is_some(),
        "{:?}",
        inputs.drives[0]
    );
    // not in lockstep (realtime pace) the cycle does not wait: the value
    // comes when it comes
    let mut p = cycling(&cfg, false);
    cycle(&mut p);
    let now = p.now;
    p.master.begin_cycle(now).expect("cycling");
    let _ = p.master.handle_frame(now, &stored.frame(node(1)));
    assert!(p.run_until(Duration::from_secs(1), |p| closed(p).is_some()));
    let held = hold_back(&mut p, CobId::sdo_tx(node(1)));
    let now = p.now;
    p.master.begin_cycle(now).expect("cycling");
    let inputs = {
        let mut got = None;
        assert!(p.run_until(Duration::from_millis(50), |p| {
            got = closed(p);
            got.is_some()
        }));
        got.expect("inputs")
    };
    assert_eq!(inputs.drives[0].probe_values[0], None);
    assert_eq!(held.borrow().len(), 1);
}
