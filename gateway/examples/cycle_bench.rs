//! Cycle benchmark over the real code path (BENCHMARKS.md): the gateway's master
//! (`gateway::master::run`, the same function the binary runs) against four
//! simulated CiA 402 drives and the plant, over
//!
//! - `--transport mem`: the in-process bus, everything in this process (the
//!   plant and the drives are `drive_sim`'s library tasks, linked by the same
//!   Unix socket as the processes), on one tokio thread unless `--threads`;
//! - `--transport hub`: the real binaries, `drive-sim up` (hub, plant, four
//!   drives: six processes) and `gateway`, over the socketcand hub on
//!   loopback.
//!
//! A passive observer on the bus records the time of every SYNC and RPDO1
//! (the hub's forwarding timestamp over the hub, the sender's on the mem
//! bus). Reported:
//!
//! - cycles per second and the real-time factor (simulated time / wall time)
//!   from the first to the last SYNC (`--pace fast`: next SYNC as soon as the
//!   cycle's work is done);
//! - SYNC period jitter |Δt − T| p50/p99/max, latency from SYNC to the last
//!   RPDO1 of its cycle p50/p99/max, and deadline misses (a cycle whose four
//!   RPDO1 are not all on the bus within one SYNC period of its SYNC), over
//!   a window of `--window-s` seconds from the MPC's first tracking cycle,
//!   over the MPC's run alone and over the whole run (meaningful with
//!   `--pace realtime`);
//! - for each deadline miss (the first 100): the cycle's controller, whether
//!   it computed a move and that move's solve time (the gateway's
//!   `report/tracking.csv`), the TPDOs the gateway missed at its own
//!   deadline (`report/telemetry.csv`), and the cause: `control` when the
//!   miss would not have happened without the solve time (latency − solve ≤
//!   period), `transport/scheduling` otherwise; and the control solve times
//!   of the window (p50/p99/max).
//!
//! `--ts-us` sets the `mpc` row's sample time (`tracking.rows.mpc.sample_period_us`,
//! default 20 000) and `--horizon` the MPC's N (default 10, a 200 ms
//! preview); `--ts-us 2000 --horizon 100` runs the MPC every SYNC (500 Hz)
//! with the same preview time. The gateway's summary.json (MPC solve time
//! p50/p99/max, fallbacks, tracking error) is read from the report
//! directory and quoted.
//!
//! Examples (see BENCHMARKS.md):
//!
//! ```text
//! cargo build --release -p drive-sim -p gateway --bins --examples
//! target/release/examples/cycle_bench --transport mem --pace fast --plan run
//! target/release/examples/cycle_bench --transport hub --pace fast --plan run
//! target/release/examples/cycle_bench --transport hub --pace realtime --plan compare \
//!     --ts-us 2000 --horizon 100
//! ```
//!
//! Output, under `--out` (default `out/cycle-bench`): the result as JSON in
//! `cycle_bench.json` (also printed to standard error), the observer's raw
//! record in `trace.csv`, the gateway's report in `report/`, its
//! configuration in `gateway.toml`, the truth log and calibration data;
//! over the hub also `gateway.log` and `drive-sim.log`. With the mem
//! transport the gateway's summary JSON (which `master::run` prints) goes to
//! standard output. A failed gateway run (its safety stop, say) is evaluated
//! up to where it stopped, then the bench exits non-zero.

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use anyhow::{Context, bail};
use clap::{Parser, ValueEnum};
use gateway::master::{Pace, RunOptions};
use gateway::sequence::Plan;

