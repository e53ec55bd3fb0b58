//! `swarmctl run`: the fixed-rate control loop over every vehicle link.
//!
//! Design (after tokio's mini-redis): one [`LinkHandle`] per vehicle owns its socket and tasks and
//! publishes the latest ENU/FLU snapshot. The loop's tick (`Control::tick`, in `tick.rs`) is a
//! plain function: it reads those snapshots, the command tasks' events and the GCS requests,
//! runs the law for every vehicle under control and returns `Action`s; being synchronous, it
//! cannot wait on a vehicle. The driver here hands each link its newest setpoint (latest wins),
//! spawns the commands that wait for an ACK (mode, arm, land, disarm) as tasks that report back
//! over a bounded channel, and queues the GCS messages. The GCS requests (`commands.rs`) and the
//! phase machine (`phases.rs`) are transitions of the state, unit tested in `tests.rs`.
//!
//! Shutdown: the interrupt is a future passed in (SIGINT, SIGTERM or SIGHUP in the binary, see
//! [`super::signals`]); it makes the swarm land.
//! When the flight is over (or on any early return) a `Shutdown` broadcast stops every link
//! task, after the disarm sweeps still running have finished.

mod actions;
mod commands;
mod phases;
mod plan;
mod record;
mod report;
mod startup;
mod state;
#[cfg(test)]
mod tests;
mod tick;
mod timing;
mod view;

pub use report::{RunReport, RunSummary, VehicleOutcome};
pub use view::view_meta;

use std::future::Future;
use std::path::PathBuf;
use std::time::Duration;

use tokio::sync::{mpsc, watch};
use tokio::task::JoinHandle;
use tokio::time::{Instant, MissedTickBehavior};
use tracing::warn;

use actions::{Action, Event, From, Telemetry};
use startup::{patiently, Patience};
use state::{Control, Flow, Status};
use tick::TickInput;

use super::gcs::{self, GcsLink};
use super::settings::ServiceSettings;
use crate::config::{Config, ConfigError};
use crate::link::{self, tlog, LinkError, LinkHandle, LinkSettings, Tlog, VehicleTarget};

#[derive(Debug, thiserror::Error)]
pub enum ServiceError {
    #[error(transparent)]
    Config(#[from] ConfigError),
    #[error("{0}")]
    Link(#[from] LinkError),
    #[error("{} vehicle(s) did not answer; nothing was armed:\n  {}", .0.len(), .0.iter().map(|e| e.to_string()).collect::<Vec<_>>().join("\n  "))]
    NoHeartbeat(Vec<LinkError>),
    #[error(
        "vehicle `{vehicle}` [{network}/sysid {sysid}]: no position/attitude telemetry within {timeout:?}"
    )]
    NoTelemetry {
        vehicle: String,
        network: String,
        sysid: u8,
        timeout: Duration,
    },
    #[error("interrupted during start-up, before anything was armed")]
    Interrupted,
    #[error("bring-up failed, the swarm did not take off: {0}")]
    BringUp(String),
    #[error("leader `{0}`: {1}")]
    Leader(String, String),
    #[error(transparent)]
    Gcs(#[from] gcs::GcsError),
    #[error("outputs: {0}")]
    Output(String),
    #[error("tlog {path}: {source}")]
    Tlog {
        path: PathBuf,
        source: std::io::Error,
    },
}

/// Options of one run.
#[derive(Debug, Clone)]
pub struct RunOptions {
    /// Record every MAVLink packet to this `.tlog` (one per network, [`tlog::network_path`]),
    /// and the GCS link's traffic to `gcs.tlog` beside it ([`tlog::gcs_path`]).
    pub tlog: Option<PathBuf>,
    /// Recording rate of the time series (Hz).
    pub record_hz: f64,
    /// Stream the time series, `summary.json` and the plots into this folder as the flight
    /// goes (memory stays bounded however long it flies). Without it every sample is kept in
    /// [`RunReport::recorder`].
    pub out: Option<PathBuf>,
    /// Publish snapshots for the operator view ([`crate::view`]); the view's server stops
    /// when the run (which holds the publisher) is over.
    pub view: Option<crate::view::Publisher>,
}

impl Default for RunOptions {
    fn default() -> Self {
        RunOptions {
            tlog: None,
            record_hz: 50.0,
            out: None,
            view: None,
        }
    }
}

/// The broadcast that stops every link task (they hold its receivers): sent by
/// [`Shutdown::trigger`], and when dropped, so an early return stops the links too.
struct Shutdown(watch::Sender<bool>);

impl Shutdown {
    fn new() -> Shutdown {
        Shutdown(watch::channel(false).0)
    }

    fn subscribe(&self) -> watch::Receiver<bool> {
        self.0.subscribe()
    }

