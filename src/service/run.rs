//! `swarmctl run`: the fixed-rate control loop over every vehicle link.
//!
//! Design (after tokio's mini-redis): one [`LinkHandle`] per vehicle owns its socket and tasks and
//! publishes the latest ENU/FLU snapshot; the control loop never awaits a single vehicle — it reads
//! snapshots, runs the law for every vehicle under control, and hands each link its newest
//! setpoint (latest wins). Commands that wait for an ACK (mode, arm, land) run in their own tasks
//! and report back over a bounded channel. Shutdown is a future passed in (Ctrl-C in the binary);
//! it makes the swarm land, then a `watch` broadcast stops every link task.

use std::future::Future;
use std::path::PathBuf;
use std::time::Duration;

use nalgebra::Vector3;
use tokio::sync::{mpsc, watch};
use tokio::time::{Instant, MissedTickBehavior};
use tracing::{error, info, warn};

use mavlink::dialects::common::{
    MavFrame, MavMessage, MavSeverity, PositionTargetTypemask, MISSION_CURRENT_DATA,
    MISSION_ITEM_REACHED_DATA, POSITION_TARGET_LOCAL_NED_DATA,
};

use super::follower::{Follower, FollowerSettings, Measurement};
use super::gcs::{self, GcsLink, Request, SwarmCommand, View, Waypoint};
use super::mission::{Phase, Transfer};
use super::settings::ServiceSettings;
use crate::config::{Config, ConfigError, VehicleConfig};
use crate::leader::{Leader, LeaderState};
use crate::link::{
    self, LinkError, LinkHandle, LinkSettings, MavCmd, MavLandedState, MavResult, Px4Mode,
    RateSetpoint, Tlog, VehicleTarget,
};
use crate::model::quadrotor::tilt;
use crate::model::{frames, Params};
use crate::record::rpy_deg;
use crate::record::{Recorder, Sample};
use crate::swarm::{LawSettings, Obstacle, StepStats, SwarmLaw};

