//! One control tick: a plain function of the state and the latest telemetry, events and GCS
//! requests, returning (in [`Control::out`]) the actions to send. It cannot wait on a vehicle:
//! it is not async.

use std::time::Duration;

use mavlink::dialects::common::MavSeverity;
use nalgebra::Vector3;
use tokio::time::Instant;
use tracing::{error, info, warn};

use super::actions::{Action, Event, Telemetry};
use super::state::{Buffers, Control, Flow, Status};
use super::ServiceError;
use crate::leader::Leader;
use crate::link::{HeartbeatInfo, MavLandedState, RateSetpoint};
use crate::model::frames;
use crate::model::quadrotor::tilt;
use crate::record::rpy_deg;
use crate::record::Sample;
use crate::service::follower::{Measurement, Setpoint};
use crate::service::gcs::{Request, View};
use crate::service::mission::Phase;
use crate::swarm::{Obstacle, SwarmLaw};

/// Everything a tick reads.
pub(super) struct TickInput<'a> {
    /// Run clock (s).
    pub t: f64,
    /// The same instant (telemetry ages are measured from it).
    pub now: Instant,
    /// One per vehicle, in config order.
    pub telemetry: &'a [Telemetry],
    pub events: Vec<Event>,
    pub requests: Vec<Request>,
    /// The interrupt (Ctrl-C) has fired.
    pub interrupt: bool,
}

/// How long after a vehicle is brought up (or back) its HEARTBEAT may still show the mode it
/// had before: PX4 sends it at 1 Hz from its own view of the vehicle status.
const MODE_SETTLE: Duration = Duration::from_millis(1500);

/// A controlled vehicle whose HEARTBEAT, sent well after it was brought up at `since`, says it
/// is no longer armed in OFFBOARD: the pilot took over, or a failsafe (offboard loss, low
/// battery, geofence) switched its mode. Offboard control must then stop commanding it.
fn left_offboard(hb: Option<HeartbeatInfo>, since: Option<Instant>) -> bool {
    match (hb, since) {
        (Some(h), Some(since)) => h.received > since + MODE_SETTLE && !(h.offboard && h.armed),
        _ => false,
    }
}

/// A heartbeat arrived within the last `secs` before `now`.
fn heard_since(hb: Option<HeartbeatInfo>, now: Instant, secs: f64) -> bool {
    let since = now.checked_sub(Duration::from_secs_f64(secs.max(0.0)));
    match (hb, since) {
        (Some(h), Some(since)) => h.received >= since,
        _ => false,
    }
}

impl Control {
    /// One tick. The actions to execute are in `self.out` afterwards.
    pub(super) fn tick(&mut self, input: TickInput<'_>) -> Flow {
        match self.tick_inner(input) {
            Ok(true) => Flow::Done,
            Ok(false) => Flow::Continue,
            Err(e) => Flow::Failed(e),
        }
    }

    fn tick_inner(&mut self, input: TickInput<'_>) -> Result<bool, ServiceError> {
        let t = input.t;
        for ev in input.events {
            self.on_event(ev, input.now)?;
        }
        for req in input.requests {
            self.on_request(req, t)?;
        }
        if input.interrupt && !self.interrupted {
            self.on_interrupt(t);
        }
        self.link_health(input.telemetry, input.now, t);
        self.advance_phase(t)?;
        if self.phase == Phase::Done {
            return Ok(true);
        }
        self.geofence();
        let started = std::time::Instant::now();
        self.fly(input.telemetry, input.now, t);
        let loop_us = started.elapsed().as_secs_f64() * 1e6;
        self.law.loop_us.push(loop_us);
        self.report(input.telemetry, t, loop_us);
        Ok(false)
    }

    pub(super) fn on_event(&mut self, ev: Event, now: Instant) -> Result<(), ServiceError> {
        match ev {
            Event::BroughtUp(i, Ok(())) => {
                self.brought_up += 1;
                self.vehicles[i].status = Status::Controlled;
                self.vehicles[i].controlled_at = Some(now);
                info!(vehicle = %self.vehicles[i].cfg.name, "in OFFBOARD (GUIDED for an ArduCopter) and armed");
            }
            Event::BroughtUp(i, Err(e)) => {
                error!(vehicle = %self.vehicles[i].cfg.name, "bring-up failed: {e}");
                self.abort_bring_up();
                return Err(ServiceError::BringUp(e.to_string()));
            }
            Event::LandSent(i, Err(e)) => {
                let v = &mut self.vehicles[i];
                warn!(vehicle = %v.cfg.name, "NAV_LAND: {e}");
                v.outcome
                    .events
                    .push(format!("NAV_LAND not acknowledged: {e}"));
            }
            Event::LandSent(_, Ok(())) => {}
            Event::Aborted => self.aborting = self.aborting.saturating_sub(1),
            Event::Planned(p) => self.pick_up_plan(p)?,
        }
        Ok(())
    }

