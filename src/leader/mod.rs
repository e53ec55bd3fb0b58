//! TEMPORARY stand-in (replaced on merge).
use crate::config::{LeaderConfig, Trajectory};
use nalgebra::Vector3;
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LeaderState {
    pub p: [Vector3<f64>; 5],
}
#[derive(Debug, Clone)]
pub struct Leader {
    p: Vector3<f64>,
}
#[derive(Debug, thiserror::Error)]
#[error("leader")]
pub struct LeaderError;
impl Leader {
    pub fn from_config(c: &LeaderConfig) -> Result<Leader, LeaderError> {
        match &c.trajectory {
            Trajectory::Stationary { position } => Ok(Leader {
                p: Vector3::from(*position),
            }),
            _ => Err(LeaderError),
        }
    }
    pub fn stationary(p: Vector3<f64>) -> Leader {
        Leader { p }
    }
    pub fn eval(&self, _t: f64) -> LeaderState {
        LeaderState {
            p: [
                self.p,
                Vector3::zeros(),
                Vector3::zeros(),
                Vector3::zeros(),
                Vector3::zeros(),
            ],
        }
    }
}
