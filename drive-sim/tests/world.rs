//! In-process tests of the simulated world: the plant and four drives as tokio
//! tasks on the in-process bus (`mem:NAME`), with a dummy master that sends
//! SYNCs and constant small torques. Lockstep determinism (same seed →
//! byte-identical truth log), a disconnecting drive (zero torque, the others
//! go on), and the drive's object dictionary and state machine through the
//! protocol crate's SDO client.

#![allow(clippy::unwrap_used)] // a test file: a failed unwrap is a failed test

use bus::{Bus, BusReceiver, BusSender};
use drive_sim::config::Config;
use drive_sim::drive::run::{DriveOptions, run as run_drive};
use drive_sim::plant::{PlantOptions, run as run_plant};
use drive_sim::world::InitialPose;
use protocol::sdo::{ClientEvent, SdoAbort, SdoClient, SdoError, Transfer};
use protocol::{CanId, Frame, Index, NodeId, SubIndex, Timestamp};
use std::path::{Path, PathBuf};
use std::time::Duration;
use tokio::task::JoinHandle;
use tokio::time::{Instant, timeout};

struct World {
    plant: JoinHandle<anyhow::Result<()>>,
    drives: Vec<JoinHandle<anyhow::Result<()>>>,
    tx: BusSender,
    rx: BusReceiver,
    truth: PathBuf,
}

async fn start(dir: &Path, name: &str, seed: u64, drives: &[u8], max_cycles: u64) -> World {
    let link = dir.join(format!("{name}.sock"));
    let truth = dir.join(format!("{name}.csv"));
    let cfg = Config::default_config();
    let plant = tokio::spawn(run_plant(PlantOptions {
        link: link.clone(),
        config: cfg.clone(),
        seed,
        initial_pose: InitialPose::Random,
        truth: Some(truth.clone()),
        calibration: Some(dir.join(format!("{name}.calibration.toml"))),
        drives: drives.to_vec(),
        max_cycles: Some(max_cycles),
        jam: None,
    }));
    let bus_name = format!("mem:{name}");
    let master = Bus::open_str(&bus_name).await.unwrap();
    let (tx, mut rx) = master.split();
    let mut handles = Vec::new();
    for &n in drives {
        handles.push(tokio::spawn(run_drive(DriveOptions {
            node: NodeId::new(n).unwrap(),
            bus: bus_name.clone(),
            link: link.clone(),
            config: cfg.clone(),
            connect_timeout: Duration::from_secs(10),
            faults: Vec::new(),
            fault_seed: 0,
            profile: Default::default(),
            receive_all: false,
        })));
    }
    // wait for the boot-ups
    let mut booted = Vec::new();
    while booted.len() < drives.len() {
        let r = timeout(Duration::from_secs(20), rx.recv())
            .await
            .expect("boot-up in time")
            .unwrap();
        if let Some(id) = r.frame.standard_id()
            && (0x701..=0x77F).contains(&id)
            && r.frame.data() == [0]
        {
            booted.push(id - 0x700);
        }
    }
    World {
        plant,
        drives: handles,
        tx,
        rx,
        truth,
    }
}

fn std_frame(id: u16, data: &[u8]) -> Frame {
    Frame::new(CanId::Standard(id), data).unwrap()
}

/// NMT start, then per cycle: RPDO1 (controlword, torque) and RPDO2 (mode 10)
/// to every live node, SYNC, and wait for every live node's TPDO1.
async fn drive_cycles(w: &mut World, live: &mut Vec<u8>, cycles: u64, kill_at: Option<(u64, u8)>) {
    w.tx.send(std_frame(0x000, &[0x01, 0x00])).await.unwrap();
    let torque: [i16; 4] = [60, -40, 50, -30];
    for c in 0..cycles {
        if let Some((at, node)) = kill_at
            && at == c
        {
            let i = usize::from(node - 1);
            w.drives[i].abort();
            live.retain(|n| *n != node);
        }
        let cw: u16 = match c {
            0 | 1 => 0x06,
            2 | 3 => 0x07,
            _ => 0x0F,
        };
        for &n in live.iter() {
            let t = torque[usize::from(n - 1)];
            let mut d = [0u8; 4];
            d[..2].copy_from_slice(&cw.to_le_bytes());
            d[2..].copy_from_slice(&t.to_le_bytes());
            w.tx.send(std_frame(0x200 + u16::from(n), &d))
                .await
                .unwrap();
            w.tx.send(std_frame(0x300 + u16::from(n), &[0, 0, 0, 0, 0, 0, 10]))
                .await
                .unwrap();
        }
        w.tx.send(std_frame(0x080, &[])).await.unwrap();
        let mut seen: Vec<u8> = Vec::new();
        let deadline = Instant::now() + Duration::from_secs(10);
        while seen.len() < live.len() {
            let r = tokio::time::timeout_at(deadline, w.rx.recv())
                .await
                .expect("TPDO1 in time")
                .unwrap();
            if let Some(id) = r.frame.standard_id()
                && (0x181..=0x1FF).contains(&id)
            {
                let n = (id - 0x180) as u8;
                if live.contains(&n) && !seen.contains(&n) {
                    seen.push(n);
                }
            }
        }
    }
}

