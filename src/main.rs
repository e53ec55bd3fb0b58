//! `swarmctl`: command-line entry. A thin layer: parse, call the library, map errors to exit codes.

use std::net::SocketAddr;
use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Duration;

use anyhow::Context;
use clap::{Parser, Subcommand};

use swarmctl::{bench, record, service, show, sim, view};

#[derive(Parser)]
#[command(
    name = "swarmctl",
    version,
    about = "GGPLC offboard controller for a swarm of quadrotors over MAVLink"
)]
struct Cli {
    #[command(subcommand)]
    cmd: Cmd,
    #[command(flatten)]
    log: LogArgs,
}

/// The global output flags (any subcommand): how much is logged to stderr, and how.
#[derive(clap::Args)]
struct LogArgs {
    /// More log output: -v debug, -vv trace. RUST_LOG, when set, wins over -v and -q.
    #[arg(short, long, global = true, action = clap::ArgAction::Count)]
    verbose: u8,
    /// Less output: -q warnings and errors only, and no progress bars; -qq errors only.
    #[arg(short, long, global = true, action = clap::ArgAction::Count, conflicts_with = "verbose")]
    quiet: u8,
    /// Log lines on stderr as text, or as JSON objects, one per line.
    #[arg(long, global = true, value_enum, default_value_t = LogFormat::Text)]
    log_format: LogFormat,
}

#[derive(Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
enum LogFormat {
    Text,
    Json,
}

impl LogArgs {
    /// The level -v/-q ask for (info without either).
    fn level(&self) -> &'static str {
        match (self.verbose, self.quiet) {
            (0, 0) => "info",
            (1, _) => "debug",
            (_, 0) => "trace",
            (_, 1) => "warn",
            _ => "error",
        }
    }

    /// Start logging to stderr: RUST_LOG's filter when it is set and valid, else the level of
    /// -v/-q; text or JSON lines. `-q` also turns the progress bars off.
    fn init(&self) {
        swarmctl::progress::set_quiet(self.quiet > 0);
        let from_env = tracing_subscriber::EnvFilter::try_from_default_env().ok();
        let by_env = from_env.is_some();
        let filter = from_env.unwrap_or_else(|| self.level().into());
        let fmt = tracing_subscriber::fmt()
            .with_env_filter(filter)
            .with_writer(std::io::stderr);
        match self.log_format {
            LogFormat::Text => fmt.init(),
            LogFormat::Json => fmt.json().init(),
        }
        tracing::debug!(
            version = env!("CARGO_PKG_VERSION"),
            level = self.level(),
            rust_log = by_env,
            "logging to stderr"
        );
    }
}

