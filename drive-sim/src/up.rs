//! `drive-sim up`: start the simulated world as processes — the hub (when the
//! bus is a socketcand address on loopback that nobody serves yet), the plant
//! and the four drives, all the same executable — forward SIGINT/SIGTERM to
//! them, and leave no orphan: every child is killed on every exit path
//! (children also ask the kernel to signal them when `up` dies, see
//! [`die_with_parent`]). Exits non-zero when a child dies unexpectedly.
//!
//! `--eds FILE` makes every drive present that EDS's or DCF's dictionary
//! (`drive --eds`, [`crate::drive::from_eds`]); the file is read once for
//! each node before anything starts.
//!
//! Fault injection: `--fault NODE:SPEC` goes to that drive
//! ([`crate::drive::faults`]), `--jam` to the plant. A drive told to crash
//! is expected to exit: `up` logs it and keeps the rest of the world running
//! (a crashed drive is the point of the test, not a reason to tear down).

use anyhow::{Context as _, bail};
use bus::BusSpec;
use nix::sys::signal::{Signal, kill};
use nix::unistd::Pid;
use std::net::{SocketAddr, TcpStream};
use std::path::PathBuf;
use std::process::ExitStatus;
use std::time::Duration;
use tokio::process::{Child, Command};
use tokio::signal::unix::{SignalKind, signal};

/// Environment variable that tells a child the PID of the `up` that started it.
pub const PARENT_ENV: &str = "DRIVE_SIM_UP_PID";

/// `drive-sim up`.
#[derive(Debug, Clone, clap::Args)]
pub struct UpArgs {
    /// The bus (docs/ARCHITECTURE.md, "Processes").
    #[arg(long)]
    pub bus: String,
    /// World seed.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// `random` or `x,y,phi` (m, m, rad).
    #[arg(long, default_value = "random", allow_hyphen_values = true)]
    pub initial_pose: String,
    /// Configuration file (TOML).
    #[arg(long, value_name = "FILE")]
    pub config: Option<PathBuf>,
    /// Truth log (CSV).
    #[arg(long, value_name = "FILE")]
    pub truth: Option<PathBuf>,
    /// Mechanical calibration data output (TOML).
    #[arg(long, value_name = "FILE")]
    pub calibration: Option<PathBuf>,
    /// The plant's Unix socket; a fresh one under the temp dir by default.
    #[arg(long, value_name = "PATH")]
    pub link: Option<PathBuf>,
    /// Candump log of the hub (only when `up` starts the hub).
    #[arg(long, value_name = "FILE")]
    pub candump: Option<PathBuf>,
    /// pcapng capture of the hub, for Wireshark (only when `up` starts the hub).
    #[arg(long, value_name = "FILE")]
    pub pcapng: Option<PathBuf>,
    /// Fault injection for one drive (repeatable): NODE:SPEC, e.g.
    /// 2:crash@1.5s, 3:emcy=0x2310@800ms, 1:sdo-delay=400ms.
    #[arg(long, value_name = "NODE:SPEC")]
    pub fault: Vec<NodeFault>,
    /// Seed of the fault times given as ranges.
    #[arg(long, default_value_t = 0)]
    pub fault_seed: u64,
    /// Jam a leg: LEG@TIME[,FORCE_N] (passed to the plant).
    #[arg(long, value_name = "LEG@TIME[,FORCE_N]")]
    pub jam: Option<String>,
    /// Nodes that play the quirky drive (`drive --profile quirky`), e.g. 2,4.
    #[arg(long, value_name = "NODES", value_delimiter = ',')]
    pub quirky: Vec<u8>,
    /// Every drive presents the object dictionary of this EDS or DCF
    /// (`drive --eds FILE`, $NODEID = each drive's node-ID).
    #[arg(long, value_name = "FILE", conflicts_with = "quirky")]
    pub eds: Option<PathBuf>,
    /// Every drive takes every frame on the bus (`drive --receive-all`)
    /// instead of only what it consumes.
    #[arg(long)]
    pub receive_all: bool,
    /// The ideal world: the rigid model plant and exact sensors (passed to
    /// the plant; see `[world]` in the configuration).
    #[arg(long)]
    pub ideal: bool,
}

/// A drive fault for `up`: the node and the spec for that drive.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct NodeFault {
    /// Node-ID 1..=4.
    pub node: u8,
    /// The spec text (checked when parsed).
    pub spec: String,
    /// Whether the spec is a crash.
    pub crash: bool,
}