#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
enum Transport {
    /// In-process bus; plant, drives and master in this process.
    Mem,
    /// The real binaries over the socketcand hub on loopback.
    Hub,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
enum PlanArg {
    /// Bring-up, homing, calibration, verification, MPC, PI, raw PI.
    Run,
    /// Bring-up, homing, calibration, MPC, PI, raw PI.
    Compare,
    /// Bring-up, homing, calibration, MPC only.
    Track,
}

#[derive(Debug, Parser)]
#[command(about = "Cycle benchmark: gateway master + four drives + plant")]
struct Args {
    /// The bus between master and drives.
    #[arg(long, value_enum)]
    transport: Transport,
    /// SYNC pacing.
    #[arg(long, value_enum, default_value_t = Pace::Fast)]
    pace: Pace,
    /// The gateway's plan.
    #[arg(long, value_enum, default_value_t = PlanArg::Run)]
    plan: PlanArg,
    /// Controller sample time Ts, µs (a multiple of the 2000 µs SYNC period);
    /// the configuration's 20 000 when absent.
    #[arg(long)]
    ts_us: Option<u32>,
    /// MPC horizon N; the configuration's 10 when absent.
    #[arg(long)]
    horizon: Option<usize>,
    /// The realtime statistics window, s, from the MPC's first cycle.
    #[arg(long, default_value_t = 30.0)]
    window_s: f64,
    /// World seed.
    #[arg(long, default_value_t = 7)]
    seed: u64,
    /// tokio worker threads for `--transport mem` (0: one current-thread
    /// runtime for everything).
    #[arg(long, default_value_t = 0)]
    threads: usize,
    /// Directory of the `drive-sim` and `gateway` binaries (hub); default:
    /// the directory above this example's executable (target/<profile>).
    #[arg(long)]
    bins: Option<PathBuf>,
    /// Output directory (report, logs, truth, result).
    #[arg(long, default_value = "out/cycle-bench")]
    out: PathBuf,
}

/// What the observer saw: SYNC times and RPDO1 times with their node, s
/// since the Unix epoch, in bus order.
#[derive(Debug, Default)]
struct Trace {
    syncs: Vec<f64>,
    rpdos: Vec<(f64, u8)>,
}

fn main() -> anyhow::Result<()> {
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env()
                .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("warn")),
        )
        .with_writer(std::io::stderr)
        .init();
    let args = Args::parse();
    if !(args.window_s.is_finite() && args.window_s > 0.0) {
        bail!("--window-s must be a positive number of seconds");
    }
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("creating {}", args.out.display()))?;
    let config = write_config(&args)?;
    // Over the hub this process reads every frame (the trace): in fast pace
    // it is one of the world's processes and runs, as they do, under
    // SCHED_BATCH (bus::sched); a default-policy reader woken by each frame
    // would preempt the hub and undo the batching.
    if args.transport == Transport::Hub && args.pace == Pace::Fast {
        bus::sched::set_batch().context("SCHED_BATCH")?;
    }
    let rt = if args.transport == Transport::Mem && args.threads > 0 {
        tokio::runtime::Builder::new_multi_thread()
            .worker_threads(args.threads)
            .enable_all()
            .build()?
    } else {
        tokio::runtime::Builder::new_current_thread()
            .enable_all()
            .build()?
    };
    let started = Instant::now();
    let report = args.out.join("report");
    // No stale report from an earlier run is read as this run's.
    for f in ["summary.json", "tracking.csv", "telemetry.csv"] {
        let _ = std::fs::remove_file(report.join(f));
    }
    // The trace, and the gateway's outcome: a failed run (the gateway's
    // safety stop, say) is still evaluated up to where it stopped, and the
    // bench then exits non-zero.
    let (trace, outcome) = match args.transport {
        Transport::Mem => rt.block_on(run_mem(&args, &config))?,
        Transport::Hub => rt.block_on(run_hub(&args, &config))?,
    };
    let wall_total_s = started.elapsed().as_secs_f64();
    write_trace(&args.out.join("trace.csv"), &trace)?;
    let summary_path = report.join("summary.json");
    let text = match std::fs::read_to_string(&summary_path) {
        Ok(t) => t,
        // No report: the gateway failed before writing one (a bad
        // configuration, say); its error is the one to show.
        Err(e) => {
            outcome?;
            return Err(
                anyhow::Error::new(e).context(format!("reading {}", summary_path.display()))
            );
        }
    };
    let summary: serde_json::Value = serde_json::from_str(&text)
        .with_context(|| format!("{}: not JSON", summary_path.display()))?;
    let cycles = read_cycles(&report)?;
    let result = evaluate(&args, &trace, &summary, &cycles, wall_total_s)?;
    let text = serde_json::to_string_pretty(&result)?;
    eprintln!("cycle_bench result:\n{text}");
    let json = args.out.join("cycle_bench.json");
    std::fs::write(&json, text).with_context(|| format!("writing {}", json.display()))?;
    outcome.context("the gateway's run failed (its report and the bench's result were written)")
}

