//! `swarm-sitl`: emulate N PX4-like quadrotors over MAVLink/UDP.
//!
//! `swarm-sitl --config FILE` or `swarm-sitl --count N --base-port P --sysid-start S
//! --spawn circle:R` (+ `--airborne`, `--altitude A`, `--truth FILE`, `--any-port`,
//! `--stats SECONDS`, `--autopilot px4|ardupilot`). Prints `READY sysid=<id> addr=<ip:port>` per vehicle and `READY all` on
//! stdout once bound; logs go to stderr. SIGINT/SIGTERM end the run cleanly.

use std::path::PathBuf;
use std::process::ExitCode;

use clap::Parser;
use swarm_sitl::{Options, SitlError};

#[derive(Parser, Debug)]
#[command(name = "swarm-sitl", version, about)]
struct Cli {
    /// swarmctl config file ([[vehicle]] entries and an optional [sitl] table).
    #[arg(long, conflicts_with = "count")]
    config: Option<PathBuf>,
    /// Number of vehicles (instead of --config).
    #[arg(long)]
    count: Option<usize>,
    /// Vehicle k binds 127.0.0.1:(base_port + k) (also the default for config vehicles
    /// without `bind`).
    #[arg(long, default_value_t = swarm_sitl::options::DEFAULT_BASE_PORT)]
    base_port: u16,
    /// System id of the first vehicle (--count).
    #[arg(long, default_value_t = 1)]
    sysid_start: u8,
    /// Ground layout of --count vehicles: circle:R (ENU, metres).
    #[arg(long, default_value = "circle:0")]
    spawn: String,
    /// Altitude (m) of --count vehicles spawned --airborne.
    #[arg(long, default_value_t = 3.0)]
    altitude: f64,
    /// Spawn in the air, armed, in HOLD.
    #[arg(long)]
    airborne: bool,
    /// Ground-truth CSV file.
    #[arg(long)]
    truth: Option<PathBuf>,
    /// Bind every vehicle to 127.0.0.1:0 (ports are printed in the READY lines).
    #[arg(long)]
    any_port: bool,
    /// Print a STATS line (physics rate, CPU) to stderr every this many seconds.
    #[arg(long)]
    stats: Option<f64>,
    /// Require MAVLink 2 signing with the key in this file (overrides `[sitl] signing_key_file`).
    #[arg(long)]
    signing_key_file: Option<PathBuf>,
    /// The autopilot every vehicle plays: px4 or ardupilot (ArduCopter); overrides `[sitl]
    /// autopilot` and `[[vehicle]] autopilot`.
    #[arg(long)]
    autopilot: Option<String>,
}

fn options(cli: &Cli) -> Result<Options, SitlError> {
    let mut opts = if let Some(path) = &cli.config {
        let cfg = swarm_config::load(path)?;
        Options::from_config(&cfg, cli.base_port, cli.any_port, cli.airborne)?
    } else {
        let radius = match cli.spawn.strip_prefix("circle:") {
            Some(r) => r
                .parse::<f64>()
                .map_err(|e| SitlError::Args(format!("--spawn {}: {e}", cli.spawn)))?,
            None => {
                return Err(SitlError::Args(format!(
                    "--spawn {}: expected circle:R",
                    cli.spawn
                )))
            }
        };
        Options::from_count(
            cli.count.unwrap_or(1),
            cli.base_port,
            cli.sysid_start,
            radius,
            cli.altitude,
            cli.any_port,
            cli.airborne,
        )?
    };
    opts.truth = cli.truth.clone();
    if let Some(a) = &cli.autopilot {
        let face = swarm_sitl::ardupilot::Face::parse(a).ok_or_else(|| {
            SitlError::Args(format!("--autopilot {a}: expected px4 or ardupilot"))
        })?;
        opts.sitl.autopilot = face;
        for v in &mut opts.vehicles {
            v.autopilot = face;
        }
    }
    if let Some(f) = &cli.signing_key_file {
        opts.signing_key = Some(swarm_config::SigningKey::load(f)?);
    }
    if let Some(s) = cli.stats {
        if !(s.is_finite() && s > 0.0) {
            return Err(SitlError::Args("--stats must be > 0".into()));
        }
        opts.stats_every_s = Some(s);
    }
    Ok(opts)
}

async fn shutdown_signal() {
    #[cfg(unix)]
    {
        use tokio::signal::unix::{signal, SignalKind};
        match signal(SignalKind::terminate()) {
            Ok(mut term) => {
                tokio::select! {
                    _ = tokio::signal::ctrl_c() => {}
                    _ = term.recv() => {}
                }
            }
            Err(_) => {
                let _ = tokio::signal::ctrl_c().await;
            }
        }
    }
    #[cfg(not(unix))]
    {
        let _ = tokio::signal::ctrl_c().await;
    }
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let opts = match options(&cli) {
        Ok(o) => o,
        Err(e) => {
            eprintln!("swarm-sitl: {e}");
            return ExitCode::from(2);
        }
    };
    let rt = match tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
    {
        Ok(rt) => rt,
        Err(e) => {
            eprintln!("swarm-sitl: cannot start the runtime: {e}");
            return ExitCode::from(1);
        }
    };
    match rt.block_on(swarm_sitl::run(opts, shutdown_signal())) {
        Ok(s) => {
            let bad: u64 = s.counters.iter().map(|(_, c)| c.bad_total()).sum();
            let refused: u64 = s.counters.iter().map(|(_, c)| c.signing_refused()).sum();
            eprintln!(
                "swarm-sitl: done: {} vehicles, sim {:.2} s in wall {:.2} s, physics {:.1} Hz, cpu {:.2} s ({:.1}%), slipped {:.3} s, bad input {}, refused by signing {}",
                s.vehicles,
                s.sim_time_s,
                s.wall_s,
                s.physics_hz(),
                s.cpu_s,
                100.0 * s.cpu_s / s.wall_s.max(1e-9),
                s.slipped_s,
                bad,
                refused
            );
            ExitCode::SUCCESS
        }
        Err(e) => {
            eprintln!("swarm-sitl: {e}");
            ExitCode::from(1)
        }
    }
}
