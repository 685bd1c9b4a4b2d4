//! `gateway`: the CANopen master of the Moving Slide robot.
//!
//! Subcommands: `home`, `calibrate`, `run` (bring-up, homing, calibration,
//! backward verification, then the path with the MPC, the projected PI and
//! the raw PI), `track` (homing, calibration, one controller on a path),
//! `compare` (homing, calibration, the three controllers on the same path),
//! `identify` (homing, calibration, the excitation run and the geometric
//! identification; `--identify` does it inside `run`, `track`, `compare`),
//! `axis jog` / `axis home` (one leg alone, [`gateway::axis`]),
//! `campaign-report`, `tune` (the PI rows' gains over tuning seeds, see
//! [`gateway::tune`]). Each talks to the four drives over `--bus`, paces SYNC
//! by `--pace`, and writes `summary.json`, telemetry and figures to
//! `--report-dir`. Logs go to stderr, filtered by `RUST_LOG`.

use std::path::PathBuf;
use std::process::ExitCode;

use gateway::exit::{BadInput, Exit, Refused};

use clap::{Args, Parser, Subcommand};
use gateway::master::{Pace, RunOptions};
use gateway::sequence::{Controller, Plan};

#[derive(Debug, Parser)]
#[command(
    name = "gateway",
    version,
    about = "CANopen master for the Moving Slide 4×RPR parallel robot"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// The whole sequence: bring-up, homing, calibration, backward
    /// verification, then the path with the MPC, the projected PI and the raw
    /// PI in turn (re-settling at the path start between them), and the report.
    ///
    /// Example: gateway run --bus socketcand://127.0.0.1:29536/can0 --pace fast
    ///   --calibration-data out/cal.toml --truth out/truth.csv --report-dir out/run
    Run {
        #[command(flatten)]
        common: CommonArgs,
        #[command(flatten)]
        tracking: TrackingArgs,
    },
    /// Bring-up, homing, calibration, then one controller along a path.
    ///
    /// Example: gateway track --controller pi-raw --path my-path.ngc --bus vcan0
    ///   --pace fast --calibration-data out/cal.toml --truth out/truth.csv --report-dir out/track
    Track {
        /// The controller: mpc, pi (projected, eq. 9) or pi-raw.
        #[arg(long, value_parser = parse_controller, default_value = "mpc")]
        controller: Controller,
        #[command(flatten)]
        common: CommonArgs,
        #[command(flatten)]
        tracking: TrackingArgs,
    },
    /// Bring-up, homing, calibration, then the controller rows (default: mpc,
    /// mpc_fast, pi_projected, pi_raw, pi_projected_ts20; or --rows) on the
    /// same path from the same calibrated state (paper Fig. 8).
    ///
    /// Example: gateway compare --bus vcan0 --pace fast --calibration-data out/cal.toml
    ///   --truth out/truth.csv --report-dir out/compare
    Compare {
        #[command(flatten)]
        common: CommonArgs,
        #[command(flatten)]
        tracking: TrackingArgs,
    },
    /// Bring-up, homing, calibration, then the excitation run (designed poses,
    /// a settled record at each) and the geometric identification from the
    /// redundant leg lengths (paper §3.2); writes identified_geometry.toml,
    /// which `--geometry` takes.
    ///
    /// Example: gateway identify --bus vcan0 --pace fast --calibration-data out/cal.toml
    ///   --truth out/truth.csv --report-dir out/identify
    Identify(CommonArgs),
    /// Bring-up and simultaneous homing, then a hold at home (integrator growth).
    ///
    /// Example: gateway home --bus vcan0 --report-dir out/home
    Home(CommonArgs),
    /// Bring-up, homing and encoder calibration.
    ///
    /// Example: gateway calibrate --bus vcan0 --calibration-data cal.toml --report-dir out/cal
    Calibrate(CommonArgs),
    /// Tune a row reproducibly: a PI row's gains (kp, ki, kd) or an MPC row's
    /// weights (Qy, Qv, disturbance gain). For each tuning seed one simulated
    /// world (drive-sim up) and one gateway session (homing and calibration
    /// once, then every candidate as its own tracking row); a coarse grid,
    /// then a refinement around its best; the smallest mean true RMS error
    /// (truth log, every SYNC) among the candidates without oscillation at
    /// rest, abort or saturation on every seed. Writes tune.json and
    /// tuned.toml (with this command) to --out.
    ///
    /// Example: gateway tune --controller pi --seeds 101-104 --out out/tune
    Tune {
        /// The row to tune: pi (= pi_projected), pi-raw, mpc, mpc-fast, or a row name.
        #[arg(long, value_parser = parse_controller, default_value = "pi")]
        controller: Controller,
        /// Tuning seeds (never 1-10, the evaluation seeds): `101-104`, `101,105`.
        #[arg(long, value_parser = gateway::tune::parse_seeds, default_value = "101-104")]
        seeds: std::vec::Vec<u64>,
        /// Base configuration (TOML); the built-in default when absent.
        #[arg(long, value_name = "FILE")]
        config: Option<PathBuf>,
        /// Output directory (tune.json, tuned.toml, one report per session).
        #[arg(long, value_name = "DIR", default_value = "out/tune")]
        out: PathBuf,
        /// The drive-sim binary; default: beside this gateway binary.
        #[arg(long, value_name = "FILE")]
        drive_sim: Option<PathBuf>,
        /// An extra argument of `drive-sim up` (repeatable), e.g. --world-arg=--ideal.
        #[arg(long = "world-arg", value_name = "ARG", allow_hyphen_values = true)]
        world_args: Vec<String>,
        /// Largest position ripple at rest (true, µm) of an acceptable candidate.
        #[arg(long, default_value_t = 5.0)]
        max_ripple_um: f64,
        /// Largest torque ripple at rest (N·m) of an acceptable candidate.
        #[arg(long, default_value_t = 0.02)]
        max_torque_ripple_nm: f64,
    },
    /// Aggregate the report directories of many runs (scripts/homing-campaign.sh):
    /// campaign.json and Fig. 6 with several start poses.
    ///
    /// Example: gateway campaign-report --out out/campaign out/campaign/seed-*
    CampaignReport {
        /// Output directory.
        #[arg(long, value_name = "DIR")]
        out: PathBuf,
        /// How many runs' paths to draw in Fig. 6.
        #[arg(long, default_value_t = 8)]
        paths: usize,
        /// Report directories of the runs.
        runs: Vec<PathBuf>,
    },
    /// Commissioning one axis: jog one leg, or run one drive's own homing
    /// (mode 6), the other drives disabled and free to follow.
    ///
    /// Example: gateway axis jog --node 2 --velocity 5 --for 1s --bus vcan0
    #[command(subcommand)]
    Axis(gateway::axis::AxisCommand),
    /// Inspection tools: decode, monitor, scan, sdo, nmt, config.
    #[command(flatten)]
    Tools(gateway::tools::ToolCommand),
}

