//! The tokio driver of one drive process: moves frames between the bus and
//! the sans-IO [`Drive`], link messages between the plant and the drive, and
//! time. Lockstep (docs/ARCHITECTURE.md, "Time model"): after a SYNC the drive reports its torque to
//! the plant and processes no further frame until the plant's answer for the
//! next cycle has arrived; frames arriving meanwhile wait in order. The
//! drive's [`super::Drive::own_clock`] goes to the plant whenever it changes;
//! a plant's tick for the drive's cycle runs [`super::Drive::handle_tick`]
//! and is reported like a SYNC (docs/ARCHITECTURE.md, "Time model").
//!
//! Fault injection ([`super::faults`]): the plan is checked after every
//! frame and link message against the drive's simulated time; crash returns
//! an error (the process exits non-zero), freeze stops the loop with both
//! sockets kept open, SDO delay holds the SDO responses in a timed queue.

use super::Drive;
use super::faults::{FaultKind, FaultPlan, FaultSpec};
use crate::config::Config;
use crate::link::{self, LINK_VERSION, OwnClock, ToDrive, ToPlant};
use anyhow::{Context as _, bail};
use bus::{Bus, ReceiveFilter};
use protocol::od::ObjectDictionary;
use protocol::{Frame, NodeId, Timestamp};
use std::collections::VecDeque;
use std::path::PathBuf;
use std::time::Duration;
use tokio::net::UnixStream;
use tokio::net::unix::OwnedWriteHalf;
use tokio::sync::mpsc;
use tokio::time::Instant;

/// What a drive logs once its boot-up message (CiA 301 §7.2.8.3.2.2) is on
/// the bus: the drive is ready for a master.
pub const READY_LINE: &str = "on the bus: boot-up sent";

/// What a drive process is told on its command line.
#[derive(Debug, Clone)]
pub struct DriveOptions {
    /// CANopen node-ID = leg number.
    pub node: NodeId,
    /// The `--bus` string (docs/ARCHITECTURE.md, "Processes").
    pub bus: String,
    /// The plant's Unix socket.
    pub link: PathBuf,
    /// The configuration.
    pub config: Config,
    /// How long to keep trying to reach the plant at start-up.
    pub connect_timeout: Duration,
    /// Faults to inject (none normally).
    pub faults: Vec<FaultSpec>,
    /// Seed of the fault times given as ranges.
    pub fault_seed: u64,
    /// Which drive to play ([`super::profile`]).
    pub profile: super::profile::DriveProfile,
    /// Take every frame instead of setting the drive's receive filter.
    pub receive_all: bool,
}

/// Run one drive until the future is dropped or the bus fails.
pub async fn run(opts: DriveOptions) -> anyhow::Result<()> {
    run_with_dictionary(opts, None).await
}

