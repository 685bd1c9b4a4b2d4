//! Drive-level system tests of the simulated CiA 402 servo drive: the real
//! drive driver ([`drive_sim::drive::run`]) and the real plant
//! ([`drive_sim::plant::run`], the true world) as tokio tasks on the
//! in-process bus (`mem:NAME`), with the protocol crate's SDO client and
//! message types as the master.
//!
//! The master here is a lockstep bench: per cycle it sends the RPDOs it was
//! told to send, then a SYNC, and waits for the node's two TPDOs; every other
//! frame (EMCY, heartbeat, SDO) is kept with the number of the cycle during
//! whose wait it arrived. The drive processes the bus in order and waits for
//! the plant after each SYNC, so what the drive sees is deterministic; so are
//! the cycle numbers asserted below. Expected encoder counts are computed from
//! a [`World`] built locally with the same seed, configuration and pose.
//!
//! What is covered: homing mode 6 (methods 19–22, 33, 34, 35, 37), CSV and
//! CSP, the following-error fault, the RPDO watchdog, the touch probe, the
//! torque limit 0x6072, the limit-switch fault, NMT stop/reset while enabled
//! and heartbeat timing (0x1017); leaving operational while enabled and
//! 0x6007, the RPDO event-timer watchdog, and the injected faults (EMCY,
//! heartbeat stop, slow SDO, crash, freeze).

#![allow(clippy::unwrap_used)] // a test file: a failed unwrap is a failed test

use bus::{Bus, BusReceiver, BusSender};
use drive_sim::config::Config;
use drive_sim::drive::faults::FaultSpec;
use drive_sim::drive::run::{DriveOptions, run as run_drive};
use drive_sim::plant::{PlantOptions, run as run_plant};
use drive_sim::sensor::Encoder;
use drive_sim::world::{InitialPose, World};
use protocol::emcy::Emcy;
use protocol::heartbeat::Heartbeat;
use protocol::sdo::{ClientEvent, SdoAbort, SdoClient, SdoError, Transfer};
use protocol::{CanId, Frame, Index, NodeId, SubIndex, Timestamp};
use robot::Pose;
use std::f64::consts::TAU;
use std::path::PathBuf;
use std::time::Duration;
use tokio::task::JoinHandle;
use tokio::time::{Instant, timeout};

const NODE: u8 = 1;
const SEED: u64 = 11;

// Statusword bits (CiA 402).
const SW_FAULT: u16 = 0x0008;
const SW_TARGET_REACHED: u16 = 0x0400;
const SW_INTERNAL_LIMIT: u16 = 0x0800;
const SW_BIT12: u16 = 0x1000;
const SW_BIT13: u16 = 0x2000;
const SW_STATE: u16 = 0x006F;
/// The mask for the states whose bit 5 is free (Fault, Switch on disabled).
const SW_STATE_4F: u16 = 0x004F;
const OPERATION_ENABLED: u16 = 0x0027;
const SWITCH_ON_DISABLED: u16 = 0x0040;
const FAULT_STATE: u16 = 0x0008;
const FAULT_REACTION: u16 = 0x000F;

/// What the master sends node 1 before each SYNC.
#[derive(Debug, Clone, Copy)]
struct Cmd {
    /// Send RPDO1 and RPDO2 at all (the watchdog tests stop this).
    send: bool,
    /// RPDO1: 0x6040 controlword.
    cw: u16,
    /// RPDO1: 0x6071 target torque, ‰.
    torque: i16,
    /// RPDO2 bytes 0..4: 0x60FF target velocity (default mapping) or
    /// 0x607A target position (after [`Bench::map_target_position`]).
    target: i32,
    /// RPDO2: 0x60B8 touch probe function.
    touch: u16,
    /// RPDO2: 0x6060 modes of operation.
    mode: i8,
}

/// TPDO1 and TPDO2 of one SYNC (default mappings).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
struct Tpdo {
    position: i32,
    velocity: i32,
    statusword: u16,
    inputs: u32,
    touch_status: u16,
}

struct Bench {
    plant: JoinHandle<anyhow::Result<()>>,
    drive: JoinHandle<anyhow::Result<()>>,
    tx: BusSender,
    rx: BusReceiver,
    epoch: Instant,
    truth: PathBuf,
    _dir: tempfile::TempDir,
    sdo: SdoClient,
    /// SYNCs sent so far; cycle k is the k-th SYNC (1-based).
    cycle: u64,
    cmd: Cmd,
    /// TPDOs per cycle, index k-1 for cycle k.
    tpdos: Vec<Tpdo>,
    /// Frames other than TPDOs: (cycle during whose wait it arrived, frame).
    other: Vec<(u64, Frame)>,
    /// The truth of the world, built locally like the plant builds it.
    world: World,
    cfg: Config,
}

impl Bench {
    async fn start(name: &str, cfg: Config, pose: Pose) -> Bench {
        Bench::start_with(name, cfg, pose, &[]).await
    }

    /// A bench whose drive injects `faults` (drive_sim::drive::faults specs).
    async fn start_with(name: &str, cfg: Config, pose: Pose, faults: &[&str]) -> Bench {
        let faults: Vec<FaultSpec> = faults.iter().map(|f| f.parse().unwrap()).collect();
        let dir = tempfile::tempdir().unwrap();
        let link = dir.path().join(format!("{name}.sock"));
        let truth = dir.path().join(format!("{name}.csv"));
        let initial = InitialPose::At(pose);
        let world = World::new(&cfg, SEED, initial).unwrap();
        let plant = tokio::spawn(run_plant(PlantOptions {
            link: link.clone(),
            config: cfg.clone(),
            seed: SEED,
            initial_pose: initial,
            truth: Some(truth.clone()),
            calibration: None,
            drives: vec![NODE],
            max_cycles: None,
            jam: None,
        }));
        let bus_name = format!("mem:drive-{name}");
        let (tx, mut rx) = Bus::open_str(&bus_name).await.unwrap().split();
        let drive = tokio::spawn(run_drive(DriveOptions {
            node: NodeId::new(NODE).unwrap(),
            bus: bus_name,
            link,
            config: cfg.clone(),
            connect_timeout: Duration::from_secs(10),
            faults,
            fault_seed: 0,
            profile: Default::default(),
            receive_all: false,
        }));
        loop {
            let r = timeout(Duration::from_secs(20), rx.recv())
                .await
                .expect("boot-up in time")
                .unwrap();
            if r.frame.standard_id() == Some(0x700 + u16::from(NODE)) && r.frame.data() == [0] {
                break;
            }
        }
        Bench {
            plant,
            drive,
            tx,
            rx,
            epoch: Instant::now(),
            truth,
            _dir: dir,
            sdo: SdoClient::new(NodeId::new(NODE).unwrap()),
            cycle: 0,
            cmd: Cmd {
                send: true,
                cw: 0x0006,
                torque: 0,
                target: 0,
                touch: 0,
                mode: 10,
            },
            tpdos: Vec::new(),
            other: Vec::new(),
            world,
            cfg,
        }
    }

    fn now(&self) -> Timestamp {
        Timestamp::from_duration(self.epoch.elapsed())
    }

    async fn send(&mut self, id: u16, data: &[u8]) {
        self.tx
            .send(Frame::new(CanId::Standard(id), data).unwrap())
            .await
            .unwrap();
    }

