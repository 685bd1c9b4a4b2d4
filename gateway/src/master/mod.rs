//! The CANopen master: bring-up ([`bringup`]) and the SYNC-paced cycle loop
//! ([`cycle`]) over any `--bus`, driving the pure [`crate::sequence`]. Thin
//! tokio code around the protocol crate's state machines ([`link`]); every
//! exchange has a timeout.
//!
//! At the end — done, failed, or an alarm (lost heartbeat, EMCY, fault,
//! TPDOs missing too many cycles in a row, SIGINT/SIGTERM) — every drive
//! gets zero torque and a quick stop, all at once, so that a parallel robot
//! never keeps pushing with three legs; the report is written in every case
//! (also when bring-up fails); the exit is non-zero unless the plan
//! succeeded. With `--recover N` a fault that a fault reset clears is
//! followed by a fault reset, re-enable and the plan again from homing, at
//! most N times, recorded in `summary.json`'s `reliability.recoveries`.

pub mod bringup;
pub mod cycle;
pub mod link;
pub mod machine;
pub mod pacer;
pub mod sdo_pool;
#[cfg(test)]
mod virtual_time;

use std::path::PathBuf;
use std::time::Duration;

use anyhow::Context;
use protocol::{CobId, NodeId};

use crate::config::Config;
use crate::exit::BadInput;
use crate::sequence::{Clock, Controller, DRIVES, Plan, Sequencer, TrackingSetup, online};

/// How SYNC is paced.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Pace {
    /// A timer at the cycle period (real drives, demos).
    Realtime,
    /// The next SYNC as soon as the cycle's work is done (tests, reports).
    Fast,
}

/// What `gateway home|calibrate|run` was asked to do.
#[derive(Debug, Clone)]
pub struct RunOptions {
    /// Which phases.
    pub plan: Plan,
    /// The `--bus` string.
    pub bus: String,
    /// Configuration file.
    pub config: Option<PathBuf>,
    /// SYNC pacing.
    pub pace: Pace,
    /// Report directory.
    pub report_dir: PathBuf,
    /// Mechanical calibration data file.
    pub calibration_data: Option<PathBuf>,
    /// Truth log, for evaluation only.
    pub truth: Option<PathBuf>,
    /// The controllers of a tracking plan (empty: the plan's default).
    pub controllers: Vec<Controller>,
    /// A path in G-code (millimetres); the shipped nine-segment path if absent.
    pub path: Option<PathBuf>,
    /// A geometry file for the controllers' model (TOML, `[robot.geometry]`
    /// or `[geometry]` or bare Geometry fields); the configuration's if absent.
    pub geometry: Option<PathBuf>,
    /// After a fault that a fault reset clears (an EMCY, a drive's Fault
    /// bit): fault-reset, re-enable and run the plan again from homing, at
    /// most this many times (`--recover N`; 0 = stop at the first fault).
    pub recover: u32,
    /// Run the excitation run and the geometric identification after
    /// calibration (after verification in `Run`), and track with the
    /// identified geometry (`--identify`; always on for `Plan::Identify`).
    pub identify: bool,
    /// `--identify=online`: records from the run itself, the geometry solved
    /// after it and persisted (crate::sequence::online).
    pub online: bool,
    /// `--accept-geometry`: persist an on-line estimate that moved more than
    /// `identification.online.max_change_m`.
    pub accept_geometry: bool,
    /// `--dry-run`: read and print the SDO writes bring-up would make; send
    /// no NMT, no SDO download, no SYNC, enable nothing.
    pub dry_run: bool,
    /// `--enable-motion`: consent to enable drives on a bus that is not
    /// virtual ([`crate::profile::motion_needs_consent`]).
    pub enable_motion: bool,
    /// `--store`: 0x1010:1 "save" at every drive after its configuration
    /// (behind the same gate as `enable_motion` on a real bus).
    pub store: bool,
}

/// The real clock the tracking stage measures the MPC's solve time with.
#[derive(Debug)]
pub struct MonotonicClock(std::time::Instant);

impl MonotonicClock {
    /// A clock starting now.
    pub fn new() -> Self {
        Self(std::time::Instant::now())
    }
}

impl Default for MonotonicClock {
    fn default() -> Self {
        Self::new()
    }
}

