//! The swarm controller service: `swarmctl run` (the control loop over every vehicle link), its
//! GCS face, the follower that turns the law into rate setpoints, the flight plan, and the demo.
pub mod demo;
pub mod follower;
pub mod gcs;
pub mod mission;
pub mod plan;
pub mod run;
pub mod settings;
pub mod signals;
pub mod truth;