    async fn nmt(&mut self, command: u8) {
        self.send(0x000, &[command, NODE]).await;
    }

    /// One cycle: RPDOs (if `cmd.send`), SYNC; with `wait_tpdo`, wait for
    /// both TPDOs of this SYNC and return them.
    async fn cycle_with(&mut self, wait_tpdo: bool) -> Option<Tpdo> {
        let c = self.cmd;
        if c.send {
            let mut r1 = [0u8; 4];
            r1[..2].copy_from_slice(&c.cw.to_le_bytes());
            r1[2..].copy_from_slice(&c.torque.to_le_bytes());
            self.send(0x200 + u16::from(NODE), &r1).await;
            let mut r2 = [0u8; 7];
            r2[..4].copy_from_slice(&c.target.to_le_bytes());
            r2[4..6].copy_from_slice(&c.touch.to_le_bytes());
            r2[6] = c.mode as u8;
            self.send(0x300 + u16::from(NODE), &r2).await;
        }
        self.send(0x080, &[]).await;
        self.cycle += 1;
        if !wait_tpdo {
            return None;
        }
        let (mut t1, mut t2) = (None, None);
        let deadline = Instant::now() + Duration::from_secs(10);
        while t1.is_none() || t2.is_none() {
            let r = tokio::time::timeout_at(deadline, self.rx.recv())
                .await
                .unwrap_or_else(|_| panic!("TPDOs of cycle {} in time", self.cycle))
                .unwrap();
            let d = r.frame.data();
            match r.frame.standard_id() {
                Some(id) if id == 0x180 + u16::from(NODE) => {
                    t1 = Some((
                        i32::from_le_bytes(d[0..4].try_into().unwrap()),
                        i32::from_le_bytes(d[4..8].try_into().unwrap()),
                    ));
                }
                Some(id) if id == 0x280 + u16::from(NODE) => {
                    t2 = Some((
                        u16::from_le_bytes(d[0..2].try_into().unwrap()),
                        u32::from_le_bytes(d[2..6].try_into().unwrap()),
                        u16::from_le_bytes(d[6..8].try_into().unwrap()),
                    ));
                }
                _ => self.other.push((self.cycle, r.frame)),
            }
        }
        let ((position, velocity), (statusword, inputs, touch_status)) = (t1.unwrap(), t2.unwrap());
        let t = Tpdo {
            position,
            velocity,
            statusword,
            inputs,
            touch_status,
        };
        self.tpdos.push(t);
        Some(t)
    }

    async fn cycle(&mut self) -> Tpdo {
        self.cycle_with(true).await.unwrap()
    }

    async fn cycles(&mut self, n: u64) -> Tpdo {
        let mut last = Tpdo::default();
        for _ in 0..n {
            last = self.cycle().await;
        }
        last
    }

    /// Cycles until `pred` holds for the TPDOs (at most `max`); the cycle.
    async fn until(&mut self, max: u64, mut pred: impl FnMut(&Tpdo) -> bool) -> Option<u64> {
        for _ in 0..max {
            let t = self.cycle().await;
            if pred(&t) {
                return Some(self.cycle);
            }
        }
        None
    }

    /// NMT start and walk to Operation enabled in `mode` over RPDO1.
    async fn enable(&mut self, mode: i8) {
        self.nmt(0x01).await;
        self.cmd.mode = mode;
        self.cmd.cw = 0x0006;
        self.cycle().await;
        self.cmd.cw = 0x000F;
        let at = self
            .until(5, |t| t.statusword & SW_STATE == OPERATION_ENABLED)
            .await;
        assert!(at.is_some(), "operation enabled: {:?}", self.tpdos.last());
    }

    /// The drive is in Switch on disabled (0x6041 read by SDO).
    async fn assert_switch_on_disabled(&mut self) {
        let sw = self.read_u16(0x6041).await;
        assert_eq!(
            sw & SW_STATE_4F,
            SWITCH_ON_DISABLED,
            "statusword 0x{sw:04X}"
        );
    }

    /// EMCYs of the node with the cycle they arrived in.
    fn emcys(&self) -> Vec<(u64, Emcy)> {
        self.other
            .iter()
            .filter_map(|(c, f)| Emcy::parse(f).ok().map(|(_, e)| (*c, e)))
            .collect()
    }

    async fn transfer(&mut self) -> Result<Transfer, SdoError> {
        loop {
            while let Some(f) = self.sdo.poll_transmit() {
                self.tx.send(f).await.unwrap();
            }
            if let Some(ClientEvent::Completed(r)) = self.sdo.poll_event() {
                return r;
            }
            match timeout(Duration::from_millis(50), self.rx.recv()).await {
                Ok(r) => {
                    let f = r.unwrap().frame;
                    let now = self.now();
                    if f.standard_id() == Some(0x580 + u16::from(NODE)) {
                        self.sdo.handle_frame(now, &f);
                    } else {
                        self.other.push((self.cycle, f));
                    }
                }
                Err(_) => {
                    let now = self.now();
                    self.sdo.handle_timeout(now);
                }
            }
        }
    }

    async fn read(&mut self, i: u16, s: u8) -> Result<Vec<u8>, SdoError> {
        let now = self.now();
        self.sdo.start_upload(now, Index(i), SubIndex(s)).unwrap();
        match self.transfer().await? {
            Transfer::Uploaded { data, .. } => Ok(data.as_bytes().to_vec()),
            other => panic!("{other:?}"),
        }
    }

    async fn read_u16(&mut self, i: u16) -> u16 {
        let b = self.read(i, 0).await.unwrap();
        u16::from_le_bytes([b[0], b[1]])
    }

    async fn read_i16(&mut self, i: u16) -> i16 {
        self.read_u16(i).await as i16
    }

    async fn read_i32(&mut self, i: u16) -> i32 {
        let b = self.read(i, 0).await.unwrap();
        i32::from_le_bytes(b[..4].try_into().unwrap())
    }

    async fn write(&mut self, i: u16, s: u8, b: &[u8]) -> Result<(), SdoError> {
        let now = self.now();
        self.sdo
            .start_download(now, Index(i), SubIndex(s), b)
            .unwrap();
        self.transfer().await.map(|_| ())
    }

    /// Remap RPDO2 to 0x607A target position + 0x60B8 + 0x6060 (same layout).
    async fn map_target_position(&mut self) {
        let cob = 0x300 + u32::from(NODE);
        self.write(0x1401, 1, &(0x8000_0000 | cob).to_le_bytes())
            .await
            .unwrap();
        self.write(0x1601, 0, &[0]).await.unwrap();
        self.write(0x1601, 1, &0x607A_0020u32.to_le_bytes())
            .await
            .unwrap();
        self.write(0x1601, 2, &0x60B8_0010u32.to_le_bytes())
            .await
            .unwrap();
        self.write(0x1601, 3, &0x6060_0008u32.to_le_bytes())
            .await
            .unwrap();
        self.write(0x1601, 0, &[3]).await.unwrap();
        self.write(0x1401, 1, &cob.to_le_bytes()).await.unwrap();
    }

    /// The truth log's rows so far (cycle, …, tau1 at column 9, l1 at 5).
    fn truth(&self) -> Vec<Vec<f64>> {
        std::fs::read_to_string(&self.truth)
            .unwrap()
            .lines()
            .skip(1)
            .filter_map(|l| l.split(',').map(|v| v.parse().ok()).collect())
            .collect()
    }