impl Clock for MonotonicClock {
    fn now(&self) -> Duration {
        self.0.elapsed()
    }
}

/// Reads a geometry file: a `[robot.geometry]` table (as in the gateway's
/// configuration), a `[geometry]` table, or the Geometry's fields at the top.
pub fn load_geometry(path: &std::path::Path) -> anyhow::Result<robot::Geometry> {
    let text = std::fs::read_to_string(path)
        .with_context(|| format!("{}: cannot read the geometry", path.display()))?;
    let v: toml::Value = toml::from_str(&text)
        .map_err(|e| anyhow::anyhow!("{}: not valid TOML: {e}", path.display()))?;
    let table = v
        .get("robot")
        .and_then(|r| r.get("geometry"))
        .or_else(|| v.get("geometry"))
        .cloned()
        .unwrap_or(v);
    let g: robot::Geometry = table
        .try_into()
        .map_err(|e| anyhow::anyhow!("{}: not a robot geometry: {e}", path.display()))?;
    Ok(g)
}

/// The tracking set-up of `opts` (path file, controllers, geometry).
pub fn tracking_setup(opts: &RunOptions, cfg: &Config) -> anyhow::Result<Option<TrackingSetup>> {
    if !opts.plan.tracks() {
        return Ok(None);
    }
    let controllers: Vec<Controller> = if !opts.controllers.is_empty() {
        opts.controllers.clone()
    } else if opts.plan == Plan::Track {
        vec![Controller::Mpc]
    } else {
        Controller::ALL.to_vec()
    };
    let text = match &opts.path {
        Some(p) => Some(
            std::fs::read_to_string(p)
                .with_context(|| format!("{}: cannot read the path", p.display()))?,
        ),
        None => None,
    };
    let mut setup = TrackingSetup::new(cfg, &controllers, text.as_deref()).map_err(|e| {
        let file = opts
            .path
            .as_ref()
            .map_or("<nine-segment path>".to_owned(), |p| {
                p.display().to_string()
            });
        anyhow::anyhow!("{file}: {e}")
    })?;
    if let Some(g) = &opts.geometry {
        setup = setup
            .with_geometry(load_geometry(g)?)
            .map_err(|e| anyhow::anyhow!("{}: {e}", g.display()))?;
    }
    Ok(Some(setup))
}