/// [`run`], the drive presenting `dictionary` when given (a dictionary read
/// from an EDS or DCF, [`super::from_eds`]; `opts.profile` is then not used)
/// instead of its profile's built-in one.
pub async fn run_with_dictionary(
    opts: DriveOptions,
    dictionary: Option<ObjectDictionary>,
) -> anyhow::Result<()> {
    let epoch = Instant::now();
    let now = move || Timestamp::from_duration(epoch.elapsed());
    let node = opts.node;

    // 1. The plant: connect, identify, receive the power-on sensors.
    let stream = connect(&opts.link, opts.connect_timeout).await?;
    let (rd, mut wr) = stream.into_split();
    // Buffered: a message (length prefix and body) is one read, not two.
    let mut rd = tokio::io::BufReader::new(rd);
    link::write_msg(
        &mut wr,
        &ToPlant::Hello {
            node: node.get(),
            version: LINK_VERSION,
        },
    )
    .await?;
    let welcome = tokio::time::timeout(opts.connect_timeout, link::read_msg::<_, ToDrive>(&mut rd))
        .await
        .context("the plant did not answer the Hello")??;
    let sensors = match welcome {
        Some(ToDrive::Welcome { sensors, .. }) => sensors,
        Some(ToDrive::Refused { reason }) => bail!("the plant refused node {node}: {reason}"),
        Some(other) => bail!("unexpected first message from the plant: {other:?}"),
        None => bail!("the plant closed the link"),
    };
    let (link_tx, mut link_rx) = mpsc::unbounded_channel::<Option<ToDrive>>();
    let reader = tokio::spawn(async move {
        loop {
            match link::read_msg::<_, ToDrive>(&mut rd).await {
                Ok(Some(m)) => {
                    if link_tx.send(Some(m)).is_err() {
                        break;
                    }
                }
                Ok(None) | Err(_) => {
                    let _ = link_tx.send(None);
                    break;
                }
            }
        }
    });

    // 2. The bus.
    let bus = Bus::open_str(&opts.bus)
        .await
        .with_context(|| format!("opening bus {}", opts.bus))?;
    let (tx, mut rx) = bus.split();

    // 3. The node.
    let mut drive = match dictionary {
        Some(od) => Drive::with_dictionary(node, &opts.config, od, now()),
        None => Drive::with_profile(node, &opts.config, opts.profile, now()),
    };
    drive.power_on(&sensors);
    drive.boot(now());
    let mut cycle = sensors.cycle;
    let mut plant: Option<OwnedWriteHalf> = Some(wr);
    let plant_timeout = Duration::from_millis(opts.config.drive.plant_timeout_ms);
    let mut awaiting: Option<Instant> = None;
    let mut queue: VecDeque<Frame> = VecDeque::new();
    let mut plan = FaultPlan::new(&opts.faults, opts.fault_seed);
    let mut sdo_delay: Option<Duration> = None;
    let mut delayed: VecDeque<(Instant, Frame)> = VecDeque::new();
    let sdo_tx = protocol::CobId::sdo_tx(node).raw();
    tracing::info!(node = node.get(), bus = %opts.bus, "drive up");
    let mut told_clock: Option<OwnClock> = None;
    let mut outgoing: Vec<Frame> = Vec::with_capacity(8);
    let mut announced = false;

    loop {
        let clock = drive.own_clock();
        if told_clock != Some(clock)
            && let Some(w) = plant.as_mut()
        {
            if link::write_msg(w, &ToPlant::Clock(clock)).await.is_ok() {
                told_clock = Some(clock);
            } else {
                plant = None;
                drive.plant_lost(now());
                continue;
            }
        }
        // What the drive has to send goes out in one write (TPDO1 and TPDO2
        // of a cycle together: one wake-up at the hub and its readers).
        // Before what the drive sends: its filter is in place before the
        // boot-up and before the SDO response that confirms a change.
        if let Some(ids) = drive.poll_receive_filter()
            && !opts.receive_all
        {
            tx.set_receive_filter(&ReceiveFilter::Only(ids))
                .await
                .context("setting the receive filter")?;
        }
        outgoing.clear();
        while let Some(f) = drive.poll_transmit() {
            match sdo_delay {
                Some(d) if f.standard_id() == Some(sdo_tx) => {
                    delayed.push_back((Instant::now() + d, f));
                }
                _ => outgoing.push(f),
            }
        }
        if !outgoing.is_empty() {
            tx.send_all(&outgoing).await.context("sending on the bus")?;
            if !announced {
                // The readiness line: tests and scripts wait for it (four
                // of them in `drive-sim up`'s log) instead of sleeping.
                tracing::info!(node = node.get(), "{READY_LINE}");
                announced = true;
            }
        }
        let due = plan.due(drive.sim_time());
        let fired = !due.is_empty();
        for kind in due {
            let t = drive.sim_time();
            tracing::warn!(node = node.get(), ?kind, sim_time = ?t, "injected fault");
            match kind {
                FaultKind::Crash => bail!("node {node}: injected crash at simulated time {t:?}"),
                FaultKind::Freeze => {
                    reader.abort();
                    // hold the bus and the plant link open, answer nothing
                    let _keep = (tx, rx, plant);
                    return std::future::pending().await;
                }
                FaultKind::Emcy(code) => drive.inject_fault(now(), code),
                FaultKind::HeartbeatStop => drive.stop_heartbeat(),
                FaultKind::SdoDelay(d) => sdo_delay = Some(d),
                FaultKind::CountLoss(n) => drive.lose_counts(n),
            }
        }
        if fired {
            // send what the fault produced (EMCY) before waiting again
            continue;
        }
        let timer = drive.poll_timeout().map(|t| epoch + t.since_epoch());
        let sdo_due = delayed.front().map(|(t, _)| *t);
        tokio::select! {
            _ = sleep_until(sdo_due) => {
                while delayed.front().is_some_and(|(t, _)| *t <= Instant::now()) {
                    if let Some((_, f)) = delayed.pop_front() {
                        tx.send(f).await.context("sending on the bus")?;
                    }
                }
            }
            r = rx.recv() => {
                let r = r.context("receiving from the bus")?;
                // Heartbeats (of the master, which 0x1016 watches) are
                // consumed at once, also while the drive waits for the
                // plant: they carry no cycle, and a world that stalls for
                // longer than the consumer time must not look like a lost
                // master (docs/ARCHITECTURE.md, "Time model").
                let heartbeat = r
                    .frame
                    .standard_id()
                    .is_some_and(|id| (0x701..=0x77F).contains(&id));
                if awaiting.is_some() && !heartbeat {
                    queue.push_back(r.frame);
                } else {
                    process(&mut drive, &mut plant, &mut awaiting, &mut queue, cycle, r.frame, plant_timeout, now()).await;
                }
            }
            m = link_rx.recv() => {
                match m.flatten() {
                    Some(ToDrive::Sensors(s)) if s.cycle == cycle + 1 && awaiting.is_some() => {
                        cycle = s.cycle;
                        awaiting = None;
                        drive.handle_sensors(now(), &s);
                        while awaiting.is_none() {
                            let Some(f) = queue.pop_front() else { break };
                            process(&mut drive, &mut plant, &mut awaiting, &mut queue, cycle, f, plant_timeout, now()).await;
                        }
                    }
                    Some(ToDrive::Tick { cycle: c }) => {
                        // a tick for a cycle the drive has already reported
                        // (a SYNC came first) is answered by that report
                        if c == cycle && awaiting.is_none() {
                            let report = drive.handle_tick(now());
                            send_report(&mut drive, &mut plant, &mut awaiting, cycle, report, plant_timeout, now()).await;
                        }
                    }
                    Some(other) => {
                        tracing::warn!(node = node.get(), "unexpected message from the plant: {other:?}");
                    }
                    None => {
                        if plant.take().is_some() {
                            tracing::error!(node = node.get(), "plant link lost");
                            drive.plant_lost(now());
                        }
                        awaiting = None;
                        while let Some(f) = queue.pop_front() {
                            process(&mut drive, &mut plant, &mut awaiting, &mut queue, cycle, f, plant_timeout, now()).await;
                        }
                    }
                }
            }
            _ = sleep_until(awaiting) => {
                tracing::error!(node = node.get(), cycle, "no answer from the plant in time: plant lost");
                plant = None;
                reader.abort();
                drive.plant_lost(now());
                awaiting = None;
                while let Some(f) = queue.pop_front() {
                    process(&mut drive, &mut plant, &mut awaiting, &mut queue, cycle, f, plant_timeout, now()).await;
                }
            }
            _ = sleep_until(timer) => {
                drive.handle_timeout(now());
            }
        }
    }
}

