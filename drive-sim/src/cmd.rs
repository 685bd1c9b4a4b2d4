//! The command-line subcommands of `drive-sim` that live in this library:
//! `plant`, `drive`, `up`, `calibration-data` and `eds` (the `hub` subcommand
//! is the binary's own). Each has an `Args` struct and a `run`. `drive
//! --eds FILE` reads its dictionary ([`crate::drive::from_eds`]) before it
//! reaches the plant or the bus.

use crate::config::Config;
use crate::drive::faults::FaultSpec;
use crate::drive::profile::DriveProfile;
use crate::drive::run::{self as drive_run, DriveOptions};
use crate::plant::{self, PlantOptions};
use crate::world::{InitialPose, Jam};
use anyhow::Context as _;
use protocol::NodeId;
use std::path::PathBuf;
use std::time::Duration;

/// `drive-sim plant`: the true mechanism, lockstep with the drives.
#[derive(Debug, Clone, clap::Args)]
pub struct PlantArgs {
    /// Unix socket the drives connect to.
    #[arg(long, value_name = "PATH")]
    pub link: PathBuf,
    /// Configuration file (TOML); the built-in default when absent.
    #[arg(long, value_name = "FILE")]
    pub config: Option<PathBuf>,
    /// World seed (true parameters, marks, index pulses, random pose).
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// `random` or `x,y,phi` (m, m, rad).
    #[arg(long, default_value = "random", allow_hyphen_values = true)]
    pub initial_pose: InitialPose,
    /// Truth log (CSV); its metadata goes next to it as FILE with `.meta.toml`.
    #[arg(long, value_name = "FILE")]
    pub truth: Option<PathBuf>,
    /// Write the mechanical calibration data (TOML) here.
    #[arg(long, value_name = "FILE")]
    pub calibration: Option<PathBuf>,
    /// Nodes the plant has drives for (comma separated).
    #[arg(long, value_delimiter = ',', default_value = "1,2,3,4")]
    pub drives: Vec<u8>,
    /// Stop after this many cycles.
    #[arg(long)]
    pub max_cycles: Option<u64>,
    /// Fault injection: jam leg LEG at simulated time TIME with FORCE_N more
    /// Coulomb friction (default 600 N, at most 1000 N), e.g. 2@1.5s,600.
    #[arg(long, value_name = "LEG@TIME[,FORCE_N]")]
    pub jam: Option<Jam>,
    /// The ideal world (`world.ideal = true`): the rigid model plant and
    /// exact sensors instead of the realistic world.
    #[arg(long)]
    pub ideal: bool,
}

/// `drive-sim drive`: one CiA 402 drive, one CAN node.
#[derive(Debug, Clone, clap::Args)]
pub struct DriveArgs {
    /// CANopen node-ID (= leg number, 1..=4).
    #[arg(long)]
    pub node: u8,
    /// The bus (docs/ARCHITECTURE.md, "Processes"): vcan0, socketcan:NAME, socketcand://HOST:PORT/CHANNEL, mem.
    #[arg(long)]
    pub bus: String,
    /// The plant's Unix socket.
    #[arg(long, value_name = "PATH")]
    pub link: PathBuf,
    /// Configuration file (TOML); the built-in default when absent.
    #[arg(long, value_name = "FILE")]
    pub config: Option<PathBuf>,
    /// Fault injection at a simulated time (repeatable): crash@T, freeze@T,
    /// emcy[=CODE]@T, heartbeat-stop@T, sdo-delay=D[@T]; T may be a range
    /// A..B drawn with --fault-seed. See drive_sim::drive::faults.
    #[arg(long, value_name = "SPEC")]
    pub fault: Vec<FaultSpec>,
    /// Seed of the fault times given as ranges.
    #[arg(long, default_value_t = 0)]
    pub fault_seed: u64,
    /// The drive to play: `default` or `quirky` (another drive
    /// family's differences, see drive_sim::drive::profile).
    #[arg(long, value_enum, default_value_t = DriveProfile::Default)]
    pub profile: DriveProfile,
    /// Present the object dictionary of this EDS or DCF (CiA 306-1) instead
    /// of the built-in one ($NODEID = --node); see drive_sim::drive::from_eds.
    #[arg(long, value_name = "FILE", conflicts_with = "profile")]
    pub eds: Option<PathBuf>,
    /// Take every frame on the bus instead of only the identifiers the
    /// drive consumes (its receive filter, drive_sim::drive::Drive::poll_receive_filter).
    #[arg(long)]
    pub receive_all: bool,
}