impl std::str::FromStr for NodeFault {
    type Err = String;
    fn from_str(s: &str) -> Result<NodeFault, String> {
        let (n, spec) = s
            .split_once(':')
            .ok_or_else(|| format!("expected NODE:SPEC, got `{s}`"))?;
        let node: u8 = n
            .parse()
            .ok()
            .filter(|n| (1..=4).contains(n))
            .ok_or_else(|| format!("fault node `{n}`: expected 1..=4"))?;
        let parsed: crate::drive::faults::FaultSpec = spec.parse().map_err(|e| format!("{e}"))?;
        Ok(NodeFault {
            node,
            spec: spec.to_owned(),
            crash: parsed.kind == crate::drive::faults::FaultKind::Crash,
        })
    }
}

/// If started by `up`, ask the kernel for SIGTERM when `up` dies, and exit if
/// it is already gone (Linux `PR_SET_PDEATHSIG`).
pub fn die_with_parent() {
    let Ok(pid) = std::env::var(PARENT_ENV) else {
        return;
    };
    let Ok(pid) = pid.parse::<i32>() else { return };
    #[cfg(target_os = "linux")]
    {
        let _ = nix::sys::prctl::set_pdeathsig(Signal::SIGTERM);
    }
    if nix::unistd::getppid().as_raw() != pid {
        std::process::exit(1);
    }
}

struct Children {
    list: Vec<(String, Child)>,
}

impl Children {
    fn spawn(&mut self, name: &str, args: &[String]) -> anyhow::Result<()> {
        let exe = std::env::current_exe().context("locating the drive-sim executable")?;
        let child = Command::new(exe)
            .args(args)
            .env(PARENT_ENV, std::process::id().to_string())
            .kill_on_drop(true)
            .spawn()
            .with_context(|| format!("starting {name}"))?;
        self.list.push((name.to_owned(), child));
        Ok(())
    }

    fn signal_all(&self, sig: Signal) {
        for (_, c) in &self.list {
            if let Some(pid) = c.id() {
                let _ = kill(Pid::from_raw(pid as i32), sig);
            }
        }
    }

    async fn stop_all(&mut self) {
        self.signal_all(Signal::SIGTERM);
        let deadline = tokio::time::Instant::now() + Duration::from_secs(3);
        for (_, c) in &mut self.list {
            if tokio::time::timeout_at(deadline, c.wait()).await.is_err() {
                let _ = c.kill().await;
            }
        }
    }

    /// The first child to exit, with its status.
    async fn first_exit(&mut self) -> (String, std::io::Result<ExitStatus>) {
        let futs = self.list.iter_mut().map(|(n, c)| {
            let n = n.clone();
            Box::pin(async move { (n, c.wait().await) })
        });
        futures_select_all(futs).await
    }
}

impl Drop for Children {
    fn drop(&mut self) {
        for (_, c) in &mut self.list {
            let _ = c.start_kill();
        }
    }
}

async fn futures_select_all<F, T>(futs: impl IntoIterator<Item = F>) -> T
where
    F: std::future::Future<Output = T> + Unpin,
{
    let mut futs: Vec<F> = futs.into_iter().collect();
    if futs.is_empty() {
        return std::future::pending().await;
    }
    std::future::poll_fn(move |cx| {
        for f in futs.iter_mut() {
            if let std::task::Poll::Ready(v) = std::pin::Pin::new(f).poll(cx) {
                return std::task::Poll::Ready(v);
            }
        }
        std::task::Poll::Pending
    })
    .await
}