#[derive(Debug, Args)]
struct CommonArgs {
    /// The bus: vcan0, can0, socketcan:NAME, socketcand://HOST:PORT/CHANNEL, mem
    /// (`-i` as candump's interface; the environment's `GATEWAY_BUS` when absent).
    #[arg(short = 'i', long, env = "GATEWAY_BUS")]
    bus: String,
    /// Configuration file (TOML); the built-in default when absent.
    #[arg(long, value_name = "FILE")]
    config: Option<PathBuf>,
    /// SYNC pacing: `realtime` (a timer at the cycle period) or `fast` (next
    /// SYNC as soon as the cycle's work is done).
    #[arg(long, value_enum, default_value_t = Pace::Realtime)]
    pace: Pace,
    /// Where summary.json, telemetry.csv and the figures go.
    #[arg(long, value_name = "DIR", default_value = "out/gateway")]
    report_dir: PathBuf,
    /// Mechanical calibration data (TOML, `[[drives]]` or `[[calibration_data]]`
    /// entries with node and reference_index_length_m), e.g. drive-sim's.
    #[arg(long, value_name = "FILE")]
    calibration_data: Option<PathBuf>,
    /// The simulator's truth log (CSV), read ONLY for evaluation in the
    /// summary, never by the sequence. Its `.meta.toml` is read beside it.
    #[arg(long, value_name = "FILE")]
    truth: Option<PathBuf>,
    /// After a fault that a fault reset clears (an EMCY, a drive's Fault
    /// bit): quick stop, fault reset, re-enable and the plan again from
    /// homing, without restarting the drives, at most N times.
    #[arg(long, value_name = "N", default_value_t = 0)]
    recover: u32,
    /// Print every SDO write bring-up would make (node, index:sub, value,
    /// meaning) and exit: only SDO uploads are sent, no NMT, no download,
    /// no SYNC, nothing is enabled.
    #[arg(long)]
    dry_run: bool,
    /// Allow enabling drives on a bus that is not virtual (canN, other
    /// SocketCAN names, socketcand to a host that is not loopback). Without
    /// it such a bus is refused before anything is sent; see
    /// docs/REAL-DRIVES.md's safety checklist first.
    #[arg(long)]
    enable_motion: bool,
    /// After configuring each drive, write 0x1010:1 "save" (CiA 301 store
    /// parameters) so that it keeps the configuration over a power cycle.
    /// Never by default; on a bus that is not virtual only with
    /// --enable-motion.
    #[arg(long)]
    store: bool,
}

