//! `demine-base`: the base station binary. Parses flags, sets up logging and
//! runs the library until Ctrl-C or SIGTERM.

use std::net::SocketAddr;
use std::path::PathBuf;
use std::process::ExitCode;

use clap::{Parser, Subcommand};
use demine_basestation::auth::{Account, Role, hash_password};
use demine_basestation::config::BaseConfig;
use demine_link::ZenohArgs;

#[derive(Parser)]
#[command(
    name = "demine-base",
    about = "demine base station: ingest, reconstruction, store and operators' dashboard"
)]
struct Cli {
    /// TOML configuration (see deploy/base.toml).
    #[arg(long)]
    config: Option<PathBuf>,
    /// HTTP address of the dashboard and API.
    #[arg(long)]
    http: Option<SocketAddr>,
    /// Data folder for the store.
    #[arg(long)]
    data_dir: Option<PathBuf>,
    /// Create an operator account `operator` with this password.
    #[arg(long)]
    operator_password: Option<String>,
    #[command(flatten)]
    zenoh: ZenohArgs,
    #[command(subcommand)]
    cmd: Option<Cmd>,
}

#[derive(Subcommand)]
enum Cmd {
    /// Print an argon2 hash of a password read from stdin, for the config file.
    HashPassword,
}

fn main() -> ExitCode {
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env()
                .unwrap_or_else(|_| "info,zenoh=warn".into()),
        )
        .init();
    let cli = Cli::parse();
    match real_main(cli) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("demine-base: {e:#}");
            ExitCode::FAILURE
        }
    }
}

fn real_main(cli: Cli) -> anyhow::Result<()> {
    if let Some(Cmd::HashPassword) = cli.cmd {
        let mut line = String::new();
        std::io::stdin().read_line(&mut line)?;
        println!("{}", hash_password(line.trim_end_matches(['\n', '\r']))?);
        return Ok(());
    }
    let mut cfg = match &cli.config {
        Some(p) => BaseConfig::load(p)?,
        None => BaseConfig::default(),
    };
    cfg.zenoh = cfg.zenoh.clone().with_args(&cli.zenoh);
    if let Some(h) = cli.http {
        cfg.http = h;
    }
    if let Some(d) = cli.data_dir {
        cfg.data_dir = d;
    }
    let mut extra = Vec::new();
    if let Some(p) = &cli.operator_password {
        extra.push(Account {
            username: "operator".into(),
            role: Role::Operator,
            password_hash: hash_password(p)?,
        });
    }
    let rt = tokio::runtime::Runtime::new()?;
    rt.block_on(demine_basestation::run(cfg, extra, shutdown_signal()))
}

async fn shutdown_signal() {
    let ctrl_c = async {
        let _ = tokio::signal::ctrl_c().await;
    };
    #[cfg(unix)]
    let term = async {
        if let Ok(mut s) = tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate())
        {
            s.recv().await;
        }
    };
    #[cfg(not(unix))]
    let term = std::future::pending::<()>();
    tokio::select! { _ = ctrl_c => {}, _ = term => {} }
}