    /// The truth log once it has the row of plant cycle `k`.
    async fn truth_until(&self, k: u64) -> Vec<Vec<f64>> {
        let deadline = Instant::now() + Duration::from_secs(10);
        loop {
            let rows = self.truth();
            if rows.len() as u64 > k {
                return rows;
            }
            assert!(Instant::now() < deadline, "truth row {k} of {}", rows.len());
            tokio::time::sleep(Duration::from_millis(5)).await;
        }
    }

    /// Leg 1's torque of SYNC `k` (plant cycle k − 1: the plant's first
    /// report is cycle 0) from the truth log, N·m.
    async fn truth_torque(&self, k: u64) -> f64 {
        let rows = self.truth_until(k - 1).await;
        assert_eq!(rows[(k - 1) as usize][0], (k - 1) as f64);
        rows[(k - 1) as usize][9]
    }

    /// Encoder of leg 1 as the drive counts it (zero at power-on).
    fn encoder(&self) -> Encoder {
        Encoder {
            counts_per_rev: self.cfg.robot.dynamics.encoder_counts_per_rev,
            power_on_angle_rad: self.world.sensors(0).motor_angle_rad,
        }
    }

    /// Raw count of leg 1's homing-mark edge.
    fn mark_edge_counts(&self) -> i64 {
        let leg = self.world.leg(0);
        self.encoder()
            .counts(leg.screw.angle_rad(leg.mark.edge_length_m))
    }

    /// Raw counts of leg 1's index pulses (θ ≡ φ mod 2π) between two raw counts.
    fn index_counts_between(&self, lo: i64, hi: i64) -> Vec<i64> {
        let enc = self.encoder();
        let phase = self.world.leg(0).index_phase_rad;
        let cpr = f64::from(enc.counts_per_rev);
        let a_lo = enc.power_on_angle_rad + lo as f64 * TAU / cpr;
        let a_hi = enc.power_on_angle_rad + hi as f64 * TAU / cpr;
        let mut n = ((a_lo - phase) / TAU).floor();
        let mut out = Vec::new();
        loop {
            let a = phase + TAU * n;
            if a > a_hi {
                break;
            }
            if a >= a_lo {
                out.push(enc.counts(a));
            }
            n += 1.0;
        }
        out
    }

    async fn stop(self) {
        self.drive.abort();
        self.plant.abort();
    }
}

/// A pose with leg 1 `dl_m` longer than at home (others moved along).
fn home_pose_offset(dl_m: f64) -> Pose {
    // leg 1 points from the platform towards base anchor (0.5, 0.5): moving
    // the platform along (−1, −1)/√2 lengthens it by about that much.
    let d = dl_m / std::f64::consts::SQRT_2;
    Pose {
        x_m: -d,
        y_m: -d,
        phi_rad: 0.0,
    }
}

/// The ideal world: these tests check the drive's logic (homing, probes,
/// counts) against exact sensors; the realistic world has its own tests in
/// `drive_sim::world` and `drive_sim::physics`.
fn cfg() -> Config {
    Config::default_config().ideal()
}

#[track_caller]
fn assert_close(got: f64, want: f64) {
    assert!((got - want).abs() < 1e-9, "{got} != {want}");
}

