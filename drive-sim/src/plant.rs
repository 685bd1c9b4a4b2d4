//! `drive-sim plant`: the process that owns the true mechanism. A thin tokio
//! driver around [`crate::world::World`] and [`crate::lockstep::Lockstep`]:
//! it accepts drives on a Unix socket, collects their SYNC reports, steps the
//! world, answers with sensors and appends one truth-log row per cycle
//! (buffered: flushed at least every 100 ms while the world runs and once
//! the plant has had no report for 2 ms, so the log is complete whenever a
//! master has finished or stalls, and a killed plant loses at most its last
//! 100 ms).
//!
//! Fault injection: with [`PlantOptions::jam`] one leg gets a friction spike
//! at a simulated time ([`crate::world::Jam`]), logged and in the truth log
//! from that cycle on.
//!
//! Guarantees: a drive that sends garbage, disconnects, stalls or stops
//! reading its link (a full socket buffer: [`crate::link::Link`]) is dropped
//! and counts as unpowered (zero torque); the others go on. The plant never
//! waits to send. Does not do: CAN.

use crate::calibration::{self, CalibrationData};
use crate::config::Config;
use crate::link::{LINK_VERSION, Link, LinkWriter, ToDrive, ToPlant};
use crate::lockstep::{Lockstep, Report};
use crate::world::{InitialPose, Jam, World};
use anyhow::Context as _;
use protocol::Timestamp;
use std::collections::BTreeMap;
use std::io::Write as _;
use std::path::{Path, PathBuf};
use std::time::Duration;
use tokio::net::{UnixListener, UnixStream};
use tokio::sync::mpsc;

/// The truth log's write buffer (a row is about 400 bytes).
const TRUTH_BUFFER: usize = 256 * 1024;
/// The longest a written row waits for its flush while the world runs: what
/// a killed plant can lose of the truth log.
const TRUTH_FLUSH_EVERY: Duration = Duration::from_millis(100);
/// A plant without a report for this long flushes the truth log: the run
/// that drove the world has finished (or stalls) and its report reads the
/// log now (the report waits for the row of its last cycle: `gateway`'s
/// report::truth).
const TRUTH_IDLE_FLUSH: Duration = Duration::from_millis(2);

/// What the plant is told on its command line.
#[derive(Debug, Clone)]
pub struct PlantOptions {
    /// Unix socket path to listen on (replaced if it exists).
    pub link: PathBuf,
    /// The configuration.
    pub config: Config,
    /// World seed.
    pub seed: u64,
    /// Initial pose.
    pub initial_pose: InitialPose,
    /// Truth log (CSV) path; `None` for no log.
    pub truth: Option<PathBuf>,
    /// Where to write the mechanical calibration data, if anywhere.
    pub calibration: Option<PathBuf>,
    /// Nodes the plant has legs for and waits for at start-up.
    pub drives: Vec<u8>,
    /// Stop after this many cycles (bench and tests); `None` runs forever.
    pub max_cycles: Option<u64>,
    /// A leg to jam (fault injection).
    pub jam: Option<Jam>,
}

enum Event {
    Hello(u64, u8, u16, LinkWriter),
    Msg(u64, ToPlant),
    Gone(u64),
}

/// Run the plant until `max_cycles` or until the future is dropped.
pub async fn run(opts: PlantOptions) -> anyhow::Result<()> {
    run_until(opts, std::future::pending()).await
}

/// [`run`] until `shutdown` completes too; then the truth log is flushed
/// and the plant returns `Ok` (`drive-sim plant` on SIGTERM or SIGINT).
pub async fn run_until(
    opts: PlantOptions,
    shutdown: impl std::future::Future<Output = ()>,
) -> anyhow::Result<()> {
    let world =
        World::new(&opts.config, opts.seed, opts.initial_pose).context("building the world")?;
    let _ = std::fs::remove_file(&opts.link);
    let listener = UnixListener::bind(&opts.link)
        .with_context(|| format!("binding {}", opts.link.display()))?;
    serve(listener, world, opts, shutdown).await
}

