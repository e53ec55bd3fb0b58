//! What the control loop knows: every vehicle's state (no sockets: the links live in the driver),
//! the leaders, the phase and the GCS-driven plans. Built once before the loop.

use std::path::Path;

use nalgebra::Vector3;

use super::actions::Actions;
use super::plan::PendingPlan;
use super::ServiceError;
use crate::config::{Config, Trajectory, VehicleConfig};
use crate::leader::{Leader, LeaderState};
use crate::model::Params;
use crate::service::follower::{Follower, FollowerSettings};
use crate::service::gcs::Waypoint;
use crate::service::mission::{Phase, Transfer};
use crate::service::settings::ServiceSettings;
use crate::swarm::{LawSettings, StepStats, SwarmLaw};

use super::record::Record;
use super::VehicleOutcome;

#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) enum Status {
    /// Setpoints stream; not yet armed in OFFBOARD.
    Streaming,
    /// Armed, OFFBOARD, flown by the law.
    Controlled,
    /// NAV_LAND sent (or failsafe); no longer flown by the law.
    Landing,
    /// Silent longer than the link-loss timeout, since `since` (s of the run clock).
    Lost { since: f64 },
}

pub(super) struct Vehicle {
    pub cfg: VehicleConfig,
    pub params: Params,
    pub follower: Follower,
    pub status: Status,
    /// Own trajectory (hold, take-off, approach) replacing the configured leader.
    pub transfer: Option<Transfer>,
    pub last_p: Vector3<f64>,
    pub last_v: Vector3<f64>,
    pub last_seen_t: f64,
    pub outcome: VehicleOutcome,
    pub target_now: Option<LeaderState>,
    /// When its approach trajectory ended (run clock).
    pub approach_done_at: Option<f64>,
    /// The tick that last made it [`Status::Controlled`] (brought up, or its link back).
    pub controlled_at: Option<tokio::time::Instant>,
    /// Reboots of the vehicle already acted on (the link counts them).
    pub reboots_seen: u32,
}

impl Vehicle {
    /// `name [network/sysid N]` for logs and STATUSTEXT: sysids repeat across networks.
    pub fn label(&self) -> String {
        self.outcome.label()
    }
}

/// A leader as the GCS drives it (see [`crate::service::gcs`]).
#[derive(Debug, Default)]
pub(super) struct LeaderCtl {
    /// The last accepted set-point (ENU).
    pub goal: Option<Vector3<f64>>,
    pub mission: Option<MissionRun>,
    pub paused: bool,
}

/// A running waypoint mission: go to `items[idx]`, wait until every vehicle of the leader is
/// within the acceptance radius, hold, next.
#[derive(Debug)]
pub(super) struct MissionRun {
    pub items: Vec<Waypoint>,
    /// Mission sequence number of `items[0]`.
    pub seq0: usize,
    pub idx: usize,
    pub reached_at: Option<f64>,
}

/// Pending long commands, answered with a final COMMAND_ACK when done.
#[derive(Debug, Default)]
pub(super) struct Pending {
    pub arm: bool,
    pub takeoff: bool,
    pub land: bool,
}

/// The law and its reused buffers.
pub(super) struct LawState {
    pub law: SwarmLaw,
    pub settings: LawSettings,
    pub safe: Option<crate::swarm::safe::SafeSettings>,
    /// The vehicles the law flew last tick (its indices).
    pub prev_map: Vec<usize>,
    pub stats: StepStats,
    /// The law's step times (µs), for the report's percentiles.
    pub loop_us: super::timing::LoopTimes,
    pub buffers: Buffers,
}

/// The law's inputs and outputs, reused from tick to tick.
#[derive(Default)]
pub(super) struct Buffers {
    pub kin: Vec<crate::model::Kinematics>,
    pub params: Vec<Params>,
    pub targets: Vec<LeaderState>,
    /// The vehicle index of each of the law's rows.
    pub map: Vec<usize>,
    pub groups: Vec<usize>,
    pub obstacles: Vec<crate::swarm::Obstacle>,
    pub cmds: Vec<crate::model::Input>,
}