/// `--identify=…`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
enum IdentifyArg {
    /// The designed excitation run before tracking.
    Excitation,
    /// Records from the run itself, solved after it.
    Online,
}

#[derive(Debug, Args)]
struct TrackingArgs {
    /// The path to track, G-code in millimetres (G0, G1, G2, G3, F); default:
    /// the shipped nine-segment path (control/paths/nine-segment.ngc).
    #[arg(long, value_name = "FILE")]
    path: Option<PathBuf>,
    /// The controllers' model geometry (TOML: a `[robot.geometry]` table, e.g.
    /// an identified one); default: the configuration's robot.geometry.
    #[arg(long, value_name = "FILE")]
    geometry: Option<PathBuf>,
    /// Identify the geometry: `--identify` or `--identify=excitation` runs
    /// the excitation run of `gateway identify` before tracking (after
    /// verification in `run`) and tracks with the result;
    /// `--identify=online` takes the records from the run itself (homing,
    /// calibration, verification, tracking), solves the geometry after the
    /// run and persists it to `[identification.online] persist` for the next
    /// run (the controllers never switch within a run).
    #[arg(long, value_enum, num_args = 0..=1, require_equals = true,
          default_missing_value = "excitation")]
    identify: Option<IdentifyArg>,
    /// With --identify=online: persist an estimate whose anchors moved more
    /// than `identification.online.max_change_m` from the previous one.
    #[arg(long, requires = "identify")]
    accept_geometry: bool,
    /// The controller rows to run, in order (names of `[tracking.rows.*]`,
    /// comma-separated; `run` and `compare` only): default the five rows
    /// mpc, mpc_fast, pi_projected, pi_raw, pi_projected_ts20.
    #[arg(long, value_delimiter = ',', value_parser = parse_controller)]
    rows: Vec<Controller>,
}

fn parse_controller(s: &str) -> Result<Controller, String> {
    Controller::parse(s).ok_or_else(|| {
        format!(
            "`{s}`: expected a row name (mpc, mpc_fast, pi_projected, pi_raw, pi_projected_ts20, \
             or another [tracking.rows.NAME]) or pi, pi-raw, mpc-fast, pi-ts20"
        )
    })
}

