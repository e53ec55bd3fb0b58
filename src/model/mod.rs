//! The nonlinear quadrotor of the paper (eq. 13-20) and the frame conventions.
pub mod frames;