/// A failure of the master (transport, a peer, or a drive).
#[derive(Debug, thiserror::Error)]
pub enum MasterError {
    /// The bus failed.
    #[error("bus: {0}")]
    Bus(bus::BusError),
    /// No boot-up from a node.
    #[error(
        "node {node} never answered: no boot-up after {attempts} NMT reset-communication attempts"
    )]
    NoBootUp {
        /// Node-ID.
        node: u8,
        /// Attempts made.
        attempts: u32,
    },
    /// A node's heartbeat never said Operational after NMT start.
    #[error("node {node}: not operational after {attempts} NMT start commands (its heartbeat)")]
    NotOperational {
        /// Node-ID.
        node: u8,
        /// NMT starts sent.
        attempts: u32,
    },
    /// An SDO exchange timed out.
    #[error("node {node}: SDO {index:#06x}:{sub} timed out")]
    SdoTimeout {
        /// Node-ID.
        node: u8,
        /// Object index.
        index: u16,
        /// Sub-index.
        sub: u8,
    },
    /// The SDO client was busy.
    #[error("node {node}: SDO client busy")]
    SdoBusy {
        /// Node-ID.
        node: u8,
    },
    /// The drive refused (abort code, as data).
    #[error("node {node}: SDO {index:#06x}:{sub} aborted: {abort}")]
    SdoAbort {
        /// Node-ID.
        node: u8,
        /// Object index.
        index: u16,
        /// Sub-index.
        sub: u8,
        /// The abort code (CiA 301 §7.2.4.3.17).
        abort: protocol::sdo::SdoAbort,
    },
    /// The exchange broke down.
    #[error("node {node}: SDO {index:#06x}:{sub} failed: {error:?}")]
    SdoTransport {
        /// Node-ID.
        node: u8,
        /// Object index.
        index: u16,
        /// Sub-index.
        sub: u8,
        /// What happened.
        error: protocol::sdo::TransportError,
    },
    /// A required object missing from the identification's readings: the
    /// read plan lacks it ([`bringup::READS`]).
    #[error("node {node}: object {index:#06x}:{sub} is required but was not read")]
    RequiredNotRead {
        /// Node-ID.
        node: u8,
        /// Object index.
        index: u16,
        /// Sub-index.
        sub: u8,
    },
    /// Not a node of the configuration.
    #[error("node {0} is not configured")]
    UnknownNode(u8),
    /// A cycle was begun before the cyclic exchange was started.
    #[error("a cycle was begun before the cyclic exchange was started")]
    NotCycling,
    /// The realtime SYNC clock's thread could not be started.
    #[error("cannot start the SYNC clock thread: {0}")]
    Pacer(String),
    /// 0x1000 is not a CiA 402 device.
    #[error(
        "node {node}: device type {device_type:#010x} is not a CiA 402 drive (low word 0x0192)"
    )]
    NotCia402 {
        /// Node-ID.
        node: u8,
        /// 0x1000.
        device_type: u32,
    },
    /// 0x6502 lacks cyclic synchronous torque.
    #[error("node {node}: 0x6502 = {modes:#x} does not support cyclic synchronous torque (bit 9)")]
    NoCst {
        /// Node-ID.
        node: u8,
        /// 0x6502.
        modes: u32,
    },
    /// The CiA 402 walk did not reach Operation enabled.
    #[error(
        "node {node}: not Operation enabled within {timeout_ms} ms: {}",
        not_enabled_reason(*statusword, *error_code)
    )]
    NotEnabled {
        /// Node-ID.
        node: u8,
        /// Last statusword.
        statusword: u16,
        /// `bus.enable_timeout_ms`.
        timeout_ms: u64,
        /// 0x603F error code, read when the drive stayed in Fault (None when
        /// not read or absent).
        error_code: Option<u16>,
    },
    /// TPDOs of a node did not come in more than `bus.max_missed_tpdo_cycles`
    /// SYNCs in a row.
    #[error("node {node}: TPDOs missing in {cycles} SYNCs in a row (up to SYNC {cycle})")]
    TpdosMissing {
        /// Node-ID.
        node: u8,
        /// SYNCs in a row.
        cycles: u32,
        /// The last SYNC number.
        cycle: u64,
    },
    /// Heartbeat lost.
    #[error("node {node}: heartbeat lost")]
    HeartbeatLost {
        /// Node-ID.
        node: u8,
    },
    /// EMCY received.
    #[error("node {node}: EMCY {code:#06x} ({})", protocol::emcy::ErrorCode(*code).description())]
    Emcy {
        /// Node-ID.
        node: u8,
        /// Error code.
        code: u16,
    },
    /// SIGINT or SIGTERM was caught.
    #[error("stopped by {signal}")]
    Signal {
        /// The signal's name.
        signal: &'static str,
    },
    /// The drive does not fit its profile or the configuration (docs/REAL-DRIVES.md).
    #[error(transparent)]
    Profile(#[from] crate::profile::ProfileRefusal),
    /// An init-list write (`[[drives]] sdo`) or `--store` failed at the drive.
    #[error("{field}: {source}")]
    InitWrite {
        /// `drives[0].sdo[2]` or `--store`.
        field: String,
        /// The transfer's failure (its abort code).
        #[source]
        source: Box<MasterError>,
    },
    /// A node rebooted while running.
    #[error("node {node}: unexpected boot-up (reset) while running")]
    UnexpectedBootUp {
        /// Node-ID.
        node: u8,
    },
}