    /// Interrupt: land everything that flies (or disarm during bring-up).
    pub(super) fn on_interrupt(&mut self, t: f64) {
        self.interrupted = true;
        self.planning = None; // an approach being planned comes too late
        warn!("interrupted: landing every flying vehicle");
        if matches!(self.phase, Phase::BringUp | Phase::Idle | Phase::Ready) {
            self.abort_bring_up();
            self.phase = Phase::Done;
            return;
        }
        for i in 0..self.vehicles.len() {
            if matches!(
                self.vehicles[i].status,
                Status::Controlled | Status::Streaming
            ) {
                self.land(i, "interrupt");
            }
        }
        self.phase = Phase::Landing;
        self.landing_since = Some(t);
    }

    /// Latest positions, link loss and recovery, a vehicle that left OFFBOARD, landed and armed
    /// states.
    fn link_health(&mut self, telemetry: &[Telemetry], now: Instant, t: f64) {
        let in_flight = matches!(
            self.phase,
            Phase::Takeoff { .. } | Phase::Mission { .. } | Phase::Approach { .. }
        );
        for (v, tel) in self.vehicles.iter_mut().zip(telemetry) {
            let s = &tel.snap;
            if let (Some(p), Some(vel), false) = (s.position, s.velocity, tel.lost) {
                v.last_p = p;
                v.last_v = vel;
                v.last_seen_t = t;
            }
            if s.reboots > v.reboots_seen {
                v.reboots_seen = s.reboots;
                if v.status != Status::Landing {
                    warn!(vehicle = %v.cfg.name, network = %v.cfg.network, "rebooted: released, never commanded again this run");
                    let text = format!("{}: rebooted, released", v.label());
                    self.out.say(MavSeverity::MAV_SEVERITY_CRITICAL, text);
                    v.outcome.rebooted = true;
                    v.outcome.events.push(format!("t = {t:.1} s: rebooted"));
                    v.status = Status::Landing;
                }
            }
            match v.status {
                // Back only on a heartbeat sent after the loss: the one kept from before it may
                // describe a vehicle that has since failsafed or restarted.
                Status::Lost { since } if !tel.lost && heard_since(s.heartbeat, now, t - since) => {
                    let offboard = s.heartbeat.is_some_and(|h| h.offboard && h.armed);
                    info!(vehicle = %v.cfg.name, network = %v.cfg.network, offboard, "link back");
                    let text = format!("{}: link back", v.label());
                    self.out.say(MavSeverity::MAV_SEVERITY_NOTICE, text);
                    v.outcome.events.push(format!("t = {t:.1} s: link back"));
                    v.status = if offboard && in_flight {
                        v.follower.reset();
                        v.controlled_at = Some(now);
                        Status::Controlled
                    } else {
                        Status::Landing
                    };
                }
                Status::Controlled if left_offboard(s.heartbeat, v.controlled_at) => {
                    let mode = s.heartbeat.map_or("?".into(), |h| h.mode_name());
                    warn!(vehicle = %v.cfg.name, network = %v.cfg.network, %mode, "left OFFBOARD: the autopilot flies it now (pilot or failsafe); no longer commanded, kept clear of as an obstacle");
                    let text = format!("{}: left OFFBOARD ({mode}), released", v.label());
                    self.out.say(MavSeverity::MAV_SEVERITY_CRITICAL, text);
                    v.outcome.left_offboard = true;
                    v.outcome
                        .events
                        .push(format!("t = {t:.1} s: left OFFBOARD ({mode})"));
                    v.status = Status::Landing;
                }
                Status::Streaming | Status::Controlled if tel.lost => {
                    warn!(vehicle = %v.cfg.name, network = %v.cfg.network, sysid = v.cfg.sysid, "link lost: kept clear of as an obstacle");
                    let text = format!("{}: link lost", v.label());
                    self.out.say(MavSeverity::MAV_SEVERITY_CRITICAL, text);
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
    }

    /// Land every controlled vehicle outside the geofence.
    fn geofence(&mut self) {
        let safety = &self.settings.safety;
        let (Some(lo), Some(hi)) = (safety.geofence_min, safety.geofence_max) else {
            return;
        };
        for i in 0..self.vehicles.len() {
            let v = &self.vehicles[i];
            let p = v.last_p;
            if v.status == Status::Controlled && (0..3).any(|a| p[a] < lo[a] || p[a] > hi[a]) {
                error!(vehicle = %v.cfg.name, "left the geofence at {p:?}: landing it");
                let text = format!("{}: geofence breach, landing it", v.label());
                self.out.say(MavSeverity::MAV_SEVERITY_CRITICAL, text);
                self.land(i, "geofence");
            }
        }
    }

    /// The law over every vehicle that streams or is controlled; the rest are obstacles.
    fn fly(&mut self, telemetry: &[Telemetry], now: Instant, t: f64) {
        let (dt, mission_t0) = (self.dt, self.mission_t0());
        let mut b = std::mem::take(&mut self.law.buffers);
        b.clear();
        let Buffers {
            kin,
            params,
            targets,
            map,
            groups,
            obstacles,
            cmds,
        } = &mut b;
        for (i, (v, tel)) in self.vehicles.iter_mut().zip(telemetry).enumerate() {
            let s = &tel.snap;
            match v.status {
                Status::Streaming | Status::Controlled => {
                    let (Some(p), Some(vel), Some(q)) = (s.position, s.velocity, s.attitude) else {
                        continue;
                    };
                    let age = now
                        .saturating_duration_since(s.position_age_ref)
                        .as_secs_f64()
                        + self.settings.link.latency_s;
                    let m = Measurement { p, v: vel, q, age };
                    let target = match (&v.transfer, mission_t0) {
                        (Some(tr), _) => tr.eval(t),
                        (None, Some(t0)) => self.leaders[v.cfg.leader].eval(t - t0),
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
                Status::Lost { .. } => {
                    // Propagate with the last velocity for up to 1 s, then hold.
                    let tau = (t - v.last_seen_t).clamp(0.0, 1.0);
                    obstacles.push(Obstacle {
                        p: v.last_p + v.last_v * tau,
                        v: Vector3::zeros(),
                    });
                }
                Status::Landing if !v.outcome.landed => obstacles.push(Obstacle {
                    p: v.last_p,
                    v: v.last_v,
                }),
                Status::Landing => {}
            }
        }
        if !kin.is_empty() {
            self.step_law(kin, params, targets, map, groups, obstacles, cmds);
        }
        self.law.buffers = b;
    }

    /// One step of the law over the vehicles `map` (buffers reused from tick to tick).
    #[allow(clippy::too_many_arguments)]
    fn step_law(
        &mut self,
        kin: &[crate::model::Kinematics],
        params: &[crate::model::Params],
        targets: &[crate::leader::LeaderState],
        map: &[usize],
        groups: &[usize],
        obstacles: &[Obstacle],
        cmds: &mut Vec<crate::model::Input>,
    ) {
        let dt = self.dt;
        if map != self.law.prev_map.as_slice() {
            // The law keeps per-index memory (safe mode's activation hysteresis): when the set
            // of controlled vehicles changes, their indices shift, so start it afresh.
            self.law.law =
                SwarmLaw::new(self.law.settings.clone()).with_safe(self.law.safe.clone());
            self.law.prev_map.clear();
            self.law.prev_map.extend_from_slice(map);
        }
        self.law.law.set_leader_groups(groups);
        let result = self.law.law.step(kin, params, targets, obstacles).map(|u| {
            cmds.clear();
            cmds.extend_from_slice(u);
        });
        match result {
            Ok(()) => {
                let u = &cmds;
                self.law.stats = self.law.law.stats();
                for (k, &i) in map.iter().enumerate() {
                    let v = &mut self.vehicles[i];
                    let finite = u[k].ftdd.is_finite() && u[k].tau.iter().all(|x| x.is_finite());
                    let sp = if finite {
                        v.follower.apply(&u[k], dt)
                    } else {
                        warn!(vehicle = %v.cfg.name, "non-finite command: level hover setpoint");
                        v.follower.reset();
                        v.follower.hover_setpoint()
                    };
                    self.out.push(Action::Setpoint(i, rate_setpoint(sp)));
                }
            }
            Err(e) => {
                warn!("law failed ({e}): level hover setpoints");
                for &i in map {
                    let v = &mut self.vehicles[i];
                    v.follower.reset();
                    let sp = v.follower.hover_setpoint();
                    self.out.push(Action::Setpoint(i, rate_setpoint(sp)));
                }
            }
        }
    }

    /// Record a sample, publish the GCS view and log the status line when each is due.
    fn report(&mut self, telemetry: &[Telemetry], t: f64, loop_us: f64) {
        if t >= self.next.record {
            self.next.record = t + self.record_dt;
            let s = self.sample(telemetry, t, loop_us);
            self.record.push(s, self.mission_started_at);
        }
        let closest = self.record.closest();
        let stats = self.law.stats;
        if t >= self.next.view {
            self.next.view = t + 0.05;
            let view = self.view(t, closest, loop_us);
            self.out.push(Action::View(view));
        }
        if t >= self.next.status {
            self.next.status = t + 2.0;
            info!(
                phase = self.phase.name(),
                flying = self.flying(),
                collision_rows = stats.collision_rows,
                closest_m = format!("{closest:.2}"),
                loop_us = format!("{loop_us:.0}"),
                missed = self.missed,
                "status"
            );
        }
    }

    fn view(&self, t: f64, closest_m: f64, loop_us: f64) -> View {
        let mission_t0 = self.mission_t0();
        let leaders = (0..self.leaders.len())
            .map(|k| {
                match self.vehicles.iter().find(|v| v.cfg.leader == k) {
                    Some(v) => v.target_now,
                    None => mission_t0.map(|t0| self.leaders[k].eval(t - t0)),
                }
                .map(|s| (s.p[0], s.p[1]))
            })
            .collect();
        View {
            phase: self.phase.name(),
            leaders,
            closest_m,
            collision_rows: self.law.stats.collision_rows,
            loop_ms: loop_us * 1e-3,
            flying: self.flying(),
            active: !matches!(self.phase, Phase::Idle | Phase::Done),
        }
    }

    fn sample(&self, telemetry: &[Telemetry], t: f64, loop_us: f64) -> Sample {
        let snaps: Vec<_> = telemetry.iter().map(|tel| tel.snap).collect();
        let pos: Vec<Vector3<f64>> = self.vehicles.iter().map(|v| v.last_p).collect();
        let (closest, closest_dxyz) = closest_pair(&pos);
        let stats = self.law.stats;
        let (active_min, active_min_dxyz) = if stats.collision_rows > 0 {
            (closest, closest_dxyz)
        } else {
            (f64::NAN, [f64::NAN; 3])
        };
        let tm = self.mission_t0().map_or(0.0, |t0| t - t0);
        let vs = &self.vehicles;
        Sample {
            t,
            pos: pos.iter().map(|p| [p.x, p.y, p.z]).collect(),
            vel: vs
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
            thrust: vs.iter().map(|v| v.follower.ft).collect(),
            // None for a vehicle lost or released: it no longer follows its last reference.
            tracking_error: vs
                .iter()
                .map(|v| {
                    let gone = matches!(v.status, Status::Lost { .. })
                        || v.outcome.rebooted
                        || v.outcome.left_offboard;
                    match v.target_now {
                        Some(tg) if !gone => (v.last_p - tg.p[0]).norm(),
                        _ => f64::NAN,
                    }
                })
                .collect(),
            leaders: self
                .leaders
                .iter()
                .map(|l| {
                    let p = l.eval(tm).p[0];
                    [p.x, p.y, p.z]
                })
                .collect(),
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
}

/// The closest pair of positions: distance and |dx|, |dy|, |dz| (NaN for fewer than two).
fn closest_pair(pos: &[Vector3<f64>]) -> (f64, [f64; 3]) {
    let mut closest = f64::NAN;
    let mut dxyz = [f64::NAN; 3];
    for i in 0..pos.len() {
        for j in i + 1..pos.len() {
            let d = pos[i] - pos[j];
            if closest.is_nan() || d.norm() < closest {
                closest = d.norm();
                dxyz = [d.x.abs(), d.y.abs(), d.z.abs()];
            }
        }
    }
    (closest, dxyz)
}

/// The follower's setpoint on the wire (FRD body rates).
fn rate_setpoint(sp: Setpoint) -> RateSetpoint {
    let r = frames::flu_to_frd(sp.rates_flu);
    RateSetpoint {
        rates_frd: [r.x as f32, r.y as f32, r.z as f32],
        thrust: sp.thrust as f32,
    }
}