/// The gateway configuration of the run: the built-in default with the
/// sample time and horizon of the `mpc` row replaced.
fn write_config(args: &Args) -> anyhow::Result<PathBuf> {
    let text = gateway::config::DEFAULT_TOML.to_owned();
    let head = "[tracking.rows.mpc]\n";
    let Some(at) = text.find(head) else {
        bail!("default.toml: no `[tracking.rows.mpc]` table");
    };
    let (before, row) = text.split_at(at + head.len());
    let end = row.find("\n[").map_or(row.len(), |i| i + 1);
    let (mut table, after) = (row[..end].to_owned(), &row[end..]);
    if let Some(ts) = args.ts_us {
        table = replace_line(
            &table,
            "sample_period_us = ",
            &format!("sample_period_us = {ts}"),
        )?;
    }
    if let Some(n) = args.horizon {
        table = replace_line(&table, "horizon = ", &format!("horizon = {n}"))?;
    }
    let text = format!("{before}{table}{after}");
    let path = args.out.join("gateway.toml");
    std::fs::write(&path, text).with_context(|| format!("writing {}", path.display()))?;
    Ok(path)
}

/// Replaces the single line starting with `prefix` (after indentation).
fn replace_line(text: &str, prefix: &str, new: &str) -> anyhow::Result<String> {
    let hits = text
        .lines()
        .filter(|l| l.trim_start().starts_with(prefix))
        .count();
    if hits != 1 {
        bail!("default.toml: expected one line starting with `{prefix}`, found {hits}");
    }
    Ok(text
        .lines()
        .map(|l| {
            if l.trim_start().starts_with(prefix) {
                new.to_owned()
            } else {
                l.to_owned()
            }
        })
        .collect::<Vec<_>>()
        .join("\n")
        + "\n")
}

fn plan(args: &Args) -> (Plan, &'static str) {
    match args.plan {
        PlanArg::Run => (Plan::Run, "run"),
        PlanArg::Compare => (Plan::Compare, "compare"),
        PlanArg::Track => (Plan::Track, "track"),
    }
}

/// Records SYNC and RPDO1 frames until `stop` fires.
async fn observe(
    mut rx: bus::BusReceiver,
    mut stop: tokio::sync::oneshot::Receiver<()>,
) -> anyhow::Result<Trace> {
    let mut t = Trace::default();
    loop {
        tokio::select! {
            _ = &mut stop => return Ok(t),
            r = rx.recv() => {
                let r = r.context("observer: receiving")?;
                let at = r.since_epoch().as_secs_f64();
                match r.frame.standard_id() {
                    Some(0x080) => t.syncs.push(at),
                    Some(id @ 0x201..=0x27F) => t.rpdos.push((at, (id - 0x200) as u8)),
                    _ => {}
                }
            }
        }
    }
}

/// The observer's raw record, for a closer look: `t_s,cob_id` (SYNC 0x080,
/// RPDO1 0x201..0x204), in bus order, times since the first SYNC.
fn write_trace(path: &Path, trace: &Trace) -> anyhow::Result<()> {
    use std::fmt::Write as _;
    let t0 = trace.syncs.first().copied().unwrap_or(0.0);
    let mut s = String::with_capacity((trace.syncs.len() + trace.rpdos.len()) * 20 + 16);
    s.push_str("t_s,cob_id\n");
    let (mut i, mut j) = (0, 0);
    while i < trace.syncs.len() || j < trace.rpdos.len() {
        let sync_next =
            j >= trace.rpdos.len() || (i < trace.syncs.len() && trace.syncs[i] <= trace.rpdos[j].0);
        if sync_next {
            let _ = writeln!(s, "{:.6},0x080", trace.syncs[i] - t0);
            i += 1;
        } else {
            let (t, node) = trace.rpdos[j];
            let _ = writeln!(s, "{:.6},{:#05x}", t - t0, 0x200 + u16::from(node));
            j += 1;
        }
    }
    std::fs::write(path, s).with_context(|| format!("writing {}", path.display()))
}