/// Where a drive stopped on the walk to Operation enabled and what that
/// means (CiA 402-2 §6.3.2), for [`MasterError::NotEnabled`].
fn not_enabled_reason(statusword: u16, error_code: Option<u16>) -> String {
    use protocol::cia402::{PowerState as S, Statusword};
    let Some(state) = Statusword(statusword).power_state() else {
        return format!("statusword {statusword:#06x} is no CiA 402 state");
    };
    let why = match state {
        S::NotReadyToSwitchOn => "the drive has not finished its start-up".to_owned(),
        S::SwitchOnDisabled | S::ReadyToSwitchOn | S::SwitchedOn => {
            "the drive did not take the walk's next command (Shutdown, Switch on, \
             Enable operation): another master, or the drive's local control?"
                .to_owned()
        }
        S::OperationEnabled => "it is enabled now, too late".to_owned(),
        S::QuickStopActive => {
            "the drive stayed in its quick stop: it did not take Disable voltage \
             (transition 12)"
                .to_owned()
        }
        S::FaultReactionActive => {
            "the drive is still executing its fault reaction (the stop ramp); it \
             enters Fault once the motion has stopped"
                .to_owned()
        }
        S::Fault => match error_code {
            Some(c) => format!(
                "the fault reset was not accepted, the fault is still present \
             (0x603F error code {c:#06x}: {})",
                protocol::emcy::ErrorCode(c).description()
            ),
            None => "the fault reset was not accepted, the fault is still present".to_owned(),
        },
    };
    format!("{state} (statusword {statusword:#06x}): {why}")
}