#[derive(Subcommand)]
enum Cmd {
    /// Fly a scenario in the ideal in-process simulator and write summary, time series and plots;
    /// ends with a verdict (pass/fail and why) and exits 1 when the flight fails it.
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
        /// Rows written to the tables per simulated second (the summary always takes every
        /// tick); overrides `[sim] record_hz`. Default: every tick while that stays within 100,000 drone rows per simulated
        /// second (every tick for up to 1,000 drones at dt = 0.01 s), fewer ticks beyond
        /// (10 Hz for 10,000 drones at dt = 0.01 s).
        #[arg(long)]
        record_hz: Option<f64>,
    },
    /// Reproduce the paper's Table I (§IV-3) and beyond: control time per iteration vs N.
    Bench {
        /// Swarm sizes, comma separated.
        #[arg(
            long,
            value_delimiter = ',',
            default_value = "5,10,20,40,80,160,320,1000,3000,10000"
        )]
        n: Vec<usize>,
        /// Simulated duration per size (s); default: the config's (20 s).
        #[arg(long)]
        t_end: Option<f64>,
        /// Print one JSON object `{"rows": [...]}` instead of the table.
        #[arg(long)]
        json: bool,
        /// Seed of the random start positions.
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// The §IV-3 scenario (count, cube edge and seed are overridden);
        /// configs/table1-safe.toml is the same set-up in safe mode. A config without
        /// `[swarm] random_cube` is flown as written (its own vehicles and leaders), one row.
        /// Repeatable: every config's rows go into one table.
        #[arg(long, default_value = "configs/table1.toml")]
        config: Vec<PathBuf>,
        /// Save every size's snapshot (swarm at its peak active rows) there as n{N}.snap.
        #[arg(long)]
        snapshot_dir: Option<PathBuf>,
        /// Fly each size K times and keep each tick's least time (the flights are identical;
        /// the minimum strips the interference of other jobs on a shared machine).
        #[arg(long, default_value_t = 1, value_parser = clap::value_parser!(u32).range(1..=1000))]
        repeat: u32,
        /// Threads of the law's per-drone pass in paper mode, used from 2048 drones on (the
        /// flights are bit for bit those of one thread).
        #[arg(long, default_value_t = 1, value_parser = clap::value_parser!(u32).range(1..=256))]
        threads: u32,
        /// Internal: run one size in this process and print its JSON row (the parent spawns this).
        #[arg(long, hide = true)]
        single: Option<usize>,
    },
    /// Fly the configured swarm over MAVLink (PX4 offboard): take off, fly the leaders, land.
    Run {
        /// Service file (configs/*-sitl.toml or your own).
        config: PathBuf,
        /// Output folder for summary, time series, plots and the .tlog.
        #[arg(long, default_value = "runs/run")]
        out: PathBuf,
        /// Fly a QGroundControl .plan as a leader's path (repeatable): LEADER=FILE.
        #[arg(long = "plan", value_name = "LEADER=FILE")]
        plans: Vec<String>,
        /// Serve the live 3-D view at ADDR (default 127.0.0.1:8080; port 0 picks one, logged).
        #[arg(long, value_name = "ADDR", num_args = 0..=1, default_missing_value = swarmctl::view::DEFAULT_ADDR)]
        view: Option<SocketAddr>,
    },
    /// Start the bundled SITL on loopback and fly a mission against it over real UDP.
    Demo {
        /// Mission to fly.
        #[arg(long, default_value = "configs/swap8-sitl.toml")]
        config: PathBuf,
        /// Output folder.
        #[arg(long, default_value = "runs/demo")]
        out: PathBuf,
        /// Fly a QGroundControl .plan as a leader's path (repeatable): LEADER=FILE.
        #[arg(long = "plan", value_name = "LEADER=FILE")]
        plans: Vec<String>,
        /// swarm-sitl binary (default: $SWARM_SITL_BIN, else next to swarmctl).
        #[arg(long)]
        sitl: Option<PathBuf>,
        /// Extra arguments for swarm-sitl (repeatable), e.g. --sitl-arg=--stats --sitl-arg=5.
        #[arg(long = "sitl-arg", allow_hyphen_values = true)]
        sitl_args: Vec<String>,
        /// Serve the live 3-D view at ADDR (default 127.0.0.1:8080; port 0 picks one, logged).
        #[arg(long, value_name = "ADDR", num_args = 0..=1, default_missing_value = swarmctl::view::DEFAULT_ADDR)]
        view: Option<SocketAddr>,
    },
    /// Monte Carlo validation of a flight: N seeded runs with random start offsets (and random
    /// starts where the config asks for them), in parallel; prints the distributions and writes
    /// sweep.json and histograms. Every run gets a verdict; exits 1 when any run fails.
    Sweep {
        /// Scenario file (configs/*.toml).
        config: PathBuf,
        /// Number of runs (seeds 0..N-1).
        #[arg(long, default_value_t = 20)]
        seeds: usize,
        /// Uniform start offset per axis, in [-M, M] metres (seeded by the run's number). With
        /// 0 the runs differ only where the config draws random starts ([swarm] random_cube);
        /// otherwise they are all the same flight.
        #[arg(long, default_value_t = 0.3)]
        offset: f64,
        /// Output folder.
        #[arg(long, default_value = "runs/sweep")]
        out: PathBuf,
        /// Fly shard K of S only (1-based): the seeds (K-1)*N/S .. K*N/S - 1, each the run the
        /// whole sweep flies for it. `swarmctl sweep-merge` joins the S outputs.
        #[arg(long, value_name = "K/S", value_parser = parse_shard)]
        shard: Option<sim::shard::Shard>,
    },
    /// Join the outputs of `swarmctl sweep --shard K/S` (all S shards of one sweep) into the
    /// sweep.json and histograms the sweep flown in one piece writes; exits 1 when any run fails.
    SweepMerge {
        /// The shards' output folders (or their sweep.json), in any order.
        #[arg(required = true)]
        shards: Vec<PathBuf>,
        /// Output folder.
        #[arg(long, default_value = "runs/sweep")]
        out: PathBuf,
    },
    /// Write a drone-show transition config: N drones on a square grid, each with a waypoint
    /// leader of its own to a slot of the same grid `rise` m higher (safe mode, the model and
    /// gains of configs/sitl-swarm-100.toml, t_end = last arrival + 15 s).
    Show {
        #[command(flatten)]
        opts: show::ShowOptions,
        /// Config file to write (its stem is the scenario name).
        #[arg(long)]
        out: PathBuf,
    },
    /// Replay a finished run (the output folder of sim, run or demo) in the 3-D view, with a
    /// time slider; serves until Ctrl-C.
    View {
        /// The run's output folder (timeseries.csv, or drones.csv and swarm.csv).
        dir: PathBuf,
        /// Address to serve on (port 0 picks one, logged).
        #[arg(long, default_value = swarmctl::view::DEFAULT_ADDR)]
        addr: SocketAddr,
    },
}

