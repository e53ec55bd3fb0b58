//! TEMPORARY stand-in (replaced on merge).
use std::path::Path;
#[derive(Debug, thiserror::Error)]
#[error("plot")]
pub struct PlotError;
pub fn trajectories_png(
    _p: &Path,
    _t: &str,
    _d: &[Vec<[f64; 3]>],
    _l: &[Vec<[f64; 3]>],
) -> Result<(), PlotError> {
    Ok(())
}
pub fn min_distance_png(
    _p: &Path,
    _t: &str,
    _x: &[f64],
    _d: &[f64],
    _c: &[[f64; 3]],
    _th: Option<[f64; 3]>,
    _s: Option<f64>,
) -> Result<(), PlotError> {
    Ok(())
}
pub fn thrust_png(
    _p: &Path,
    _t: &str,
    _x: &[f64],
    _th: &[Vec<f64>],
    _h: Option<f64>,
) -> Result<(), PlotError> {
    Ok(())
}