// ---------------------------------------------------------------------------
// Torque limit, CSV, CSP, following error
// ---------------------------------------------------------------------------

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn torque_beyond_0x6072_is_limited_not_obeyed() {
    let mut b = Bench::start("tlimit", cfg(), home_pose_offset(0.0)).await;
    // the default limit is the peak torque, 3000 ‰
    assert_eq!(b.read_u16(0x6072).await, 3000);
    b.write(0x6072, 0, &200u16.to_le_bytes()).await.unwrap();
    b.enable(10).await;
    b.cmd.torque = 150;
    let t = b.cycles(3).await;
    assert_eq!(t.statusword & SW_INTERNAL_LIMIT, 0, "150 ‰ is within 200 ‰");
    assert_eq!(b.read_i16(0x6077).await, 150);
    let k_ok = b.cycle;
    b.cmd.torque = 900;
    let t = b.cycles(3).await;
    let k = b.cycle;
    assert_ne!(t.statusword & SW_INTERNAL_LIMIT, 0, "internal limit active");
    assert_eq!(b.read_i16(0x6077).await, 200, "torque actual at the limit");
    b.cmd.torque = -900;
    let t = b.cycles(2).await;
    assert_ne!(t.statusword & SW_INTERNAL_LIMIT, 0);
    assert_eq!(b.read_i16(0x6077).await, -200);
    let k_neg = b.cycle;
    // the plant was given the limited torques
    assert_close(b.truth_torque(k_ok).await, 0.15);
    assert_close(b.truth_torque(k).await, 0.2);
    assert_close(b.truth_torque(k_neg).await, -0.2);
    b.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn csv_follows_the_target_velocity() {
    let mut b = Bench::start("csv", cfg(), home_pose_offset(0.0)).await;
    b.enable(9).await;
    assert_eq!(b.read(0x6061, 0).await.unwrap(), [9]);
    b.cmd.target = 4096; // 5 mm/s
    b.cycles(150).await;
    let p0 = b.tpdos.last().unwrap().position;
    let t = b.cycles(100).await;
    // 100 cycles of 2 ms at 4096 counts/s = 819 counts
    let moved = t.position - p0;
    assert!(
        (780..=860).contains(&moved),
        "moved {moved} counts in 0.2 s at 4096 counts/s"
    );
    assert!(
        (t.velocity - 4096).abs() < 150,
        "velocity actual {}",
        t.velocity
    );
    assert_ne!(t.statusword & SW_BIT12, 0, "CSV: target velocity followed");
    b.cmd.target = -2048;
    let t = b.cycles(150).await;
    assert!(
        (t.velocity + 2048).abs() < 100,
        "velocity actual {}",
        t.velocity
    );
    b.stop().await;
}

/// Profile velocity (mode 3): the demand ramps to 0x60FF at 0x6083 and
/// back at 0x6084; bit 10 says target reached, bit 12 speed zero.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn profile_velocity_ramps_at_the_profile_acceleration() {
    let mut b = Bench::start("pv", cfg(), home_pose_offset(0.0)).await;
    // 20 480 counts/s²: 4096 counts/s in 0.2 s (100 cycles); down in 0.1 s
    b.write(0x6083, 0, &20_480u32.to_le_bytes()).await.unwrap();
    b.write(0x6084, 0, &40_960u32.to_le_bytes()).await.unwrap();
    b.enable(3).await;
    assert_eq!(b.read(0x6061, 0).await.unwrap(), [3]);
    b.cmd.target = 4096;
    let t = b.cycles(50).await;
    assert!(
        (1500..2600).contains(&t.velocity),
        "half way up the ramp after 0.1 s: {}",
        t.velocity
    );
    assert_eq!(t.statusword & SW_TARGET_REACHED, 0, "not reached yet");
    let t = b.cycles(150).await;
    assert!((t.velocity - 4096).abs() < 150, "at speed: {}", t.velocity);
    assert_ne!(t.statusword & SW_TARGET_REACHED, 0, "target reached");
    assert_eq!(t.statusword & SW_BIT12, 0, "moving");
    b.cmd.target = 0;
    let t = b.cycles(25).await;
    assert!(
        (800..2600).contains(&t.velocity),
        "half way down after 0.05 s: {}",
        t.velocity
    );
    let t = b.cycles(150).await;
    assert!(t.velocity.abs() < 50, "stopped: {}", t.velocity);
    assert_ne!(t.statusword & SW_BIT12, 0, "speed zero");
    b.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn csp_tracks_a_ramp_and_a_large_step_is_a_following_error() {
    let mut b = Bench::start("csp", cfg(), home_pose_offset(0.0)).await;
    b.map_target_position().await;
    let start = b.read_i32(0x6064).await;
    b.cmd.target = start;
    b.enable(8).await;
    assert_eq!(b.read(0x6061, 0).await.unwrap(), [8]);
    // a ramp of 4 counts per cycle (2048 counts/s) for 200 cycles
    for k in 1..=200 {
        b.cmd.target = start + 4 * k;
        b.cycle().await;
    }
    b.cycles(100).await;
    let t = b.tpdos.last().copied().unwrap();
    assert!(
        (t.position - (start + 800)).abs() <= 3,
        "CSP position {} for target {}",
        t.position,
        start + 800
    );
    let fe = b.read_i32(0x60F4).await;
    assert!(fe.abs() <= 3, "following error actual {fe}");
    assert_ne!(t.statusword & SW_BIT12, 0, "CSP: drive follows the target");
    assert_eq!(t.statusword & SW_BIT13, 0, "no following error");
    assert!(b.emcys().is_empty(), "{:?}", b.emcys());
    // a step of 10 revolutions, far beyond the 16384-count window: fault after
    // more than 0x6066 = 20 ms = 10 cycles outside the window
    b.cmd.target = start + 800 + 81_920;
    let k0 = b.cycle + 1; // the SYNC that first applies the step
    b.cycles(14).await;
    let emcys = b.emcys();
    assert_eq!(emcys.len(), 1, "{emcys:?}");
    let (at, e) = emcys[0];
    assert_eq!(e.code.0, 0x8611, "following error EMCY");
    assert_eq!(e.register.0 & 0x21, 0x21, "generic + device profile");
    assert_eq!(at, k0 + 10, "11th cycle outside the window");
    let t = b.tpdos[(at - 1) as usize];
    assert_ne!(
        t.statusword & SW_BIT13,
        0,
        "statusword bit 13 following error"
    );
    assert_ne!(
        t.statusword & SW_FAULT,
        0,
        "fault reaction at the EMCY's SYNC"
    );
    assert_eq!(
        b.tpdos[(at - 2) as usize].statusword & (SW_BIT13 | SW_FAULT),
        0,
        "no fault one cycle before"
    );
    let at_fault = b
        .until(300, |t| t.statusword & SW_STATE_4F == FAULT_STATE)
        .await;
    assert!(at_fault.is_some(), "reaches Fault");
    assert_eq!(b.read_u16(0x603F).await, 0x8611);
    // fault reset (rising edge of bit 7) → Switch on disabled, EMCY 0x0000
    b.cmd.target = b.tpdos.last().unwrap().position;
    b.cmd.cw = 0x0080;
    let t = b.cycles(2).await;
    assert_eq!(
        t.statusword & SW_STATE_4F,
        SWITCH_ON_DISABLED,
        "fault reset"
    );
    assert_eq!(b.emcys().last().unwrap().1.code.0, 0x0000);
    assert_eq!(b.read_u16(0x603F).await, 0);
    b.stop().await;
}

// ---------------------------------------------------------------------------
// RPDO watchdog
// ---------------------------------------------------------------------------

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn rpdo_watchdog_three_missed_cycles_quick_stop_and_emcy() {
    let mut b = Bench::start("wdog", cfg(), home_pose_offset(0.0)).await;
    b.enable(10).await;
    b.cmd.torque = 100;
    b.cycles(20).await;
    // two missed RPDOs, then RPDOs again: no fault
    b.cmd.send = false;
    b.cycles(2).await;
    b.cmd.send = true;
    b.cycles(5).await;
    assert!(b.emcys().is_empty(), "two missed RPDOs: {:?}", b.emcys());
    // three missed RPDOs: fault at the third SYNC without one
    b.cmd.send = false;
    let first_missing = b.cycle + 1;
    let t1 = b.cycle().await;
    let t2 = b.cycle().await;
    assert_eq!(t1.statusword & SW_STATE, OPERATION_ENABLED);
    assert_eq!(t2.statusword & SW_STATE, OPERATION_ENABLED);
    let t3 = b.cycle().await;
    let emcys = b.emcys();
    assert_eq!(emcys.len(), 1, "{emcys:?}");
    assert_eq!(emcys[0].1.code.0, 0x8250, "RPDO timeout");
    assert_eq!(
        emcys[0].1.register.0 & 0x11,
        0x11,
        "generic + communication"
    );
    assert_eq!(emcys[0].0, first_missing + 2);
    assert_eq!(
        t3.statusword & SW_STATE_4F,
        FAULT_REACTION,
        "fault reaction"
    );
    // the reaction is a quick stop: the drive brakes (torque against the
    // motion), then Fault with no torque
    let at_fault = b
        .until(300, |t| t.statusword & SW_STATE_4F == FAULT_STATE)
        .await;
    let at_fault = at_fault.expect("Fault after the quick stop");
    b.cycles(3).await;
    assert_eq!(b.truth_torque(at_fault).await, 0.0, "no torque in Fault");
    assert!(b.tpdos.last().unwrap().velocity.abs() < 200);
    b.stop().await;
}

// ---------------------------------------------------------------------------
// Limit switch
// ---------------------------------------------------------------------------

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn limit_switch_is_a_fault_with_emcy_0x8612_and_refuses_torque_into_it() {
    let mut c = cfg();
    // leg 1's positive limit 3 mm above where it stands
    let w = World::new(&c, SEED, InitialPose::At(home_pose_offset(0.0))).unwrap();
    let l1 = w.leg(0).screw.length_m(w.sensors(0).motor_angle_rad);
    c.robot.geometry.stroke_max_m[0] = l1 + 0.003;
    let mut b = Bench::start("limit", c, home_pose_offset(0.0)).await;
    b.enable(10).await;
    b.cmd.torque = 300;
    let at = b.until(400, |t| t.inputs & 0x2 != 0).await;
    let at = at.expect("positive limit switch reached (0x60FD bit 1)");
    let emcys = b.emcys();
    assert_eq!(emcys.len(), 1, "{emcys:?}");
    let (k, e) = emcys[0];
    assert_eq!(e.code.0, 0x8612, "reference limit");
    assert_eq!(e.manufacturer[0], 2, "positive limit");
    assert_eq!(
        k, at,
        "EMCY before the TPDOs of the SYNC that sees the switch"
    );
    assert_ne!(b.tpdos[(at - 1) as usize].statusword & SW_FAULT, 0);
    assert!(
        b.until(300, |t| t.statusword & SW_STATE_4F == FAULT_STATE)
            .await
            .is_some()
    );
    // reset while still on the switch, enable again: torque into the limit is
    // refused, torque out of it is applied
    b.cmd.torque = 0;
    b.cmd.cw = 0x0080;
    b.cycles(2).await;
    assert_eq!(
        b.tpdos.last().unwrap().statusword & SW_STATE_4F,
        SWITCH_ON_DISABLED
    );
    let still_on = b.tpdos.last().unwrap().inputs & 0x2 != 0;
    b.cmd.cw = 0x0006;
    b.cycle().await;
    b.cmd.cw = 0x000F;
    assert!(
        b.until(5, |t| t.statusword & SW_STATE == OPERATION_ENABLED)
            .await
            .is_some()
    );
    if still_on {
        b.cmd.torque = 300;
        let t = b.cycles(2).await;
        assert_eq!(
            b.truth_torque(b.cycle).await,
            0.0,
            "no torque into the limit"
        );
        assert_ne!(t.statusword & SW_INTERNAL_LIMIT, 0);
    }
    b.cmd.torque = -300;
    b.cycles(2).await;
    assert_close(b.truth_torque(b.cycle).await, -0.3);
    assert!(b.until(400, |t| t.inputs & 0x2 == 0).await.is_some());
    assert_eq!(b.emcys().iter().filter(|e| e.1.code.0 == 0x8612).count(), 1);
    b.stop().await;
}

// ---------------------------------------------------------------------------
// Touch probe
// ---------------------------------------------------------------------------

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn touch_probe_latches_mark_edges_and_index_pulses_exactly() {
    // leg 1 starts 1.5 mm below its mark, moves up across it at 5 mm/s
    let mut b = Bench::start("touch", cfg(), home_pose_offset(-0.0015)).await;
    b.enable(9).await;
    // probe 1: first event, TP input (mark), positive edge: 0x0011;
    // probe 2: continuous, zero impulse, both edges: 0x3700
    b.cmd.touch = 0x3711;
    let t = b.cycle().await;
    assert_eq!(
        t.touch_status & 0x0707,
        0x0101,
        "both switched on, no values"
    );
    assert_eq!(t.inputs & 0x4, 0, "below the mark");
    let start = t.position;
    b.cmd.target = 4096;
    let at = b.until(400, |t| t.touch_status & 0x0002 != 0).await;
    let at = at.expect("probe 1 positive edge stored");
    let t = b.tpdos[(at - 1) as usize];
    assert_ne!(t.inputs & 0x4, 0, "mark active when its edge was latched");
    assert_ne!(t.touch_status & 0x0080, 0, "bit 7: probe input level");
    assert_eq!(
        b.tpdos[(at - 2) as usize].inputs & 0x4,
        0,
        "stored in the cycle the mark became active"
    );
    let edge = b.read_i32(0x60BA).await;
    assert_eq!(
        i64::from(edge),
        b.mark_edge_counts(),
        "exact count of the edge"
    );
    assert_eq!(b.read_i32(0x60BB).await, 0, "no negative edge sampled");
    // probe 2: index pulses (one per 10 mm): go up 15 mm at 50 mm/s; both
    // edges stored, continuous = the last pulse passed
    b.cmd.target = 40_960;
    b.cycles(150).await;
    b.cmd.target = 0;
    b.cycles(60).await;
    let now = b.tpdos.last().unwrap().position;
    let pulses = b.index_counts_between(i64::from(start), i64::from(now));
    assert!(!pulses.is_empty(), "an index pulse in 1.5 mm (1.5 revs)");
    let last = *pulses.last().unwrap();
    assert_eq!(b.tpdos.last().unwrap().touch_status & 0x0600, 0x0600);
    assert_eq!(i64::from(b.read_i32(0x60BC).await), last);
    assert_eq!(i64::from(b.read_i32(0x60BD).await), last);
    // first event: back down across the mark and up again does not overwrite
    b.cmd.target = -20_480;
    assert!(b.until(600, |t| t.inputs & 0x4 == 0).await.is_some());
    b.cmd.target = 4096;
    assert!(b.until(600, |t| t.inputs & 0x4 != 0).await.is_some());
    assert_eq!(i64::from(b.read_i32(0x60BA).await), b.mark_edge_counts());
    // re-arm probe 1 for the negative edge and cross it downwards
    b.cmd.touch = 0x3701;
    let t = b.cycle().await;
    assert_eq!(t.touch_status & 0x0006, 0, "edge bits cleared by disabling");
    b.cmd.touch = 0x3721;
    b.cmd.target = -4096;
    let at = b.until(600, |t| t.touch_status & 0x0004 != 0).await;
    assert!(at.is_some(), "probe 1 negative edge stored");
    assert_eq!(i64::from(b.read_i32(0x60BB).await), b.mark_edge_counts());
    assert_eq!(b.tpdos.last().unwrap().touch_status & 0x0002, 0);
    // switching a probe off clears its status
    b.cmd.touch = 0;
    let t = b.cycle().await;
    assert_eq!(t.touch_status & 0x0707, 0);
    b.stop().await;
}

// ---------------------------------------------------------------------------
// Homing
// ---------------------------------------------------------------------------

/// Bits 13, 12, 10 of the statusword in homing mode.
fn homing_bits(sw: u16) -> (bool, bool, bool) {
    (
        sw & SW_BIT13 != 0,
        sw & SW_BIT12 != 0,
        sw & SW_TARGET_REACHED != 0,
    )
}

/// Runs homing with `method` from `dl_m` off the mark (0x2004 = `inverted`)
/// to completion; returns the bench and the raw count of the home point as
/// reconstructed from 0x6064 and the truth log.
async fn home(name: &str, method: i8, dl_m: f64, inverted: bool, offset: i32) -> Bench {
    let mut b = Bench::start(name, cfg(), home_pose_offset(dl_m)).await;
    b.write(0x6098, 0, &[method as u8]).await.unwrap();
    if matches!(method, 33 | 34) {
        // an index pulse per 10 mm: search it at 10 mm/s
        b.write(0x6099, 2, &8192u32.to_le_bytes()).await.unwrap();
    }
    b.write(0x607C, 0, &offset.to_le_bytes()).await.unwrap();
    if inverted {
        b.write(0x2004, 0, &[1]).await.unwrap();
    }
    b.enable(6).await;
    let t = b.cycle().await;
    assert_eq!(
        homing_bits(t.statusword),
        (false, false, true),
        "homing not started"
    );
    b.cmd.cw = 0x001F;
    let t = b.cycle().await;
    if !matches!(method, 35 | 37) {
        assert_eq!(
            homing_bits(t.statusword),
            (false, false, false),
            "homing in progress"
        );
    }
    let done = b
        .until(3000, |t| homing_bits(t.statusword) != (false, false, false))
        .await;
    assert!(done.is_some(), "homing {method} ends");
    let t = *b.tpdos.last().unwrap();
    assert_eq!(
        homing_bits(t.statusword),
        (false, true, true),
        "homing {method} attained: statusword 0x{:04X}",
        t.statusword
    );
    assert!(b.emcys().is_empty(), "{:?}", b.emcys());
    b
}

/// The raw count the drive stands at now, from the truth log's leg length
/// (its row of the last SYNC: the plant writes the log buffered).
async fn raw_now(b: &Bench) -> f64 {
    let rows = b.truth_until(b.cycle - 1).await;
    let l1 = rows.last().unwrap()[5];
    let leg = b.world.leg(0);
    let enc = b.encoder();
    (leg.screw.angle_rad(l1) - enc.power_on_angle_rad) * f64::from(enc.counts_per_rev) / TAU
}

/// After homing, 0x6064 = home offset + (raw − raw at the home point).
async fn assert_homed_at(b: &mut Bench, home_raw: i64, offset: i32) {
    b.cycles(5).await;
    let pos = b.tpdos.last().unwrap().position;
    let expected = f64::from(offset) + raw_now(b).await - home_raw as f64;
    // one SYNC of lag between the TPDO and the truth log's last row at most
    let v = f64::from(b.tpdos.last().unwrap().velocity) * 0.002;
    assert!(
        (f64::from(pos) - expected).abs() <= 2.0 + v.abs(),
        "position {pos}, expected {expected:.1} (home raw {home_raw})"
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn homing_19_and_20_on_the_positive_home_switch() {
    // 19: final approach negative (switch 1 → 0). From below the mark: up
    // past it, back down onto the edge.
    let mut b = home("h19", 19, -0.002, false, 1000).await;
    let edge = b.mark_edge_counts();
    assert_homed_at(&mut b, edge, 1000).await;
    // the drive stands near the edge, below it (moving negative when found)
    assert_eq!(b.tpdos.last().unwrap().inputs & 0x4, 0);
    // and holds position
    let p = b.tpdos.last().unwrap().position;
    let t = b.cycles(50).await;
    assert!((t.position - p).abs() <= 5, "holds {p} → {}", t.position);
    b.stop().await;

    // 20: final approach positive (0 → 1), from above: down past, back up.
    let mut b = home("h20", 20, 0.002, false, -500).await;
    let edge = b.mark_edge_counts();
    assert_homed_at(&mut b, edge, -500).await;
    assert_ne!(b.tpdos.last().unwrap().inputs & 0x4, 0);
    b.stop().await;

    // 19 from above: straight down onto the edge
    let mut b = home("h19b", 19, 0.001, false, 0).await;
    let edge = b.mark_edge_counts();
    assert_homed_at(&mut b, edge, 0).await;
    b.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn homing_21_and_22_on_the_negative_home_switch() {
    // 0x2004 = 1: the switch reads active below the edge (negative switch).
    // 21: final approach positive (active → inactive), from above.
    let mut b = home("h21", 21, 0.002, true, 0).await;
    let edge = b.mark_edge_counts();
    assert_homed_at(&mut b, edge, 0).await;
    // 0x60FD bit 2 is the inverted mark: inactive above the edge
    assert_eq!(b.tpdos.last().unwrap().inputs & 0x4, 0);
    b.stop().await;
    // 22: final approach negative (inactive → active), from below.
    let mut b = home("h22", 22, -0.002, true, 77).await;
    let edge = b.mark_edge_counts();
    assert_homed_at(&mut b, edge, 77).await;
    assert_ne!(b.tpdos.last().unwrap().inputs & 0x4, 0);
    b.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn homing_33_and_34_on_the_next_index_pulse() {
    for (method, name) in [(33i8, "h33"), (34, "h34")] {
        let mut b = home(name, method, 0.0, false, 2500).await;
        let cpr = i64::from(b.encoder().counts_per_rev);
        // the first pulse in the method's direction from raw count 0
        let pulses = b.index_counts_between(-cpr - 1, cpr + 1);
        let expected = if method == 33 {
            *pulses.iter().rev().find(|&&c| c < 0).unwrap()
        } else {
            *pulses.iter().find(|&&c| c > 0).unwrap()
        };
        assert_homed_at(&mut b, expected, 2500).await;
        b.stop().await;
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn homing_35_and_37_take_the_current_position() {
    for (method, name) in [(35i8, "h35"), (37, "h37")] {
        let mut b = home(name, method, 0.001, false, -12345).await;
        // attained at once, without motion: position = home offset
        let t = b.tpdos.last().unwrap();
        assert!((t.position + 12345).abs() <= 1, "{}", t.position);
        let t = b.cycles(20).await;
        assert!((t.position + 12345).abs() <= 2, "{}", t.position);
        b.stop().await;
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn homing_interrupted_and_refused_method() {
    let mut b = Bench::start("hint", cfg(), home_pose_offset(-0.002)).await;
    assert_eq!(
        b.write(0x6098, 0, &[1]).await,
        Err(SdoError::Aborted(SdoAbort::InvalidValue)),
        "method 1 is not in 0x60E3"
    );
    b.write(0x6098, 0, &[19]).await.unwrap();
    b.enable(6).await;
    b.cmd.cw = 0x001F;
    let t = b.cycles(20).await;
    assert_eq!(homing_bits(t.statusword), (false, false, false));
    // bit 4 cleared while searching: interrupted (0 0 1 once at rest)
    b.cmd.cw = 0x000F;
    let t = b.cycles(60).await;
    assert_eq!(homing_bits(t.statusword), (false, false, true));
    assert!(t.velocity.abs() < 200, "stops: {}", t.velocity);
    b.stop().await;
}

// ---------------------------------------------------------------------------
// NMT stop / reset while enabled
// ---------------------------------------------------------------------------

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn nmt_stop_while_enabled_is_a_quick_stop() {
    let mut b = Bench::start("nmtstop", cfg(), home_pose_offset(0.0)).await;
    b.enable(9).await;
    b.cmd.target = 8192;
    let t = b.cycles(100).await;
    assert!(t.velocity > 7000, "{}", t.velocity);
    b.nmt(0x02).await; // stop
    // stopped: no TPDOs, no SDO; SYNCs still step the world
    b.cmd.send = false;
    for _ in 0..150 {
        b.cycle_with(false).await;
    }
    // wait for the plant to have stepped them
    let rows = b.truth_until(b.cycle - 1).await;
    let k_stop = b.tpdos.len(); // the last SYNC before the stop
    // leg 1's velocity decays to zero under the quick-stop ramp
    let v_after: Vec<f64> = rows[k_stop + 100..].iter().map(|r| r[13]).collect();
    assert!(
        v_after.iter().all(|v| v.abs() < 1e-4),
        "leg 1 at rest: {:?}",
        &v_after[..3]
    );
    // it was moving at 10 mm/s when the stop came
    assert!(rows[k_stop - 1][13] > 0.009, "{}", rows[k_stop - 1][13]);
    // back to pre-operational: the drive went to Switch on disabled
    b.nmt(0x80).await;
    b.assert_switch_on_disabled().await;
    b.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_quick_stop_without_sync_finishes_on_the_plants_own_clock() {
    let mut b = Bench::start("ownclock", cfg(), home_pose_offset(0.0)).await;
    b.enable(9).await;
    b.cmd.target = 8192;
    let t = b.cycles(100).await;
    assert!(t.velocity > 7000, "{}", t.velocity);
    let synced = b.truth_until(b.cycle - 1).await.len();
    // NMT stop: quick stop (0x6007 = 3); the master falls silent, no SYNC
    b.nmt(0x02).await;
    let started = Instant::now();
    let rows = loop {
        let rows = b.truth();
        // brought to rest on the plant's ticks
        if rows.len() > synced + 10 && rows.last().is_some_and(|r| r[13].abs() < 1e-4) {
            break rows;
        }
        assert!(
            started.elapsed() < Duration::from_secs(20),
            "the stop ramp did not finish without SYNC: {} rows, leg velocity {:?}",
            rows.len(),
            rows.last().map(|r| r[13])
        );
        tokio::time::sleep(Duration::from_millis(20)).await;
    };
    assert!(rows[synced - 1][13] > 0.009, "moving at the stop");
    // the ticks end with the stop: the world rests again
    let n = b.truth().len();
    tokio::time::sleep(Duration::from_millis(800)).await;
    let rested = b.truth().len();
    assert!(
        rested < n + 20,
        "ticks went on at rest: {n} -> {rested} rows"
    );
    b.nmt(0x80).await;
    b.assert_switch_on_disabled().await;
    b.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn disable_voltage_ends_a_forced_quick_stop_that_stays() {
    let mut b = Bench::start("qsstay", cfg(), home_pose_offset(0.0)).await;
    // 0x605A = 6: stop on the quick-stop ramp and stay in Quick stop active
    b.write(0x605A, 0, &6i16.to_le_bytes()).await.unwrap();
    b.enable(9).await;
    b.cmd.target = 4096;
    b.cycles(50).await;
    b.nmt(0x80).await; // pre-operational: quick stop by 0x6007
    b.cmd.send = false;
    for _ in 0..300 {
        b.cycle_with(false).await;
    }
    let sw = b.read_u16(0x6041).await;
    assert_eq!(sw & 0x6F, 0x07, "quick stop active, statusword 0x{sw:04X}");
    // the master's Disable voltage (transition 12) ends it, no SYNC needed
    b.write(0x6040, 0, &0u16.to_le_bytes()).await.unwrap();
    b.assert_switch_on_disabled().await;
    b.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn nmt_reset_node_while_enabled_is_a_quick_stop() {
    let mut b = Bench::start("nmtreset", cfg(), home_pose_offset(0.0)).await;
    b.enable(10).await;
    b.cmd.torque = 200;
    b.cycles(30).await;
    let k = b.cycle;
    assert_close(b.truth_torque(k).await, 0.2);
    b.nmt(0x81).await; // reset node
    b.cmd.send = false;
    // the boot-up comes again
    let mut booted = false;
    let deadline = Instant::now() + Duration::from_secs(5);
    while !booted {
        let r = tokio::time::timeout_at(deadline, b.rx.recv())
            .await
            .expect("boot-up after reset")
            .unwrap();
        booted = r.frame.standard_id() == Some(0x701) && r.frame.data() == [0];
    }
    for _ in 0..200 {
        b.cycle_with(false).await;
    }
    let rows = b.truth_until(b.cycle - 1).await;
    b.assert_switch_on_disabled().await;
    // torque right after the reset brakes (not the 0.2 N·m still commanded)
    let after = rows[k as usize][9];
    assert!(rows[k as usize - 1][13] > 0.0, "moving when reset");
    assert!(after < 0.2, "torque after reset {after}");
    assert_eq!(rows.last().unwrap()[9], 0.0, "no torque at the end");
    assert!(rows.last().unwrap()[13].abs() < 1e-4, "leg 1 at rest");
    b.stop().await;
}

// ---------------------------------------------------------------------------
// Heartbeat
// ---------------------------------------------------------------------------

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn heartbeat_at_the_period_of_0x1017_with_the_nmt_state() {
    let mut b = Bench::start("hb", cfg(), home_pose_offset(0.0)).await;
    // 0x1017 = 0 by default: no heartbeat
    let quiet = timeout(Duration::from_millis(150), async {
        loop {
            let r = b.rx.recv().await.unwrap();
            if r.frame.standard_id() == Some(0x701) {
                return r.frame;
            }
        }
    })
    .await;
    assert!(quiet.is_err(), "no heartbeat with 0x1017 = 0: {quiet:?}");
    let set_at = Instant::now();
    b.write(0x1017, 0, &25u16.to_le_bytes()).await.unwrap();
    let mut seen: Vec<(Duration, u8)> = Vec::new();
    let mut started = false;
    while seen.len() < 20 {
        let r = timeout(Duration::from_millis(500), b.rx.recv())
            .await
            .expect("heartbeats")
            .unwrap();
        if let Ok(hb) = Heartbeat::parse(&r.frame) {
            seen.push((set_at.elapsed(), hb.state.heartbeat_byte()));
            if seen.len() == 10 && !started {
                b.nmt(0x01).await;
                started = true;
            }
        }
    }
    let total = seen.last().unwrap().0 - seen[0].0;
    let mean_ms = total.as_secs_f64() * 1000.0 / 19.0;
    assert!(
        (23.0..=30.0).contains(&mean_ms),
        "mean heartbeat interval {mean_ms:.1} ms for 0x1017 = 25"
    );
    assert!(seen[0].0 >= Duration::from_millis(25), "{:?}", seen[0].0);
    assert_eq!(seen[0].1, 0x7F, "pre-operational");
    assert_eq!(seen.last().unwrap().1, 0x05, "operational after NMT start");
    b.stop().await;
}

// ---------------------------------------------------------------------------
// Abort connection (0x6007), RPDO event timer, injected faults
// ---------------------------------------------------------------------------

/// Frames of the node that arrive within `quiet` of each other, into `other`.
async fn gather(b: &mut Bench, quiet: Duration) {
    while let Ok(r) = timeout(quiet, b.rx.recv()).await {
        let f = r.unwrap().frame;
        b.other.push((b.cycle, f));
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn nmt_pre_operational_while_enabled_is_a_quick_stop() {
    let mut b = Bench::start("nmtpreop", cfg(), home_pose_offset(0.0)).await;
    b.enable(9).await;
    b.cmd.target = 8192;
    let t = b.cycles(100).await;
    assert!(t.velocity > 7000, "{}", t.velocity);
    let k_preop = b.cycle;
    b.nmt(0x80).await; // enter pre-operational: RPDOs are no longer processed
    for _ in 0..150 {
        b.cycle_with(false).await;
    }
    let rows = b.truth_until(b.cycle - 1).await;
    // moving at 10 mm/s before; the quick-stop ramp brings leg 1 to rest
    assert!(rows[k_preop as usize - 1][13] > 0.009);
    let v_after: Vec<f64> = rows[k_preop as usize + 100..]
        .iter()
        .map(|r| r[13])
        .collect();
    assert!(
        v_after.iter().all(|v| v.abs() < 1e-4),
        "leg 1 at rest, not still following the last target: {:?}",
        &v_after[..3]
    );
    // 0x605A = 2: the quick stop ends in Switch on disabled
    b.assert_switch_on_disabled().await;
    b.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn abort_connection_option_1_is_a_fault_and_2_disables_voltage_at_once() {
    // option 1: fault with EMCY 0x8100 (communication), then the fault reaction
    let mut b = Bench::start("abort1", cfg(), home_pose_offset(0.0)).await;
    assert_eq!(b.read_i16(0x6007).await, 3, "default: quick stop");
    b.write(0x6007, 0, &1i16.to_le_bytes()).await.unwrap();
    assert!(
        b.write(0x6007, 0, &4i16.to_le_bytes()).await.is_err(),
        "0..=3"
    );
    b.enable(10).await;
    b.cmd.torque = 100;
    b.cycles(10).await;
    b.nmt(0x80).await;
    for _ in 0..100 {
        b.cycle_with(false).await;
    }
    // the drive has processed every SYNC once the plant has stepped them
    b.truth_until(b.cycle - 1).await;
    gather(&mut b, Duration::from_millis(100)).await;
    let emcys = b.emcys();
    assert_eq!(emcys.len(), 1, "{emcys:?}");
    assert_eq!(emcys[0].1.code.0, 0x8100);
    assert_eq!(
        emcys[0].1.register.0 & 0x11,
        0x11,
        "generic + communication"
    );
    let sw = b.read_u16(0x6041).await;
    assert_eq!(sw & SW_STATE_4F, FAULT_STATE, "statusword 0x{sw:04X}");
    b.stop().await;

    // option 2: disable voltage: no torque from the next SYNC on
    let mut b = Bench::start("abort2", cfg(), home_pose_offset(0.0)).await;
    b.write(0x6007, 0, &2i16.to_le_bytes()).await.unwrap();
    b.enable(10).await;
    b.cmd.torque = 200;
    b.cycles(10).await;
    let k = b.cycle;
    assert_close(b.truth_torque(k).await, 0.2);
    b.nmt(0x80).await;
    b.cycle_with(false).await;
    assert_eq!(b.truth_torque(k + 1).await, 0.0, "torque off at once");
    b.assert_switch_on_disabled().await;
    b.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn rpdo_event_timer_is_a_deadline_in_time_not_in_syncs() {
    let mut b = Bench::start("evtimer", cfg(), home_pose_offset(0.0)).await;
    // RPDO1 event timer 0x1400:5 = 500 ms (CiA 301 deadline monitoring)
    b.write(0x1400, 5, &500u16.to_le_bytes()).await.unwrap();
    b.enable(10).await;
    b.cycles(10).await;
    // five quick SYNCs without RPDOs: within the deadline, no fault (the
    // three-SYNC rule does not apply with an event timer)
    b.cmd.send = false;
    let quiet_from = Instant::now();
    b.cycles(5).await;
    b.cmd.send = true;
    // the drive takes the last RPDO after this instant
    let last_rpdo = Instant::now();
    let t = b.cycle().await;
    assert!(
        quiet_from.elapsed() < Duration::from_millis(500),
        "slow bench"
    );
    assert!(b.emcys().is_empty(), "{:?}", b.emcys());
    assert_eq!(t.statusword & SW_STATE, OPERATION_ENABLED);
    // then nothing at all, not even SYNC: the drive faults on its own clock
    let emcy_at = loop {
        let r = timeout(Duration::from_secs(2), b.rx.recv())
            .await
            .expect("EMCY 0x8250 within 2 s of silence")
            .unwrap();
        if let Ok((_, e)) = Emcy::parse(&r.frame) {
            assert_eq!(e.code.0, 0x8250, "RPDO timeout");
            break last_rpdo.elapsed();
        }
    };
    assert!(
        emcy_at >= Duration::from_millis(500) && emcy_at < Duration::from_millis(1500),
        "EMCY {emcy_at:?} after the last RPDO, deadline 500 ms"
    );
    b.cmd.send = false;
    let t = b.cycle().await;
    // at rest the fault reaction (quick-stop ramp) ends at once
    assert!(
        [FAULT_REACTION, FAULT_STATE].contains(&(t.statusword & SW_STATE_4F)),
        "fault: 0x{:04X}",
        t.statusword
    );
    b.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn injected_emcy_fault_and_heartbeat_stop_at_their_simulated_times() {
    let mut b = Bench::start_with(
        "injemcy",
        cfg(),
        home_pose_offset(0.0),
        &["emcy=0x4310@100ms", "heartbeat-stop@300ms"],
    )
    .await;
    b.write(0x1017, 0, &10u16.to_le_bytes()).await.unwrap();
    b.enable(10).await;
    let enabled_at = b.cycle;
    assert!(enabled_at < 50);
    // 100 ms of 2 ms cycles: the fault comes after SYNC 50
    b.cycles(49 - enabled_at).await;
    assert!(b.emcys().is_empty());
    b.cycles(3).await;
    let emcys = b.emcys();
    assert_eq!(emcys.len(), 1, "{emcys:?}");
    let (at, e) = emcys[0];
    assert!((50..=51).contains(&at), "EMCY in cycle {at}");
    assert_eq!(e.code.0, 0x4310, "the injected code");
    assert_eq!(e.manufacturer[0], 0xFE, "marked as injected");
    let t = b
        .until(300, |t| t.statusword & SW_STATE_4F == FAULT_STATE)
        .await;
    assert!(t.is_some(), "fault reaction ends in Fault");
    // a fault reset clears it (EMCY 0x0000 = error reset)
    b.cmd.cw = 0x0080;
    b.cycles(2).await;
    let t = b.cycle().await;
    assert_eq!(t.statusword & SW_FAULT, 0, "0x{:04X}", t.statusword);
    assert!(b.emcys().iter().any(|(_, e)| e.code.0 == 0));
    // heartbeats until 300 ms of simulated time, none after
    let hb = |b: &Bench| {
        b.other
            .iter()
            .filter(|(_, f)| f.standard_id() == Some(0x701))
            .count()
    };
    // the heartbeat runs on the drive's clock, not on SYNCs: the cycles above
    // may take less than one 10 ms period, so wait for one (simulated time is
    // still before the stop at 300 ms)
    let until = tokio::time::Instant::now() + Duration::from_millis(50);
    while let Ok(r) = tokio::time::timeout_at(until, b.rx.recv()).await {
        let f = r.unwrap().frame;
        b.other.push((b.cycle, f));
    }
    assert!(hb(&b) > 0, "heartbeats before the stop");
    if b.cycle < 152 {
        b.cycles(152 - b.cycle).await;
    }
    b.other.clear();
    tokio::time::sleep(Duration::from_millis(100)).await;
    b.cycles(2).await;
    gather(&mut b, Duration::from_millis(100)).await;
    assert_eq!(
        hb(&b),
        0,
        "no heartbeat after heartbeat-stop: {:?}",
        b.other
    );
    b.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn injected_sdo_delay_then_crash() {
    let mut b = Bench::start_with(
        "injcrash",
        cfg(),
        home_pose_offset(0.0),
        &["sdo-delay=150ms", "crash@40ms"],
    )
    .await;
    let t0 = Instant::now();
    assert_eq!(
        b.read(0x1000, 0).await.unwrap(),
        0x0002_0192u32.to_le_bytes()
    );
    let took = t0.elapsed();
    assert!(
        took >= Duration::from_millis(150),
        "SDO answered after {took:?}"
    );
    b.enable(10).await;
    // 40 ms = 20 SYNCs
    while b.cycle < 19 {
        b.cycle().await;
    }
    assert!(!b.drive.is_finished());
    b.cycle_with(false).await;
    let end = timeout(Duration::from_secs(5), &mut b.drive)
        .await
        .expect("the drive task ends")
        .unwrap();
    let err = end.expect_err("a crash is an error exit");
    assert!(err.to_string().contains("injected crash"), "{err}");
    b.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn injected_freeze_answers_nothing_and_keeps_running() {
    let mut b =
        Bench::start_with("injfreeze", cfg(), home_pose_offset(0.0), &["freeze@20ms"]).await;
    b.enable(10).await;
    while b.cycle < 10 {
        b.cycle().await;
    }
    b.cycle_with(false).await;
    gather(&mut b, Duration::from_millis(300)).await;
    b.other.clear();
    b.cycle_with(false).await;
    let now = b.now();
    b.sdo.start_upload(now, Index(0x1000), SubIndex(0)).unwrap();
    while let Some(f) = b.sdo.poll_transmit() {
        b.tx.send(f).await.unwrap();
    }
    gather(&mut b, Duration::from_millis(500)).await;
    assert!(
        b.other.is_empty(),
        "a frozen drive sends nothing: {:?}",
        b.other
    );
    assert!(!b.drive.is_finished(), "frozen, not exited");
    b.stop().await;
}
