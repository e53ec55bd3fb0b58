//! `swarmctl demo`: the whole loop on one machine. Starts swarm-sitl as a child process on
//! loopback ports it picks, flies the configured mission over real UDP with [`super::run`], then
//! judges the flight from the SITL's ground truth and writes everything into one folder.

use std::collections::BTreeMap;
use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::process::Stdio;
use std::time::Duration;

use serde::Serialize;
use tokio::io::{AsyncBufReadExt, BufReader};
use tokio::process::{Child, Command};

use super::run::{run, RunOptions, RunReport, ServiceError};
use super::{signals, truth};
use crate::config::{Config, Endpoint};

#[derive(Debug, thiserror::Error)]
pub enum DemoError {
    #[error("cannot start swarm-sitl `{bin}`: {source} (build it with `cargo build --release --workspace`, or pass --sitl PATH)")]
    Spawn {
        bin: PathBuf,
        source: std::io::Error,
    },
    #[error("swarm-sitl did not report its ports within {0:?}: {1}")]
    NotReady(Duration, String),
    #[error("swarm-sitl reported no port for vehicle `{0}` (sysid {1})")]
    MissingVehicle(String, u8),
    #[error(transparent)]
    Service(#[from] ServiceError),
    #[error("{0}")]
    Output(String),
}

/// Where the SITL binary is: `--sitl`, else `$SWARM_SITL_BIN`, else next to this executable.
pub fn default_sitl_bin() -> PathBuf {
    if let Some(p) = std::env::var_os("SWARM_SITL_BIN") {
        return PathBuf::from(p);
    }
    std::env::current_exe()
        .ok()
        .map(|p| p.with_file_name("swarm-sitl"))
        .unwrap_or_else(|| PathBuf::from("swarm-sitl"))
}

/// A running swarm-sitl child with its vehicles' addresses.
///
/// The child never outlives swarmctl:
/// * dropping this (any return or unwinding panic) kills it (`kill_on_drop`);
/// * a second operator signal, which exits at once, SIGKILLs it first ([`signals`]);
/// * on Linux it also gets SIGKILL from the kernel when swarmctl dies in any way, even by SIGKILL
///   or an aborting panic (`PR_SET_PDEATHSIG`), and it runs in a process group of its own, so a
///   Ctrl-C typed in the terminal reaches only swarmctl, which lands the swarm before it stops
///   the SITL. Elsewhere the child stays in swarmctl's process group (a terminal Ctrl-C reaches
///   both) and a SIGKILL of swarmctl leaves it running.
pub struct SitlProcess {
    child: Child,
    _guard: Option<signals::ChildGuard>,
    /// Each vehicle's (sysid, address), in the order of the config (sysids repeat across
    /// networks).
    pub addrs: Vec<(u8, SocketAddr)>,
}

impl SitlProcess {
    /// Start `bin --config FILE --any-port [--truth FILE] [extra...]` and wait for its READY lines.
    pub async fn start(
        bin: &Path,
        config: &Path,
        truth: Option<&Path>,
        extra: &[String],
        log: &Path,
    ) -> Result<SitlProcess, DemoError> {
        let mut cmd = Command::new(bin);
        cmd.arg("--config").arg(config).arg("--any-port");
        if let Some(t) = truth {
            cmd.arg("--truth").arg(t);
        }
        cmd.args(extra);
        let log_file = std::fs::File::create(log)
            .map_err(|e| DemoError::Output(format!("{}: {e}", log.display())))?;
        cmd.stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(Stdio::from(log_file))
            .kill_on_drop(true);
        tie_to_parent(&mut cmd);
        let mut child = cmd.spawn().map_err(|source| DemoError::Spawn {
            bin: bin.to_path_buf(),
            source,
        })?;
        let guard = child.id().map(signals::watch_child);
        let stdout = child
            .stdout
            .take()
            .ok_or_else(|| DemoError::NotReady(Duration::ZERO, "no stdout".into()))?;
        let mut lines = BufReader::new(stdout).lines();
        let mut addrs = Vec::new();
        let wait = Duration::from_secs(30);
        let ready = tokio::time::timeout(wait, async {
            while let Ok(Some(line)) = lines.next_line().await {
                let line = line.trim().to_string();
                if line == "READY all" {
                    return Ok(());
                }
                if let Some(rest) = line.strip_prefix("READY ") {
                    let mut sysid = None;
                    let mut addr = None;
                    for kv in rest.split_whitespace() {
                        match kv.split_once('=') {
                            Some(("sysid", v)) => sysid = v.parse::<u8>().ok(),
                            Some(("addr", v)) => addr = v.parse::<SocketAddr>().ok(),
                            _ => {}
                        }
                    }
                    if let (Some(s), Some(a)) = (sysid, addr) {
                        addrs.push((s, a));
                    }
                }
            }
            Err("swarm-sitl exited before READY all (see its log)".to_string())
        })
        .await;
        match ready {
            Ok(Ok(())) => {}
            Ok(Err(m)) => return Err(DemoError::NotReady(wait, format!("{m}: {}", log.display()))),
            Err(_) => {
                return Err(DemoError::NotReady(
                    wait,
                    format!("timed out; log in {}", log.display()),
                ))
            }
        }
        // Keep draining stdout so the child never blocks on a full pipe.
        tokio::spawn(async move { while let Ok(Some(_)) = lines.next_line().await {} });
        Ok(SitlProcess {
            child,
            addrs,
            _guard: guard,
        })
    }

