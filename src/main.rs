//! `swarmctl`: command-line entry. A thin layer: parse, call the library, map errors to exit codes.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Context;
use clap::{Parser, Subcommand};

use swarmctl::sim;

#[derive(Parser)]
#[command(
    name = "swarmctl",
    version,
    about = "GGPLC offboard controller for a swarm of quadrotors over MAVLink"
)]
struct Cli {
    #[command(subcommand)]
    cmd: Cmd,
}

#[derive(Subcommand)]
enum Cmd {
    /// Fly a scenario in the ideal in-process simulator and write summary, time series and plots.
    Sim {
        /// Scenario file (configs/*.toml).
        config: PathBuf,
        /// Output folder.
        #[arg(long, default_value = "runs/sim")]
        out: PathBuf,
        /// Override the simulated duration (s).
        #[arg(long)]
        t_end: Option<f64>,
        /// Skip the PNG plots.
        #[arg(long)]
        no_plots: bool,
    },
    /// Monte Carlo validation of a flight: N seeded runs with random start offsets (and random
    /// starts where the config asks for them), in parallel; prints the distributions and writes
    /// sweep.json and histograms.
    Sweep {
        /// Scenario file (configs/*.toml).
        config: PathBuf,
        /// Number of runs (seeds 0..N-1).
        #[arg(long, default_value_t = 20)]
        seeds: usize,
        /// Uniform start offset per axis, in [-M, M] metres.
        #[arg(long, default_value_t = 0.0)]
        offset: f64,
        /// Output folder.
        #[arg(long, default_value = "runs/sweep")]
        out: PathBuf,
    },
}

fn main() -> ExitCode {
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env().unwrap_or_else(|_| "info".into()),
        )
        .with_writer(std::io::stderr)
        .init();
    match run(Cli::parse()) {
        Ok(code) => code,
        Err(e) => {
            eprintln!("swarmctl: error: {e:#}");
            ExitCode::from(2)
        }
    }
}

fn run(cli: Cli) -> anyhow::Result<ExitCode> {
    match cli.cmd {
        Cmd::Sim {
            config,
            out,
            t_end,
            no_plots,
        } => {
            let mut cfg = swarmctl::config::load(&config)?;
            if let Some(t) = t_end {
                cfg.t_end = t;
            }
            let scenario = sim::Scenario::from_config(&cfg)?;
            let leader_of = scenario.leader_of.clone();
            let rec = sim::run(scenario, sim::RunOptions { progress: true })?;
            let summary = rec.summary(&leader_of);
            std::fs::create_dir_all(&out).with_context(|| format!("creating {}", out.display()))?;
            sim::output::write_summary(&summary, &out.join("summary.json"))?;
            sim::output::write_timeseries(&rec, &out.join("timeseries.csv"))?;
            if !no_plots {
                sim::output::write_plots(&rec, &out)?;
            }
            println!("{}", sim::output::human(&summary));
            println!("outputs in {}", out.display());
            Ok(ExitCode::SUCCESS)
        }
        Cmd::Sweep {
            config,
            seeds,
            offset,
            out,
        } => {
            if !(offset.is_finite() && offset >= 0.0) {
                anyhow::bail!("--offset must be a finite number >= 0, got {offset}");
            }
            if seeds == 0 {
                anyhow::bail!("--seeds must be at least 1");
            }
            let cfg = swarmctl::config::load(&config)?;
            // Validate once up front so a bad config fails before N runs do.
            sim::Scenario::from_config(&cfg)?;
            eprintln!(
                "sweep: {seeds} runs of {} on {} threads",
                cfg.name,
                rayon::current_num_threads()
            );
            let report = sim::sweep::sweep(&cfg, sim::sweep::SweepOptions { seeds, offset });
            sim::sweep::write(&report, &out)?;
            print!("{}", sim::sweep::table(&report.summary));
            println!("outputs in {}", out.display());
            Ok(ExitCode::SUCCESS)
        }
    }
}
