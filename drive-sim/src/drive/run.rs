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
use crate::link::{LINK_VERSION, Link, OwnClock, ToDrive, ToPlant, TryRecv};
use anyhow::{Context as _, bail};
use bus::{Bus, ReceiveFilter};
use protocol::od::ObjectDictionary;
use protocol::{Frame, NodeId, Timestamp};
use std::collections::VecDeque;
use std::path::PathBuf;
use std::time::Duration;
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
    // Read in the drive's own loop, never awaited for writing (see Link).
    let mut link = connect(&opts.link, opts.connect_timeout).await?;
    link.send(&ToPlant::Hello {
        node: node.get(),
        version: LINK_VERSION,
    })?;
    let welcome = tokio::time::timeout(opts.connect_timeout, link.recv::<ToDrive>())
        .await
        .context("the plant did not answer the Hello")??;
    let sensors = match welcome {
        Some(ToDrive::Welcome { sensors, .. }) => sensors,
        Some(ToDrive::Refused { reason }) => bail!("the plant refused node {node}: {reason}"),
        Some(other) => bail!("unexpected first message from the plant: {other:?}"),
        None => bail!("the plant closed the link"),
    };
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
    let mut ps = PlantSide {
        link: Some(link),
        cycle: sensors.cycle,
        awaiting: None,
        queue: VecDeque::new(),
        timeout: Duration::from_millis(opts.config.drive.plant_timeout_ms),
        node,
    };
    // When the bus was last heard: the link is listened to after LINK_IDLE
    // of silence (see PlantSide).
    let mut last_bus = Instant::now();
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
            && let Some(l) = ps.link.as_ref()
        {
            match l.send(&ToPlant::Clock(clock)) {
                Ok(()) => told_clock = Some(clock),
                Err(e) => {
                    tracing::error!(node = node.get(), "plant link: {e}");
                    ps.cut(&mut drive, now());
                    continue;
                }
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
                    // hold the bus and the plant link open, answer nothing
                    let _keep = (tx, rx, ps);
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
        let quiet_at = last_bus + LINK_IDLE;
        let listen = !ps.queue.is_empty() || Instant::now() >= quiet_at;
        if !listen && let Some(l) = ps.link.as_mut() {
            l.stop_listening();
        }
        let deadline = ps.awaiting;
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
                last_bus = Instant::now();
                // What the plant sent while the drive did not listen comes
                // before the frame, as if the drive had been listening.
                ps.drain(&mut drive, now());
                // Heartbeats (of the master, which 0x1016 watches) are
                // consumed at once, also while the drive waits for the
                // plant: they carry no cycle, and a world that stalls for
                // longer than the consumer time must not look like a lost
                // master (docs/ARCHITECTURE.md, "Time model").
                let heartbeat = r
                    .frame
                    .standard_id()
                    .is_some_and(|id| (0x701..=0x77F).contains(&id));
                if ps.awaiting.is_some() && !heartbeat {
                    ps.queue.push_back(r.frame);
                } else {
                    ps.process(&mut drive, r.frame, now());
                }
            }
            m = ps.recv(), if listen => ps.on_message(&mut drive, m, now()),
            // the bus has gone quiet: listen to the plant from now on
            _ = tokio::time::sleep_until(quiet_at), if !listen => {}
            _ = sleep_until(deadline) => {
                ps.drain(&mut drive, now());
                if ps.awaiting.is_some() {
                    tracing::error!(node = node.get(), cycle = ps.cycle, "no answer from the plant in time: plant lost");
                    ps.lose(&mut drive, now());
                }
            }
            _ = sleep_until(timer) => {
                drive.handle_timeout(now());
            }
        }
    }
}

/// How long the bus must be silent before a drive listens to the plant
/// while nothing waits for it (see [`PlantSide`]).
const LINK_IDLE: Duration = Duration::from_millis(1);

/// The drive's side of the lockstep with the plant (docs/ARCHITECTURE.md,
/// "Time model"): after a SYNC (or a tick) the drive reports its torque and
/// processes no further frame, heartbeats apart, until the plant's sensors
/// for the next cycle have come; frames meanwhile wait in `queue`, in order.
///
/// The link is read without a wake-up of its own when it can be: the
/// plant's answer to SYNC k usually comes before SYNC k+1, and is then taken
/// when that frame wakes the drive ([`PlantSide::drain`]), one wake-up a
/// cycle instead of two. The drive listens to the link only while a frame
/// waits for the sensors, or once the bus has been silent for
/// [`LINK_IDLE`] (the plant's ticks without a master; a plant that closed).
/// Either way a message from the plant is handled before any frame that
/// came after it was read, so the order of events, and with it the run,
/// is the same.
struct PlantSide {
    /// `None` once the plant is lost.
    link: Option<Link>,
    /// The plant's cycle the drive is at.
    cycle: u64,
    /// Reported, the sensors not yet in: the deadline for them.
    awaiting: Option<Instant>,
    /// Frames that came while awaiting.
    queue: VecDeque<Frame>,
    /// How long the plant may take to answer.
    timeout: Duration,
    node: NodeId,
}