/// `gateway home|calibrate|run`.
pub async fn run(mut opts: RunOptions) -> anyhow::Result<()> {
    let spec: bus::BusSpec = opts.bus.parse()?;
    let real_bus = crate::profile::motion_needs_consent(&spec);
    if real_bus && !opts.enable_motion && !opts.dry_run {
        anyhow::bail!(
            "{}: not a virtual bus (vcan*, mem, socketcand on loopback): enabling drives on it \
             needs --enable-motion, after docs/REAL-DRIVES.md's safety checklist; --dry-run \
             shows what bring-up would write",
            opts.bus
        );
    }
    let mut cfg = Config::load(opts.config.as_deref())?;
    if let Some(p) = &opts.calibration_data {
        cfg.load_calibration_data(p)?;
    }
    // The on-line identification's earlier estimate: the controllers' model
    // of this run (unless --geometry gives one) and the reference its
    // records are checked against.
    let persist = cfg.identification.online.persist.clone();
    let persisted = match (&persist, opts.online) {
        (Some(p), true) if p.exists() => {
            let text = std::fs::read_to_string(p)
                .map_err(|e| BadInput(format!("{}: cannot read: {e}", p.display())))?;
            let v = online::Persisted::from_toml(&text).map_err(|e| {
                BadInput(format!(
                    "{} (identification.online.persist): {e}",
                    p.display()
                ))
            })?;
            if opts.geometry.is_none() {
                opts.geometry = Some(p.clone());
            }
            Some(v)
        }
        _ => None,
    };
    let setup = tracking_setup(&opts, &cfg)?;
    cfg.log_bus_load();
    if opts.identify && opts.geometry.is_some() {
        anyhow::bail!(
            "--identify and --geometry both choose the controllers' model: give one of them"
        );
    }
    if opts.plan != Plan::Home {
        cfg.check_calibration_data(
            opts.calibration_data
                .as_deref()
                .unwrap_or(std::path::Path::new("<config>")),
        )
        .context("calibration needs the mechanical calibration data (--calibration-data FILE)")?;
    }
    // Every input file is checked before the bus is opened: the truth log is
    // read only after the run, when a bad one would cost the evaluation.
    if let (Some(t), false) = (&opts.truth, opts.dry_run) {
        crate::report::truth::check_header(t).map_err(|e| BadInput(format!("--truth: {e:#}")))?;
    }
    if !opts.dry_run {
        std::fs::create_dir_all(&opts.report_dir).with_context(|| {
            format!(
                "{}: cannot create the report directory",
                opts.report_dir.display()
            )
        })?;
        // replaced by the report; what stays if the gateway dies first
        crate::report::write_unfinished(&opts.report_dir, opts.plan)?;
    }
    let nodes = cfg.bus.node_ids;
    tracing::info!(bus = %opts.bus, plan = ?opts.plan, pace = ?opts.pace, real_bus, dry_run = opts.dry_run, "opening the bus");
    let bus = bus::Bus::open_str(&opts.bus)
        .await
        .with_context(|| format!("opening bus {}", opts.bus))?;
    let mut link = link::Link::new(bus, &nodes, cfg.bus.sdo_timeout());
    // The sequencer (with the excitation design) is built before bring-up,
    // so that nothing slow happens once the drives are configured.
    let mut seq = Sequencer::with_tracking(opts.plan, cfg.clone(), setup)?;
    seq.set_identify(opts.identify || opts.plan == Plan::Identify);
    seq.set_online(opts.online && !seq.identifies());
    seq.set_clock(Box::new(MonotonicClock::new()));
    link.set_shutdown(catch_signals());
    link.master
        .set_lockstep_supervision(opts.pace == Pace::Fast);
    // The gateway's heartbeat from bring-up to exit (the drives' 0x1016
    // watches it); a dry run sends nothing it does not need to read.
    if !opts.dry_run
        && cfg.bus.master_heartbeat_ms > 0
        && let Ok(me) = NodeId::new(cfg.bus.master_node_id)
    {
        let now = link.now();
        link.master
            .start_heartbeat(me, cfg.bus.master_heartbeat_ms, now);
    }
    let started = std::time::Instant::now();
    let bopts = bringup::BringupOptions {
        dry_run: opts.dry_run,
        real_bus,
        simulator_only: !real_bus && !opts.enable_motion,
        enable_only: None,
        store: opts.store,
    };
    let identities = match link.bring_up(&cfg, bopts).await {
        Ok(ids) => ids,
        Err(e) => {
            if !opts.dry_run {
                stop_all(&mut link, &nodes).await;
            }
            let stale = link.sdo_stale_responses();
            let frames = link.frames();
            link.close().await;
            let why = format!("bring-up failed: {e}");
            if opts.dry_run {
                return Err(anyhow::anyhow!("dry run: {why}"));
            }
            write_bringup_failure(&opts, &why, stale, frames, started.elapsed())?;
            // the master's error stays in the chain: its kind is the exit
            // status (crate::exit)
            return Err(anyhow::Error::new(e).context("bring-up failed, all drives stopped"));
        }
    };
    if opts.dry_run {
        link.close().await;
        return print_dry_run(&identities);
    }
    for (leg, id) in identities.iter().enumerate() {
        cfg.set_rated_torque(leg, id.bringup.rated_torque_nm);
    }
    let model_source = match &opts.geometry {
        Some(g) => format!("geometry file {}", g.display()),
        None if seq.identifies() => {
            "identified on line (excitation run, robot::identify)".to_owned()
        }
        None => "configuration (nominal)".to_owned(),
    };
    let capacity = ((cfg.homing.timeout_s + 4.0 * 3.0 * cfg.calibration.step_timeout_s)
        / cfg.cycle_period_s())
    .min(4.0e6) as usize;
    // telemetry.csv streams from the first row, flushed every simulated
    // second, so that a killed gateway leaves what it recorded
    let per_second = (1.0 / cfg.cycle_period_s()).round().max(1.0) as u64;
    let stream = match crate::report::TelemetryStream::create(&opts.report_dir, per_second) {
        Ok(s) => Some(s),
        Err(e) => {
            tracing::warn!("telemetry is not streamed (only written at the end): {e:#}");
            None
        }
    };
    let mut rows = cycle::Recorder::new(capacity, stream);
    let mut tpdo = cycle::TpdoStats::default();
    let mut recoveries: Vec<serde_json::Value> = Vec::new();
    let end = loop {
        let end = cycle::run(
            &mut link, &cfg, &nodes, &mut seq, opts.pace, &mut rows, &mut tpdo,
        )
        .await;
        stop_all(&mut link, &nodes).await;
        if !recoverable(&end) || recoveries.len() >= opts.recover as usize {
            break end;
        }
        // Recovery: fault reset, re-enable, and the sequence again from
        // homing, with the drives as they are (not restarted).
        let fault = loop_end_text(&end);
        let phase = seq.phase_name();
        let cycle = rows.rows().last().map_or(0, |r| r.cycle);
        tracing::warn!(%fault, phase, cycle, "recovering: fault reset, re-enable, re-home");
        // The new sequencer first: nothing slow once the drives are enabled.
        let fresh = tracking_setup(&opts, &cfg)
            .and_then(|setup| Ok(Sequencer::with_tracking(opts.plan, cfg.clone(), setup)?));
        let mut next = match fresh {
            Ok(s) => s,
            Err(e) => {
                tracing::error!("recovery: cannot rebuild the sequence: {e}");
                break end;
            }
        };
        next.set_identify(seq.identifies());
        next.set_online(seq.online());
        next.set_clock(Box::new(MonotonicClock::new()));
        link.master.clear_alarms();
        let result = cycle::reenable(&mut link, &cfg, opts.pace).await;
        recoveries.push(serde_json::json!({
            "fault": fault,
            "phase": phase,
            "cycle": cycle,
            "recovered": result.is_ok(),
            "error": result.as_ref().err().map(ToString::to_string),
        }));
        if let Err(e) = result {
            tracing::error!("recovery failed: {e}");
            stop_all(&mut link, &nodes).await;
            break cycle::LoopEnd::Alarm(e);
        }
        tracing::info!(
            attempt = recoveries.len(),
            "recovered: all drives enabled, homing again"
        );
        link.master.clear_alarms();
        seq = next;
    };
    // A failure to persist is the report's to say: the run's report is
    // written in any case.
    if seq.online()
        && let Err(e) = finish_online(&mut seq, &opts, persisted.as_ref(), persist.as_deref())
    {
        tracing::error!("on-line identification: {e:#}");
        seq.online_not_persisted(&format!("{e:#}"));
    }
    let wall_s = started.elapsed().as_secs_f64();
    let stats = link.frames();
    let link_stale = link.sdo_stale_responses();
    let meter = std::mem::replace(
        &mut link.master.meter,
        protocol::busload::SyncMeter::new(CobId::SYNC, 0),
    );
    link.close().await;
    let telemetry_streamed = rows.close_stream();
    let outcome = match &end {
        cycle::LoopEnd::Done => None,
        e => Some(loop_end_text(e)),
    };
    let ctx = crate::report::Context {
        cfg: &cfg,
        plan: opts.plan,
        results: seq.results(),
        rows: rows.rows(),
        identities: &identities,
        failure: outcome.clone(),
        truth: opts.truth.as_deref(),
        wall_s,
        frames: stats,
        reliability: serde_json::json!({
            "tpdo": tpdo,
            "sdo_stale_responses": link_stale,
            "recover_allowed": opts.recover,
            "recoveries": recoveries,
        }),
        bus_meter: &meter,
        telemetry_streamed,
        tracking_model: seq
            .tracking_setup()
            .map(|s| (s.model.clone(), model_source)),
    };
    let summary = crate::report::write(&opts.report_dir, &ctx)?;
    tracing::info!(dir = %opts.report_dir.display(), "report written");
    println!(
        "{}",
        serde_json::to_string_pretty(&summary).unwrap_or_default()
    );
    let truth_error = summary.run.truth_error.clone();
    match (outcome, truth_error) {
        (None, None) => Ok(()),
        (Some(why), _) => Err(anyhow::anyhow!("{why}: all drives stopped")),
        (None, Some(e)) => Err(anyhow::anyhow!(
            "the run finished, but the evaluation against the truth log failed ({e}): \
             the report in {} has no truth-based part",
            opts.report_dir.display()
        )),
    }
}

