//! The ideal in-process plant and the scenario runner.
//!
//! [`Simulation`] integrates every drone's nonlinear rigid body (eq. 15-16) with constant-step RK4;
//! the law is evaluated once per step and its command `u = (f̈_t, τ_B)` held over the step, as in
//! the paper (§III-E, §IV). The law is handed p̈ and p⃛ from eq. 15 and 17, never integrated
//! copies, so hover thrust settles at exactly m g. [`run`] drives a whole scenario and keeps every
//! sample in a [`Recorder`]; [`fly`] streams a scenario of any size to disk in bounded memory
//! ([`crate::record::stream`]) and returns its [`Summary`].

pub mod shard;
pub mod sweep;

use std::path::Path;
use std::time::Instant;

use nalgebra::Vector3;

use crate::leader::LeaderState;
use crate::model::quadrotor::{rk4_step, tilt};
use crate::model::{Input, Kinematics, State};
use crate::record::closest::ClosestPair;
use crate::record::output::OutputError;
use crate::record::stream::{StreamOptions, Streamer};
use crate::record::{rpy_deg, Limits, Recorder, Sample, Scenario, ScenarioError, Summary};
use crate::swarm::envelope;
use crate::swarm::{LawError, StepStats, SwarmLaw};

#[derive(Debug, thiserror::Error)]
pub enum SimError {
    #[error(transparent)]
    Scenario(#[from] ScenarioError),
    #[error("t = {t:.3} s: {source}")]
    Law { t: f64, source: LawError },
    #[error("t = {t:.3} s: drone {drone} diverged (non-finite state)")]
    Diverged { t: f64, drone: usize },
    #[error("writing outputs: {0}")]
    Output(String),
}

impl From<OutputError> for SimError {
    fn from(e: OutputError) -> Self {
        SimError::Output(e.0)
    }
}

/// The closed loop: plant states, the law, and the last command.
pub struct Simulation {
    pub scenario: Scenario,
    pub t: f64,
    pub step_index: usize,
    pub states: Vec<State>,
    pub law: SwarmLaw,
    pub inputs: Vec<Input>,
    kin: Vec<Kinematics>,
    targets: Vec<LeaderState>,
    leader_now: Vec<LeaderState>,
    /// Wall time of the last control computation (active set + assembly + solve + u), seconds.
    pub last_control_s: f64,
}

impl Simulation {
    pub fn new(scenario: Scenario) -> Self {
        let mut law = SwarmLaw::new(scenario.law.clone()).with_safe(scenario.safe.clone());
        law.set_leader_groups(&scenario.leader_of);
        let states = scenario.initial.clone();
        let n = states.len();
        Simulation {
            scenario,
            t: 0.0,
            step_index: 0,
            states,
            law,
            inputs: vec![Input::default(); n],
            kin: Vec::with_capacity(n),
            targets: Vec::with_capacity(n),
            leader_now: Vec::new(),
            last_control_s: 0.0,
        }
    }

    /// States of all leaders at the current time.
    pub fn leader_states(&self) -> Vec<LeaderState> {
        self.scenario
            .leaders
            .iter()
            .map(|l| l.eval(self.t))
            .collect()
    }

    /// Evaluate the law at the current state (the timed part) and store the command.
    pub fn control(&mut self) -> Result<StepStats, SimError> {
        let sc = &self.scenario;
        self.leader_now.clear();
        self.leader_now
            .extend(sc.leaders.iter().map(|l| l.eval(self.t)));
        let started = Instant::now();
        // On the law's threads for a large swarm (the same bits).
        self.law
            .kinematics_into(&self.states, &sc.params, &mut self.kin);
        self.targets.clear();
        self.targets
            .extend(sc.leader_of.iter().map(|&k| self.leader_now[k]));
        let u = self
            .law
            .step(&self.kin, &sc.params, &self.targets, &[])
            .map_err(|source| SimError::Law { t: self.t, source })?;
        self.inputs.copy_from_slice(u);
        self.last_control_s = started.elapsed().as_secs_f64();
        Ok(self.law.stats())
    }