/// Run `drive-sim up`.
pub async fn run(args: UpArgs) -> anyhow::Result<()> {
    let spec: BusSpec = args
        .bus
        .parse()
        .with_context(|| format!("--bus {}", args.bus))?;
    if let Some(n) = args.quirky.iter().find(|n| !(1..=4).contains(*n)) {
        bail!("--quirky: node {n} is not one of the drives 1..=4");
    }
    // a file that does not read for any drive stops `up` before it starts
    // anything (each drive reads it again and logs what it leaves out)
    if let Some(path) = &args.eds {
        for n in 1..=4u8 {
            let node = protocol::NodeId::new(n).map_err(|e| anyhow::anyhow!("node {n}: {e}"))?;
            crate::drive::from_eds::load(path, node)?;
        }
    }
    let link = args.link.clone().unwrap_or_else(|| {
        std::env::temp_dir().join(format!("drive-sim-{}.sock", std::process::id()))
    });
    let mut children = Children { list: Vec::new() };
    let mut sigint = signal(SignalKind::interrupt()).context("installing SIGINT handler")?;
    let mut sigterm = signal(SignalKind::terminate()).context("installing SIGTERM handler")?;

    // hub, if the bus is a loopback socketcand address nobody serves
    if let BusSpec::Socketcand { host, port, .. } = &spec {
        let addr: Option<SocketAddr> = format!("{host}:{port}")
            .parse()
            .ok()
            .or_else(|| (host == "localhost").then(|| SocketAddr::from(([127, 0, 0, 1], *port))));
        if let Some(addr) = addr.filter(|a| a.ip().is_loopback())
            && TcpStream::connect_timeout(&addr, Duration::from_millis(200)).is_err()
        {
            let mut a = vec!["hub".to_owned(), "--listen".to_owned(), addr.to_string()];
            if let Some(c) = &args.candump {
                a.extend(["--candump".to_owned(), c.display().to_string()]);
            }
            if let Some(c) = &args.pcapng {
                a.extend(["--pcapng".to_owned(), c.display().to_string()]);
            }
            children.spawn("hub", &a)?;
            wait_for(
                &mut children,
                || TcpStream::connect_timeout(&addr, Duration::from_millis(100)).is_ok(),
                "the hub",
            )
            .await?;
        }
    }

    let _ = std::fs::remove_file(&link);
    let mut plant = vec![
        "plant".to_owned(),
        "--link".to_owned(),
        link.display().to_string(),
        "--seed".to_owned(),
        args.seed.to_string(),
        "--initial-pose".to_owned(),
        args.initial_pose.clone(),
    ];
    if let Some(j) = &args.jam {
        // refuse a bad spec here, not in the plant after the world is up
        j.parse::<crate::world::Jam>()
            .map_err(|e| anyhow::anyhow!("--jam: {e}"))?;
        plant.extend(["--jam".to_owned(), j.clone()]);
    }
    if args.ideal {
        plant.push("--ideal".to_owned());
    }
    for (flag, v) in [
        ("--config", &args.config),
        ("--truth", &args.truth),
        ("--calibration", &args.calibration),
    ] {
        if let Some(p) = v {
            plant.extend([flag.to_owned(), p.display().to_string()]);
        }
    }
    children.spawn("plant", &plant)?;
    let l = link.clone();
    wait_for(&mut children, move || l.exists(), "the plant's socket").await?;
    for n in 1..=4u8 {
        let mut a = vec![
            "drive".to_owned(),
            "--node".to_owned(),
            n.to_string(),
            "--bus".to_owned(),
            args.bus.clone(),
            "--link".to_owned(),
            link.display().to_string(),
        ];
        if let Some(c) = &args.config {
            a.extend(["--config".to_owned(), c.display().to_string()]);
        }
        if args.quirky.contains(&n) {
            a.extend(["--profile".to_owned(), "quirky".to_owned()]);
        }
        if let Some(e) = &args.eds {
            a.extend(["--eds".to_owned(), e.display().to_string()]);
        }
        if args.receive_all {
            a.push("--receive-all".to_owned());
        }
        for f in args.fault.iter().filter(|f| f.node == n) {
            a.extend(["--fault".to_owned(), f.spec.clone()]);
        }
        if !args.fault.is_empty() {
            a.extend(["--fault-seed".to_owned(), args.fault_seed.to_string()]);
        }
        children.spawn(&format!("drive {n}"), &a)?;
    }
    let crashing: Vec<String> = args
        .fault
        .iter()
        .filter(|f| f.crash)
        .map(|f| format!("drive {}", f.node))
        .collect();
    tracing::info!(bus = %args.bus, seed = args.seed, link = %link.display(), "world up");

    let outcome = loop {
        let exited = tokio::select! {
            _ = sigint.recv() => break Ok(()),
            _ = sigterm.recv() => break Ok(()),
            e = children.first_exit() => e,
        };
        let (name, status) = exited;
        if crashing.contains(&name) {
            tracing::warn!(child = %name, ?status, "drive exited by injected crash; the world goes on");
            children.list.retain(|(n, _)| *n != name);
            continue;
        }
        break Err((name, status));
    };
    children.stop_all().await;
    let _ = std::fs::remove_file(&link);
    match outcome {
        Ok(()) => Ok(()),
        Err((name, status)) => bail!(
            "{name} exited unexpectedly ({})",
            match status {
                Ok(s) => s.to_string(),
                Err(e) => e.to_string(),
            }
        ),
    }
}

/// Waits up to 5 s for `ready`; a child that exits meanwhile (a bad
/// argument it refuses, with its own message on stderr) ends the wait at
/// once with its name and status.
async fn wait_for(
    children: &mut Children,
    mut ready: impl FnMut() -> bool,
    what: &str,
) -> anyhow::Result<()> {
    for _ in 0..200 {
        if ready() {
            return Ok(());
        }
        for (name, c) in &mut children.list {
            if let Ok(Some(status)) = c.try_wait() {
                bail!("{name} exited ({status}) before {what} was ready: see its message above");
            }
        }
        tokio::time::sleep(Duration::from_millis(25)).await;
    }
    bail!("timed out waiting for {what}")
}
