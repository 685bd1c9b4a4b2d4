//! `drive-sim hub`: run the socketcand hub ([`bus::hub`]) until SIGINT or
//! SIGTERM, then drop the clients, flush the candump log and print the
//! counters. The fault-injection flags (`--drop`, `--duplicate`, `--delay`,
//! `--delay-share`, `--reorder`, `--cut`, `--fault-seed`) configure
//! [`bus::hub_faults`]; without them nothing is injected.

use std::net::SocketAddr;
use std::path::PathBuf;

use anyhow::Context;
use bus::hub::{DEFAULT_LISTEN, Hub, HubConfig};
use bus::hub_faults::{Cut, FaultConfig, parse_duration};
use std::time::Duration;

/// Options of `drive-sim hub`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// Address to listen on; a non-loopback address is allowed with a warning.
    #[arg(long, value_name = "ADDR:PORT", default_value_t = DEFAULT_LISTEN)]
    pub listen: SocketAddr,
    /// Write a candump -L log of every forwarded frame to FILE.
    #[arg(long, value_name = "FILE")]
    pub candump: Option<PathBuf>,
    /// Write a pcapng capture of every forwarded frame to FILE, for Wireshark
    /// or tshark (LINKTYPE_CAN_SOCKETCAN; tshark names CANopen with
    /// `-d can.subdissector,canopen`).
    #[arg(long, value_name = "FILE")]
    pub pcapng: Option<PathBuf>,
    /// Frames queued per client before frames for a slow client are dropped.
    #[arg(long, value_name = "N", default_value_t = HubConfig::default().client_queue)]
    pub client_queue: usize,
    /// Seed of the injected faults.
    #[arg(long, value_name = "N", default_value_t = 0)]
    pub fault_seed: u64,
    /// Share (0..=1) of frames dropped: forwarded to nobody, not logged.
    #[arg(long, value_name = "SHARE", default_value_t = 0.0)]
    pub drop: f64,
    /// Share (0..=1) of frames forwarded twice.
    #[arg(long, value_name = "SHARE", default_value_t = 0.0)]
    pub duplicate: f64,
    /// Share (0..=1) of frames delayed by --delay.
    #[arg(long, value_name = "SHARE", default_value_t = 0.0)]
    pub delay_share: f64,
    /// Delay of a delayed frame, and the longest a reordered frame waits (e.g. 20ms).
    #[arg(long, value_name = "TIME", value_parser = parse_duration, default_value = "10ms")]
    pub delay: Duration,
    /// Share (0..=1) of frames forwarded after the next frame.
    #[arg(long, value_name = "SHARE", default_value_t = 0.0)]
    pub reorder: f64,
    /// Cut one client off at a time after the hub started, keeping its
    /// socket: node:N@TIME (the client that sent node N's heartbeat) or
    /// client:N@TIME (the N-th connection), e.g. node:2@3s.
    #[arg(long, value_name = "WHO@TIME")]
    pub cut: Option<Cut>,
}

impl Args {
    /// The hub's fault configuration from the flags.
    pub fn faults(&self) -> FaultConfig {
        FaultConfig {
            seed: self.fault_seed,
            drop_share: self.drop,
            duplicate_share: self.duplicate,
            delay_share: self.delay_share,
            delay: self.delay,
            reorder_share: self.reorder,
            cut: self.cut,
        }
    }
}

/// Run the hub until a termination signal.
pub async fn run(args: Args) -> anyhow::Result<()> {
    let config = HubConfig {
        faults: args.faults(),
        listen: args.listen,
        candump: args.candump,
        pcapng: args.pcapng,
        client_queue: args.client_queue,
        ..HubConfig::default()
    };
    let hub = Hub::bind(config).await?;
    // Scripts wait for this line (on standard error) to know the port.
    tracing::info!(addr = %hub.local_addr(), "hub ready");
    let stats = hub
        .run_until(terminated())
        .await
        .context("hub stopped with an error")?;
    tracing::info!(?stats, "hub stopped");
    Ok(())
}

/// Completes on SIGINT (Ctrl-C) or SIGTERM.
async fn terminated() {
    #[cfg(unix)]
    {
        use tokio::signal::unix::{SignalKind, signal};
        match signal(SignalKind::terminate()) {
            Ok(mut term) => {
                tokio::select! {
                    _ = tokio::signal::ctrl_c() => {}
                    _ = term.recv() => {}
                }
            }
            Err(e) => {
                tracing::warn!("cannot watch SIGTERM ({e}); stopping on Ctrl-C only");
                let _ = tokio::signal::ctrl_c().await;
            }
        }
    }
    #[cfg(not(unix))]
    {
        let _ = tokio::signal::ctrl_c().await;
    }
}