async fn run_mem(args: &Args, config: &Path) -> anyhow::Result<(Trace, anyhow::Result<()>)> {
    use drive_sim::drive::run::{DriveOptions, run as run_drive};
    use drive_sim::plant::{PlantOptions, run as run_plant};
    let name = format!("mem:cycle-bench-{}", std::process::id());
    let link = std::env::temp_dir().join(format!("cycle-bench-{}.sock", std::process::id()));
    let truth = args.out.join("truth.csv");
    let cal = args.out.join("calibration.toml");
    let _ = std::fs::remove_file(&cal);
    let sim_cfg = drive_sim::config::Config::default_config();
    let plant = tokio::spawn(run_plant(PlantOptions {
        link: link.clone(),
        config: sim_cfg.clone(),
        seed: args.seed,
        initial_pose: drive_sim::world::InitialPose::Random,
        truth: Some(truth.clone()),
        calibration: Some(cal.clone()),
        drives: vec![1, 2, 3, 4],
        max_cycles: None,
        jam: None,
    }));
    wait_for_file(&cal, Duration::from_secs(30)).await?;
    let observer = bus::Bus::open_str(&name).await?;
    let (_tx, rx) = observer.split();
    let (stop_tx, stop_rx) = tokio::sync::oneshot::channel();
    let obs = tokio::spawn(observe(rx, stop_rx));
    let (plan, _) = plan(args);
    let opts = RunOptions {
        plan,
        bus: name.clone(),
        config: Some(config.to_owned()),
        pace: args.pace,
        report_dir: args.out.join("report"),
        calibration_data: Some(cal.clone()),
        truth: Some(truth.clone()),
        controllers: vec![],
        path: None,
        geometry: None,
        recover: 0,
        identify: false,
        online: false,
        accept_geometry: false,
        dry_run: false,
        enable_motion: false,
        store: false,
    };
    // `master::run` is not `Send` (its injected clock): it runs on this
    // task, the drives are spawned once the master is on the bus.
    let drive_opts = (1..=4u8)
        .map(|n| {
            Ok(DriveOptions {
                node: protocol::NodeId::new(n)?,
                bus: name.clone(),
                link: link.clone(),
                config: sim_cfg.clone(),
                connect_timeout: Duration::from_secs(10),
                faults: Vec::new(),
                fault_seed: 0,
                profile: drive_sim::drive::profile::DriveProfile::Default,
                receive_all: false,
            })
        })
        .collect::<anyhow::Result<Vec<_>>>()?;
    let starter = tokio::spawn(async move {
        // The master is on the bus before the drives boot.
        tokio::time::sleep(Duration::from_millis(100)).await;
        drive_opts
            .into_iter()
            .map(|o| tokio::spawn(run_drive(o)))
            .collect::<Vec<_>>()
    });
    let outcome = gateway::master::run(opts).await;
    let drives = starter.await.context("the drive starter task panicked")?;
    let _ = stop_tx.send(());
    let trace = obs.await.context("the observer task panicked")??;
    for d in drives {
        d.abort();
    }
    plant.abort();
    let _ = std::fs::remove_file(&link);
    Ok((trace, outcome.context("gateway master")))
}

/// Kills the child (a process this bench started) when dropped.
struct Guard(Child);