/// `drive-sim calibration-data`: the mechanical calibration data of a seed.
#[derive(Debug, Clone, clap::Args)]
pub struct CalibrationArgs {
    /// World seed.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Configuration file (TOML).
    #[arg(long, value_name = "FILE")]
    pub config: Option<PathBuf>,
    /// Output file (TOML).
    #[arg(long, value_name = "FILE")]
    pub out: PathBuf,
    /// The ideal world's calibration data (`world.ideal = true`).
    #[arg(long)]
    pub ideal: bool,
}

/// `drive-sim eds`: write the drive's EDS.
#[derive(Debug, Clone, clap::Args)]
pub struct EdsArgs {
    /// Configuration file (TOML).
    #[arg(long, value_name = "FILE")]
    pub config: Option<PathBuf>,
    /// Output file; standard output when absent.
    #[arg(long, value_name = "FILE")]
    pub out: Option<PathBuf>,
}

/// Run `drive-sim plant`.
pub async fn plant(args: PlantArgs) -> anyhow::Result<()> {
    let mut config = Config::load(args.config.as_deref())?;
    config.world.ideal |= args.ideal;
    use tokio::signal::unix::{SignalKind, signal};
    let mut term = signal(SignalKind::terminate()).context("installing a SIGTERM handler")?;
    let mut int = signal(SignalKind::interrupt()).context("installing a SIGINT handler")?;
    // A stopped plant flushes the truth log first (`drive-sim up` stops its
    // children with SIGTERM).
    let stopped = async move {
        tokio::select! {
            _ = term.recv() => {}
            _ = int.recv() => {}
        }
    };
    plant::run_until(
        PlantOptions {
            link: args.link,
            config,
            seed: args.seed,
            initial_pose: args.initial_pose,
            truth: args.truth,
            calibration: args.calibration,
            drives: args.drives,
            max_cycles: args.max_cycles,
            jam: args.jam,
        },
        stopped,
    )
    .await
}

/// Run `drive-sim drive`.
pub async fn drive(args: DriveArgs) -> anyhow::Result<()> {
    let config = Config::load(args.config.as_deref())?;
    let node = NodeId::new(args.node).map_err(|e| anyhow::anyhow!("--node: {e}"))?;
    // the file is read before the drive reaches the plant or the bus: a
    // file that does not read stops it here, naming the file and the line
    let dictionary = match &args.eds {
        None => None,
        Some(path) => Some(eds_dictionary(path, node, &config)?),
    };
    drive_run::run_with_dictionary(
        DriveOptions {
            node,
            bus: args.bus,
            link: args.link,
            config,
            connect_timeout: Duration::from_secs(10),
            faults: args.fault,
            fault_seed: args.fault_seed,
            profile: args.profile,
            receive_all: args.receive_all,
        },
        dictionary,
    )
    .await
}

/// The dictionary of the EDS or DCF at `path` for `node`, with what it
/// leaves out and how it differs from the built-in drive logged.
fn eds_dictionary(
    path: &std::path::Path,
    node: NodeId,
    config: &Config,
) -> anyhow::Result<protocol::od::ObjectDictionary> {
    use crate::drive::from_eds;
    let loaded = from_eds::load(path, node)?;
    let file = path.display();
    let n = node.get();
    for s in &loaded.skipped {
        tracing::warn!(node = n, "{file}: {s}");
    }
    if let Some(c) = loaded.commissioned_node.filter(|c| *c != n) {
        tracing::warn!(
            node = n,
            "{file}: the DCF is commissioned for node {c}; $NODEID is {n} (--node)"
        );
    }
    let c = from_eds::compare_with_builtin(&loaded.od, &crate::drive::od::build(node, config));
    for t in &c.other_type {
        tracing::warn!(
            node = n,
            "{file}: {t}: where the drive's own code reads it, it uses its default instead"
        );
    }
    if !c.absent.is_empty() {
        let list: Vec<String> = c.absent.iter().map(|i| format!("0x{i:04X}")).collect();
        tracing::info!(
            node = n,
            "{file}: objects of the simulated drive not in the file (the drive uses its defaults): {}",
            list.join(", ")
        );
    }
    tracing::info!(
        node = n,
        objects = loaded.od.objects().count(),
        left_out = loaded.skipped.len(),
        "{file}: the drive presents this dictionary"
    );
    Ok(loaded.od)
}

/// Run `drive-sim calibration-data`.
pub fn calibration(args: CalibrationArgs) -> anyhow::Result<()> {
    let mut config = Config::load(args.config.as_deref())?;
    config.world.ideal |= args.ideal;
    plant::write_calibration_data(&config, args.seed, &args.out)
}

/// Run `drive-sim eds`.
pub fn eds(args: EdsArgs) -> anyhow::Result<()> {
    let config = Config::load(args.config.as_deref())?;
    let text = crate::eds::generate(&config);
    match args.out {
        Some(p) => std::fs::write(&p, text).with_context(|| format!("writing {}", p.display())),
        None => {
            print!("{text}");
            Ok(())
        }
    }
}