#[allow(clippy::too_many_arguments)]
async fn process(
    drive: &mut Drive,
    plant: &mut Option<OwnedWriteHalf>,
    awaiting: &mut Option<Instant>,
    _queue: &mut VecDeque<Frame>,
    cycle: u64,
    frame: Frame,
    plant_timeout: Duration,
    now: Timestamp,
) {
    let Some(report) = drive.handle_frame(now, &frame) else {
        return;
    };
    send_report(drive, plant, awaiting, cycle, report, plant_timeout, now).await;
}

/// Report the torque of `cycle` to the plant and wait for its answer.
async fn send_report(
    drive: &mut Drive,
    plant: &mut Option<OwnedWriteHalf>,
    awaiting: &mut Option<Instant>,
    cycle: u64,
    report: super::SyncReport,
    plant_timeout: Duration,
    now: Timestamp,
) {
    if let Some(w) = plant.as_mut() {
        let msg = ToPlant::Report {
            cycle,
            torque_nm: report.torque_nm,
            period_us: report.period_us,
        };
        if link::write_msg(w, &msg).await.is_ok() {
            *awaiting = Some(Instant::now() + plant_timeout);
        } else {
            *plant = None;
            drive.plant_lost(now);
        }
    }
}

async fn sleep_until(t: Option<Instant>) {
    match t {
        Some(t) => tokio::time::sleep_until(t).await,
        None => std::future::pending().await,
    }
}

async fn connect(path: &std::path::Path, timeout: Duration) -> anyhow::Result<UnixStream> {
    let deadline = Instant::now() + timeout;
    loop {
        match UnixStream::connect(path).await {
            Ok(s) => return Ok(s),
            Err(e) if Instant::now() >= deadline => {
                return Err(e)
                    .with_context(|| format!("connecting to the plant at {}", path.display()));
            }
            Err(_) => tokio::time::sleep(Duration::from_millis(50)).await,
        }
    }
}
