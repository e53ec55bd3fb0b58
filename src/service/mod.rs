//! The swarm controller service (in progress).
pub mod follower;
pub mod settings;