impl Buffers {
    pub fn clear(&mut self) {
        self.kin.clear();
        self.params.clear();
        self.targets.clear();
        self.map.clear();
        self.groups.clear();
        self.obstacles.clear();
        self.cmds.clear();
    }
}

/// When the next sample, GCS view and status line are due (run clock).
#[derive(Debug)]
pub(super) struct Schedule {
    pub record: f64,
    pub view: f64,
    pub status: f64,
}

/// The whole state of the control loop.
pub(super) struct Control {
    pub cfg: Config,
    pub settings: ServiceSettings,
    /// Control period (s).
    pub dt: f64,
    pub record_dt: f64,
    /// Mission length before the automatic landing (s).
    pub duration: f64,
    pub vehicles: Vec<Vehicle>,
    pub leaders: Vec<Leader>,
    pub hold_leader: Vec<bool>,
    pub ground_z: Vec<f64>,
    pub ctl: Vec<LeaderCtl>,
    pub pending: Pending,
    pub phase: Phase,
    pub last_phase: &'static str,
    pub takeoff_height: Option<f64>,
    pub bring_up_started: bool,
    pub brought_up: usize,
    /// Disarm sweeps still running (bring-up waits for them).
    pub aborting: usize,
    pub landing_since: Option<f64>,
    pub transfers_done_at: Option<f64>,
    pub mission_started_at: Option<f64>,
    pub interrupted: bool,
    /// The approach being planned off the tick ([`super::plan`]), and the last plan's id.
    pub planning: Option<PendingPlan>,
    pub plan_seq: u64,
    pub law: LawState,
    pub record: Record,
    pub next: Schedule,
    pub ticks: u64,
    pub missed: u64,
    /// Filled by each tick, executed by the driver.
    pub out: Actions,
}

/// How the loop goes on after a tick.
#[derive(Debug)]
pub(super) enum Flow {
    Continue,
    /// The flight is over (landed, or nothing flew).
    Done,
    /// The bring-up failed: the driver runs the tick's actions (a disarm sweep) and returns this.
    Failed(ServiceError),
}

