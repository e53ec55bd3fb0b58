//! The ideal in-process plant and the scenario runner.
//!
//! [`Simulation`] integrates every drone's nonlinear rigid body (eq. 15-16) with constant-step RK4;
//! the law is evaluated once per step and its command `u = (f̈_t, τ_B)` held over the step, as in
//! the paper (§III-E, §IV). The law is handed p̈ and p⃛ from eq. 15 and 17, never integrated
//! copies, so hover thrust settles at exactly m g. [`run`] drives a whole scenario, records a
//! [`record::Recorder`] and produces a [`record::Summary`]; [`output`] writes the files.

pub mod output;
pub mod plot;
pub mod record;
pub mod sweep;

use std::time::Instant;

use nalgebra::{UnitQuaternion, Vector3};

use crate::config::Config;
use crate::leader::{Leader, LeaderError, LeaderState};
use crate::model::quadrotor::rk4_step;
use crate::model::{Input, Kinematics, Params, State};
use crate::swarm::safe::SafeSettings;
use crate::swarm::{LawError, LawSettings, StepStats, SwarmLaw};

#[derive(Debug, thiserror::Error)]
pub enum SimError {
    #[error("{file}: leader `{name}`: {source}")]
    Leader {
        file: String,
        name: String,
        source: LeaderError,
    },
    #[error("t = {t:.3} s: {source}")]
    Law { t: f64, source: LawError },
    #[error("t = {t:.3} s: drone {drone} diverged (non-finite state)")]
    Diverged { t: f64, drone: usize },
    #[error("writing outputs: {0}")]
    Output(String),
    #[error(transparent)]
    Safe(#[from] crate::swarm::safe::SafeConfigError),
}

/// A scenario ready to integrate: parameters, leaders and initial states of every drone.
#[derive(Debug, Clone)]
pub struct Scenario {
    pub name: String,
    pub dt: f64,
    pub t_end: f64,
    pub law: LawSettings,
    /// Safe mode (`[collision]`/`[envelope]`, issue 7); `None` = the paper's law.
    pub safe: Option<SafeSettings>,
    pub params: Vec<Params>,
    pub leaders: Vec<Leader>,
    /// Leader index of every drone.
    pub leader_of: Vec<usize>,
    pub initial: Vec<State>,
    /// Lowest thrust the law may command, per drone (N).
    pub min_thrust: Vec<f64>,
}

impl Scenario {
    /// The paper's initial conditions: every state zero except `f_t = m g` and the position.
    pub fn from_config(c: &Config) -> Result<Scenario, SimError> {
        let leaders = c
            .leaders
            .iter()
            .map(|l| {
                Leader::from_config(l).map_err(|source| SimError::Leader {
                    file: c.file.display().to_string(),
                    name: l.name.clone(),
                    source,
                })
            })
            .collect::<Result<Vec<_>, _>>()?;
        let params: Vec<Params> = c
            .vehicles
            .iter()
            .map(|v| Params::from(&v.physical))
            .collect();
        let initial = c
            .vehicles
            .iter()
            .zip(&params)
            .map(|(v, p)| State::hover(Vector3::from(v.position), p))
            .collect();
        Ok(Scenario {
            name: c.name.clone(),
            dt: c.dt,
            t_end: c.t_end,
            law: LawSettings::from_config(&c.control),
            safe: SafeSettings::from_config(c)?,
            params,
            leaders,
            leader_of: c.vehicles.iter().map(|v| v.leader).collect(),
            initial,
            min_thrust: c.vehicles.iter().map(|v| v.physical.min_thrust_n).collect(),
        })
    }

    pub fn n(&self) -> usize {
        self.initial.len()
    }

    pub fn steps(&self) -> usize {
        (self.t_end / self.dt).round() as usize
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
        self.kin.clear();
        self.kin.extend(
            self.states
                .iter()
                .zip(&sc.params)
                .map(|(s, p)| Kinematics::from_state(s, p, Vector3::zeros())),
        );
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

/// How [`run`] reports progress.
#[derive(Debug, Clone, Copy, Default)]
pub struct RunOptions {
    /// Print progress to stderr when the run takes more than a few seconds.
    pub progress: bool,
}

/// Run a scenario to its end, recording everything.
pub fn run(scenario: Scenario, opts: RunOptions) -> Result<record::Recorder, SimError> {
    let steps = scenario.steps();
    let mut sim = Simulation::new(scenario);
    let mut rec = record::Recorder::new(&sim.scenario);
    let wall = Instant::now();
    let mut last_print = 0.0;
    for _ in 0..steps {
        let stats = sim.control()?;
        rec.record(&sim, stats);
        sim.integrate()?;
        if opts.progress {
            let el = wall.elapsed().as_secs_f64();
            if el > 3.0 && el - last_print > 2.0 {
                last_print = el;
                eprintln!(
                    "  t = {:6.2} / {:.2} s  ({:.0}%)",
                    sim.t,
                    sim.scenario.t_end,
                    100.0 * sim.t / sim.scenario.t_end
                );
            }
        }
    }
    // The final state, with the command that would follow.
    let stats = sim.control()?;
    rec.record(&sim, stats);
    Ok(rec)
}

/// Roll, pitch, yaw in degrees (ZYX, eq. 13).
pub fn rpy_deg(q: &UnitQuaternion<f64>) -> [f64; 3] {
    let (r, p, y) = crate::model::quadrotor::euler_zyx(q);
    [r.to_degrees(), p.to_degrees(), y.to_degrees()]
}
