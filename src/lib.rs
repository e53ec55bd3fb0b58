//! # swarmctl
//!
//! An offboard controller for a swarm of nonlinear quadrotors, after *Unified Position-Attitude
//! Control of a Nonlinear Quadrotor Swarm* (GGPLC). At every control tick the law finds the active
//! constraints (tracking of virtual leaders, pairwise collision avoidance), stabilizes them with
//! fourth-order Baumgarte dynamics and solves one regularized KKT system (eq. 12) for every drone's
//! snap and yaw acceleration; the command is `u = -B⁻¹Aᵀλ = (f̈_t, τ_B)` per drone.
//!
//! The crate is laid out as the architecture:
//!
//! * [`ggplc`]: the generic law, independent of quadrotors (KKT, Baumgarte, tuning).
//! * [`model`]: the quadrotor (eq. 13-20) and the frame conventions ([`model::frames`]).
//! * [`swarm`]: constraint rows: tracking, the collision active set, assembly of eq. 12.
//! * [`leader`]: virtual-leader trajectories with four continuous derivatives.
//! * [`sim`]: an ideal in-process plant and the scenario runner.
//! * [`record`]: scenarios, samples, online summaries, output tables and plots, shared by the
//!   simulator, the service, the sweep and the benchmark.
//! * [`link`]: one MAVLink UDP link per vehicle (knows nothing of the law).
//! * [`service`]: the fixed-rate control loop over all links.
//! * [`config`]: the validated form of `configs/*.toml`.
//! * [`show`]: the drone-show transition generator (`swarmctl show`).
//! * [`view`]: the operator's live 3-D view and the replay of a finished run.
//! * [`progress`]: the progress bars of the long commands.

pub mod bench;
pub use swarm_config as config;
pub mod ggplc;
pub mod leader;
pub mod link;
pub mod model;
pub mod progress;
pub mod record;
pub mod service;
pub mod show;
pub mod sim;
pub mod swarm;
pub mod view;