/// `--dry-run`: every planned SDO write on stdout, then what was found.
fn print_dry_run(ids: &[bringup::Identity]) -> anyhow::Result<()> {
    println!("dry run: SDO uploads only; no NMT, no SDO download, no SYNC, no PDO sent");
    for id in ids {
        println!(
            "node {}: vendor {:#x} product {:#x} {:?}, {} via profile {}, rated torque {} N·m",
            id.node,
            id.identity[0],
            id.identity[1],
            id.name,
            id.bringup.mode.name(),
            id.bringup.profile,
            id.bringup.rated_torque_nm
        );
        for w in &id.bringup.workarounds {
            println!("  work-around {w}");
        }
        for c in id
            .bringup
            .objects
            .iter()
            .filter(|c| c.found.starts_with("EDS ") || c.object == "EDS")
        {
            println!("  EDS check {}: {} ({})", c.object, c.found, c.handling);
        }
        for w in &id.bringup.planned_writes {
            println!("  would write {w}");
        }
    }
    let n: usize = ids.iter().map(|i| i.bringup.planned_writes.len()).sum();
    println!("dry run: {n} SDO writes planned, none sent; no drive enabled");
    Ok(())
}

/// The on-line identification after the run ([`Sequencer::finish_online`]):
/// checked against the previous estimate (the persisted one, or
/// `--geometry`), persisted unless it failed or moved too far without
/// `--accept-geometry`.
fn finish_online(
    seq: &mut Sequencer,
    opts: &RunOptions,
    persisted: Option<&online::Persisted>,
    persist: Option<&std::path::Path>,
) -> anyhow::Result<()> {
    let previous = match (persisted, &opts.geometry) {
        (Some(p), _) => Some(p.robot.geometry.clone()),
        (None, Some(g)) => Some(load_geometry(g)?),
        (None, None) => None,
    };
    let earlier = persisted
        .map(online::Persisted::records)
        .unwrap_or_default();
    let runs = persisted.map_or(0, |p| p.online.runs).saturating_add(1);
    let Some(outcome) = seq.finish_online(previous.as_ref(), &earlier).cloned() else {
        return Ok(());
    };
    tracing::info!(
        records = outcome.this_run,
        earlier = outcome.earlier,
        rejected = outcome.rejected.len(),
        identified = outcome.identification.is_some(),
        held = outcome.held.is_some(),
        "on-line identification"
    );
    let (Some(id), Some(path)) = (&outcome.identification, persist) else {
        return Ok(());
    };
    if outcome.held.is_some() && !opts.accept_geometry {
        tracing::warn!("{}", outcome.held.as_deref().unwrap_or(""));
        return Ok(());
    }
    let keep = seq.config().identification.online.persist_max_records;
    let text = online::Persisted::new(&id.geometry, &outcome.used, runs, keep)
        .to_toml()
        .map_err(|e| anyhow::anyhow!("the on-line estimate does not serialise: {e}"))?;
    let tmp = path.with_extension("tmp");
    std::fs::write(&tmp, text)
        .and_then(|()| std::fs::rename(&tmp, path))
        .with_context(|| format!("{}: cannot persist the on-line estimate", path.display()))?;
    seq.online_persisted(path);
    tracing::info!(file = %path.display(), runs, "on-line estimate persisted");
    Ok(())
}

