//! `drive-sim hub`: run the socketcand hub ([`bus::hub`]) until SIGINT or
//! SIGTERM, then drop the clients, flush the candump log and print the
//! counters.

use std::net::SocketAddr;
use std::path::PathBuf;

use anyhow::Context;
use bus::hub::{DEFAULT_LISTEN, Hub, HubConfig};

/// Options of `drive-sim hub`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// Address to listen on; a non-loopback address is allowed with a warning.
    #[arg(long, value_name = "ADDR:PORT", default_value_t = DEFAULT_LISTEN)]
    pub listen: SocketAddr,
    /// Write a candump -L log of every forwarded frame to FILE.
    #[arg(long, value_name = "FILE")]
    pub candump: Option<PathBuf>,
    /// Frames queued per client before frames for a slow client are dropped.
    #[arg(long, value_name = "N", default_value_t = HubConfig::default().client_queue)]
    pub client_queue: usize,
}

/// Run the hub until a termination signal.
pub async fn run(args: Args) -> anyhow::Result<()> {
    let config = HubConfig {
        listen: args.listen,
        candump: args.candump,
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
