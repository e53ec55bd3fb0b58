//! (in progress)
pub mod baumgarte;
pub mod kkt;
pub mod tuning;
pub use baumgarte::Baumgarte;