/// Write the mechanical calibration data of a seed's world.
pub fn write_calibration_data(cfg: &Config, seed: u64, out: &Path) -> anyhow::Result<()> {
    let world = World::new(cfg, seed, InitialPose::Random).context("building the world")?;
    std::fs::write(out, CalibrationData::of(&world).to_toml())
        .with_context(|| format!("writing {}", out.display()))
}

async fn serve(
    listener: UnixListener,
    mut world: World,
    opts: PlantOptions,
    shutdown: impl std::future::Future<Output = ()>,
) -> anyhow::Result<()> {
    tokio::pin!(shutdown);
    let epoch = tokio::time::Instant::now();
    let now = || Timestamp::from_duration(epoch.elapsed());
    let mut lockstep = Lockstep::new(
        opts.drives.iter().copied(),
        Duration::from_millis(opts.config.plant.stall_timeout_ms),
        Duration::from_millis(opts.config.plant.startup_timeout_ms),
    )
    .with_free_run_after(Duration::from_millis(opts.config.plant.free_run_after_ms));
    let mut truth = match &opts.truth {
        Some(p) => {
            let f =
                std::fs::File::create(p).with_context(|| format!("creating {}", p.display()))?;
            let mut w = std::io::BufWriter::with_capacity(TRUTH_BUFFER, f);
            writeln!(w, "{}", World::truth_header())?;
            w.flush()?;
            let meta = p.with_extension("meta.toml");
            let angles: [f64; 4] = std::array::from_fn(|i| world.sensors(i).motor_angle_rad);
            std::fs::write(
                &meta,
                calibration::truth_meta_toml(&world, opts.seed, angles),
            )
            .with_context(|| format!("writing {}", meta.display()))?;
            Some(w)
        }
        None => None,
    };
    if let Some(p) = &opts.calibration {
        std::fs::write(p, CalibrationData::of(&world).to_toml())
            .with_context(|| format!("writing {}", p.display()))?;
    }
    let default_period = Duration::from_micros(u64::from(opts.config.drive.cycle_period_us));
    let (ev_tx, mut ev_rx) = mpsc::unbounded_channel::<Event>();
    // Each connection's reader is a task of its own; the main loop sends
    // (link::Link: never awaited, a drive that stops reading is dropped).
    let mut conns: BTreeMap<u64, (u8, LinkWriter)> = BTreeMap::new();
    let mut by_node: BTreeMap<u8, u64> = BTreeMap::new();
    let mut next_conn = 0u64;
    let mut jam = opts.jam;
    tracing::info!(seed = opts.seed, pose = ?world.initial_pose(), link = %opts.link.display(), "plant ready");

    // the world's cycle period: the drives' 0x1006 of the last step
    let mut period = default_period;
    // Rows written but not flushed: flushed when the plant is idle
    // (TRUTH_IDLE_FLUSH) and at least every TRUTH_FLUSH_EVERY, not every
    // cycle (a write system call on the critical path of each step).
    let mut truth_dirty = false;
    let mut truth_flushed = std::time::Instant::now();
    loop {
        if let Some(cycle) = lockstep.poll_tick(now(), period) {
            if !lockstep.ticking() {
                tracing::info!(
                    cycle,
                    "no master clocks the world and a drive is stopping: the plant ticks it"
                );
            }
            let deaf: Vec<u64> = conns
                .iter()
                .filter(|(_, (_, w))| w.send(&ToDrive::Tick { cycle }).is_err())
                .map(|(id, _)| *id)
                .collect();
            for id in deaf {
                drop_deaf(&mut conns, &mut by_node, &mut lockstep, id);
            }
        }
        let deadline = lockstep
            .poll_timeout(period)
            .map(|t| epoch + t.since_epoch());
        tokio::select! {
            acc = listener.accept() => {
                match acc {
                    Ok((stream, _)) => {
                        next_conn += 1;
                        tokio::spawn(connection(next_conn, stream, ev_tx.clone()));
                    }
                    Err(e) => tracing::warn!("accept: {e}"),
                }
            }
            Some(ev) = ev_rx.recv() => match ev {
                Event::Hello(id, node, version, tx) => {
                    // (a refused drive's writer is dropped here: the link closes)
                    if version != LINK_VERSION {
                        let _ = tx.send(&ToDrive::Refused { reason: format!("link version {version}, plant speaks {LINK_VERSION}") });
                        continue;
                    }
                    match lockstep.connect(node) {
                        Ok(()) => {
                            let leg = usize::from(node) - 1;
                            if tx.send(&ToDrive::Welcome { sensors: world.sensors(leg), lead_m: world.leg(leg).screw.lead_m }).is_ok() {
                                tracing::info!(node, cycle = lockstep.cycle(), "drive connected");
                                conns.insert(id, (node, tx));
                                by_node.insert(node, id);
                            } else {
                                lockstep.disconnect(node);
                            }
                        }
                        Err(e) => {
                            let _ = tx.send(&ToDrive::Refused { reason: e.to_string() });
                        }
                    }
                }
                Event::Msg(id, msg) => {
                    let Some(node) = conns.get(&id).map(|(n, _)| *n) else { continue };
                    match msg {
                        ToPlant::Report { cycle, torque_nm, period_us } => {
                            let torque_nm = if torque_nm.is_finite() { torque_nm } else { 0.0 };
                            if let Err(e) = lockstep.report(now(), node, cycle, Report { torque_nm, period_us }) {
                                tracing::warn!(node, "dropping drive: {e}");
                                drop_conn(&mut conns, &mut by_node, &mut lockstep, id);
                            }
                        }
                        ToPlant::Clock(clock) => lockstep.set_clock(node, clock),
                        ToPlant::Hello { .. } => {
                            tracing::warn!(node, "dropping drive: second Hello");
                            drop_conn(&mut conns, &mut by_node, &mut lockstep, id);
                        }
                    }
                }
                Event::Gone(id) => {
                    if let Some((node, _)) = conns.get(&id) {
                        tracing::warn!(node, cycle = lockstep.cycle(), "drive disconnected: unpowered from now on");
                    }
                    drop_conn(&mut conns, &mut by_node, &mut lockstep, id);
                }
            },
            _ = async { match deadline { Some(d) => tokio::time::sleep_until(d).await, None => std::future::pending().await } } => {}
            () = &mut shutdown => {
                if let Some(w) = truth.as_mut() {
                    w.flush().context("flushing the truth log")?;
                }
                tracing::info!(cycle = lockstep.cycle(), "plant stopped");
                return Ok(());
            }
            // Idle (no drive reported for a while: the master is done or
            // stalled): what the truth log holds goes to the file, so that a
            // report read now sees every row.
            _ = tokio::time::sleep(TRUTH_IDLE_FLUSH), if truth_dirty => {
                if let Some(w) = truth.as_mut() {
                    w.flush().context("flushing the truth log")?;
                }
                truth_flushed = std::time::Instant::now();
                truth_dirty = false;
            }
        }
        while let Some(step) = lockstep.poll_step(now()) {
            while let Some(node) = lockstep.poll_dropped() {
                tracing::warn!(
                    node,
                    cycle = step.cycle,
                    "drive stalled: unpowered from now on"
                );
                if let Some(id) = by_node.get(&node).copied() {
                    conns.remove(&id);
                    by_node.remove(&node);
                }
            }
            let mut torques = [0.0f64; 4];
            let mut powered = [false; 4];
            let mut period_us = None;
            for (node, r) in &step.reports {
                let leg = usize::from(*node).saturating_sub(1).min(3);
                torques[leg] = r.torque_nm;
                powered[leg] = true;
                if r.period_us > 0 {
                    match period_us {
                        None => period_us = Some(r.period_us),
                        Some(p) if p != r.period_us => {
                            tracing::warn!(
                                node,
                                p,
                                other = r.period_us,
                                "drives disagree on 0x1006; using the lowest node's"
                            );
                        }
                        _ => {}
                    }
                }
            }
            period = period_us.map_or(default_period, |p| Duration::from_micros(u64::from(p)));
            if let Some(w) = truth.as_mut() {
                writeln!(w, "{}", world.truth_row(torques, powered))
                    .context("writing the truth log")?;
                truth_dirty = true;
                if truth_flushed.elapsed() >= TRUTH_FLUSH_EVERY {
                    w.flush().context("flushing the truth log")?;
                    truth_flushed = std::time::Instant::now();
                    truth_dirty = false;
                }
            }
            if let Some(j) = jam.filter(|j| u128::from(world.time_ns()) >= j.at.as_nanos()) {
                jam = None;
                tracing::warn!(
                    leg = j.leg,
                    force_n = j.extra_coulomb_n,
                    cycle = world.cycle(),
                    "injected fault: leg jammed"
                );
                world
                    .jam(j.leg, j.extra_coulomb_n)
                    .context("jamming the leg")?;
            }
            let sensors = world.step(torques, period);
            for node in step.reports.keys() {
                let leg = usize::from(*node).saturating_sub(1).min(3);
                if let Some(&id) = by_node.get(node)
                    && let Some((_, w)) = conns.get(&id)
                    && w.send(&ToDrive::Sensors(sensors[leg].clone())).is_err()
                {
                    drop_deaf(&mut conns, &mut by_node, &mut lockstep, id);
                }
            }
            if opts.max_cycles.is_some_and(|m| world.cycle() >= m) {
                if let Some(w) = truth.as_mut() {
                    writeln!(w, "{}", world.truth_row([0.0; 4], [false; 4]))?;
                    w.flush()?;
                }
                return Ok(());
            }
        }
    }
}