    /// Point every vehicle of `cfg` at the SITL's port for it (the SITL reports them in config
    /// order).
    pub fn wire(&self, cfg: &mut Config) -> Result<(), DemoError> {
        for (k, v) in cfg.vehicles.iter_mut().enumerate() {
            let a = match self.addrs.get(k) {
                Some(&(sysid, a)) if sysid == v.sysid => a,
                _ => return Err(DemoError::MissingVehicle(v.name.clone(), v.sysid)),
            };
            v.endpoint = Some(Endpoint::UdpOut(a));
        }
        Ok(())
    }

    /// Ask the child to stop (SIGINT, so it flushes its truth file), then wait for it (bounded).
    pub async fn stop(mut self) {
        if let Some(pid) = self.child.id() {
            let _ = Command::new("kill")
                .arg("-INT")
                .arg(pid.to_string())
                .status()
                .await;
        }
        if tokio::time::timeout(Duration::from_secs(10), self.child.wait())
            .await
            .is_err()
        {
            let _ = self.child.kill().await;
        }
    }

    pub fn pid(&self) -> Option<u32> {
        self.child.id()
    }
}

/// Linux: the child gets SIGKILL when the thread that spawned it ends (the whole process ending
/// included), and leads a process group of its own. The spawning thread is the one polling
/// [`SitlProcess::start`]: `swarmctl demo` polls it on the main thread, which lives as long as
/// the process.
#[cfg(target_os = "linux")]
fn tie_to_parent(cmd: &mut Command) {
    let parent = std::process::id();
    cmd.process_group(0);
    // SAFETY: the closure runs in the forked child before exec and calls only async-signal-safe
    // system calls (prctl, getppid); it allocates nothing.
    unsafe {
        cmd.pre_exec(move || {
            if libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGKILL) != 0 {
                return Err(std::io::Error::last_os_error());
            }
            // The parent may have died between fork and prctl: then nobody would send the signal.
            if u32::try_from(libc::getppid()).ok() != Some(parent) {
                return Err(std::io::Error::from_raw_os_error(libc::ESRCH));
            }
            Ok(())
        });
    }
}

#[cfg(not(target_os = "linux"))]
fn tie_to_parent(_cmd: &mut Command) {}

