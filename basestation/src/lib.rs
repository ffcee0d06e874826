//! The demine base station: the service in the field tent.
//!
//! It subscribes to every robot over zenoh, stores every sample exactly once
//! in SQLite, merges alarms into targets, reconstructs each target's shape when
//! its scan completes, publishes the results, and serves the operators' API
//! and dashboard.
//!
//! ```no_run
//! # async fn demo() -> anyhow::Result<()> {
//! use demine_basestation::{config::BaseConfig, run};
//! let cfg = BaseConfig::default();
//! run(cfg, Vec::new(), async { let _ = tokio::signal::ctrl_c().await; }).await?;
//! # Ok(()) }
//! ```

pub mod aggregate;
pub mod api;
pub mod auth;
pub mod config;
pub mod metrics;
pub mod mission_report;
pub mod reconstruct;
pub mod recording;
pub mod service;
pub mod store;

/// The pure reconstruction library, re-exported: it lives with the base station.
pub use demine_recon as recon;

use std::future::Future;
use std::net::SocketAddr;

use anyhow::Context;
use auth::{Account, Auth};
use config::BaseConfig;
use service::Base;

/// A started base station: its HTTP address and a handle to stop it.
pub struct Running {
    pub http_addr: SocketAddr,
    pub base: Base,
    server: tokio::task::JoinHandle<std::io::Result<()>>,
    stop: tokio::sync::oneshot::Sender<()>,
}

impl Running {
    /// Stops HTTP, flushes the store, closes zenoh.
    pub async fn stop(self) {
        let _ = self.stop.send(());
        let _ = self.server.await;
        self.base.shutdown().await;
    }
}

/// Starts the base station and returns once it serves.
pub async fn start(cfg: BaseConfig, extra_accounts: Vec<Account>) -> anyhow::Result<Running> {
    cfg.validate()?;
    let mut accounts = cfg.accounts.clone();
    accounts.extend(extra_accounts);
    let auth = Auth::new(accounts)?;
    let http = cfg.http;
    let base = Base::start(cfg, auth)
        .await
        .context("starting the base station")?;
    let listener = tokio::net::TcpListener::bind(http)
        .await
        .with_context(|| format!("binding HTTP on {http}"))?;
    let http_addr = listener.local_addr()?;
    let router = api::app(base.state.clone());
    let (stop, stop_rx) = tokio::sync::oneshot::channel::<()>();
    let server = tokio::spawn(async move {
        axum::serve(listener, router)
            .with_graceful_shutdown(async move {
                let _ = stop_rx.await;
            })
            .await
    });
    tracing::info!(%http_addr, "base station serving");
    Ok(Running {
        http_addr,
        base,
        server,
        stop,
    })
}

/// Runs until `shutdown` resolves, then stops cleanly.
pub async fn run(
    cfg: BaseConfig,
    extra_accounts: Vec<Account>,
    shutdown: impl Future<Output = ()>,
) -> anyhow::Result<()> {
    let running = start(cfg, extra_accounts).await?;
    println!(
        "demine base station: dashboard at http://{}/",
        running.http_addr
    );
    shutdown.await;
    running.stop().await;
    Ok(())
}
