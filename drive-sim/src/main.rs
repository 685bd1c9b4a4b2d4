//! `drive-sim`: the simulated world of the Moving Slide gateway — the
//! socketcand hub, the plant, the CiA 402 drives, `up` (all of them as
//! processes), the mechanical calibration data and the drive's EDS.
//!
//! Each subcommand lives in a module of its own (`hub_cmd`, …) with an
//! `Args` struct and an `async fn run(args)`; [`Command`] dispatches to them.
//! Logging goes through `tracing` with the level from `RUST_LOG` (default
//! `info`), on standard error.

mod hub_cmd;

use clap::{Parser, Subcommand};
use tracing_subscriber::EnvFilter;

/// The simulated world: socketcand hub, plant process, CiA 402 drive processes.
#[derive(Debug, Parser)]
#[command(name = "drive-sim", version, about)]
struct Cli {
    #[command(subcommand)]
    command: Command,
    /// Run under the kernel's SCHED_BATCH policy, and so every process
    /// `up` starts: a process woken by a frame does not preempt the one
    /// that sent it. For worlds driven by `gateway --pace fast` (which sets
    /// it for itself), about a fifth faster there (BENCHMARKS.md); not for
    /// `--pace realtime`, whose drives have deadlines. A host that refuses
    /// the policy gets a warning and the same run.
    #[arg(long, global = true)]
    sched_batch: bool,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// A socketcand-compatible hub that forwards every frame to every other client.
    Hub(hub_cmd::Args),
    /// The plant: the true mechanism, in lockstep with the drives over a Unix socket.
    Plant(drive_sim::cmd::PlantArgs),
    /// One simulated CiA 402 servo drive (one CAN node).
    Drive(drive_sim::cmd::DriveArgs),
    /// Start hub (if needed), plant and four drives; stop them all on SIGINT/SIGTERM.
    Up(drive_sim::up::UpArgs),
    /// Write the mechanical calibration data of a seed's world (TOML).
    CalibrationData(drive_sim::cmd::CalibrationArgs),
    /// Write the drive's EDS (CiA 306), generated from its object dictionary.
    Eds(drive_sim::cmd::EdsArgs),
}