fn main() -> ExitCode {
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env()
                .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info")),
        )
        .with_writer(gateway::progress::log_writer)
        // Colour only on a terminal: log files get plain text.
        .with_ansi(std::io::IsTerminal::is_terminal(&std::io::stderr()))
        .init();
    let cli = Cli::parse();
    let none = || TrackingArgs {
        path: None,
        geometry: None,
        identify: None,
        accept_geometry: false,
        rows: Vec::new(),
    };
    let (plan, args, tracking, controllers) = match cli.command {
        Command::Tools(t) => return gateway::tools::main(t),
        Command::Axis(a) => return axis(a),
        Command::Run { common, tracking } => {
            let rows = tracking.rows.clone();
            (Plan::Run, common, tracking, rows)
        }
        Command::Track {
            controller,
            common,
            tracking,
        } => (Plan::Track, common, tracking, vec![controller]),
        Command::Compare { common, tracking } => {
            let rows = tracking.rows.clone();
            (Plan::Compare, common, tracking, rows)
        }
        Command::Tune {
            controller,
            seeds,
            config,
            out,
            drive_sim,
            world_args,
            max_ripple_um,
            max_torque_ripple_nm,
        } => {
            let drive_sim = match drive_sim {
                Some(p) => p,
                None => match std::env::current_exe() {
                    Ok(e) => e.with_file_name("drive-sim"),
                    Err(e) => {
                        eprintln!(
                            "gateway: cannot find the drive-sim binary ({e}): give --drive-sim"
                        );
                        return ExitCode::FAILURE;
                    }
                },
            };
            let opts = gateway::tune::TuneOptions {
                row: controller.name().to_owned(),
                seeds,
                config,
                out,
                drive_sim,
                world_args,
                max_ripple_um,
                max_torque_ripple_nm,
                command: std::env::args().collect::<Vec<_>>().join(" "),
            };
            return match gateway::tune::run(&opts) {
                Ok(()) => ExitCode::SUCCESS,
                Err(e) => {
                    eprintln!("gateway: {e:#}");
                    Exit::of_error(&e).into()
                }
            };
        }
        Command::Identify(a) => (Plan::Identify, a, none(), vec![]),
        Command::Home(a) => (Plan::Home, a, none(), vec![]),
        Command::Calibrate(a) => (Plan::Calibrate, a, none(), vec![]),
        Command::CampaignReport { out, paths, runs } => {
            return match gateway::report::campaign::aggregate(&runs, &out, paths) {
                Ok(s) => {
                    println!("{}", serde_json::to_string_pretty(&s).unwrap_or_default());
                    ExitCode::SUCCESS
                }
                Err(e) => {
                    eprintln!("gateway: {e:#}");
                    Exit::of_error(&e).into()
                }
            };
        }
    };
    if let Err(e) = motion_allowed(&args.bus, args.enable_motion || args.dry_run) {
        eprintln!("gateway: {e:#}");
        return Exit::of_error(&e).into();
    }
    let opts = RunOptions {
        plan,
        bus: args.bus,
        config: args.config,
        pace: args.pace,
        report_dir: args.report_dir,
        calibration_data: args.calibration_data,
        truth: args.truth,
        controllers,
        path: tracking.path,
        geometry: tracking.geometry,
        identify: tracking.identify == Some(IdentifyArg::Excitation),
        online: tracking.identify == Some(IdentifyArg::Online),
        accept_geometry: tracking.accept_geometry,
        recover: args.recover,
        dry_run: args.dry_run,
        enable_motion: args.enable_motion,
        store: args.store,
    };
    fast_pace_scheduling(opts.pace);
    on_runtime(gateway::master::run(opts), |()| {})
}

/// With `--pace fast` the gateway is one of a lockstepped world's processes
/// and runs under SCHED_BATCH (`bus::sched`: a woken process does not
/// preempt the running one; the run is the same, faster). Set before the
/// runtime, so that every thread has it; a refusal is a warning.
fn fast_pace_scheduling(pace: Pace) {
    if pace == Pace::Fast {
        bus::sched::set_batch_or_warn("--pace fast");
    }
}

/// `gateway axis …`: the motion gate, then the move; its result line on
/// standard output.
fn axis(cmd: gateway::axis::AxisCommand) -> ExitCode {
    use gateway::axis::AxisCommand as A;
    let common = match &cmd {
        A::Jog { common, .. } | A::Home { common, .. } => common,
    };
    if let Err(e) = motion_allowed(&common.bus, common.enable_motion) {
        eprintln!("gateway: {e:#}");
        return Exit::of_error(&e).into();
    }
    fast_pace_scheduling(common.pace);
    on_runtime(gateway::axis::run(cmd), |line| println!("{line}"))
}