    /// Integrate one step of `dt` with the stored command held. Thrust is kept above the
    /// configured minimum (B⁻¹ needs f_t > 0).
    pub fn integrate(&mut self) -> Result<(), SimError> {
        let dt = self.scenario.dt;
        for (i, (s, u)) in self.states.iter_mut().zip(&self.inputs).enumerate() {
            let par = &self.scenario.params[i];
            let mut next = rk4_step(s, u, par, dt);
            let fmin = self.scenario.min_thrust[i];
            if next.ft < fmin {
                next.ft = fmin;
                next.ftd = next.ftd.max(0.0);
            }
            if !(next
                .p
                .iter()
                .chain(next.v.iter())
                .chain(next.w.iter())
                .all(|x| x.is_finite())
                && next.ft.is_finite())
            {
                return Err(SimError::Diverged {
                    t: self.t,
                    drone: i,
                });
            }
            *s = next;
        }
        self.step_index += 1;
        self.t = self.step_index as f64 * dt;
        Ok(())
    }
}

impl Simulation {
    /// The current instant into `s` (its buffers reused): states, leaders, the closest pair
    /// (exact, from `closest`), the closest active pair, and the envelope margins.
    pub fn fill_sample(&self, s: &mut Sample, stats: StepStats, closest: &mut ClosestPair) {
        let sc = &self.scenario;
        s.t = self.t;
        s.pos.clear();
        s.pos
            .extend(self.states.iter().map(|x| [x.p.x, x.p.y, x.p.z]));
        s.vel.clear();
        s.vel
            .extend(self.states.iter().map(|x| [x.v.x, x.v.y, x.v.z]));
        s.rpy_deg.clear();
        s.rpy_deg.extend(self.states.iter().map(|x| rpy_deg(&x.q)));
        s.rates.clear();
        s.rates
            .extend(self.states.iter().map(|x| [x.w.x, x.w.y, x.w.z]));
        s.thrust.clear();
        s.thrust.extend(self.states.iter().map(|x| x.ft));
        s.tracking_error.clear();
        s.tracking_error.extend(
            self.states
                .iter()
                .zip(&sc.leader_of)
                .map(|(x, &k)| (x.p - self.leader_now[k].p[0]).norm()),
        );
        s.leaders.clear();
        s.leaders.extend(
            self.leader_now
                .iter()
                .map(|l| [l.p[0].x, l.p[0].y, l.p[0].z]),
        );
        s.stats = stats;
        self.fill_distances(s, closest);
        s.max_tilt_deg = self
            .states
            .iter()
            .map(|x| tilt(&x.q).to_degrees())
            .fold(0.0, f64::max);
        s.control_s = self.last_control_s;
        s.max_pq_rad_s = self
            .states
            .iter()
            .map(|x| x.w.x.abs().max(x.w.y.abs()))
            .fold(0.0, f64::max);
        s.margins = self.margins();
    }

    /// The closest pair over all pairs and the per-axis minima over the active pairs.
    // `!(x >= y)` is deliberate: it is true for NaN as well, so the first pair sets the minimum.
    #[allow(clippy::neg_cmp_op_on_partial_ord)]
    fn fill_distances(&self, s: &mut Sample, closest: &mut ClosestPair) {
        let p: Vec<Vector3<f64>> = self.states.iter().map(|x| x.p).collect();
        match closest.find(&p) {
            Some(c) => (s.closest, s.closest_dxyz) = (c.distance, c.dxyz),
            None => (s.closest, s.closest_dxyz) = (f64::NAN, [f64::NAN; 3]),
        }
        s.active_min = f64::NAN;
        s.active_min_dxyz = [f64::NAN; 3];
        for &(i, j) in self.law.pairs() {
            let d = p[i as usize] - p[j as usize];
            let n = d.norm();
            if !(n >= s.active_min) {
                s.active_min = n;
            }
            for a in 0..3 {
                if !(d[a].abs() >= s.active_min_dxyz[a]) {
                    s.active_min_dxyz[a] = d[a].abs();
                }
            }
        }
    }