/// `println!` / `print!` to stdout that hand a closed pipe (`swarmctl sim … | head`) back as an
/// error value instead of panicking.
macro_rules! outln {
    ($($t:tt)*) => {{
        use std::io::Write as _;
        writeln!(std::io::stdout(), $($t)*)?
    }};
}
macro_rules! out {
    ($($t:tt)*) => {{
        use std::io::Write as _;
        write!(std::io::stdout(), $($t)*)?
    }};
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    cli.log.init();
    match run(cli) {
        Ok(code) => code,
        // The reader of stdout went away (`| head`): stop quietly, as the usual tools do.
        Err(e)
            if e.chain().any(|c| {
                c.downcast_ref::<std::io::Error>()
                    .is_some_and(|io| io.kind() == std::io::ErrorKind::BrokenPipe)
            }) =>
        {
            ExitCode::SUCCESS
        }
        Err(e) if interrupted(&e) => {
            eprintln!("swarmctl: {}", report(&e));
            ExitCode::from(1)
        }
        Err(e) => {
            eprintln!("swarmctl: error: {}", report(&e));
            ExitCode::from(2)
        }
    }
}

/// The error and its causes joined by `: `, each said once: the library's errors already print
/// their source in their own message (`configs/x.toml: cannot read: No such file …`), which
/// `{:#}` would repeat.
fn report(e: &anyhow::Error) -> String {
    let mut out = String::new();
    for cause in e.chain() {
        let text = cause.to_string();
        if out.contains(&text) {
            continue;
        }
        if !out.is_empty() {
            out.push_str(": ");
        }
        out.push_str(&text);
    }
    out
}