fn drop_conn(
    conns: &mut BTreeMap<u64, (u8, LinkWriter)>,
    by_node: &mut BTreeMap<u8, u64>,
    lockstep: &mut Lockstep,
    id: u64,
) {
    if let Some((node, _)) = conns.remove(&id) {
        by_node.remove(&node);
        lockstep.disconnect(node);
    }
}

/// Drop a drive whose link did not take a message: it has stopped reading
/// (a full socket buffer) or is gone.
fn drop_deaf(
    conns: &mut BTreeMap<u64, (u8, LinkWriter)>,
    by_node: &mut BTreeMap<u8, u64>,
    lockstep: &mut Lockstep,
    id: u64,
) {
    if let Some((node, _)) = conns.get(&id) {
        tracing::warn!(
            node,
            cycle = lockstep.cycle(),
            "dropping drive: it does not read its link; unpowered from now on"
        );
    }
    drop_conn(conns, by_node, lockstep, id);
}

async fn connection(id: u64, stream: UnixStream, events: mpsc::UnboundedSender<Event>) {
    let mut link = match stream.into_std().and_then(Link::new) {
        Ok(l) => l,
        Err(e) => {
            tracing::warn!("link: {e}");
            return;
        }
    };
    let hello: Option<ToPlant> = match link.recv().await {
        Ok(m) => m,
        Err(e) => {
            tracing::warn!("link: {e}");
            None
        }
    };
    let Some(ToPlant::Hello { node, version }) = hello else {
        return;
    };
    if events
        .send(Event::Hello(id, node, version, link.writer()))
        .is_err()
    {
        return;
    }
    loop {
        match link.recv::<ToPlant>().await {
            Ok(Some(m)) => {
                if events.send(Event::Msg(id, m)).is_err() {
                    break;
                }
            }
            Ok(None) => break,
            Err(e) => {
                tracing::warn!(node, "link: {e}");
                break;
            }
        }
    }
    let _ = events.send(Event::Gone(id));
}