#[derive(Debug, thiserror::Error)]
pub enum ServiceError {
    #[error(transparent)]
    Config(#[from] ConfigError),
    #[error("{0}")]
    Link(#[from] LinkError),
    #[error("{} vehicle(s) did not answer; nothing was armed:\n  {}", .0.len(), .0.iter().map(|e| e.to_string()).collect::<Vec<_>>().join("\n  "))]
    NoHeartbeat(Vec<LinkError>),
    #[error(
        "vehicle `{vehicle}` (sysid {sysid}): no position/attitude telemetry within {timeout:?}"
    )]
    NoTelemetry {
        vehicle: String,
        sysid: u8,
        timeout: Duration,
    },
    #[error("bring-up failed, the swarm did not take off: {0}")]
    BringUp(String),
    #[error("leader `{0}`: {1}")]
    Leader(String, String),
    #[error(transparent)]
    Gcs(#[from] gcs::GcsError),
    #[error("tlog {path}: {source}")]
    Tlog {
        path: PathBuf,
        source: std::io::Error,
    },
}

/// Options of one run.
#[derive(Debug, Clone)]
pub struct RunOptions {
    /// Record every MAVLink packet to this `.tlog`.
    pub tlog: Option<PathBuf>,
    /// Recording rate of the time series (Hz).
    pub record_hz: f64,
}

impl Default for RunOptions {
    fn default() -> Self {
        RunOptions {
            tlog: None,
            record_hz: 50.0,
        }
    }
}

/// What became of one vehicle.
#[derive(Debug, Clone, serde::Serialize)]
pub struct VehicleOutcome {
    pub name: String,
    pub sysid: u8,
    pub landed: bool,
    pub disarmed: bool,
    pub was_lost: bool,
    pub lost_at_end: bool,
    pub events: Vec<String>,
}

/// The result of a run.
#[derive(Debug, Clone)]
pub struct RunReport {
    pub recorder: Recorder,
    pub leader_of: Vec<usize>,
    pub outcomes: Vec<VehicleOutcome>,
    pub interrupted: bool,
    pub ticks: u64,
    pub missed_ticks: u64,
    pub loop_us_p50: f64,
    pub loop_us_p99: f64,
    /// When the leaders started (run clock, s), if they did.
    pub mission_t0: Option<f64>,
}

impl RunReport {
    /// Every vehicle flew the mission and is down and disarmed, nobody was lost.
    pub fn success(&self) -> bool {
        !self.interrupted
            && self
                .outcomes
                .iter()
                .all(|o| !o.was_lost && o.landed && o.disarmed)
    }
}

#[derive(Debug, Clone, Copy, PartialEq)]
enum Status {
    /// Setpoints stream; not yet armed in OFFBOARD.
    Streaming,
    /// Armed, OFFBOARD, flown by the law.
    Controlled,
    /// NAV_LAND sent (or failsafe); no longer flown by the law.
    Landing,
    /// Silent longer than the link-loss timeout, since `since` (s of the run clock).
    Lost { since: f64 },
}

struct Vehicle {
    cfg: VehicleConfig,
    params: Params,
    link: LinkHandle,
    follower: Follower,
    status: Status,
    /// Own trajectory (hold, take-off, approach) replacing the configured leader.
    transfer: Option<Transfer>,
    last_p: Vector3<f64>,
    last_v: Vector3<f64>,
    last_seen_t: f64,
    outcome: VehicleOutcome,
    target_now: Option<LeaderState>,
    /// When its approach trajectory ended (run clock).
    approach_done_at: Option<f64>,
}

/// How long a vehicle may take to reach its landing slot after its approach trajectory ended.
const APPROACH_GRACE_S: f64 = 8.0;

enum Event {
    BroughtUp(usize, Result<(), LinkError>),
    LandSent(usize, Result<(), LinkError>),
}

/// A leader as the GCS drives it (see [`super::gcs`]).
#[derive(Debug, Default)]
struct LeaderCtl {
    /// The last accepted set-point (ENU).
    goal: Option<Vector3<f64>>,
    mission: Option<MissionRun>,
    paused: bool,
}

/// A running waypoint mission: go to `items[idx]`, wait until every vehicle of the leader is
/// within the acceptance radius, hold, next.
#[derive(Debug)]
struct MissionRun {
    items: Vec<Waypoint>,
    /// Mission sequence number of `items[0]`.
    seq0: usize,
    idx: usize,
    reached_at: Option<f64>,
}

/// How long past the planned arrival a waypoint may take to be reached before moving on.
const WAYPOINT_GRACE_S: f64 = 15.0;

/// Pending long commands, answered with a final COMMAND_ACK when done.
#[derive(Debug, Default)]
struct Pending {
    arm: bool,
    takeoff: bool,
    land: bool,
}

fn say(g: &Option<GcsLink>, severity: MavSeverity, text: &str) {
    if let Some(g) = g {
        g.text(severity, text);
    }
}

fn ack(g: &Option<GcsLink>, cmd: MavCmd, result: MavResult) {
    if let Some(g) = g {
        g.ack_swarm(cmd, result);
    }
}

/// Per leader of `cfg`, the lowest spawn height of its vehicles (the ground its take-off and
/// landing heights count from); 0 for a leader without vehicles.
fn ground_z(cfg: &Config) -> Vec<f64> {
    (0..cfg.leaders.len())
        .map(|k| {
            cfg.vehicles
                .iter()
                .filter(|v| v.leader == k)
                .map(|v| v.spawn[2])
                .fold(f64::INFINITY, f64::min)
        })
        .map(|z| if z.is_finite() { z } else { 0.0 })
        .collect()
}

fn percentile(v: &mut [f64], q: f64) -> f64 {
    if v.is_empty() {
        return f64::NAN;
    }
    v.sort_by(|a, b| a.total_cmp(b));
    v[((v.len() - 1) as f64 * q).round() as usize]
}

/// Fly the configured swarm. `interrupt` resolving (Ctrl-C) lands every flying vehicle.
pub async fn run(
    cfg: &Config,
    opts: RunOptions,
    interrupt: impl Future<Output = ()> + Send + 'static,
) -> Result<RunReport, ServiceError> {
    let settings = ServiceSettings::from_config(cfg)?;
    let mut leaders: Vec<Leader> = cfg
        .leaders
        .iter()
        .map(|l| match l.trajectory {
            crate::config::Trajectory::Hold => Ok(None),
            _ => Leader::from_config(l)
                .map(Some)
                .map_err(|e| ServiceError::Leader(l.name.clone(), e.to_string())),
        })
        .collect::<Result<Vec<_>, _>>()?
        .into_iter()
        .map(|l| l.unwrap_or_else(|| Leader::stationary(Vector3::zeros())))
        .collect();
    let hold_leader: Vec<bool> = cfg
        .leaders
        .iter()
        .map(|l| matches!(l.trajectory, crate::config::Trajectory::Hold))
        .collect();

    let tlog = match &opts.tlog {
        Some(p) => Some(Tlog::create(p).map_err(|source| ServiceError::Tlog {
            path: p.clone(),
            source,
        })?),
        None => None,
    };
    let (stop_tx, stop_rx) = watch::channel(false);
    // Raw vehicle frames for the GCS forwarder (bounded: a slow GCS loses frames, not the loop).
    let (tap_tx, tap_rx) = if settings.gcs.enabled {
        let (tx, rx) = mpsc::channel::<Vec<u8>>(1024 + 64 * cfg.vehicles.len());
        (Some(tx), Some(rx))
    } else {
        (None, None)
    };
    let link_settings = LinkSettings {
        tap: tap_tx,
        own_sysid: settings.link.own_sysid,
        own_compid: settings.link.own_compid,
        heartbeat_timeout: settings.link.heartbeat_timeout(),
        link_loss_timeout: Duration::from_secs_f64(settings.safety.link_loss_timeout_s),
        telemetry_hz: settings.link.telemetry_hz as f32,
        ..LinkSettings::default()
    };

    // Links.
    let mut vehicles = Vec::with_capacity(cfg.vehicles.len());
    for v in &cfg.vehicles {
        let endpoint = v
            .endpoint
            .expect("validated by ServiceSettings::from_config");
        let link = link::spawn(
            VehicleTarget {
                name: v.name.clone(),
                sysid: v.sysid,
                endpoint,
            },
            link_settings.clone(),
            tlog.clone(),
            stop_rx.clone(),
        )?;
        let params = Params::from(&v.physical);
        let mut fs = FollowerSettings::new(v.physical.max_thrust_n);
        fs.min_thrust_n = v.physical.min_thrust_n;
        fs.rate_bandwidth =
            (settings.link.rate_bandwidth > 0.0).then_some(settings.link.rate_bandwidth);
        fs.motor_tau = settings.link.motor_tau_s;
        fs.observer_bandwidth = settings.link.observer_bandwidth;
        vehicles.push(Vehicle {
            cfg: v.clone(),
            params,
            link,
            follower: Follower::new(params, fs),
            status: Status::Streaming,
            transfer: None,
            last_p: Vector3::from(v.spawn),
            last_v: Vector3::zeros(),
            last_seen_t: 0.0,
            outcome: VehicleOutcome {
                name: v.name.clone(),
                sysid: v.sysid,
                landed: false,
                disarmed: false,
                was_lost: false,
                lost_at_end: false,
                events: vec![],
            },
            target_now: None,
            approach_done_at: None,
        });
    }

    // The GCS face: up before the vehicles answer, so a GCS sees swarmctl during start-up.
    let mut gcs_link: Option<GcsLink> = if settings.gcs.enabled {
        let ground_z = ground_z(cfg);
        let geofence = match (settings.safety.geofence_min, settings.safety.geofence_max) {
            (Some(lo), Some(hi)) => Some((lo, hi)),
            _ => None,
        };
        Some(gcs::spawn(gcs::GcsSetup {
            settings: settings.gcs.clone(),
            endpoint: settings.gcs_endpoint,
            own_sysid: settings.link.own_sysid,
            leader_names: cfg.leaders.iter().map(|l| l.name.clone()).collect(),
            limits: gcs::Limits {
                geofence,
                ground_z,
                min_height_m: settings.gcs.min_height_m,
                max_range_m: settings.gcs.max_range_m,
            },
            links: vehicles.iter().map(|v| v.link.clone()).collect(),
            tap: tap_rx,
        })?)
    } else {
        None
    };

    // Heartbeats, all at once; any silent vehicle stops the start-up before anything is armed.
    let hb_timeout = settings.link.heartbeat_timeout();
    let waits = vehicles.iter().map(|v| {
        let l = v.link.clone();
        async move { l.wait_heartbeat(hb_timeout).await }
    });
    let results = futures_join_all(waits).await;
    let failures: Vec<LinkError> = results.into_iter().filter_map(|r| r.err()).collect();
    if !failures.is_empty() {
        let _ = stop_tx.send(true);
        return Err(ServiceError::NoHeartbeat(failures));
    }
    for v in &vehicles {
        info!(vehicle = %v.cfg.name, sysid = v.cfg.sysid, "heartbeat received");
    }
    // Telemetry rates (an autopilot that refuses keeps its defaults: warn only).
    let reqs = vehicles.iter().map(|v| {
        let l = v.link.clone();
        async move { l.request_telemetry().await }
    });
    for (v, r) in vehicles.iter().zip(futures_join_all(reqs).await) {
        if let Err(e) = r {
            warn!(vehicle = %v.cfg.name, "telemetry rate request: {e}");
        }
    }
    // First position and attitude of every vehicle.
    let tel_timeout = hb_timeout;
    for v in &vehicles {
        let mut rx = v.link.subscribe();
        let ok = tokio::time::timeout(
            tel_timeout,
            rx.wait_for(|s| s.position.is_some() && s.attitude.is_some()),
        )
        .await;
        if !matches!(ok, Ok(Ok(_))) {
            let _ = stop_tx.send(true);
            return Err(ServiceError::NoTelemetry {
                vehicle: v.cfg.name.clone(),
                sysid: v.cfg.sysid,
                timeout: tel_timeout,
            });
        }
    }

    // The loop.
    let (int_tx, mut int_rx) = watch::channel(false);
    tokio::spawn(async move {
        interrupt.await;
        let _ = int_tx.send(true);
    });
    let (ev_tx, mut ev_rx) = mpsc::channel::<Event>(4 * vehicles.len() + 4);
    let dt = 1.0 / cfg.control.rate_hz;
    // The scenario (law settings, recorder layout) needs concrete leaders: a hold leader stands
    // for its (first) vehicle's start point there.
    let mut scenario_cfg = cfg.clone();
    for (k, l) in scenario_cfg.leaders.iter_mut().enumerate() {
        if matches!(l.trajectory, crate::config::Trajectory::Hold) {
            let position = cfg
                .vehicles
                .iter()
                .find(|v| v.leader == k)
                .map_or([0.0; 3], |v| v.position);
            l.trajectory = crate::config::Trajectory::Stationary { position };
        }
    }
    let scenario = crate::record::Scenario::from_config(&scenario_cfg)
        .map_err(|e| ServiceError::Leader("scenario".into(), e.to_string()))?;
    let mut law =
        SwarmLaw::new(LawSettings::from_config(&cfg.control)).with_safe(scenario.safe.clone());
    let mut recorder = Recorder::new(&scenario);
    recorder.dt = 1.0 / opts.record_hz;
    let mut groups: Vec<usize> = Vec::new();
    let mut prev_map: Vec<usize> = Vec::new();
    let mut mission_started_at: Option<f64> = None;
    let mission = &settings.mission;
    let duration = mission.duration_s.unwrap_or(cfg.t_end);
    let mut phase = if mission.wait_for_gcs {
        Phase::Idle
    } else {
        Phase::BringUp
    };
    let mut ctl: Vec<LeaderCtl> = (0..leaders.len()).map(|_| LeaderCtl::default()).collect();
    let mut pending = Pending::default();
    let mut takeoff_height: Option<f64> = None;
    let mut last_phase = "";
    let mut next_view = 0.0;
    let ground_z = ground_z(cfg);
    let mut interrupted = false;
    let start = Instant::now();
    let mut ticker = tokio::time::interval(Duration::from_secs_f64(dt));
    ticker.set_missed_tick_behavior(MissedTickBehavior::Skip);
    let mut bring_up_started = false;
    let mut brought_up = 0usize;
    let mut landing_since: Option<f64> = None;
    let mut transfers_done_at: Option<f64> = None;
    let (mut ticks, mut missed) = (0u64, 0u64);
    let mut loop_us: Vec<f64> = Vec::new();
    let mut next_record = 0.0;
    let mut next_status = 2.0;
    let mut expected_tick = start;
    let mut stats = StepStats::default();
    // Reused buffers.
    let mut kin = Vec::new();
    let mut params = Vec::new();
    let mut targets = Vec::new();
    let mut map = Vec::new();
    let mut obstacles = Vec::new();
    let mut cmds = Vec::new();

    // Hold every vehicle where it stands until take-off.
    for v in vehicles.iter_mut() {
        let s = v.link.snapshot();
        let p = s.position.unwrap_or(v.last_p);
        v.last_p = p;
        v.transfer = Some(
            Transfer::from_rest(0.0, p, p, 1.0, 1.0)
                .map_err(|e| ServiceError::Leader(v.cfg.name.clone(), e.to_string()))?,
        );
    }

    loop {
        tokio::select! {
            _ = ticker.tick() => {}
            _ = int_rx.changed(), if !interrupted => {}
        }
        let now = Instant::now();
        let t = (now - start).as_secs_f64();
        ticks += 1;
        if now.saturating_duration_since(expected_tick).as_secs_f64() > dt {
            missed += 1;
        }
        expected_tick = now + Duration::from_secs_f64(dt);

        // Events from command tasks.
        while let Ok(ev) = ev_rx.try_recv() {
            match ev {
                Event::BroughtUp(i, Ok(())) => {
                    brought_up += 1;
                    vehicles[i].status = Status::Controlled;
                    info!(vehicle = %vehicles[i].cfg.name, "OFFBOARD and armed");
                }
                Event::BroughtUp(i, Err(e)) => {
                    error!(vehicle = %vehicles[i].cfg.name, "bring-up failed: {e}");
                    abort_bring_up(&vehicles).await;
                    let _ = stop_tx.send(true);
                    return Err(ServiceError::BringUp(e.to_string()));
                }
                Event::LandSent(i, r) => {
                    if let Err(e) = r {
                        warn!(vehicle = %vehicles[i].cfg.name, "NAV_LAND: {e}");
                        vehicles[i]
                            .outcome
                            .events
                            .push(format!("NAV_LAND not acknowledged: {e}"));
                    }
                }
            }
        }

        // GCS requests (validated by the GCS task; never waits).
        while let Some(req) = gcs_link.as_mut().and_then(|g| g.try_recv()) {
            match req {
                Request::Swarm(c) => {
                    let cmd = c.mav_cmd();
                    let r = |x| ack(&gcs_link, cmd, x);
                    use MavResult::*;
                    match (c, phase) {
                        (SwarmCommand::Arm, Phase::Idle) => {
                            phase = Phase::BringUp;
                            pending.arm = true;
                            r(MAV_RESULT_IN_PROGRESS);
                        }
                        (SwarmCommand::Arm, Phase::BringUp) => {
                            pending.arm = true;
                            r(MAV_RESULT_IN_PROGRESS);
                        }
                        (
                            SwarmCommand::Arm,
                            Phase::Ready | Phase::Takeoff { .. } | Phase::Mission { .. },
                        ) => r(MAV_RESULT_ACCEPTED),
                        (SwarmCommand::Arm, _) => r(MAV_RESULT_DENIED),
                        (SwarmCommand::Takeoff { height }, Phase::Idle | Phase::BringUp) => {
                            takeoff_height = Some(height);
                            phase = Phase::BringUp;
                            pending.takeoff = true;
                            r(MAV_RESULT_IN_PROGRESS);
                        }
                        (SwarmCommand::Takeoff { height }, Phase::Ready) => {
                            takeoff_height = Some(height);
                            start_takeoff(&mut vehicles, t, takeoff_height, mission)?;
                            phase = Phase::Takeoff { t0: t };
                            pending.takeoff = true;
                            r(MAV_RESULT_IN_PROGRESS);
                        }
                        (SwarmCommand::Takeoff { height }, Phase::Mission { t0 }) => {
                            let mut ok = true;
                            for k in 0..leaders.len() {
                                let p = leaders[k].eval(t - t0).p[0];
                                let goal = Vector3::new(p.x, p.y, ground_z[k] + height);
                                if let Err(e) = replan(&mut leaders, k, t - t0, goal, &settings.gcs)
                                {
                                    ok = false;
                                    say(&gcs_link, MavSeverity::MAV_SEVERITY_WARNING, &e);
                                }
                                ctl[k] = LeaderCtl {
                                    goal: Some(goal),
                                    ..LeaderCtl::default()
                                };
                            }
                            r(if ok {
                                MAV_RESULT_ACCEPTED
                            } else {
                                MAV_RESULT_FAILED
                            });
                        }
                        (SwarmCommand::Takeoff { .. }, _) => r(MAV_RESULT_TEMPORARILY_REJECTED),
                        (SwarmCommand::Land, Phase::Idle | Phase::Done) => {
                            phase = Phase::Done;
                            r(MAV_RESULT_ACCEPTED);
                        }
                        (SwarmCommand::Land, Phase::BringUp | Phase::Ready) => {
                            abort_bring_up(&vehicles).await;
                            phase = Phase::Done;
                            r(MAV_RESULT_ACCEPTED);
                        }
                        (SwarmCommand::Land, Phase::Takeoff { .. } | Phase::Mission { .. }) => {
                            let t0 = match phase {
                                Phase::Mission { t0 } => t0,
                                _ => t,
                            };
                            start_approach(&mut vehicles, &leaders, mission, t, t0)?;
                            phase = Phase::Approach { t0: t };
                            pending.land = true;
                            r(MAV_RESULT_IN_PROGRESS);
                        }
                        (SwarmCommand::Land, _) => {
                            pending.land = true;
                            r(MAV_RESULT_IN_PROGRESS);
                        }
                        (SwarmCommand::Disarm { .. }, Phase::Idle) => r(MAV_RESULT_ACCEPTED),
                        (SwarmCommand::Disarm { .. }, Phase::BringUp) => {
                            r(MAV_RESULT_TEMPORARILY_REJECTED)
                        }
                        (SwarmCommand::Disarm { .. }, Phase::Ready) => {
                            abort_bring_up(&vehicles).await;
                            for v in vehicles.iter_mut() {
                                if v.status == Status::Controlled {
                                    v.status = Status::Streaming;
                                }
                            }
                            bring_up_started = false;
                            brought_up = 0;
                            takeoff_height = None;
                            phase = Phase::Idle;
                            r(MAV_RESULT_ACCEPTED);
                        }
                        (SwarmCommand::Disarm { force }, _) => {
                            let on_ground = vehicles.iter().all(|v| v.outcome.landed);
                            if force || on_ground {
                                warn!(force, "GCS: disarm every vehicle");
                                for v in vehicles.iter_mut() {
                                    let l = v.link.clone();
                                    tokio::spawn(async move {
                                        let _ = l.disarm(force).await;
                                    });
                                    if !matches!(v.status, Status::Lost { .. }) {
                                        v.status = Status::Landing;
                                    }
                                    v.outcome
                                        .events
                                        .push(format!("disarmed by the GCS (force {force})"));
                                }
                                if phase != Phase::Landing {
                                    phase = Phase::Landing;
                                    landing_since = Some(t);
                                }
                                r(MAV_RESULT_ACCEPTED);
                            } else {
                                say(
                                    &gcs_link,
                                    MavSeverity::MAV_SEVERITY_WARNING,
                                    "disarm refused in flight (param2 21196 forces it)",
                                );
                                r(MAV_RESULT_DENIED);
                            }
                        }
                        (SwarmCommand::Pause, Phase::Mission { t0 }) => {
                            for (k, c) in ctl.iter_mut().enumerate() {
                                match leaders[k].hold_at(t - t0) {
                                    Ok(l) => leaders[k] = l,
                                    Err(e) => warn!("pause: {e}"),
                                }
                                c.paused = true;
                            }
                            say(
                                &gcs_link,
                                MavSeverity::MAV_SEVERITY_INFO,
                                "paused: leaders hold",
                            );
                            r(MAV_RESULT_ACCEPTED);
                        }
                        (SwarmCommand::Continue, Phase::Mission { t0 }) => {
                            for (k, c) in ctl.iter_mut().enumerate() {
                                if !c.paused {
                                    continue;
                                }
                                c.paused = false;
                                let goal = match c.mission.as_mut() {
                                    Some(m) => {
                                        m.reached_at = None;
                                        Some(m.items[m.idx].p)
                                    }
                                    None => c.goal,
                                };
                                if let Some(g) = goal {
                                    if let Err(e) =
                                        replan(&mut leaders, k, t - t0, g, &settings.gcs)
                                    {
                                        say(&gcs_link, MavSeverity::MAV_SEVERITY_WARNING, &e);
                                    }
                                }
                            }
                            say(&gcs_link, MavSeverity::MAV_SEVERITY_INFO, "continue");
                            r(MAV_RESULT_ACCEPTED);
                        }
                        (SwarmCommand::Pause | SwarmCommand::Continue, _) => {
                            say(
                                &gcs_link,
                                MavSeverity::MAV_SEVERITY_WARNING,
                                &format!(
                                    "pause/continue only in the mission (now {})",
                                    phase.name()
                                ),
                            );
                            r(MAV_RESULT_DENIED);
                        }
                    }
                }
                Request::Goto { leader: k, p } => {
                    let name = &cfg.leaders[k].name;
                    let Some(g) = &gcs_link else { continue };
                    let compid = g.leader_compid(k).unwrap_or(g.swarm_compid());
                    match phase {
                        Phase::Mission { t0 } => {
                            match replan(&mut leaders, k, t - t0, p, &settings.gcs) {
                                Ok(()) => {
                                    info!(leader = %name, goal = ?p, "GCS set-point");
                                    ctl[k] = LeaderCtl {
                                        goal: Some(p),
                                        ..LeaderCtl::default()
                                    };
                                    g.leader_msg(k, position_target(p, t));
                                }
                                Err(e) => {
                                    g.text_from(compid, MavSeverity::MAV_SEVERITY_WARNING, &e)
                                }
                            }
                        }
                        _ => g.text_from(
                            compid,
                            MavSeverity::MAV_SEVERITY_WARNING,
                            &format!("{name}: set-point ignored, swarm is {}", phase.name()),
                        ),
                    }
                }
                Request::StartMission {
                    compid,
                    first,
                    missions,
                } => {
                    let Some(g) = &gcs_link else { continue };
                    let cmd = MavCmd::MAV_CMD_MISSION_START;
                    let Phase::Mission { t0 } = phase else {
                        g.text_from(
                            compid,
                            MavSeverity::MAV_SEVERITY_WARNING,
                            &format!("MISSION_START: swarm is {}, take off first", phase.name()),
                        );
                        g.ack(compid, cmd, MavResult::MAV_RESULT_TEMPORARILY_REJECTED);
                        continue;
                    };
                    let mut ok = true;
                    for (k, items) in missions {
                        match replan(&mut leaders, k, t - t0, items[0].p, &settings.gcs) {
                            Ok(()) => {
                                info!(leader = %cfg.leaders[k].name, items = items.len(), "mission start");
                                g.leader_msg(
                                    k,
                                    MavMessage::MISSION_CURRENT(MISSION_CURRENT_DATA {
                                        seq: first as u16,
                                    }),
                                );
                                ctl[k] = LeaderCtl {
                                    goal: None,
                                    mission: Some(MissionRun {
                                        items,
                                        seq0: first,
                                        idx: 0,
                                        reached_at: None,
                                    }),
                                    paused: false,
                                };
                            }
                            Err(e) => {
                                ok = false;
                                g.text_from(compid, MavSeverity::MAV_SEVERITY_WARNING, &e);
                            }
                        }
                    }
                    g.ack(
                        compid,
                        cmd,
                        if ok {
                            MavResult::MAV_RESULT_ACCEPTED
                        } else {
                            MavResult::MAV_RESULT_FAILED
                        },
                    );
                }
            }
        }

        // Interrupt: land everything that flies (or disarm during bring-up).
        if *int_rx.borrow() && !interrupted {
            interrupted = true;
            warn!("interrupted: landing every flying vehicle");
            if matches!(phase, Phase::BringUp | Phase::Idle | Phase::Ready) {
                abort_bring_up(&vehicles).await;
                phase = Phase::Done;
            } else {
                for (i, v) in vehicles.iter_mut().enumerate() {
                    if matches!(v.status, Status::Controlled | Status::Streaming) {
                        send_land(i, v, &ev_tx, "interrupt");
                    }
                }
                phase = Phase::Landing;
                landing_since = Some(t);
            }
        }

        // Link health.
        for v in vehicles.iter_mut() {
            let s = v.link.snapshot();
            if let (Some(p), Some(vel)) = (s.position, s.velocity) {
                if !v.link.is_lost(now) {
                    v.last_p = p;
                    v.last_v = vel;
                    v.last_seen_t = t;
                }
            }
            let lost = v.link.is_lost(now);
            match v.status {
                Status::Lost { .. } if !lost => {
                    let offboard = s.heartbeat.is_some_and(|h| h.offboard && h.armed);
                    info!(vehicle = %v.cfg.name, offboard, "link back");
                    say(
                        &gcs_link,
                        MavSeverity::MAV_SEVERITY_NOTICE,
                        &format!("{} (sysid {}): link back", v.cfg.name, v.cfg.sysid),
                    );
                    v.outcome.events.push(format!("t = {t:.1} s: link back"));
                    v.status = if offboard
                        && matches!(
                            phase,
                            Phase::Takeoff { .. } | Phase::Mission { .. } | Phase::Approach { .. }
                        ) {
                        v.follower.reset();
                        Status::Controlled
                    } else {
                        Status::Landing
                    };
                }
                Status::Streaming | Status::Controlled if lost => {
                    warn!(vehicle = %v.cfg.name, sysid = v.cfg.sysid, "link lost: kept clear of as an obstacle");
                    say(
                        &gcs_link,
                        MavSeverity::MAV_SEVERITY_CRITICAL,
                        &format!("{} (sysid {}): link lost", v.cfg.name, v.cfg.sysid),
                    );
                    v.outcome.was_lost = true;
                    v.outcome.events.push(format!("t = {t:.1} s: link lost"));
                    v.status = Status::Lost { since: t };
                }
                _ => {}
            }
            if let Some(h) = s.heartbeat {
                v.outcome.disarmed = !h.armed;
            }
            v.outcome.landed = s.landed_state == Some(MavLandedState::MAV_LANDED_STATE_ON_GROUND);
        }

        // Phase transitions.
        match phase {
            Phase::Idle | Phase::Ready => {}
            Phase::BringUp => {
                if !bring_up_started && t > 1.2 {
                    bring_up_started = true;
                    for (i, v) in vehicles.iter().enumerate() {
                        let l = v.link.clone();
                        let tx = ev_tx.clone();
                        tokio::spawn(async move {
                            let r = async {
                                l.set_mode(Px4Mode::OFFBOARD).await?;
                                l.arm().await
                            }
                            .await;
                            let _ = tx.send(Event::BroughtUp(i, r)).await;
                        });
                    }
                }
                if brought_up == vehicles.len() {
                    if pending.arm {
                        pending.arm = false;
                        ack(
                            &gcs_link,
                            MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
                            MavResult::MAV_RESULT_ACCEPTED,
                        );
                    }
                    if mission.wait_for_gcs && takeoff_height.is_none() {
                        info!("all vehicles armed in OFFBOARD: waiting for take-off");
                        phase = Phase::Ready;
                    } else {
                        info!("all vehicles armed in OFFBOARD: take-off");
                        start_takeoff(&mut vehicles, t, takeoff_height, mission)?;
                        phase = Phase::Takeoff { t0: t };
                    }
                }
            }
            Phase::Takeoff { t0 } => {
                let flying: Vec<&Vehicle> = vehicles
                    .iter()
                    .filter(|v| v.status == Status::Controlled)
                    .collect();
                let arrived = flying.iter().all(|v| {
                    let tr = v.transfer.as_ref().expect("take-off sets a transfer");
                    let tgt = tr.eval(t).p[0];
                    (tgt - tr.goal).norm() < 1e-3
                        && (v.last_p - tr.goal).norm() < mission.start_tolerance_m
                });
                let all_done = flying.iter().all(|v| {
                    let tr = v.transfer.as_ref().expect("take-off sets a transfer");
                    (tr.eval(t).p[0] - tr.goal).norm() < 1e-3
                });
                if all_done && transfers_done_at.is_none() {
                    transfers_done_at = Some(t);
                }
                let late = transfers_done_at.is_some_and(|t1| t - t1 > mission.start_timeout_s);
                if late && !arrived {
                    warn!(
                        t_s = t,
                        t_takeoff = t - t0,
                        "not every vehicle reached its start point: starting anyway"
                    );
                }
                if arrived || late {
                    info!(t_s = t, "at the start points: the leaders start");
                    // A leader flown by one vehicle that holds (a hold leader, or every leader
                    // under GCS control) becomes a stationary leader at that vehicle's point, so
                    // the GCS can re-plan it; a hold leader shared by several vehicles keeps one
                    // hold per vehicle.
                    for (k, l) in leaders.iter_mut().enumerate() {
                        let mine: Vec<&Vehicle> =
                            vehicles.iter().filter(|v| v.cfg.leader == k).collect();
                        if mine.len() == 1 && (mission.wait_for_gcs || hold_leader[k]) {
                            let v = mine[0];
                            let p = match (&v.transfer, mission.wait_for_gcs) {
                                (Some(tr), true) => tr.goal,
                                _ => v.last_p,
                            };
                            *l = Leader::stationary(p).with_name(cfg.leaders[k].name.clone());
                        }
                    }
                    for v in vehicles.iter_mut() {
                        let shared_hold = hold_leader[v.cfg.leader]
                            && cfg
                                .vehicles
                                .iter()
                                .filter(|w| w.leader == v.cfg.leader)
                                .count()
                                > 1;
                        v.transfer = None;
                        if shared_hold {
                            v.transfer = Some(
                                Transfer::from_rest(t, v.last_p, v.last_p, 1.0, 1.0).map_err(
                                    |e| ServiceError::Leader(v.cfg.name.clone(), e.to_string()),
                                )?,
                            );
                        }
                    }
                    if pending.takeoff {
                        pending.takeoff = false;
                        ack(
                            &gcs_link,
                            MavCmd::MAV_CMD_NAV_TAKEOFF,
                            MavResult::MAV_RESULT_ACCEPTED,
                        );
                    }
                    phase = Phase::Mission { t0: t };
                    mission_started_at = Some(t);
                }
            }
            Phase::Mission { t0 } => {
                run_missions(
                    &mut ctl,
                    &mut leaders,
                    &vehicles,
                    &gcs_link,
                    &settings.gcs,
                    &cfg.leaders,
                    t,
                    t0,
                );
                if !mission.wait_for_gcs && mission.land && t - t0 >= duration {
                    info!(t_s = t, "mission over: approach to the landing slots");
                    start_approach(&mut vehicles, &leaders, mission, t, t0)?;
                    phase = Phase::Approach { t0: t };
                }
            }
            Phase::Approach { .. } => {
                for (i, v) in vehicles.iter_mut().enumerate() {
                    if v.status != Status::Controlled {
                        continue;
                    }
                    let tr = v.transfer.as_ref().expect("approach sets a transfer");
                    let planned = (tr.eval(t).p[0] - tr.goal).norm() < 1e-3;
                    if planned && v.approach_done_at.is_none() {
                        v.approach_done_at = Some(t);
                    }
                    if planned && (v.last_p - tr.goal).norm() < 0.3 {
                        send_land(i, v, &ev_tx, "approach reached");
                    } else if v
                        .approach_done_at
                        .is_some_and(|t1| t - t1 > APPROACH_GRACE_S)
                    {
                        warn!(vehicle = %v.cfg.name, "landing slot not reached: landing where it is");
                        send_land(i, v, &ev_tx, "approach timeout");
                    }
                }
                if vehicles.iter().all(|v| v.status != Status::Controlled) {
                    phase = Phase::Landing;
                    landing_since = Some(t);
                }
            }
            Phase::Landing => {
                let down = vehicles.iter().all(|v| {
                    matches!(v.status, Status::Lost { .. })
                        || (v.outcome.landed && v.outcome.disarmed)
                });
                if down || t - landing_since.unwrap_or(t) > mission.land_timeout_s {
                    if !down {
                        warn!("land timeout: not every vehicle reported landed and disarmed");
                        say(
                            &gcs_link,
                            MavSeverity::MAV_SEVERITY_WARNING,
                            "land timeout: not every vehicle landed and disarmed",
                        );
                    }
                    if pending.land {
                        pending.land = false;
                        ack(
                            &gcs_link,
                            MavCmd::MAV_CMD_NAV_LAND,
                            if down {
                                MavResult::MAV_RESULT_ACCEPTED
                            } else {
                                MavResult::MAV_RESULT_FAILED
                            },
                        );
                    }
                    phase = Phase::Done;
                }
            }
            Phase::Done => {}
        }
        if phase.name() != last_phase {
            last_phase = phase.name();
            say(
                &gcs_link,
                MavSeverity::MAV_SEVERITY_INFO,
                &format!("swarm: {last_phase}"),
            );
        }
        if phase == Phase::Done {
            break;
        }

        // Geofence.
        if let (Some(lo), Some(hi)) = (settings.safety.geofence_min, settings.safety.geofence_max) {
            for (i, v) in vehicles.iter_mut().enumerate() {
                let p = v.last_p;
                if v.status == Status::Controlled && (0..3).any(|a| p[a] < lo[a] || p[a] > hi[a]) {
                    error!(vehicle = %v.cfg.name, "left the geofence at {p:?}: landing it");
                    say(
                        &gcs_link,
                        MavSeverity::MAV_SEVERITY_CRITICAL,
                        &format!("{}: geofence breach, landing it", v.cfg.name),
                    );
                    send_land(i, v, &ev_tx, "geofence");
                }
            }
        }

        // The law over every vehicle that streams or is controlled; the rest are obstacles.
        let mission_t0 = match phase {
            Phase::Mission { t0 } => Some(t0),
            _ => None,
        };
        kin.clear();
        params.clear();
        targets.clear();
        map.clear();
        obstacles.clear();
        groups.clear();
        let tick_started = std::time::Instant::now();
        for (i, v) in vehicles.iter_mut().enumerate() {
            let s = v.link.snapshot();
            match v.status {
                Status::Streaming | Status::Controlled => {
                    let (Some(p), Some(vel), Some(q)) = (s.position, s.velocity, s.attitude) else {
                        continue;
                    };
                    let age = now
                        .saturating_duration_since(s.position_age_ref)
                        .as_secs_f64()
                        + settings.link.latency_s;
                    let m = Measurement { p, v: vel, q, age };
                    let target = match (&v.transfer, mission_t0) {
                        (Some(tr), _) => tr.eval(t),
                        (None, Some(t0)) => leaders[v.cfg.leader].eval(t - t0),
                        (None, None) => Leader::stationary(v.last_p).eval(t),
                    };
                    v.target_now = Some(target);
                    if v.status == Status::Streaming {
                        // Disarmed on the ground: keep the references at hover.
                        v.follower.reset();
                    }
                    kin.push(v.follower.kinematics(&m, dt));
                    params.push(v.params);
                    targets.push(target);
                    map.push(i);
                    groups.push(v.cfg.leader);
                }
                Status::Lost { since } => {
                    // Propagate with the last velocity for up to 1 s, then hold.
                    let tau = (t - v.last_seen_t).clamp(0.0, 1.0);
                    let _ = since;
                    obstacles.push(Obstacle {
                        p: v.last_p + v.last_v * tau,
                        v: Vector3::zeros(),
                    });
                }
                Status::Landing => {
                    if !v.outcome.landed {
                        obstacles.push(Obstacle {
                            p: v.last_p,
                            v: v.last_v,
                        });
                    }
                }
            }
        }
        if !kin.is_empty() {
            if map != prev_map {
                // The law keeps per-index memory (safe mode's activation hysteresis): when the
                // set of controlled vehicles changes, their indices shift, so start it afresh.
                law = SwarmLaw::new(LawSettings::from_config(&cfg.control))
                    .with_safe(scenario.safe.clone());
                prev_map.clone_from(&map);
            }
            law.set_leader_groups(&groups);
            let result = law.step(&kin, &params, &targets, &obstacles).map(|u| {
                cmds.clear();
                cmds.extend_from_slice(u);
            });
            match result {
                Ok(()) => {
                    let u = &cmds;
                    stats = law.stats();
                    for (k, &i) in map.iter().enumerate() {
                        let v = &mut vehicles[i];
                        let finite =
                            u[k].ftdd.is_finite() && u[k].tau.iter().all(|x| x.is_finite());
                        let sp = if finite {
                            v.follower.apply(&u[k], dt)
                        } else {
                            warn!(vehicle = %v.cfg.name, "non-finite command: level hover setpoint");
                            v.follower.reset();
                            v.follower.hover_setpoint()
                        };
                        send_setpoint(v, sp);
                    }
                }
                Err(e) => {
                    warn!("law failed ({e}): level hover setpoints");
                    for &i in &map {
                        let v = &mut vehicles[i];
                        v.follower.reset();
                        let sp = v.follower.hover_setpoint();
                        send_setpoint(v, sp);
                    }
                }
            }
        }
        loop_us.push(tick_started.elapsed().as_secs_f64() * 1e6);

        // Record.
        if t >= next_record {
            next_record = t + 1.0 / opts.record_hz;
            recorder.samples.push(sample(
                t,
                &vehicles,
                &leaders,
                mission_t0,
                &law,
                stats,
                loop_us.last().copied().unwrap_or(0.0),
            ));
        }
        if let Some(g) = &gcs_link {
            if t >= next_view {
                next_view = t + 0.05;
                let leader_refs = (0..leaders.len())
                    .map(|k| {
                        match vehicles.iter().find(|v| v.cfg.leader == k) {
                            Some(v) => v.target_now,
                            None => mission_t0.map(|t0| leaders[k].eval(t - t0)),
                        }
                        .map(|s| (s.p[0], s.p[1]))
                    })
                    .collect();
                g.publish(View {
                    phase: phase.name(),
                    leaders: leader_refs,
                    closest_m: recorder.samples.last().map_or(f64::NAN, |s| s.closest),
                    collision_rows: stats.collision_rows,
                    loop_ms: loop_us.last().copied().unwrap_or(0.0) * 1e-3,
                    flying: vehicles
                        .iter()
                        .filter(|v| v.status == Status::Controlled)
                        .count(),
                    active: !matches!(phase, Phase::Idle | Phase::Done),
                });
            }
        }
        if t >= next_status {
            next_status = t + 2.0;
            let flying = vehicles
                .iter()
                .filter(|v| v.status == Status::Controlled)
                .count();
            let closest = recorder.samples.last().map_or(f64::NAN, |s| s.closest);
            info!(
                phase = phase.name(),
                flying,
                collision_rows = stats.collision_rows,
                closest_m = format!("{closest:.2}"),
                loop_us = format!("{:.0}", loop_us.last().copied().unwrap_or(0.0)),
                missed,
                "status"
            );
        }
    }

    // Down: let the last acks out, stop the links and flush the log.
    if let Some(g) = gcs_link.take() {
        g.close().await;
    }
    let _ = stop_tx.send(true);
    for v in &vehicles {
        v.link.join().await;
    }
    if let Some(t) = &tlog {
        if let Err(e) = t.close().await {
            warn!("tlog: {e}");
        }
    }
    let mut outcomes = Vec::new();
    for v in vehicles.iter_mut() {
        v.outcome.lost_at_end = matches!(v.status, Status::Lost { .. });
        outcomes.push(v.outcome.clone());
    }
    let loop_us_p50 = percentile(&mut loop_us, 0.5);
    let loop_us_p99 = percentile(&mut loop_us, 0.99);
    Ok(RunReport {
        recorder,
        leader_of: cfg.vehicles.iter().map(|v| v.leader).collect(),
        outcomes,
        interrupted,
        ticks,
        missed_ticks: missed,
        loop_us_p50,
        loop_us_p99,
        mission_t0: mission_started_at,
    })
}

/// Take-off transfers: from where each vehicle holds to its start point, or (GCS take-off) to
/// `height` above its spawn point.
fn start_takeoff(
    vehicles: &mut [Vehicle],
    t: f64,
    height: Option<f64>,
    mission: &super::settings::Mission,
) -> Result<(), ServiceError> {
    for v in vehicles.iter_mut() {
        let from = v.transfer.as_ref().map_or(v.last_p, |tr| tr.goal);
        let goal = match height {
            Some(h) => Vector3::new(v.cfg.spawn[0], v.cfg.spawn[1], v.cfg.spawn[2] + h),
            None => Vector3::from(v.cfg.position),
        };
        v.transfer = Some(
            Transfer::from_rest(t, from, goal, mission.takeoff_speed, mission.takeoff_accel)
                .map_err(|e| ServiceError::Leader(v.cfg.name.clone(), e.to_string()))?,
        );
    }
    Ok(())
}

/// Approach transfers to the landing slots (the spawn points, assigned nearest first).
fn start_approach(
    vehicles: &mut [Vehicle],
    leaders: &[Leader],
    mission: &super::settings::Mission,
    t: f64,
    t0: f64,
) -> Result<(), ServiceError> {
    let slots: Vec<Vector3<f64>> = vehicles
        .iter()
        .map(|v| Vector3::from(v.cfg.spawn))
        .collect();
    let here: Vec<Vector3<f64>> = vehicles.iter().map(|v| v.last_p).collect();
    let slot_of = super::mission::assign_slots(&here, &slots);
    for (i, v) in vehicles.iter_mut().enumerate() {
        let (cur, off) = match &v.transfer {
            Some(tr) => (tr.leader.clone(), tr.offset),
            None => (leaders[v.cfg.leader].clone(), t0),
        };
        let s = slots[slot_of[i]];
        let goal = Vector3::new(s.x, s.y, s.z + mission.land_approach_height_m);
        v.approach_done_at = None;
        v.transfer = Some(
            Transfer::from_leader(
                &cur,
                t,
                off,
                goal,
                mission.takeoff_speed,
                mission.takeoff_accel,
            )
            .map_err(|e| ServiceError::Leader(v.cfg.name.clone(), e.to_string()))?,
        );
    }
    Ok(())
}

/// Re-plan leader `k` (mission clock `tm`) to rest at `p` with the GCS limits, C⁴ from its
/// current state (`Leader::goto`).
fn replan(
    leaders: &mut [Leader],
    k: usize,
    tm: f64,
    p: Vector3<f64>,
    g: &super::settings::Gcs,
) -> Result<(), String> {
    let now = leaders[k].eval(tm);
    if (now.p[0] - p).norm() < 1e-6 && now.is_at_rest(1e-9) {
        return Ok(());
    }
    leaders[k] = leaders[k]
        .goto(tm, p, g.speed, g.accel)
        .map_err(|e| format!("{}: re-plan failed: {e}", leaders[k].name()))?;
    Ok(())
}

/// POSITION_TARGET_LOCAL_NED echoing an accepted set-point (position only).
fn position_target(p: Vector3<f64>, t: f64) -> MavMessage {
    let ned = frames::enu_to_ned(p);
    MavMessage::POSITION_TARGET_LOCAL_NED(POSITION_TARGET_LOCAL_NED_DATA {
        time_boot_ms: (t * 1e3) as u32,
        x: ned.x as f32,
        y: ned.y as f32,
        z: ned.z as f32,
        vx: 0.0,
        vy: 0.0,
        vz: 0.0,
        afx: 0.0,
        afy: 0.0,
        afz: 0.0,
        yaw: 0.0,
        yaw_rate: 0.0,
        type_mask: PositionTargetTypemask::POSITION_TARGET_TYPEMASK_VX_IGNORE
            | PositionTargetTypemask::POSITION_TARGET_TYPEMASK_VY_IGNORE
            | PositionTargetTypemask::POSITION_TARGET_TYPEMASK_VZ_IGNORE
            | PositionTargetTypemask::POSITION_TARGET_TYPEMASK_AX_IGNORE
            | PositionTargetTypemask::POSITION_TARGET_TYPEMASK_AY_IGNORE
            | PositionTargetTypemask::POSITION_TARGET_TYPEMASK_AZ_IGNORE
            | PositionTargetTypemask::POSITION_TARGET_TYPEMASK_YAW_IGNORE
            | PositionTargetTypemask::POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE,
        coordinate_frame: MavFrame::MAV_FRAME_LOCAL_NED,
    })
}

/// Advance every running waypoint mission: a waypoint is reached once the leader's plan has
/// arrived and every controlled vehicle of the leader is within the acceptance radius (or
/// [`WAYPOINT_GRACE_S`] later, with a warning); after its hold the leader goes on to the next.
#[allow(clippy::too_many_arguments)]
fn run_missions(
    ctl: &mut [LeaderCtl],
    leaders: &mut [Leader],
    vehicles: &[Vehicle],
    g: &Option<GcsLink>,
    gs: &super::settings::Gcs,
    names: &[crate::config::LeaderConfig],
    t: f64,
    t0: f64,
) {
    let tm = t - t0;
    for (k, c) in ctl.iter_mut().enumerate() {
        if c.paused {
            continue;
        }
        let Some(run) = c.mission.as_mut() else {
            continue;
        };
        let wp = run.items[run.idx];
        let seq = (run.seq0 + run.idx) as u16;
        match run.reached_at {
            None => {
                let end = leaders[k].end_time();
                if tm < end {
                    continue;
                }
                let near = vehicles
                    .iter()
                    .filter(|v| v.cfg.leader == k && v.status == Status::Controlled)
                    .all(|v| (v.last_p - wp.p).norm() <= wp.accept_m);
                let late = tm - end > WAYPOINT_GRACE_S;
                if near || late {
                    if !near {
                        say(
                            g,
                            MavSeverity::MAV_SEVERITY_WARNING,
                            &format!("{}: waypoint {seq} not reached, going on", names[k].name),
                        );
                    }
                    info!(leader = %names[k].name, seq, "waypoint reached");
                    run.reached_at = Some(t);
                    if let Some(g) = g {
                        g.leader_msg(
                            k,
                            MavMessage::MISSION_ITEM_REACHED(MISSION_ITEM_REACHED_DATA { seq }),
                        );
                    }
                }
            }
            Some(t1) if t - t1 >= wp.hold_s => {
                run.idx += 1;
                if run.idx == run.items.len() {
                    info!(leader = %names[k].name, "mission complete");
                    say(
                        g,
                        MavSeverity::MAV_SEVERITY_INFO,
                        &format!("{}: mission complete", names[k].name),
                    );
                    c.goal = Some(wp.p);
                    c.mission = None;
                    continue;
                }
                run.reached_at = None;
                let next = run.items[run.idx].p;
                if let Err(e) = replan(leaders, k, tm, next, gs) {
                    say(g, MavSeverity::MAV_SEVERITY_WARNING, &e);
                    c.mission = None;
                    continue;
                }
                if let Some(g) = g {
                    g.leader_msg(
                        k,
                        MavMessage::MISSION_CURRENT(MISSION_CURRENT_DATA { seq: seq + 1 }),
                    );
                }
            }
            Some(_) => {}
        }
    }
}

fn send_setpoint(v: &mut Vehicle, sp: super::follower::Setpoint) {
    let r = frames::flu_to_frd(sp.rates_flu);
    let out = RateSetpoint {
        rates_frd: [r.x as f32, r.y as f32, r.z as f32],
        thrust: sp.thrust as f32,
    };
    if let Err(e) = v.link.send_attitude_target(out) {
        warn!(vehicle = %v.cfg.name, "setpoint not sent: {e}");
    }
}

fn send_land(i: usize, v: &mut Vehicle, tx: &mpsc::Sender<Event>, why: &str) {
    info!(vehicle = %v.cfg.name, why, "NAV_LAND");
    v.outcome.events.push(format!("land ({why})"));
    v.status = Status::Landing;
    let l = v.link.clone();
    let tx = tx.clone();
    tokio::spawn(async move {
        let r = l.land().await;
        let _ = tx.send(Event::LandSent(i, r)).await;
    });
}

async fn abort_bring_up(vehicles: &[Vehicle]) {
    let all = vehicles.iter().map(|v| {
        let l = v.link.clone();
        async move {
            if l.snapshot().heartbeat.is_some_and(|h| h.armed) {
                let _ = l.disarm(false).await;
            }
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

fn sample(
    t: f64,
    vehicles: &[Vehicle],
    leaders: &[Leader],
    mission_t0: Option<f64>,
    law: &SwarmLaw,
    stats: StepStats,
    loop_us: f64,
) -> Sample {
    let snaps: Vec<_> = vehicles.iter().map(|v| v.link.snapshot()).collect();
    let pos: Vec<Vector3<f64>> = vehicles.iter().map(|v| v.last_p).collect();
    let mut closest = f64::NAN;
    let mut closest_dxyz = [f64::NAN; 3];
    for i in 0..pos.len() {
        for j in i + 1..pos.len() {
            let d = pos[i] - pos[j];
            if closest.is_nan() || d.norm() < closest {
                closest = d.norm();
                closest_dxyz = [d.x.abs(), d.y.abs(), d.z.abs()];
            }
        }
    }
    let mut active_min = f64::NAN;
    let mut active_min_dxyz = [f64::NAN; 3];
    let _ = law;
    if stats.collision_rows > 0 {
        active_min = closest;
        active_min_dxyz = closest_dxyz;
    }
    let leader_p: Vec<[f64; 3]> = leaders
        .iter()
        .map(|l| {
            let p = l.eval(mission_t0.map_or(0.0, |t0| t - t0)).p[0];
            [p.x, p.y, p.z]
        })
        .collect();
    Sample {
        t,
        pos: pos.iter().map(|p| [p.x, p.y, p.z]).collect(),
        vel: vehicles
            .iter()
            .map(|v| [v.last_v.x, v.last_v.y, v.last_v.z])
            .collect(),
        rpy_deg: snaps
            .iter()
            .map(|s| s.attitude.map_or([f64::NAN; 3], |q| rpy_deg(&q)))
            .collect(),
        rates: snaps
            .iter()
            .map(|s| s.rates_flu.map_or([f64::NAN; 3], |w| [w.x, w.y, w.z]))
            .collect(),
        thrust: vehicles.iter().map(|v| v.follower.ft).collect(),
        tracking_error: vehicles
            .iter()
            .map(|v| {
                v.target_now
                    .map_or(f64::NAN, |tg| (v.last_p - tg.p[0]).norm())
            })
            .collect(),
        leaders: leader_p,
        stats,
        closest,
        closest_dxyz,
        active_min,
        active_min_dxyz,
        max_tilt_deg: snaps
            .iter()
            .filter_map(|s| s.attitude)
            .map(|q| tilt(&q).to_degrees())
            .fold(0.0, f64::max),
        control_s: loop_us * 1e-6,
        margins: [f64::NAN; 3],
        max_pq_rad_s: snaps
            .iter()
            .filter_map(|s| s.rates_flu)
            .map(|w| w.x.abs().max(w.y.abs()))
            .fold(0.0, f64::max),
    }
}