impl PlantSide {
    /// The next message from the plant, listening; `None` once the link has
    /// failed or closed (logged here), and never anything without a link.
    async fn recv(&mut self) -> Option<ToDrive> {
        let Some(l) = self.link.as_mut() else {
            return std::future::pending().await;
        };
        match l.recv().await {
            Ok(Some(m)) => Some(m),
            Ok(None) => self.gone("the plant closed it"),
            Err(e) => self.gone(e),
        }
    }

    /// Handle what the plant has sent, without waiting for more.
    fn drain(&mut self, drive: &mut Drive, now: Timestamp) {
        while let Some(l) = self.link.as_mut() {
            let m = match l.try_recv() {
                Ok(TryRecv::Message(m)) => Some(m),
                Ok(TryRecv::Empty) => return,
                Ok(TryRecv::Closed) => self.gone("the plant closed it"),
                Err(e) => self.gone(e),
            };
            self.on_message(drive, m, now);
        }
    }

    /// Log why the link is gone: the `None` that [`PlantSide::on_message`]
    /// takes for it.
    fn gone(&self, why: impl std::fmt::Display) -> Option<ToDrive> {
        tracing::error!(node = self.node.get(), "plant link lost: {why}");
        None
    }

    /// A message from the plant; `None`: the link failed or closed.
    fn on_message(&mut self, drive: &mut Drive, m: Option<ToDrive>, now: Timestamp) {
        match m {
            Some(ToDrive::Sensors(s)) if s.cycle == self.cycle + 1 && self.awaiting.is_some() => {
                self.cycle = s.cycle;
                self.awaiting = None;
                drive.handle_sensors(now, &s);
                while self.awaiting.is_none() {
                    let Some(f) = self.queue.pop_front() else {
                        break;
                    };
                    self.process(drive, f, now);
                }
            }
            Some(ToDrive::Tick { cycle: c }) => {
                // a tick for a cycle the drive has already reported (a SYNC
                // came first) is answered by that report
                if c == self.cycle && self.awaiting.is_none() {
                    let report = drive.handle_tick(now);
                    self.send_report(drive, report, now);
                }
            }
            Some(other) => {
                tracing::warn!(
                    node = self.node.get(),
                    "unexpected message from the plant: {other:?}"
                );
            }
            None => self.lose(drive, now),
        }
    }

    /// The plant is lost: the drive faults and goes on without it, the
    /// frames that waited for it handled now.
    fn lose(&mut self, drive: &mut Drive, now: Timestamp) {
        self.cut(drive, now);
        self.awaiting = None;
        while let Some(f) = self.queue.pop_front() {
            self.process(drive, f, now);
        }
    }

    /// Give the link up (once): the drive counts its plant lost.
    fn cut(&mut self, drive: &mut Drive, now: Timestamp) {
        if self.link.take().is_some() {
            drive.plant_lost(now);
        }
    }

    fn process(&mut self, drive: &mut Drive, frame: Frame, now: Timestamp) {
        if let Some(report) = drive.handle_frame(now, &frame) {
            self.send_report(drive, report, now);
        }
    }

    /// Report the torque of the cycle to the plant and wait for its answer.
    fn send_report(&mut self, drive: &mut Drive, report: super::SyncReport, now: Timestamp) {
        let Some(l) = self.link.as_ref() else { return };
        let msg = ToPlant::Report {
            cycle: self.cycle,
            torque_nm: report.torque_nm,
            period_us: report.period_us,
        };
        match l.send(&msg) {
            Ok(()) => self.awaiting = Some(Instant::now() + self.timeout),
            Err(e) => {
                tracing::error!(node = self.node.get(), "plant link: {e}");
                self.cut(drive, now);
            }
        }
    }
}

async fn sleep_until(t: Option<Instant>) {
    match t {
        Some(t) => tokio::time::sleep_until(t).await,
        None => std::future::pending().await,
    }
}

async fn connect(path: &std::path::Path, timeout: Duration) -> anyhow::Result<Link> {
    let deadline = Instant::now() + timeout;
    loop {
        match Link::connect(path).await {
            Ok(s) => return Ok(s),
            Err(e) if Instant::now() >= deadline => {
                return Err(e)
                    .with_context(|| format!("connecting to the plant at {}", path.display()));
            }
            Err(_) => tokio::time::sleep(Duration::from_millis(50)).await,
        }
    }
}