/// A fault that a fault reset clears (an EMCY, a drive's Fault bit): the
/// drive is still there. A lost node, missing TPDOs, a signal, a failed
/// phase are not recovered.
fn recoverable(end: &cycle::LoopEnd) -> bool {
    matches!(
        end,
        cycle::LoopEnd::Alarm(MasterError::Emcy { .. })
            | cycle::LoopEnd::Failed(crate::sequence::Failure::DriveFault { .. })
    )
}

fn loop_end_text(end: &cycle::LoopEnd) -> String {
    match end {
        cycle::LoopEnd::Done => "done".to_owned(),
        cycle::LoopEnd::Failed(f) => f.to_string(),
        cycle::LoopEnd::Alarm(e) => e.to_string(),
    }
}

/// SIGINT and SIGTERM from now on: their name on the channel (the cycle loop
/// and bring-up see it on their next receive, stop the drives and write the
/// report).
pub(crate) fn catch_signals() -> tokio::sync::watch::Receiver<Option<&'static str>> {
    use tokio::signal::unix::{SignalKind, signal};
    let (tx, rx) = tokio::sync::watch::channel(None);
    match (
        signal(SignalKind::interrupt()),
        signal(SignalKind::terminate()),
    ) {
        (Ok(mut int), Ok(mut term)) => {
            tokio::spawn(async move {
                let name = tokio::select! {
                    _ = int.recv() => "SIGINT",
                    _ = term.recv() => "SIGTERM",
                };
                tracing::warn!("{name} caught: stopping all drives");
                let _ = tx.send(Some(name));
                // Keep the handlers installed (and `tx` alive) while stopping.
                std::future::pending::<()>().await;
            });
        }
        (Err(e), _) | (_, Err(e)) => tracing::warn!("cannot catch SIGINT/SIGTERM: {e}"),
    }
    rx
}

/// `summary.json` of a run that failed in bring-up: the phase, the error,
/// the link's counters (no cycle ran, so nothing else is known).
fn write_bringup_failure(
    opts: &RunOptions,
    why: &str,
    sdo_stale_responses: u64,
    frames: (u64, u64),
    wall: Duration,
) -> anyhow::Result<()> {
    let mut summary =
        crate::report::summary::Summary::without_cycles(opts.plan.name(), true, why.to_owned());
    summary.failed_phase = Some("bring-up".to_owned());
    summary.safety.fault = Some(why.to_owned());
    summary.reliability = serde_json::json!({ "sdo_stale_responses": sdo_stale_responses });
    summary.run.wall_time_s = wall.as_secs_f64();
    summary.run.frames_sent = frames.0;
    summary.run.frames_received = frames.1;
    let p = opts.report_dir.join("summary.json");
    let text = serde_json::to_string_pretty(&summary).unwrap_or_default();
    std::fs::write(&p, &text).with_context(|| format!("{}: cannot write", p.display()))?;
    println!("{text}");
    Ok(())
}