impl Drop for Guard {
    fn drop(&mut self) {
        if let Ok(Some(_)) = self.0.try_wait() {
            return;
        }
        // SIGTERM first so that `drive-sim up` takes its children down.
        let _ = Command::new("kill")
            .arg("-TERM")
            .arg(self.0.id().to_string())
            .stderr(Stdio::null())
            .status();
        let deadline = Instant::now() + Duration::from_secs(3);
        while Instant::now() < deadline {
            if let Ok(Some(_)) = self.0.try_wait() {
                return;
            }
            std::thread::sleep(Duration::from_millis(50));
        }
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

async fn run_hub(args: &Args, config: &Path) -> anyhow::Result<(Trace, anyhow::Result<()>)> {
    let bins = match &args.bins {
        Some(b) => b.clone(),
        None => std::env::current_exe()?
            .parent()
            .and_then(Path::parent)
            .map(Path::to_path_buf)
            .context("locating target/<profile> from the example's path")?,
    };
    for b in ["drive-sim", "gateway"] {
        if !bins.join(b).exists() {
            bail!(
                "{}: not built (cargo build --release -p drive-sim -p gateway --bins)",
                bins.join(b).display()
            );
        }
    }
    let port = std::net::TcpListener::bind("127.0.0.1:0")?
        .local_addr()?
        .port();
    let bus = format!("socketcand://127.0.0.1:{port}/can0");
    let truth = args.out.join("truth.csv");
    let cal = args.out.join("calibration.toml");
    let _ = std::fs::remove_file(&cal);
    let sim = Command::new(bins.join("drive-sim"))
        .args(["up", "--bus", &bus, "--seed", &args.seed.to_string()])
        .args(["--initial-pose", "random"])
        // a lockstepped world under SCHED_BATCH, as the gateway in fast pace
        // (bus::sched); realtime pace keeps the default policy
        .args(if args.pace == Pace::Fast {
            &["--sched-batch"][..]
        } else {
            &[]
        })
        .arg("--truth")
        .arg(&truth)
        .arg("--calibration")
        .arg(&cal)
        .stdout(Stdio::null())
        .stderr(std::fs::File::create(args.out.join("drive-sim.log"))?)
        .spawn()
        .context("starting drive-sim up")?;
    let _sim = Guard(sim);
    wait_for_file(&cal, Duration::from_secs(30)).await?;
    // The hub accepts once `up` has started it.
    let observer = {
        let deadline = Instant::now() + Duration::from_secs(10);
        loop {
            match bus::Bus::open_str(&bus).await {
                Ok(b) => break b,
                Err(e) if Instant::now() > deadline => {
                    return Err(anyhow::Error::new(e).context("observer: opening the hub"));
                }
                Err(_) => tokio::time::sleep(Duration::from_millis(100)).await,
            }
        }
    };
    tokio::time::sleep(Duration::from_millis(300)).await;
    let (_tx, rx) = observer.split();
    let (stop_tx, stop_rx) = tokio::sync::oneshot::channel();
    let obs = tokio::spawn(observe(rx, stop_rx));
    let (_, plan_cmd) = plan(args);
    let pace = match args.pace {
        Pace::Fast => "fast",
        Pace::Realtime => "realtime",
    };
    let mut gw = Command::new(bins.join("gateway"));
    gw.args([plan_cmd, "--bus", &bus, "--pace", pace]);
    if args.plan == PlanArg::Track {
        gw.args(["--controller", "mpc"]);
    }
    let gw = gw
        .arg("--config")
        .arg(config)
        .arg("--calibration-data")
        .arg(&cal)
        .arg("--truth")
        .arg(&truth)
        .arg("--report-dir")
        .arg(args.out.join("report"))
        .stdout(Stdio::null())
        .stderr(std::fs::File::create(args.out.join("gateway.log"))?)
        .spawn()
        .context("starting gateway")?;
    let mut gw = Guard(gw);
    let status = loop {
        if let Some(st) = gw.0.try_wait()? {
            break st;
        }
        tokio::time::sleep(Duration::from_millis(100)).await;
    };
    let _ = stop_tx.send(());
    let trace = obs.await.context("the observer task panicked")??;
    let outcome = if status.success() {
        Ok(())
    } else {
        Err(anyhow::anyhow!(
            "gateway exited with {status} (log: {})",
            args.out.join("gateway.log").display()
        ))
    };
    Ok((trace, outcome))
}

async fn wait_for_file(path: &Path, limit: Duration) -> anyhow::Result<()> {
    let deadline = Instant::now() + limit;
    while !path.exists() {
        if Instant::now() > deadline {
            bail!("{} not written within {limit:?}", path.display());
        }
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    // Let the writer finish the file.
    tokio::time::sleep(Duration::from_millis(100)).await;
    Ok(())
}

/// Percentile (nearest rank) of sorted values; NaN for none.
fn percentile(sorted: &[f64], p: f64) -> f64 {
    if sorted.is_empty() {
        return f64::NAN;
    }
    let rank = ((p / 100.0) * sorted.len() as f64).ceil() as usize;
    sorted[rank.clamp(1, sorted.len()) - 1]
}

fn stats_us(mut v: Vec<f64>) -> serde_json::Value {
    v.sort_by(f64::total_cmp);
    serde_json::json!({
        "n": v.len(),
        "p50_us": percentile(&v, 50.0) * 1e6,
        "p99_us": percentile(&v, 99.0) * 1e6,
        "max_us": v.last().copied().unwrap_or(f64::NAN) * 1e6,
    })
}

/// What the gateway's report says about one cycle: from `tracking.csv`
/// the controller, whether the cycle computed a move and its solve time;
/// from `telemetry.csv` the TPDOs missing at the cycle's deadline.
#[derive(Debug, Clone, Default)]
struct CycleInfo {
    controller: Option<String>,
    computed: bool,
    solve_time_us: Option<f64>,
    tpdo_missing: u32,
}

/// Reads the named columns of a CSV file of the report, row by row; no rows
/// when the file is absent (a run that did not track has no tracking.csv).
fn read_csv(path: &Path, names: &[&str]) -> anyhow::Result<Vec<Vec<String>>> {
    let text = match std::fs::read_to_string(path) {
        Ok(t) => t,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(Vec::new()),
        Err(e) => return Err(anyhow::Error::new(e).context(format!("reading {}", path.display()))),
    };
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().unwrap_or_default().split(',').collect();
    let cols = names
        .iter()
        .map(|n| {
            header
                .iter()
                .position(|h| h == n)
                .with_context(|| format!("{}: no `{n}` column", path.display()))
        })
        .collect::<anyhow::Result<Vec<_>>>()?;
    lines
        .enumerate()
        .map(|(i, line)| {
            let f: Vec<&str> = line.split(',').collect();
            cols.iter()
                .map(|&c| {
                    f.get(c)
                        .map(|v| (*v).to_owned())
                        .with_context(|| format!("{}:{}: too few fields", path.display(), i + 2))
                })
                .collect()
        })
        .collect()
}

/// The report's per-cycle information, by cycle.
fn read_cycles(report: &Path) -> anyhow::Result<HashMap<u64, CycleInfo>> {
    let mut out: HashMap<u64, CycleInfo> = HashMap::new();
    let num = |v: &str, what: &str| -> anyhow::Result<f64> {
        v.parse::<f64>()
            .with_context(|| format!("{}: `{v}` is not a number ({what})", report.display()))
    };
    for r in read_csv(&report.join("telemetry.csv"), &["cycle", "tpdo_missing"])? {
        let cycle = num(&r[0], "telemetry.csv cycle")? as u64;
        out.entry(cycle).or_default().tpdo_missing = num(&r[1], "tpdo_missing")? as u32;
    }
    let cols = ["cycle", "controller", "computed", "solve_time_us"];
    for r in read_csv(&report.join("tracking.csv"), &cols)? {
        let e = out
            .entry(num(&r[0], "tracking.csv cycle")? as u64)
            .or_default();
        e.controller = Some(r[1].clone());
        e.computed = r[2] == "1";
        e.solve_time_us = Some(num(&r[3], "solve_time_us")?);
    }
    Ok(out)
}

/// Timing of SYNCs `from..to` (cycle numbers = SYNC indices: the cycle loop
/// sends SYNC k as cycle k, nothing before it sends SYNC).
///
/// A deadline miss is a cycle whose four RPDO1 are not all on the bus within
/// one SYNC period of its SYNC. Each miss is attributed: to the control
/// computation when the cycle computed a move and the miss would not have
/// happened without that move's solve time (latency − solve ≤ period, or,
/// with an RPDO1 missing, solve > period); to the transport and scheduling
/// (hub, drives, plant, the OS) otherwise.
fn window(
    trace: &Trace,
    from: usize,
    to: usize,
    period_s: f64,
    cycles: &HashMap<u64, CycleInfo>,
) -> serde_json::Value {
    let to = to.min(trace.syncs.len().saturating_sub(1));
    if from >= to {
        return serde_json::json!({"cycles": 0});
    }
    let jitter: Vec<f64> = (from..to)
        .map(|k| (trace.syncs[k + 1] - trace.syncs[k] - period_s).abs())
        .collect();
    let mut latency = Vec::new();
    let mut misses = Vec::new();
    let mut j = trace.rpdos.partition_point(|(t, _)| *t < trace.syncs[from]);
    for k in from..to {
        let (t0, t1) = (trace.syncs[k], trace.syncs[k + 1]);
        let mut seen = [false; 4];
        let mut last = t0;
        while j < trace.rpdos.len() && trace.rpdos[j].0 < t1 {
            let (t, node) = trace.rpdos[j];
            if (1..=4).contains(&node) && t >= t0 {
                seen[usize::from(node - 1)] = true;
                last = last.max(t);
            }
            j += 1;
        }
        if seen.iter().all(|s| *s) {
            latency.push(last - t0);
            if last - t0 > period_s {
                misses.push((k, Some(last - t0)));
            }
        } else {
            misses.push((k, None));
        }
    }
    let info = |k: usize| cycles.get(&(k as u64));
    let mut solve_us: Vec<f64> = (from..to)
        .filter_map(info)
        .filter(|c| c.computed)
        .filter_map(|c| c.solve_time_us)
        .collect();
    let tpdo_missing_cycles = (from..to)
        .filter_map(info)
        .filter(|c| c.tpdo_missing > 0)
        .count();
    let mut by_control = 0usize;
    let detail: Vec<serde_json::Value> = misses
        .iter()
        .map(|&(k, lat)| {
            let c = info(k);
            let solve = c.filter(|c| c.computed).and_then(|c| c.solve_time_us);
            let solve_s = solve.unwrap_or(0.0) * 1e-6;
            let control = solve.is_some()
                && match lat {
                    Some(l) => l - solve_s <= period_s,
                    None => solve_s > period_s,
                };
            by_control += usize::from(control);
            serde_json::json!({
                "cycle": k,
                "latency_us": lat.map(|l| l * 1e6),
                "rpdo1_missing": lat.is_none(),
                "controller": c.and_then(|c| c.controller.clone()),
                "solve_time_us": solve,
                "tpdo_missing": c.map(|c| c.tpdo_missing),
                "cause": if control { "control" } else { "transport/scheduling" },
            })
        })
        .collect();
    solve_us.sort_by(f64::total_cmp);
    serde_json::json!({
        "cycles": to - from,
        "seconds": trace.syncs[to] - trace.syncs[from],
        "sync_period_jitter": stats_us(jitter),
        "sync_to_last_rpdo_latency": stats_us(latency),
        "deadline_misses": misses.len(),
        "misses_caused_by_control": by_control,
        "cycles_with_tpdo_missing": tpdo_missing_cycles,
        "control_solve_time": {
            "n": solve_us.len(),
            "p50_us": percentile(&solve_us, 50.0),
            "p99_us": percentile(&solve_us, 99.0),
            "max_us": solve_us.last().copied().unwrap_or(f64::NAN),
        },
        // The first 100 misses, in cycle order.
        "misses": detail.into_iter().take(100).collect::<Vec<_>>(),
    })
}

fn evaluate(
    args: &Args,
    trace: &Trace,
    summary: &serde_json::Value,
    info: &HashMap<u64, CycleInfo>,
    wall_total_s: f64,
) -> anyhow::Result<serde_json::Value> {
    let run = &summary["run"];
    let period_s = run["cycle_period_s"]
        .as_f64()
        .context("summary.json: run.cycle_period_s missing")?;
    let cycles = run["cycles"]
        .as_u64()
        .context("summary.json: run.cycles missing")?;
    let wall_s = run["wall_time_s"]
        .as_f64()
        .context("summary.json: run.wall_time_s missing")?;
    let (first, last) = match (trace.syncs.first(), trace.syncs.last()) {
        (Some(a), Some(b)) => (*a, *b),
        _ => bail!("the observer saw no SYNC"),
    };
    let sync_span_s = last - first;
    let observed = trace.syncs.len();
    let mpc = &summary["tracking"]["mpc"];
    let mut out = serde_json::json!({
        "transport": format!("{:?}", args.transport),
        "pace": format!("{:?}", args.pace),
        "plan": plan(args).1,
        "success": summary["success"],
        "failure": summary["failure"],
        "cycle_period_s": period_s,
        "cycles": cycles,
        "syncs_observed": observed,
        "simulated_s": cycles as f64 * period_s,
        "wall_cycle_loop_s": wall_s,
        "wall_bench_total_s": wall_total_s,
        "cycles_per_s": (observed.saturating_sub(1)) as f64 / sync_span_s.max(1e-9),
        "real_time_factor": (observed.saturating_sub(1)) as f64 * period_s / sync_span_s.max(1e-9),
        "mpc": {
            "ts_s": mpc["ts_s"],
            "periods": mpc["periods"],
            "solve_time_us_p50": mpc["solve_time_us_p50"],
            "solve_time_us_p99": mpc["solve_time_us_p99"],
            "solve_time_us_max": mpc["solve_time_us_max"],
            "fallback_cycles": mpc["fallback_cycles"],
            "status": mpc["mpc_status"],
            "rms_error_mm": mpc["rms_error_mm"],
        },
    });
    if let (Some(s), Some(e)) = (mpc["start_cycle"].as_u64(), mpc["end_cycle"].as_u64()) {
        let s = usize::try_from(s).context("summary.json: start_cycle")?;
        let e = usize::try_from(e).context("summary.json: end_cycle")?;
        // `window_s` is checked finite and positive; the cast saturates.
        let n = (args.window_s / period_s).round() as usize;
        out["window_from_mpc_start"] = window(trace, s, s.saturating_add(n), period_s, info);
        out["mpc_run"] = window(trace, s, e, period_s, info);
    }
    out["whole_run"] = window(trace, 0, trace.syncs.len(), period_s, info);
    Ok(out)
}