fn run(cli: Cli) -> anyhow::Result<ExitCode> {
    match cli.cmd {
        Cmd::Sim {
            config,
            out,
            t_end,
            no_plots,
            record_hz,
        } => sim_cmd(&config, &out, t_end, no_plots, record_hz),
        Cmd::Bench {
            n,
            t_end,
            json,
            seed,
            config,
            snapshot_dir,
            repeat,
            threads,
            single,
        } => {
            let mut opts = bench::BenchOptions {
                config: config.first().cloned().unwrap_or_default(),
                sizes: n,
                t_end,
                seed,
                snapshot_dir,
                repeat: repeat as usize,
                threads: threads as usize,
            };
            if let Some(n) = single {
                let row = bench::run_single(&opts, n)?;
                outln!("{}", serde_json::to_string(&row)?);
                return Ok(ExitCode::SUCCESS);
            }
            let BenchRun {
                rows,
                sources,
                first: cfg,
            } = bench_configs(&mut opts, config)?;
            if json {
                outln!("{}", serde_json::to_string(&bench::BenchReport { rows })?);
            } else {
                if repeat > 1 {
                    outln!("each tick: the least of {repeat} identical flights");
                }
                let t = t_end.unwrap_or(cfg.t_end);
                let threads = threads as usize;
                out!(
                    "{}",
                    bench::table_threads(&rows, t, cfg.dt, &sources, threads)
                );
            }
            Ok(ExitCode::SUCCESS)
        }
        Cmd::Run {
            config,
            out,
            view,
            plans,
        } => {
            let cfg = service::plan::apply(swarmctl::config::load(&config)?, &plans)?;
            std::fs::create_dir_all(&out).with_context(|| format!("creating {}", out.display()))?;
            let rt = tokio::runtime::Runtime::new()?;
            let signals = install_signals(&rt)?;
            let (publisher, server) = start_view(&rt, view, &cfg)?;
            let report = rt.block_on(service::run::run(
                &cfg,
                service::run::RunOptions {
                    tlog: Some(out.join("flight.tlog")),
                    out: Some(out.clone()),
                    view: publisher,
                    ..Default::default()
                },
                signals.landing(),
            ));
            stop_view(&rt, server);
            let report = report?;
            print_outcomes(&report)?;
            outln!("{}", report.verdict.human());
            let summary = serde_json::to_string_pretty(&report.run_summary(&cfg.name))?;
            let path = out.join("run_summary.json");
            std::fs::write(&path, summary + "\n")
                .with_context(|| format!("writing {}", path.display()))?;
            outln!("outputs in {} (run_summary.json, summary.json, timeseries.csv, *.png, flight.tlog, gcs.tlog)", out.display());
            if let Some(e) = &report.output_error {
                anyhow::bail!("the flight ended, but its outputs are incomplete: {e}");
            }
            Ok(verdict_code(report.passed()))
        }
        Cmd::Demo {
            config,
            out,
            sitl,
            sitl_args,
            view,
            plans,
        } => {
            let cfg = service::plan::apply(swarmctl::config::load(&config)?, &plans)?;
            let bin = sitl.unwrap_or_else(service::demo::default_sitl_bin);
            let rt = tokio::runtime::Runtime::new()?;
            let signals = install_signals(&rt)?;
            let (publisher, server) = start_view(&rt, view, &cfg)?;
            let report = rt.block_on(service::demo::demo_viewed(
                cfg,
                &out,
                &bin,
                &sitl_args,
                publisher,
                signals.landing(),
            ));
            stop_view(&rt, server);
            let report = report?;
            out!("{}", service::demo::human(&report.summary));
            outln!("outputs in {} (summary.json, timeseries.csv, *.png, truth.csv, truth_summary.json, flight.tlog, gcs.tlog)", out.display());
            Ok(verdict_code(report.run.passed()))
        }
        Cmd::Sweep {
            config,
            seeds,
            offset,
            out,
            shard,
        } => sweep_cmd(&config, seeds, offset, &out, shard),
        Cmd::SweepMerge { shards, out } => {
            let report = sim::shard::merge(&shards)?;
            sim::sweep::write(&report, &out)?;
            out!("{}", sim::sweep::table(&report.summary));
            outln!(
                "merged {} shards; outputs in {}",
                shards.len(),
                out.display()
            );
            Ok(verdict_code(report.summary.verdict.passed()))
        }
        Cmd::Show { opts, out } => {
            show::write(&opts, &out)?;
            outln!("wrote {} ({} drones)", out.display(), opts.n);
            Ok(ExitCode::SUCCESS)
        }
        Cmd::View { dir, addr } => view_cmd(&dir, addr),
    }
}

/// `--view ADDR` of `run` and `demo`: the live view's server, and the publisher the run loop
/// fills (the server stops when the run drops it).
fn start_view(
    rt: &tokio::runtime::Runtime,
    addr: Option<SocketAddr>,
    cfg: &swarmctl::config::Config,
) -> anyhow::Result<(Option<view::Publisher>, Option<view::Server>)> {
    let Some(addr) = addr else {
        return Ok((None, None));
    };
    let (publisher, source) = view::Publisher::new(service::run::view_meta(cfg));
    let server = rt.block_on(view::Server::start(addr, source, std::future::pending()))?;
    Ok((Some(publisher), Some(server)))
}

/// Wait (briefly) for the live view's server to close its pages once the run is over.
fn stop_view(rt: &tokio::runtime::Runtime, server: Option<view::Server>) {
    if let Some(s) = server {
        let _ = rt.block_on(async { tokio::time::timeout(Duration::from_secs(2), s.join()).await });
    }
}