/// Zero torque and quick stop on every drive, all at once so that a dead
/// node does not delay the others: RPDO1 (controlword 0x0002, zero torque)
/// to every node and a SYNC, the SDO writes 0x6040 := 0x0002 to every node
/// back to back, RPDO1 and SYNC again (in case a frame was lost), then the
/// SDO answers collected with one deadline (the SDO timeout); last every
/// drive's statusword 0x6041 read back the same way and logged (an error for
/// one still in Operation enabled).
pub async fn stop_all(link: &mut link::Link, nodes: &[NodeId; DRIVES]) {
    let quick_stop = 0x0002u16.to_le_bytes();
    quick_stop_rpdos(link).await;
    let batch = link.start_sdo_writes(nodes, 0x6040, 0, &quick_stop).await;
    quick_stop_rpdos(link).await;
    for (n, r) in link.finish_sdo_writes(batch).await {
        if let Err(e) = r {
            tracing::warn!(node = n.get(), "quick stop by SDO: {e}");
        }
    }
    // Confirm by SDO that no drive is left enabled: the statusword is the
    // drive's own word for it, and an event-driven TPDO2 may hold the
    // change back for its inhibit time (no further SYNC comes to end it).
    let batch = link.start_sdo_reads(nodes, 0x6041, 0).await;
    for (n, r) in link.finish_sdo_reads(batch).await {
        match r {
            Ok(b) if b.len() >= 2 => {
                let sw = protocol::cia402::Statusword(u16::from_le_bytes([b[0], b[1]]));
                match sw.power_state() {
                    Some(protocol::cia402::PowerState::OperationEnabled) => tracing::error!(
                        node = n.get(),
                        "still Operation enabled after the quick stop (statusword {:#06x})",
                        sw.0
                    ),
                    state => tracing::info!(
                        node = n.get(),
                        "after the quick stop: {state:?} (statusword {:#06x})",
                        sw.0
                    ),
                }
            }
            Ok(b) => tracing::warn!(node = n.get(), "statusword of {} bytes", b.len()),
            Err(e) => tracing::warn!(node = n.get(), "statusword after the quick stop: {e}"),
        }
    }
    tracing::info!("all drives: zero torque, quick stop");
}

/// The master's quick stop ([`machine::Master::queue_quick_stop`]), sent.
async fn quick_stop_rpdos(link: &mut link::Link) {
    let now = link.now();
    link.master.queue_quick_stop(now);
    if let Err(e) = link.send_all(&[]).await {
        tracing::warn!("quick-stop RPDOs and SYNC: {e}");
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn not_enabled_names_the_state_and_why() {
        let e = |statusword, error_code| {
            MasterError::NotEnabled {
                node: 3,
                statusword,
                timeout_ms: 2000,
                error_code,
            }
            .to_string()
        };
        let qs = e(0x0217, None);
        assert!(qs.starts_with("node 3: not Operation enabled within 2000 ms: quick stop active (statusword 0x0217)"), "{qs}");
        assert!(qs.contains("Disable voltage"), "{qs}");
        for sw in [0x0217, 0x021F, 0x0218, 0x0030, 0x0050, 0x0021, 0x0023] {
            let m = e(sw, Some(0x8250));
            assert!(!m.contains("  ") && !m.contains('\n'), "one line: {m:?}");
        }
        assert!(e(0x021F, None).contains("fault reaction active"));
        let fault = e(0x0218, Some(0x5000));
        assert!(fault.contains("fault (statusword 0x0218)"), "{fault}");
        assert!(fault.contains("0x603F error code 0x5000"), "{fault}");
        assert!(e(0x0030, None).contains("not ready to switch on"));
        assert!(e(0x0050, None).contains("switch on disabled"));
    }
}