fn main() -> anyhow::Result<()> {
    let cli = Cli::parse();
    // a child of `drive-sim up` (hub, plant, drive) dies with it
    drive_sim::up::die_with_parent();
    tracing_subscriber::fmt()
        .with_env_filter(
            EnvFilter::try_from_default_env().unwrap_or_else(|_| EnvFilter::new("info")),
        )
        .with_writer(std::io::stderr)
        // Colour only on a terminal: log files get plain text.
        .with_ansi(std::io::IsTerminal::is_terminal(&std::io::stderr()))
        .init();
    // before the runtime: its threads, and `up`'s children, inherit it
    if cli.sched_batch {
        bus::sched::set_batch_or_warn("--sched-batch");
    }
    // One thread per process: the hub's, the plant's and a drive's tasks
    // hand frames to each other many times a cycle, and on one thread those
    // hand-overs are function calls, not cross-thread wake-ups (futex
    // system calls). The world already has seven processes for two cores
    // (BENCHMARKS.md, "Where a cycle's time goes").
    let runtime = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()?;
    runtime.block_on(async {
        match cli.command {
            Command::Hub(args) => hub_cmd::run(args).await,
            Command::Plant(args) => drive_sim::cmd::plant(args).await,
            Command::Drive(args) => drive_sim::cmd::drive(args).await,
            Command::Up(args) => drive_sim::up::run(args).await,
            Command::CalibrationData(args) => drive_sim::cmd::calibration(args),
            Command::Eds(args) => drive_sim::cmd::eds(args),
        }
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use clap::CommandFactory;

    #[test]
    fn cli_is_consistent() {
        Cli::command().debug_assert();
    }

    #[test]
    fn sched_batch_goes_before_or_after_the_subcommand_and_is_off_by_default() {
        for args in [
            &["drive-sim", "--sched-batch", "hub"][..],
            &["drive-sim", "up", "--sched-batch", "--bus", "mem"][..],
        ] {
            assert!(Cli::try_parse_from(args).unwrap().sched_batch, "{args:?}");
        }
        assert!(
            !Cli::try_parse_from(["drive-sim", "hub"])
                .unwrap()
                .sched_batch
        );
    }

    #[test]
    fn hub_defaults_to_loopback() {
        let cli = Cli::try_parse_from(["drive-sim", "hub"]).unwrap();
        let Command::Hub(args) = cli.command else {
            panic!("not hub")
        };
        assert_eq!(args.listen, bus::hub::DEFAULT_LISTEN);
        assert_eq!(args.candump, None);
        let cli = Cli::try_parse_from([
            "drive-sim",
            "hub",
            "--listen",
            "0.0.0.0:4000",
            "--candump",
            "x.log",
        ])
        .unwrap();
        let Command::Hub(args) = cli.command else {
            panic!("not hub")
        };
        assert_eq!(args.listen.port(), 4000);
        assert_eq!(args.candump.as_deref(), Some(std::path::Path::new("x.log")));
        assert!(Cli::try_parse_from(["drive-sim", "hub", "--listen", "nonsense"]).is_err());
        assert!(!args.faults().is_active(), "no fault unless asked");
    }

    #[test]
    fn drive_and_up_fault_flags() {
        let cli = Cli::try_parse_from([
            "drive-sim",
            "drive",
            "--node",
            "2",
            "--bus",
            "mem",
            "--link",
            "x.sock",
            "--fault",
            "crash@1s",
            "--fault",
            "sdo-delay=5ms",
            "--fault-seed",
            "4",
        ])
        .unwrap();
        let Command::Drive(args) = cli.command else {
            panic!("not drive")
        };
        assert_eq!(args.fault.len(), 2);
        assert_eq!(args.fault_seed, 4);
        assert!(
            Cli::try_parse_from([
                "drive-sim",
                "drive",
                "--node",
                "2",
                "--bus",
                "mem",
                "--link",
                "x",
                "--fault",
                "crash",
            ])
            .is_err(),
            "a crash needs a time"
        );
        let cli = Cli::try_parse_from([
            "drive-sim",
            "up",
            "--bus",
            "mem",
            "--fault",
            "3:emcy=0x2310@1s",
            "--fault",
            "2:crash@2s",
            "--jam",
            "1@1s,500",
        ])
        .unwrap();
        let Command::Up(args) = cli.command else {
            panic!("not up")
        };
        assert_eq!(args.fault.len(), 2);
        assert!(!args.fault[0].crash && args.fault[1].crash);
        assert_eq!(args.fault[1].node, 2);
        for bad in ["5:crash@1s", "crash@1s", "2:boom@1s"] {
            assert!(
                Cli::try_parse_from(["drive-sim", "up", "--bus", "mem", "--fault", bad]).is_err(),
                "{bad}"
            );
        }
        let cli =
            Cli::try_parse_from(["drive-sim", "plant", "--link", "x", "--jam", "4@250ms"]).unwrap();
        let Command::Plant(args) = cli.command else {
            panic!("not plant")
        };
        assert_eq!(args.jam.map(|j| j.leg), Some(4));
        assert!(
            Cli::try_parse_from(["drive-sim", "plant", "--link", "x", "--jam", "9@1s"]).is_err()
        );
    }

    #[test]
    fn eds_flags_replace_the_profile() {
        let base = [
            "drive-sim",
            "drive",
            "--node",
            "2",
            "--bus",
            "mem",
            "--link",
            "x",
        ];
        let cli = Cli::try_parse_from(base.iter().chain(&["--eds", "d.eds"])).unwrap();
        let Command::Drive(args) = cli.command else {
            panic!("not drive")
        };
        assert_eq!(args.eds.as_deref(), Some(std::path::Path::new("d.eds")));
        assert!(
            Cli::try_parse_from(
                base.iter()
                    .chain(&["--eds", "d.eds", "--profile", "quirky"])
            )
            .is_err(),
            "the file replaces the profile"
        );
        let cli =
            Cli::try_parse_from(["drive-sim", "up", "--bus", "mem", "--eds", "d.dcf"]).unwrap();
        let Command::Up(args) = cli.command else {
            panic!("not up")
        };
        assert_eq!(args.eds.as_deref(), Some(std::path::Path::new("d.dcf")));
        assert!(
            Cli::try_parse_from([
                "drive-sim",
                "up",
                "--bus",
                "mem",
                "--eds",
                "d",
                "--quirky",
                "2"
            ])
            .is_err()
        );
    }

    #[test]
    fn hub_fault_flags() {
        let cli = Cli::try_parse_from([
            "drive-sim",
            "hub",
            "--drop",
            "0.1",
            "--delay-share",
            "0.2",
            "--delay",
            "25ms",
            "--cut",
            "node:2@1.5s",
            "--fault-seed",
            "5",
        ])
        .unwrap();
        let Command::Hub(args) = cli.command else {
            panic!("not hub")
        };
        let f = args.faults();
        assert!(f.is_active());
        assert_eq!(f.seed, 5);
        assert_eq!(f.drop_share, 0.1);
        assert_eq!(f.delay, std::time::Duration::from_millis(25));
        assert_eq!(
            f.cut.map(|c| c.at),
            Some(std::time::Duration::from_millis(1500))
        );
        assert!(Cli::try_parse_from(["drive-sim", "hub", "--cut", "node:0@1s"]).is_err());
        assert!(Cli::try_parse_from(["drive-sim", "hub", "--delay", "5"]).is_err());
    }
}
