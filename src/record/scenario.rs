//! A flight ready to integrate or to fly: law settings, leaders and the drones' parameters,
//! names and start states, built once from a [`Config`].

use nalgebra::Vector3;

use crate::config::{Config, VehicleConfig};
use crate::leader::{Leader, LeaderError};
use crate::model::{Params, State};
use crate::swarm::safe::{SafeConfigError, SafeSettings};
use crate::swarm::LawSettings;

#[derive(Debug, thiserror::Error)]
pub enum ScenarioError {
    #[error("{file}: leader `{name}`: {source}")]
    Leader {
        file: String,
        name: String,
        source: LeaderError,
    },
    #[error(transparent)]
    Safe(#[from] SafeConfigError),
}

/// A scenario ready to integrate: parameters, leaders and initial states of every drone.
#[derive(Debug, Clone)]
pub struct Scenario {
    pub name: String,
    pub dt: f64,
    pub t_end: f64,
    pub law: LawSettings,
    /// Safe mode (`[collision]`/`[envelope]`); `None` = the paper's law.
    pub safe: Option<SafeSettings>,
    pub params: Vec<Params>,
    pub leaders: Vec<Leader>,
    /// Leader index of every drone.
    pub leader_of: Vec<usize>,
    pub initial: Vec<State>,
    /// Lowest thrust the law may command, per drone (N).
    pub min_thrust: Vec<f64>,
    /// Name, MAVLink network and system id of every drone (the columns of the long tables).
    pub names: Vec<String>,
    pub networks: Vec<String>,
    pub sysids: Vec<u8>,
}

/// The MAVLink network a vehicle is on.
fn network_of(v: &VehicleConfig) -> String {
    v.network.clone()
}

impl Scenario {
    /// The paper's initial conditions: every state zero except `f_t = m g` and the position.
    pub fn from_config(c: &Config) -> Result<Scenario, ScenarioError> {
        let leaders = c
            .leaders
            .iter()
            .map(|l| {
                Leader::from_config(l).map_err(|source| ScenarioError::Leader {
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
            names: c.vehicles.iter().map(|v| v.name.clone()).collect(),
            networks: c.vehicles.iter().map(network_of).collect(),
            sysids: c.vehicles.iter().map(|v| v.sysid).collect(),
        })
    }

    /// The separation the sphere rows keep (`[collision] d_safe`, m); `None` with the paper's
    /// cuboid rows (paper mode, or an `[envelope]` over the cuboid).
    pub fn d_safe(&self) -> Option<f64> {
        use crate::swarm::collision::CollisionModel;
        self.safe
            .as_ref()
            .filter(|s| s.collision.model == CollisionModel::Sphere)
            .map(|s| s.collision.d_safe)
    }

    pub fn n(&self) -> usize {
        self.initial.len()
    }

    pub fn steps(&self) -> usize {
        (self.t_end / self.dt).round() as usize
    }
}