    fn trigger(&self) {
        self.0.send_replace(true);
    }
}

impl Drop for Shutdown {
    fn drop(&mut self) {
        self.trigger();
    }
}

/// Fly the configured swarm. `interrupt` resolving (an operator signal in the binary) lands
/// every flying vehicle; before the links are up it ends the start-up with
/// [`ServiceError::Interrupted`] (nothing is armed by then).
pub async fn run(
    cfg: &Config,
    opts: RunOptions,
    interrupt: impl Future<Output = ()> + Send,
) -> Result<RunReport, ServiceError> {
    tokio::pin!(interrupt);
    let settings = ServiceSettings::from_config(cfg)?;
    let tlogs = match &opts.tlog {
        Some(p) => open_tlogs(cfg, p)?,
        None => Vec::new(),
    };
    let shutdown = Shutdown::new();
    // Raw vehicle frames for the GCS forwarder (bounded: a slow GCS loses frames, not the loop).
    let (tap_tx, tap_rx) = match settings.gcs.enabled {
        true => {
            let (tx, rx) = mpsc::channel::<Vec<u8>>(1024 + 64 * cfg.vehicles.len());
            (Some(tx), Some(rx))
        }
        false => (None, None),
    };
    let links = spawn_links(cfg, &settings, tap_tx, &tlogs, &shutdown)?;
    // The GCS face: up before the vehicles answer, so a GCS sees swarmctl during start-up.
    // The GCS link's own tlog beside the vehicles' ([`tlog::gcs_path`]).
    let gcs_tlog = match (&opts.tlog, settings.gcs.enabled) {
        (Some(p), true) => {
            let p = tlog::gcs_path(p);
            Some(Tlog::create(&p).map_err(|source| ServiceError::Tlog { path: p, source })?)
        }
        _ => None,
    };
    let mut gcs_link = match settings.gcs.enabled {
        true => Some(spawn_gcs(cfg, &settings, &links, tap_rx, gcs_tlog.clone())?),
        false => None,
    };
    let first_p = tokio::select! {
        r = startup::bring_links_up(cfg, &links, &settings) => r?,
        _ = &mut interrupt => return Err(ServiceError::Interrupted),
    };
    let mut ctl = Control::new(cfg, settings, opts.record_hz, opts.out.as_deref(), &first_p)?;
    drive(
        &mut ctl,
        &links,
        &mut gcs_link,
        opts.view.as_ref(),
        interrupt,
    )
    .await?;

    // Down: let the last acks out, stop the links and flush the log.
    if let Some(g) = gcs_link.take() {
        g.close().await;
    }
    shutdown.trigger();
    for l in &links {
        l.join().await;
    }
    for t in tlogs.iter().map(|(_, t)| t).chain(&gcs_tlog) {
        if let Err(e) = t.close().await {
            warn!("tlog {}: {e}", t.path().display());
        }
    }
    Ok(report(ctl))
}

fn spawn_links(
    cfg: &Config,
    settings: &ServiceSettings,
    tap: Option<mpsc::Sender<Vec<u8>>>,
    tlogs: &[(String, Tlog)],
    shutdown: &Shutdown,
) -> Result<Vec<LinkHandle>, ServiceError> {
    let link_settings = LinkSettings {
        tap,
        own_sysid: settings.link.own_sysid,
        own_compid: settings.link.own_compid,
        heartbeat_timeout: settings.link.heartbeat_timeout(),
        link_loss_timeout: Duration::from_secs_f64(settings.safety.link_loss_timeout_s),
        telemetry_hz: settings.link.telemetry_hz as f32,
        signing: settings.link.signing_key.clone(),
        ..LinkSettings::default()
    };
    let mut links = Vec::with_capacity(cfg.vehicles.len());
    for v in &cfg.vehicles {
        let endpoint = v
            .endpoint
            .clone()
            .expect("validated by ServiceSettings::from_config");
        let target = VehicleTarget {
            name: v.name.clone(),
            sysid: v.sysid,
            endpoint,
        };
        let tlog = tlogs.iter().find(|(n, _)| *n == v.network).map(|(_, t)| t);
        // The vehicle's own key, if it has one, replaces `[link]`'s for its link.
        let mut own = link_settings.clone();
        if let Some(k) = &v.signing_key {
            own.signing = Some(k.clone());
        }
        own.autopilot = v.autopilot;
        let l = link::spawn(target, own, tlog.cloned(), shutdown.subscribe())?;
        links.push(l);
    }
    Ok(links)
}

/// One `.tlog` per MAVLink network (a tlog is one sysid space): the first network's at `path`,
/// every other one's beside it ([`tlog::network_path`]).
fn open_tlogs(cfg: &Config, path: &std::path::Path) -> Result<Vec<(String, Tlog)>, ServiceError> {
    let mut out = Vec::new();
    for (k, network) in cfg.networks.iter().enumerate() {
        let p = match k {
            0 => path.to_path_buf(),
            _ => tlog::network_path(path, network),
        };
        let t = Tlog::create(&p).map_err(|source| ServiceError::Tlog { path: p, source })?;
        out.push((network.clone(), t));
    }
    Ok(out)
}

fn spawn_gcs(
    cfg: &Config,
    settings: &ServiceSettings,
    links: &[LinkHandle],
    tap: Option<mpsc::Receiver<Vec<u8>>>,
    tlog: Option<Tlog>,
) -> Result<GcsLink, ServiceError> {
    let geofence = match (settings.safety.geofence_min, settings.safety.geofence_max) {
        (Some(lo), Some(hi)) => Some((lo, hi)),
        _ => None,
    };
    Ok(gcs::spawn(gcs::GcsSetup {
        settings: settings.gcs.clone(),
        endpoint: settings.gcs_endpoint.clone(),
        own_sysid: settings.link.own_sysid,
        leader_names: cfg.leaders.iter().map(|l| l.name.clone()).collect(),
        limits: gcs::Limits {
            geofence,
            ground_z: state::ground_z(cfg),
            min_height_m: settings.gcs.min_height_m,
            max_range_m: settings.gcs.max_range_m,
        },
        links: links.to_vec(),
        tap,
        tlog,
        origin: cfg.origin,
    })?)
}

/// The loop: tick at the control rate, execute each tick's actions, until the flight is over.
/// The disarm sweeps still running are awaited before it returns.
async fn drive(
    ctl: &mut Control,
    links: &[LinkHandle],
    gcs_link: &mut Option<GcsLink>,
    view: Option<&crate::view::Publisher>,
    interrupt: impl Future<Output = ()>,
) -> Result<(), ServiceError> {
    let (ev_tx, mut ev_rx) = mpsc::channel::<Event>(4 * links.len() + 4);
    let mut sweeps: Vec<JoinHandle<()>> = Vec::new();
    tokio::pin!(interrupt);
    let mut interrupted = false;
    let dt = ctl.dt;
    let start = Instant::now();
    let mut ticker = tokio::time::interval(Duration::from_secs_f64(dt));
    ticker.set_missed_tick_behavior(MissedTickBehavior::Skip);
    let mut expected_tick = start;
    let patience = Patience::from_settings(&ctl.settings);
    let flow = loop {
        tokio::select! {
            _ = ticker.tick() => {}
            _ = &mut interrupt, if !interrupted => interrupted = true,
        }
        let now = Instant::now();
        ctl.ticks += 1;
        // A tick late by k periods missed k deadlines (the ticker skips the ones in between).
        let late = now.saturating_duration_since(expected_tick).as_secs_f64();
        if late > dt {
            ctl.missed += (late / dt).floor() as u64;
        }
        expected_tick = now + Duration::from_secs_f64(dt);
        let telemetry: Vec<Telemetry> = links
            .iter()
            .map(|l| Telemetry {
                snap: l.snapshot(),
                lost: l.is_lost(now),
            })
            .collect();
        let input = TickInput {
            t: (now - start).as_secs_f64(),
            now,
            telemetry: &telemetry,
            events: std::iter::from_fn(|| ev_rx.try_recv().ok()).collect(),
            requests: match gcs_link.as_mut() {
                Some(g) => std::iter::from_fn(|| g.try_recv()).collect(),
                None => Vec::new(),
            },
            interrupt: interrupted,
        };
        let flow = ctl.tick(input);
        if let Some(v) = view {
            let t = (now - start).as_secs_f64();
            v.publish_due(|| ctl.view_snapshot(&telemetry, t, now));
        }
        for a in ctl.out.take() {
            execute(a, links, gcs_link.as_ref(), &ev_tx, &mut sweeps, patience);
        }
        if !matches!(flow, Flow::Continue) {
            break flow;
        }
    };
    for s in sweeps {
        let _ = s.await;
    }
    match flow {
        Flow::Failed(e) => Err(e),
        _ => Ok(()),
    }
}

/// Hand one action to a link, a command task or the GCS; never waits.
fn execute(
    a: Action,
    links: &[LinkHandle],
    gcs_link: Option<&GcsLink>,
    ev_tx: &mpsc::Sender<Event>,
    sweeps: &mut Vec<JoinHandle<()>>,
    patience: Patience,
) {
    match a {
        Action::Setpoint(i, sp) => {
            if let Err(e) = links[i].send_attitude_target(sp) {
                warn!(vehicle = %links[i].target().name, "setpoint not sent: {e}");
            }
        }
        Action::BringUp(i) => {
            let (l, tx) = (links[i].clone(), ev_tx.clone());
            tokio::spawn(async move {
                let r = async {
                    let p = patience;
                    // OFFBOARD for PX4, GUIDED for ArduPilot ([`link::Dialect`]).
                    let mode = l.dialect().control_mode_name();
                    patiently(&l, p, mode, || l.take_control()).await?;
                    patiently(&l, p, "arm", || l.arm()).await
                }
                .await;
                let _ = tx.send(Event::BroughtUp(i, r)).await;
            });
        }
        Action::Land(i) => {
            let (l, tx) = (links[i].clone(), ev_tx.clone());
            tokio::spawn(async move {
                let r = patiently(&l, patience, "NAV_LAND", || l.land()).await;
                let _ = tx.send(Event::LandSent(i, r)).await;
            });
        }
        Action::Disarm { vehicle, force } => {
            let l = links[vehicle].clone();
            tokio::spawn(async move {
                let _ = l.disarm(force).await;
            });
        }
        Action::AbortBringUp => {
            let (links, tx) = (links.to_vec(), ev_tx.clone());
            sweeps.push(tokio::spawn(async move {
                disarm_armed(links).await;
                let _ = tx.send(Event::Aborted).await;
            }));
        }
        Action::Plan(job) => {
            let tx = ev_tx.clone();
            tokio::spawn(async move {
                let (id, n, started) = (job.id, job.items.len(), Instant::now());
                let planned = tokio::task::spawn_blocking(move || job.run()).await;
                let ms = started.elapsed().as_secs_f64() * 1e3;
                tracing::info!(vehicles = n, ms = format!("{ms:.0}"), "transitions planned");
                let planned = planned.unwrap_or_else(|e| plan::Planned::failed(id, &e));
                let _ = tx.send(Event::Planned(planned)).await;
            });
        }
        a => to_gcs(a, gcs_link),
    }
}

fn to_gcs(a: Action, gcs_link: Option<&GcsLink>) {
    let Some(g) = gcs_link else { return };
    let compid = |from| match from {
        From::Swarm => g.swarm_compid(),
        From::Leader(k) => g.leader_compid(k).unwrap_or(g.swarm_compid()),
        From::Comp(c) => c,
    };
    match a {
        Action::Ack { from, cmd, result } => g.ack(compid(from), cmd, result),
        Action::Text {
            from,
            severity,
            text,
        } => g.text_from(compid(from), severity, &text),
        Action::LeaderMsg(k, msg) => g.leader_msg(k, *msg),
        Action::View(v) => g.publish(v),
        _ => unreachable!("vehicle actions are executed by `execute`"),
    }
}

/// Disarm every armed vehicle (the commands retry for a while: a spawned task).
async fn disarm_armed(links: Vec<LinkHandle>) {
    let all = links.into_iter().map(|l| async move {
        if l.snapshot().heartbeat.is_some_and(|h| h.armed) {
            let _ = l.disarm(false).await;
        }
    });
    futures_join_all(all).await;
}

/// Await every future concurrently (spawned on the runtime), keeping their order.
async fn futures_join_all<F, T>(futs: impl IntoIterator<Item = F>) -> Vec<T>
where
    F: Future<Output = T> + Send + 'static,
    T: Send + 'static,
{
    let handles: Vec<_> = futs.into_iter().map(tokio::spawn).collect();
    let mut out = Vec::with_capacity(handles.len());
    for h in handles {
        match h.await {
            Ok(v) => out.push(v),
            Err(e) => std::panic::resume_unwind(e.into_panic()),
        }
    }
    out
}

/// Logged when the control loop has ended and the outputs (summary, plots) are being written:
/// what comes after it is no longer the flight (the soak judges memory up to this line).
pub const FLIGHT_OVER: &str = "control loop ended, writing the outputs";

fn report(mut ctl: Control) -> RunReport {
    let outcomes: Vec<VehicleOutcome> = ctl
        .vehicles
        .iter_mut()
        .map(|v| {
            v.outcome.lost_at_end = matches!(v.status, Status::Lost { .. });
            v.outcome.clone()
        })
        .collect();
    let loop_us_p50 = ctl.law.loop_us.quantile(0.5);
    let loop_us_p99 = ctl.law.loop_us.quantile(0.99);
    let leader_of: Vec<usize> = ctl.cfg.vehicles.iter().map(|v| v.leader).collect();
    let mission_start = ctl.record.mission_start.take();
    tracing::info!("{FLIGHT_OVER}");
    let rec = ctl.record.finish(&leader_of);
    let verdict = report::run_verdict(rec.verdict.as_ref(), &outcomes);
    RunReport {
        leader_of,
        outcomes,
        interrupted: ctl.interrupted,
        ticks: ctl.ticks,
        missed_ticks: ctl.missed,
        loop_us_p50,
        loop_us_p99,
        mission_t0: ctl.mission_started_at,
        recorder: rec.recorder,
        summary: rec.summary,
        mission_start,
        output_error: rec.error,
        verdict,
    }
}