    /// Smallest envelope margins over the drones: thrust (units of m g), tilt (deg), roll/pitch
    /// rate (rad/s); NaN without an `[envelope]` or for a limit that is off.
    fn margins(&self) -> [f64; 3] {
        let Some(e) = self
            .scenario
            .safe
            .as_ref()
            .and_then(|s| s.envelope.as_ref())
        else {
            return [f64::NAN; 3];
        };
        let mut m = [f64::INFINITY; 3];
        for (s, par) in self.states.iter().zip(&self.scenario.params) {
            let k = Kinematics::from_state(s, par, Vector3::zeros());
            let x = envelope::margins(&k, par, e);
            m[0] = m[0].min(x[0] / (par.mass * par.g));
            m[1] = m[1].min(x[1].to_degrees());
            m[2] = m[2].min(x[2]);
        }
        m.map(|v| if v.is_finite() { v } else { f64::NAN })
    }
}

/// How [`run`] and [`fly`] report progress.
#[derive(Debug, Clone, Copy, Default)]
pub struct RunOptions {
    /// A progress bar on stderr ([`crate::progress`]: only on a terminal, not with `-q`) and
    /// an info log line at the start.
    pub progress: bool,
}

/// Where a flight stopped early: the time and drone of a non-finite state.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Halt {
    pub t: f64,
    pub drone: usize,
}

/// Fly `scenario` to its end, handing every tick's sample (the initial state through the final
/// one, with the command that would follow) to `tick`. A non-finite state stops the flight: the
/// last sample handed over is the last finite one, and the [`Halt`] says where.
fn fly_with(
    scenario: Scenario,
    opts: RunOptions,
    mut tick: impl FnMut(&Sample) -> Result<(), SimError>,
) -> Result<(Sample, Option<Halt>), SimError> {
    let steps = scenario.steps();
    let pb = match opts.progress {
        true => {
            tracing::info!(scenario = %scenario.name, drones = scenario.n(), steps, "sim: flying");
            crate::progress::bar(steps as u64, &format!("sim {}", scenario.name))
        }
        false => indicatif::ProgressBar::hidden(),
    };
    let mut sim = Simulation::new(scenario);
    let mut closest = ClosestPair::new();
    let mut sample = Sample::default();
    for _ in 0..steps {
        let stats = sim.control()?;
        sim.fill_sample(&mut sample, stats, &mut closest);
        tick(&sample)?;
        match sim.integrate() {
            Ok(()) => {}
            Err(SimError::Diverged { t, drone }) => {
                let t = t + sim.scenario.dt;
                return Ok((sample, Some(Halt { t, drone })));
            }
            Err(e) => return Err(e),
        }
        pb.inc(1);
    }
    pb.finish_and_clear();
    let stats = sim.control()?;
    sim.fill_sample(&mut sample, stats, &mut closest);
    tick(&sample)?;
    Ok((sample, None))
}

/// Run a scenario to its end, keeping every sample in memory; a non-finite state is
/// [`SimError::Diverged`] (at the time of the step that produced it).
pub fn run(scenario: Scenario, opts: RunOptions) -> Result<Recorder, SimError> {
    let mut rec = Recorder::new(&scenario);
    let (_, halt) = fly_with(scenario, opts, |s| {
        rec.samples.push(s.clone());
        Ok(())
    })?;
    match halt {
        Some(Halt { t, drone }) => Err(SimError::Diverged { t, drone }),
        None => Ok(rec),
    }
}

/// Run a scenario to its end, streaming its tables into `dir` (created if needed) and
/// summarising every tick online; writes `summary.json` (and the plots if asked) at the end.
///
/// With `limits` the summary carries the flight's verdict ([`crate::record::verdict`]), and a
/// non-finite state ends the flight early as a verdict reason (the summary covers the ticks
/// before it); without, a non-finite state is [`SimError::Diverged`].
pub fn fly(
    scenario: Scenario,
    dir: &Path,
    stream: StreamOptions,
    opts: RunOptions,
    limits: Option<Limits>,
) -> Result<Summary, SimError> {
    let leader_of = scenario.leader_of.clone();
    let mut out = Streamer::create(&scenario, dir, stream)?;
    let judged = limits.is_some();
    if let Some(l) = limits {
        out = out.with_verdict(l);
    }
    let (last, halt) = fly_with(scenario, opts, |s| Ok(out.tick(s)?))?;
    if let Some(Halt { t, drone }) = halt {
        if !judged {
            return Err(SimError::Diverged { t, drone });
        }
        out.halt(t, drone);
    }
    Ok(out.finish(&last, &leader_of)?)
}

#[cfg(test)]
mod tests;
