//! The nonlinear quadrotor of the paper (eq. 13-20) and the frame conventions.
//!
//! * [`quadrotor`]: plant state, eq. 15-20, the analytic `B⁻¹`, an RK4 step.
//! * [`frames`]: ENU/FLU ↔ NED/FRD, the only place frames are converted.
pub mod frames;
pub mod quadrotor;

pub use quadrotor::{Input, Kinematics, Params, State};