/// Per leader of `cfg`, the lowest spawn height of its vehicles (the ground its take-off and
/// landing heights count from); 0 for a leader without vehicles.
pub(super) fn ground_z(cfg: &Config) -> Vec<f64> {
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

fn leaders_of(cfg: &Config) -> Result<Vec<Leader>, ServiceError> {
    cfg.leaders
        .iter()
        .map(|l| match l.trajectory {
            Trajectory::Hold => Ok(Leader::stationary(Vector3::zeros())),
            _ => Leader::from_config(l)
                .map_err(|e| ServiceError::Leader(l.name.clone(), e.to_string())),
        })
        .collect()
}

/// The scenario (law settings, recorder layout) needs concrete leaders: a hold leader stands for
/// its (first) vehicle's start point there.
fn scenario_of(cfg: &Config) -> Result<crate::record::Scenario, ServiceError> {
    let mut scenario_cfg = cfg.clone();
    for (k, l) in scenario_cfg.leaders.iter_mut().enumerate() {
        if matches!(l.trajectory, Trajectory::Hold) {
            let position = cfg
                .vehicles
                .iter()
                .find(|v| v.leader == k)
                .map_or([0.0; 3], |v| v.position);
            l.trajectory = Trajectory::Stationary { position };
        }
    }
    crate::record::Scenario::from_config(&scenario_cfg)
        .map_err(|e| ServiceError::Leader("scenario".into(), e.to_string()))
}

fn vehicle_of(v: &VehicleConfig, settings: &ServiceSettings) -> Vehicle {
    let params = Params::from(&v.physical);
    let mut fs = FollowerSettings::new(v.physical.max_thrust_n);
    fs.min_thrust_n = v.physical.min_thrust_n;
    fs.rate_bandwidth =
        (settings.link.rate_bandwidth > 0.0).then_some(settings.link.rate_bandwidth);
    fs.motor_tau = settings.link.motor_tau_s;
    fs.observer_bandwidth = settings.link.observer_bandwidth;
    Vehicle {
        cfg: v.clone(),
        params,
        follower: Follower::new(params, fs),
        status: Status::Streaming,
        transfer: None,
        last_p: Vector3::from(v.spawn),
        last_v: Vector3::zeros(),
        last_seen_t: 0.0,
        outcome: VehicleOutcome {
            name: v.name.clone(),
            network: v.network.clone(),
            sysid: v.sysid,
            landed: false,
            disarmed: false,
            was_lost: false,
            lost_at_end: false,
            left_offboard: false,
            rebooted: false,
            events: vec![],
        },
        target_now: None,
        approach_done_at: None,
        controlled_at: None,
        reboots_seen: 0,
    }
}

impl Control {
    /// The loop's state before the first tick; `first_p` is each vehicle's first reported
    /// position (it holds there until take-off).
    pub fn new(
        cfg: &Config,
        settings: ServiceSettings,
        record_hz: f64,
        out: Option<&Path>,
        first_p: &[Option<Vector3<f64>>],
    ) -> Result<Control, ServiceError> {
        let scenario = scenario_of(cfg)?;
        let law_settings = LawSettings::from_config(&cfg.control);
        let law = SwarmLaw::new(law_settings.clone()).with_safe(scenario.safe.clone());
        let limits = crate::record::Limits::new(cfg, &scenario, settings.safety.safety_distance_m);
        let record = Record::new(&scenario, 1.0 / record_hz, out, limits.without_thrust())
            .map_err(ServiceError::Output)?;
        let mut vehicles: Vec<Vehicle> = cfg
            .vehicles
            .iter()
            .map(|v| vehicle_of(v, &settings))
            .collect();
        for (v, p) in vehicles.iter_mut().zip(first_p) {
            let p = p.unwrap_or(v.last_p);
            v.last_p = p;
            v.transfer = Some(
                Transfer::from_rest(0.0, p, p, 1.0, 1.0)
                    .map_err(|e| ServiceError::Leader(v.cfg.name.clone(), e.to_string()))?,
            );
        }
        let phase = if settings.mission.wait_for_gcs {
            Phase::Idle
        } else {
            Phase::BringUp
        };
        let leaders = leaders_of(cfg)?;
        Ok(Control {
            dt: 1.0 / cfg.control.rate_hz,
            record_dt: 1.0 / record_hz,
            duration: settings.mission.duration_s.unwrap_or(cfg.t_end),
            vehicles,
            ctl: (0..leaders.len()).map(|_| LeaderCtl::default()).collect(),
            leaders,
            hold_leader: cfg
                .leaders
                .iter()
                .map(|l| matches!(l.trajectory, Trajectory::Hold))
                .collect(),
            ground_z: ground_z(cfg),
            pending: Pending::default(),
            phase,
            last_phase: "",
            takeoff_height: None,
            bring_up_started: false,
            brought_up: 0,
            aborting: 0,
            landing_since: None,
            transfers_done_at: None,
            mission_started_at: None,
            interrupted: false,
            planning: None,
            plan_seq: 0,
            law: LawState {
                law,
                settings: law_settings,
                safe: scenario.safe.clone(),
                prev_map: Vec::new(),
                stats: StepStats::default(),
                loop_us: Default::default(),
                buffers: Buffers::default(),
            },
            record,
            next: Schedule {
                record: 0.0,
                view: 0.0,
                status: 2.0,
            },
            ticks: 0,
            missed: 0,
            out: Actions::default(),
            cfg: cfg.clone(),
            settings,
        })
    }

    /// The mission clock's origin, in the mission phase (and while the approach that ends it is
    /// planned: the vehicles keep following their leaders until then).
    pub fn mission_t0(&self) -> Option<f64> {
        match self.phase {
            Phase::Mission { t0 } => Some(t0),
            Phase::Approach { .. } => self.planning.as_ref().and_then(|p| p.mission_t0),
            _ => None,
        }
    }

    pub fn flying(&self) -> usize {
        self.vehicles
            .iter()
            .filter(|v| v.status == Status::Controlled)
            .count()
    }
}