/// `swarmctl view DIR`: replay a finished run until Ctrl-C.
fn view_cmd(dir: &std::path::Path, addr: SocketAddr) -> anyhow::Result<ExitCode> {
    let started = std::time::Instant::now();
    let replay = view::Replay::read(dir)?;
    let range = replay.meta.replay.unwrap_or_default();
    eprintln!(
        "view: {} vehicles, {} frames from t = {:.2} to {:.2} s, read in {:.1} s",
        replay.n(),
        range.frames,
        range.t0,
        range.t1,
        started.elapsed().as_secs_f64()
    );
    let rt = tokio::runtime::Runtime::new()?;
    rt.block_on(async {
        let stop = async {
            let _ = tokio::signal::ctrl_c().await;
        };
        let source = view::Source::Replay(std::sync::Arc::new(replay));
        view::Server::start(addr, source, stop).await?.join().await;
        anyhow::Ok(())
    })?;
    Ok(ExitCode::SUCCESS)
}

/// `--shard K/S` for clap.
fn parse_shard(s: &str) -> Result<sim::shard::Shard, sim::shard::ShardError> {
    sim::shard::Shard::parse(s)
}

/// `swarmctl sweep`: fly the seeds (of the shard, if given) and write `sweep.json` with its
/// provenance and the histograms.
fn sweep_cmd(
    config: &std::path::Path,
    seeds: usize,
    offset: f64,
    out: &std::path::Path,
    shard: Option<sim::shard::Shard>,
) -> anyhow::Result<ExitCode> {
    if !(offset.is_finite() && offset >= 0.0) {
        anyhow::bail!("--offset must be a finite number >= 0, got {offset}");
    }
    if seeds == 0 {
        anyhow::bail!("--seeds must be at least 1");
    }
    let range = match shard {
        Some(s) => s.seeds(seeds)?,
        None => 0..seeds as u64,
    };
    let cfg = swarmctl::config::load(config)?;
    let config_bytes =
        std::fs::read(config).with_context(|| format!("{}: cannot read", config.display()))?;
    // Validate once up front so a bad config fails before N runs do.
    record::Scenario::from_config(&cfg)?;
    let safety = service::settings::safety_of(&cfg)?;
    if offset == 0.0 && cfg.raw.swarm.is_none() && seeds > 1 {
        eprintln!(
            "sweep: warning: --offset 0 and no [swarm] random_cube in {}: all {seeds} \
             runs are the same flight",
            config.display()
        );
    }
    let of_shard = shard.map_or(String::new(), |s| {
        format!(
            " (shard {}/{}: seeds {}..{})",
            s.index,
            s.count,
            range.start,
            range.end - 1
        )
    });
    eprintln!(
        "sweep: {} runs of {}{of_shard} on {} threads",
        range.end - range.start,
        cfg.name,
        rayon::current_num_threads()
    );
    let opts = sim::sweep::SweepOptions {
        seeds,
        offset,
        safety_distance_m: safety.safety_distance_m,
    };
    let provenance = sim::shard::Provenance {
        swarmctl_version: env!("CARGO_PKG_VERSION").to_string(),
        swarmctl_sha256: std::env::current_exe()
            .and_then(std::fs::read)
            .ok()
            .map(|b| sim::shard::sha256_hex(&b)),
        config_sha256: sim::shard::sha256_hex(&config_bytes),
        seeds_total: seeds,
        offset_m: offset,
        seed_start: range.start,
        seed_end: range.end,
        shard,
        merged_shards: 0,
    };
    let mut report = sim::sweep::sweep_seeds(&cfg, range, opts);
    report.provenance = Some(provenance);
    sim::sweep::write(&report, out)?;
    out!("{}", sim::sweep::table(&report.summary));
    outln!("outputs in {}", out.display());
    Ok(verdict_code(report.summary.verdict.passed()))
}

/// `swarmctl sim`: fly the ideal plant, streaming the tables to `out`.
fn sim_cmd(
    config: &std::path::Path,
    out: &std::path::Path,
    t_end: Option<f64>,
    no_plots: bool,
    record_hz: Option<f64>,
) -> anyhow::Result<ExitCode> {
    let mut cfg = swarmctl::config::load(config)?;
    if let Some(t) = t_end {
        cfg.t_end = t;
    }
    let scenario = record::Scenario::from_config(&cfg)?;
    let record_every = match record_hz.or(cfg.raw.sim.record_hz) {
        Some(hz) => record::stream::record_every_for_hz(hz, scenario.dt)?,
        None => record::stream::default_record_every(scenario.n(), scenario.dt),
    };
    let stream = record::stream::StreamOptions {
        record_every,
        plots: !no_plots,
    };
    let safety = service::settings::safety_of(&cfg)?;
    let limits = record::Limits::new(&cfg, &scenario, safety.safety_distance_m);
    let opts = sim::RunOptions { progress: true };
    let summary = sim::fly(scenario, out, stream, opts, Some(limits))?;
    outln!("{}", record::output::human(&summary));
    let passed = summary.verdict.as_ref().is_none_or(|v| v.passed());
    if let Some(v) = &summary.verdict {
        outln!("{}", v.human());
    }
    outln!("outputs in {}", out.display());
    Ok(verdict_code(passed))
}