/// The demo's verdict, from the telemetry and from the SITL's ground truth.
#[derive(Debug, Clone, Serialize)]
pub struct DemoSummary {
    pub scenario: String,
    pub success: bool,
    pub interrupted: bool,
    pub truth: truth::TruthSummary,
    /// Closest approach of the same flight in the ideal in-process simulator, from the
    /// configured start points.
    pub sim_min_pair_distance_m: Option<f64>,
    /// ... and from the positions the vehicles actually had when the leaders started.
    pub sim_from_actual_start_min_pair_distance_m: Option<f64>,
    /// Per vehicle (by the config's name): the closest the true track came to its goal (m).
    pub truth_goal_error_m: BTreeMap<String, f64>,
    pub ticks: u64,
    pub missed_ticks: u64,
    pub loop_us_p50: f64,
    pub loop_us_p99: f64,
    pub outcomes: Vec<super::run::VehicleOutcome>,
    /// The run's verdict (telemetry and outcomes), which decides the exit code.
    pub verdict: crate::record::Verdict,
}

/// Everything `demo` did.
pub struct DemoReport {
    pub run: RunReport,
    pub summary: DemoSummary,
}

/// Fly `cfg` against a swarm-sitl child; all outputs go to `out`.
pub async fn demo(
    cfg: Config,
    out: &Path,
    sitl_bin: &Path,
    sitl_extra: &[String],
    interrupt: impl std::future::Future<Output = ()> + Send + 'static,
) -> Result<DemoReport, DemoError> {
    demo_viewed(cfg, out, sitl_bin, sitl_extra, None, interrupt).await
}

/// [`demo`], the flight published to the operator view ([`crate::view`]) through `view`.
pub async fn demo_viewed(
    mut cfg: Config,
    out: &Path,
    sitl_bin: &Path,
    sitl_extra: &[String],
    view: Option<crate::view::Publisher>,
    interrupt: impl std::future::Future<Output = ()> + Send + 'static,
) -> Result<DemoReport, DemoError> {
    std::fs::create_dir_all(out)
        .map_err(|e| DemoError::Output(format!("{}: {e}", out.display())))?;
    let truth_path = out.join("truth.csv");
    let sitl = SitlProcess::start(
        sitl_bin,
        &cfg.file,
        Some(&truth_path),
        sitl_extra,
        &out.join("sitl.log"),
    )
    .await?;
    sitl.wire(&mut cfg)?;
    let report = run(
        &cfg,
        RunOptions {
            tlog: Some(out.join("flight.tlog")),
            out: Some(out.to_path_buf()),
            view,
            ..RunOptions::default()
        },
        interrupt,
    )
    .await;
    sitl.stop().await;
    let report = report?;

    // The same mission in the ideal simulator, for comparison: from the configured start points,
    // and from where the vehicles really were when the leaders started.
    let sim_min = ideal_closest(&cfg, None);
    let actual_start = report.mission_start.clone();
    let sim_actual = actual_start.and_then(|p| ideal_closest(&cfg, Some(&p)));

    let tracks = truth::read(&truth_path).map_err(|e| DemoError::Output(e.to_string()))?;
    let min_h = cfg
        .vehicles
        .iter()
        .map(|v| v.spawn[2])
        .fold(f64::NEG_INFINITY, f64::max)
        + 0.5;
    let names: BTreeMap<u8, String> = cfg
        .vehicles
        .iter()
        .map(|v| (v.sysid, v.name.clone()))
        .collect();
    let ts = truth::summarize(&tracks, min_h, &names);
    let mut goal_err = BTreeMap::new();
    for v in &cfg.vehicles {
        if let (Some(tr), Ok(l)) = (
            tracks.get(&v.sysid),
            crate::leader::Leader::from_config(&cfg.leaders[v.leader]),
        ) {
            let goal = l.eval(1e9).p[0];
            let e = tr
                .iter()
                .map(|(_, p)| (p - goal).norm())
                .fold(f64::INFINITY, f64::min);
            goal_err.insert(v.name.clone(), e);
        }
    }
    let summary = DemoSummary {
        scenario: cfg.name.clone(),
        success: report.success(),
        interrupted: report.interrupted,
        truth: ts,
        sim_min_pair_distance_m: sim_min,
        sim_from_actual_start_min_pair_distance_m: sim_actual,
        truth_goal_error_m: goal_err,
        ticks: report.ticks,
        missed_ticks: report.missed_ticks,
        loop_us_p50: report.loop_us_p50,
        loop_us_p99: report.loop_us_p99,
        outcomes: report.outcomes.clone(),
        verdict: report.verdict.clone(),
    };
    write_outputs(&report, &summary, &tracks, &names, out)?;
    if let Some(e) = &report.output_error {
        return Err(DemoError::Output(format!(
            "the flight ended, but its outputs are incomplete: {e}"
        )));
    }
    Ok(DemoReport {
        run: report,
        summary,
    })
}

