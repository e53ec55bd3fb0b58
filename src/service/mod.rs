//! The swarm controller service (in progress).
pub mod demo;
pub mod follower;
pub mod gcs;
pub mod mission;
pub mod run;
pub mod settings;
pub mod truth;
