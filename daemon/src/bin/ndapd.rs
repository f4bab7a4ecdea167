//! `ndapd`: the ndap real-time controller daemon.

use clap::Parser;
use ndap_config::Config;
use ndap_daemon::daemon::{self, DaemonOptions};

// Small allocations on the servo thread (iceoryx2's per-loan cell) come from
// a preallocated pool; see ndap_rt::rt_alloc.
#[global_allocator]
static ALLOCATOR: ndap_rt::rt_alloc::RtPoolAllocator = ndap_rt::rt_alloc::RtPoolAllocator;

#[derive(Parser, Debug)]
#[command(name = "ndapd", version, about = "ndap real-time controller daemon")]
struct Args {
    /// Config file (TOML), e.g. config/ndap.toml.
    #[arg(long)]
    config: std::path::PathBuf,
    /// Instance name; overrides `ipc.instance`.
    #[arg(long)]
    instance: Option<String>,
    /// Exit after this many servo cycles (tests and benchmarks).
    #[arg(long, hide = true)]
    max_cycles: Option<u64>,
}

fn main() {
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_env("NDAP_LOG")
                .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info")),
        )
        .with_writer(std::io::stderr)
        .init();
    let args = Args::parse();
    let result = Config::load(&args.config)
        .map_err(anyhow::Error::from)
        .and_then(|mut config| {
            if let Some(i) = args.instance {
                config.ipc.instance = i;
                config
                    .validate()
                    .map_err(|problems| ndap_config::ConfigError::Invalid {
                        file: "--instance".into(),
                        problems,
                    })?;
            }
            daemon::run(DaemonOptions {
                config,
                config_path: Some(args.config.clone()),
                max_cycles: args.max_cycles,
            })
        });
    if let Err(e) = result {
        eprintln!("ndapd: error: {e:#}");
        std::process::exit(1);
    }
}