/// Exit code of a judged flight: 0 on pass, 1 on fail.
fn verdict_code(passed: bool) -> ExitCode {
    if passed {
        ExitCode::SUCCESS
    } else {
        ExitCode::from(1)
    }
}

/// What `swarmctl bench` flew: every config's rows, the configs' sources and modes for the
/// table, and the first config (its `t_end` and `dt` head the table).
struct BenchRun {
    rows: Vec<bench::BenchRow>,
    sources: Vec<(PathBuf, String)>,
    first: swarmctl::config::Config,
}

/// `swarmctl bench` over its configs, each size in a child process.
fn bench_configs(
    opts: &mut bench::BenchOptions,
    configs: Vec<PathBuf>,
) -> anyhow::Result<BenchRun> {
    let exe = std::env::current_exe().context("locating the swarmctl binary")?;
    let (mut rows, mut sources) = (Vec::new(), Vec::new());
    let mut first: Option<swarmctl::config::Config> = None;
    for file in configs {
        let cfg = swarmctl::config::load(&file)?;
        sources.push((file.clone(), bench::mode_label(&cfg)?));
        opts.config = file;
        rows.extend(bench::run_all(&exe, opts, |r| {
            eprintln!(
                "  N = {:>5}: control {:.2} µs mean, step {:.1} µs, {:.1} MB",
                r.n, r.control_us_mean, r.step_us_mean, r.peak_rss_mb
            )
        })?);
        first.get_or_insert(cfg);
    }
    let Some(cfg) = first else {
        anyhow::bail!("--config: no config given");
    };
    Ok(BenchRun {
        rows,
        sources,
        first: cfg,
    })
}

/// SIGINT, SIGTERM and SIGHUP land the swarm; a second one exits at once ([`service::signals`]).
fn install_signals(rt: &tokio::runtime::Runtime) -> anyhow::Result<service::signals::Signals> {
    let _in_runtime = rt.enter();
    service::signals::Signals::install().context("installing the signal handlers")
}

/// A start-up ended by an operator signal: the mission did not complete (exit 1), no error.
fn interrupted(e: &anyhow::Error) -> bool {
    use service::{demo::DemoError, run::ServiceError};
    e.chain().any(|c| {
        matches!(
            c.downcast_ref::<ServiceError>(),
            Some(ServiceError::Interrupted)
        ) || matches!(
            c.downcast_ref::<DemoError>(),
            Some(DemoError::Service(ServiceError::Interrupted))
        )
    })
}

fn print_outcomes(r: &service::run::RunReport) -> anyhow::Result<()> {
    outln!(
        "control loop: {} ticks, {} missed deadlines, p50 {:.0} µs, p99 {:.0} µs{}",
        r.ticks,
        r.missed_ticks,
        r.loop_us_p50,
        r.loop_us_p99,
        if r.interrupted { " (interrupted)" } else { "" }
    );
    for o in &r.outcomes {
        outln!(
            "  {}: landed {}, disarmed {}{}{}",
            o.label(),
            o.landed,
            o.disarmed,
            o.flags(),
            if o.events.is_empty() {
                String::new()
            } else {
                format!(" [{}]", o.events.join("; "))
            }
        );
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_cause_the_message_already_holds_is_said_once() {
        let missing = std::path::Path::new("/nonexistent/swarmctl-test.toml");
        let e = anyhow::Error::new(swarmctl::config::load(missing).unwrap_err());
        let io = std::fs::read_to_string(missing).unwrap_err().to_string();
        let text = report(&e);
        assert!(
            text.starts_with("/nonexistent/swarmctl-test.toml: cannot read: "),
            "{text}"
        );
        assert_eq!(text.matches(&io).count(), 1, "{text}");
        // A context that does not repeat its cause keeps it.
        let e = anyhow::Error::msg("no such vehicle").context("vehicle 3");
        assert_eq!(report(&e), "vehicle 3: no such vehicle");
    }
}