async fn finish(w: World) -> Vec<u8> {
    let r = timeout(Duration::from_secs(20), w.plant)
        .await
        .expect("plant finishes")
        .unwrap();
    r.unwrap();
    for d in w.drives {
        d.abort();
    }
    std::fs::read(&w.truth).unwrap()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn same_seed_gives_byte_identical_truth_logs() {
    let dir = tempfile::tempdir().unwrap();
    let mut logs = Vec::new();
    for run in 0..2 {
        let mut w = start(dir.path(), &format!("det{run}"), 42, &[1, 2, 3, 4], 300).await;
        let mut live = vec![1, 2, 3, 4];
        drive_cycles(&mut w, &mut live, 300, None).await;
        logs.push(finish(w).await);
    }
    assert_eq!(logs[0], logs[1], "truth logs differ");
    let text = String::from_utf8(logs[0].clone()).unwrap();
    let rows: Vec<&str> = text.lines().collect();
    assert_eq!(
        rows.len(),
        1 + 300 + 1,
        "header, one row per cycle, final state"
    );
    // the torques were applied and the robot moved
    let first: Vec<f64> = rows[1].split(',').map(|v| v.parse().unwrap()).collect();
    let last: Vec<f64> = rows[rows.len() - 1]
        .split(',')
        .map(|v| v.parse().unwrap())
        .collect();
    let moved = (5..9)
        .map(|i| (last[i] - first[i]).abs())
        .fold(0.0, f64::max);
    // 30 µm on the realistic world: its break-away friction holds most of
    // these small torques after the first moves
    assert!(moved > 1e-5, "legs moved {moved} m");
    let mid: Vec<f64> = rows[100].split(',').map(|v| v.parse().unwrap()).collect();
    assert_eq!(
        &mid[9..13],
        &[0.06, -0.04, 0.05, -0.03],
        "CST torques as commanded (N·m)"
    );
    // and a different seed gives a different world
    let mut w = start(dir.path(), "det-other", 43, &[1, 2, 3, 4], 50).await;
    let mut live = vec![1, 2, 3, 4];
    drive_cycles(&mut w, &mut live, 50, None).await;
    let other = String::from_utf8(finish(w).await).unwrap();
    assert_ne!(
        other.lines().nth(1),
        text.lines().nth(1),
        "another seed, another initial pose"
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_disconnecting_drive_is_unpowered_and_the_others_go_on() {
    let dir = tempfile::tempdir().unwrap();
    let mut w = start(dir.path(), "disc", 7, &[1, 2, 3, 4], 120).await;
    let mut live = vec![1, 2, 3, 4];
    drive_cycles(&mut w, &mut live, 120, Some((60, 2))).await;
    let log = String::from_utf8(finish(w).await).unwrap();
    let rows: Vec<Vec<f64>> = log
        .lines()
        .skip(1)
        .map(|l| l.split(',').map(|v| v.parse().unwrap()).collect())
        .collect();
    assert_eq!(rows.len(), 121);
    let powered2 = 26; // column of powered2
    assert_eq!(rows[30][powered2], 1.0);
    assert_eq!(rows[30][10], -0.04);
    let after = &rows[70];
    assert_eq!(
        after[powered2], 0.0,
        "drive 2 unpowered after its disconnect"
    );
    assert_eq!(after[10], 0.0, "zero torque on leg 2");
    assert_eq!(after[9], 0.06, "leg 1 still driven");
    assert_eq!(rows[119][0], 119.0, "the plant went on to the end");
}

/// A tiny blocking SDO master over the bus for the OD tests.
struct Master {
    tx: BusSender,
    rx: BusReceiver,
    epoch: Instant,
}

impl Master {
    fn now(&self) -> Timestamp {
        Timestamp::from_duration(self.epoch.elapsed())
    }

    async fn transfer(&mut self, c: &mut SdoClient) -> Result<Transfer, SdoError> {
        loop {
            while let Some(f) = c.poll_transmit() {
                self.tx.send(f).await.unwrap();
            }
            if let Some(ClientEvent::Completed(r)) = c.poll_event() {
                return r;
            }
            match timeout(Duration::from_millis(50), self.rx.recv()).await {
                Ok(r) => c.handle_frame(self.now(), &r.unwrap().frame),
                Err(_) => c.handle_timeout(self.now()),
            }
        }
    }

    async fn read(&mut self, c: &mut SdoClient, i: u16, s: u8) -> Result<Vec<u8>, SdoError> {
        c.start_upload(self.now(), Index(i), SubIndex(s)).unwrap();
        match self.transfer(c).await? {
            Transfer::Uploaded { data, .. } => Ok(data.as_bytes().to_vec()),
            other => panic!("{other:?}"),
        }
    }

    async fn write(&mut self, c: &mut SdoClient, i: u16, s: u8, b: &[u8]) -> Result<(), SdoError> {
        c.start_download(self.now(), Index(i), SubIndex(s), b)
            .unwrap();
        self.transfer(c).await.map(|_| ())
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn object_dictionary_and_state_machine_over_sdo() {
    let dir = tempfile::tempdir().unwrap();
    let w = start(dir.path(), "sdo", 3, &[1], 1_000_000).await;
    let mut m = Master {
        tx: w.tx,
        rx: w.rx,
        epoch: Instant::now(),
    };
    let mut c = SdoClient::new(NodeId::new(1).unwrap());
    assert_eq!(
        m.read(&mut c, 0x1000, 0).await.unwrap(),
        0x0002_0192u32.to_le_bytes()
    );
    let name = m.read(&mut c, 0x1008, 0).await.unwrap();
    assert!(name.len() > 4 && String::from_utf8(name).unwrap().contains("CiA 402"));
    assert_eq!(m.read(&mut c, 0x1018, 0).await.unwrap(), [4]);
    assert_eq!(
        m.read(&mut c, 0x1234, 0).await,
        Err(SdoError::Aborted(SdoAbort::ObjectDoesNotExist))
    );
    assert_eq!(
        m.write(&mut c, 0x6041, 0, &[0, 0]).await,
        Err(SdoError::Aborted(SdoAbort::WriteReadOnly))
    );
    // mapping writable only while the PDO is disabled
    assert_eq!(
        m.write(&mut c, 0x1A00, 0, &[0]).await,
        Err(SdoError::Aborted(SdoAbort::DeviceState))
    );
    m.write(&mut c, 0x1800, 1, &(0x8000_0181u32).to_le_bytes())
        .await
        .unwrap();
    m.write(&mut c, 0x1A00, 0, &[0]).await.unwrap();
    m.write(&mut c, 0x1A00, 1, &(0x6041_0010u32).to_le_bytes())
        .await
        .unwrap();
    m.write(&mut c, 0x1A00, 0, &[1]).await.unwrap();
    m.write(&mut c, 0x1800, 1, &(0x0000_0181u32).to_le_bytes())
        .await
        .unwrap();
    // unsupported mode refused, CST accepted
    assert_eq!(
        m.write(&mut c, 0x6060, 0, &[1]).await,
        Err(SdoError::Aborted(SdoAbort::InvalidValue))
    );
    m.write(&mut c, 0x6060, 0, &[10]).await.unwrap();
    // walk the power state machine: shutdown, switch on, enable operation
    let sw = |b: Vec<u8>| u16::from_le_bytes([b[0], b[1]]) & 0x6F;
    assert_eq!(
        sw(m.read(&mut c, 0x6041, 0).await.unwrap()),
        0x40,
        "switch on disabled"
    );
    m.write(&mut c, 0x6040, 0, &[0x06, 0]).await.unwrap();
    assert_eq!(
        sw(m.read(&mut c, 0x6041, 0).await.unwrap()),
        0x21,
        "ready to switch on"
    );
    m.write(&mut c, 0x6040, 0, &[0x07, 0]).await.unwrap();
    assert_eq!(
        sw(m.read(&mut c, 0x6041, 0).await.unwrap()),
        0x23,
        "switched on"
    );
    m.write(&mut c, 0x6040, 0, &[0x0F, 0]).await.unwrap();
    assert_eq!(
        sw(m.read(&mut c, 0x6041, 0).await.unwrap()),
        0x27,
        "operation enabled"
    );
    assert_eq!(m.read(&mut c, 0x6061, 0).await.unwrap(), [10]);
    // NMT reset node restores the defaults
    m.tx.send(std_frame(0x000, &[0x81, 0x01])).await.unwrap();
    tokio::time::sleep(Duration::from_millis(100)).await;
    assert_eq!(m.read(&mut c, 0x6060, 0).await.unwrap(), [0]);
    assert_eq!(
        m.read(&mut c, 0x1A00, 1).await.unwrap(),
        0x6064_0020u32.to_le_bytes()
    );
    w.plant.abort();
    for d in w.drives {
        d.abort();
    }
}