/// Run `job` on a current-thread runtime: `done` with its value and exit 0,
/// or its error printed and its exit status (crate::exit).
fn on_runtime<T>(
    job: impl std::future::Future<Output = anyhow::Result<T>>,
    done: impl FnOnce(T),
) -> ExitCode {
    let rt = match tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
    {
        Ok(rt) => rt,
        Err(e) => {
            eprintln!("gateway: cannot start the runtime: {e}");
            return ExitCode::FAILURE;
        }
    };
    match rt.block_on(job) {
        Ok(v) => {
            done(v);
            ExitCode::SUCCESS
        }
        Err(e) => {
            eprintln!("gateway: {e:#}");
            Exit::of_error(&e).into()
        }
    }
}

/// The motion gate: the sequence enables drives, so a bus that is not
/// virtual (see [`gateway::tools::is_virtual`]) needs `--enable-motion`.
/// A `--bus` that does not read is usage ([`BadInput`], exit 2); a real
/// bus without the flag is the safety check's refusal ([`Refused`], exit 6).
fn motion_allowed(bus: &str, enable_motion: bool) -> anyhow::Result<()> {
    let spec: bus::BusSpec = bus
        .parse()
        .map_err(|e| BadInput(format!("--bus {bus}: {e}")))?;
    if enable_motion || gateway::tools::is_virtual(&spec) {
        return Ok(());
    }
    Err(Refused(format!(
        "refusing to enable drives on {bus}, which is not a virtual bus: on a real machine \
         this moves the robot. Go through docs/REAL-DRIVES.md's safety checklist first, \
         then repeat with --enable-motion (or look first with --dry-run)"
    ))
    .into())
}

#[cfg(test)]
mod tests {
    use super::motion_allowed;
    use gateway::exit::Exit;

    #[test]
    fn the_command_line_is_consistent() {
        // clap's own checks of every command and argument (types of the
        // derived fields, conflicting short names), which otherwise fail
        // only when that command is run
        use clap::CommandFactory;
        super::Cli::command().debug_assert();
        use clap::Parser;
        for args in [
            &[
                "gateway",
                "decode",
                "--node",
                "2",
                "--id",
                "0x181-0x184",
                "x.log",
            ][..],
            &[
                "gateway", "monitor", "-i", "vcan0", "--node", "1-4", "--id", "0x80",
            ],
            &["gateway", "sdo", "-i", "vcan0", "read", "1", "0x1000"],
            &[
                "gateway",
                "axis",
                "jog",
                "-i",
                "vcan0",
                "--node",
                "2",
                "--velocity",
                "-5",
                "--for",
                "500ms",
            ],
            &[
                "gateway", "axis", "home", "-i", "vcan0", "--node", "3", "--method", "20",
            ],
        ] {
            assert!(super::Cli::try_parse_from(args).is_ok(), "{args:?}");
        }
    }

    #[test]
    fn a_real_bus_needs_enable_motion() {
        for virtual_bus in ["vcan0", "mem", "socketcand://127.0.0.1:29536/can0"] {
            assert!(motion_allowed(virtual_bus, false).is_ok(), "{virtual_bus}");
        }
        for real in [
            "can0",
            "socketcan:slcan0",
            "socketcand://192.168.1.20:29536/can0",
        ] {
            let e = motion_allowed(real, false).expect_err(real);
            let text = e.to_string();
            assert!(
                text.contains("--enable-motion") && text.contains(real),
                "{text}"
            );
            assert_eq!(Exit::of_error(&e), Exit::Refused);
            assert!(motion_allowed(real, true).is_ok(), "{real}");
        }
        let e = motion_allowed("nonsense://", true).expect_err("a bad --bus");
        assert!(e.to_string().contains("--bus nonsense://"), "{e}");
        assert_eq!(Exit::of_error(&e), Exit::Usage);
    }
}