/// Closest approach of `cfg`'s flight in the ideal simulator, from `start` (ENU) if given.
fn ideal_closest(cfg: &Config, start: Option<&Vec<[f64; 3]>>) -> Option<f64> {
    let mut sc = crate::record::Scenario::from_config(cfg).ok()?;
    if let Some(p) = start {
        for (s, q) in sc.initial.iter_mut().zip(p) {
            s.p = nalgebra::Vector3::from(*q);
        }
    }
    let lo = sc.leader_of.clone();
    crate::sim::run(sc, crate::sim::RunOptions::default())
        .ok()?
        .summary(&lo)
        .min_pair_distance_m
}

/// summary.json, timeseries.csv, plots (from telemetry); truth_summary.json and
/// truth_trajectories.png (from the ground truth).
pub fn write_outputs(
    report: &RunReport,
    summary: &DemoSummary,
    tracks: &BTreeMap<u8, truth::Track>,
    names: &BTreeMap<u8, String>,
    out: &Path,
) -> Result<(), DemoError> {
    let e = |x: String| DemoError::Output(x);
    if report.summary.is_none() && !report.recorder.samples.is_empty() {
        let s = report.recorder.summary(&report.leader_of);
        crate::record::output::write_all(&report.recorder, &s, out)
            .map_err(|x| e(x.to_string()))?;
    }
    let text = serde_json::to_string_pretty(summary).map_err(|x| e(x.to_string()))?;
    std::fs::write(out.join("truth_summary.json"), text + "\n").map_err(|x| e(x.to_string()))?;
    let drones: Vec<Vec<[f64; 3]>> = tracks
        .values()
        .map(|tr| tr.iter().map(|(_, p)| [p.x, p.y, p.z]).collect())
        .collect();
    let labels: Vec<String> = tracks.keys().map(|&k| truth::name_of(names, k)).collect();
    crate::record::plot::trajectories_png(
        &out.join("truth_trajectories.png"),
        &format!("{}: ground truth", summary.scenario),
        &drones,
        &labels,
        &[],
    )
    .map_err(|x| e(x.to_string()))?;
    Ok(())
}

/// The one-screen summary.
pub fn human(s: &DemoSummary) -> String {
    let f = |o: Option<f64>| o.map_or("n/a".to_string(), |v| format!("{v:.2} m"));
    let mut out = format!(
        "{}: {}\n  closest approach (ground truth) {}   (ideal simulator {}; from the actual start {})\n  control loop: {} ticks, {} missed, p50 {:.0} µs, p99 {:.0} µs\n",
        s.scenario,
        if s.success { "mission completed, every vehicle landed and disarmed" } else { "MISSION INCOMPLETE" },
        f(s.truth.min_pair_distance_m),
        f(s.sim_min_pair_distance_m),
        f(s.sim_from_actual_start_min_pair_distance_m),
        s.ticks,
        s.missed_ticks,
        s.loop_us_p50,
        s.loop_us_p99,
    );
    for o in &s.outcomes {
        let goal = s
            .truth_goal_error_m
            .get(&o.name)
            .map_or("n/a".into(), |e| format!("{:.3} m", e));
        out.push_str(&format!(
            "  {:<10} sysid {:>3}: closest to goal {goal}, landed {}, disarmed {}{}\n",
            o.name,
            o.sysid,
            o.landed,
            o.disarmed,
            o.flags()
        ));
    }
    out.push_str(&s.verdict.human());
    out.push('\n');
    out
}
