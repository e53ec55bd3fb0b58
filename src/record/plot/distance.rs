//! `min_distance.png`: how close the drones came, against the separation the law keeps.
//!
//! * **Sphere model** (safe mode): one panel, the closest pair over all pairs and the closest
//!   active pair, with `d_safe` dashed. The |Δx|, |Δy|, |Δz| of the closest pair are not drawn:
//!   the sphere rows act on the Euclidean distance alone, and the closest pair changes along the
//!   flight, so its components jump from pair to pair and say nothing of the law.
//! * **Cuboid model** (the paper's rows): the paper's Fig. 2/4, the distance on top and below the
//!   closest active pair's |Δ| per axis against the cuboid's `r` (dashed). The rows act inside the
//!   cuboid, so that panel shows 0 … 1.15 max r; anything above is clipped at the frame.

use std::path::Path;

use plotters::prelude::*;

use super::{range, time_panel, Ctx, Frame, PlotError, FONT};

/// The separation the law keeps, drawn as dashed lines.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Separation {
    /// `[collision] model = "sphere"`: one Euclidean distance, `d_safe` (m).
    Sphere { d_safe: f64 },
    /// The paper's cuboid rows: edge `r` per axis (m).
    Cuboid { r: [f64; 3] },
}

/// The distance series of a flight, one value per time in `t` (NaN: none at that time).
#[derive(Debug, Clone, Copy)]
pub struct DistanceSeries<'a> {
    pub t: &'a [f64],
    /// The closest pair over all pairs (NaN with fewer than two drones).
    pub closest: &'a [f64],
    /// The closest pair among the active collision rows (NaN when none is active)...
    pub active: &'a [f64],
    /// ... and its |Δx|, |Δy|, |Δz|.
    pub active_dxyz: &'a [[f64; 3]],
}

const RED: RGBColor = RGBColor(200, 0, 0);
const GREY: RGBColor = RGBColor(150, 150, 150);

/// The closest pair's distance over time against `sep` (see the module docs). Returns the
/// frames drawn: one in sphere mode (or without `sep`), two in cuboid mode.
pub fn min_distance_png(
    path: &Path,
    title: &str,
    s: &DistanceSeries,
    sep: Option<Separation>,
) -> Result<Vec<Frame>, PlotError> {
    let cx = Ctx { path };
    let cuboid = match sep {
        Some(Separation::Cuboid { r }) => Some(r),
        _ => None,
    };
    let size = if cuboid.is_some() {
        (1200, 900)
    } else {
        (1200, 600)
    };
    let root = BitMapBackend::new(path, size).into_drawing_area();
    root.fill(&WHITE).map_err(|e| cx.draw(e))?;
    let body = root
        .titled(title, (FONT, 28).into_font())
        .map_err(|e| cx.draw(e))?;
    let (t0, t1) = range(s.t.iter().copied(), 0.0, 1e-6);
    let d_safe = match sep {
        Some(Separation::Sphere { d_safe }) if d_safe.is_finite() => Some(d_safe),
        _ => None,
    };
    let y_hi = s
        .closest
        .iter()
        .chain(s.active)
        .copied()
        .chain(d_safe)
        .filter(|x| x.is_finite())
        .fold(0.0f64, f64::max);
    let y_hi = if y_hi > 0.0 { y_hi * 1.1 } else { 1.0 };
    let mut series = Vec::new();
    if s.closest.iter().any(|x| x.is_finite()) {
        series.push(("closest pair".to_string(), GREY, s.closest.to_vec()));
    }
    series.push(("closest active pair".to_string(), BLACK, s.active.to_vec()));
    let lines: Vec<(String, RGBColor, f64)> = d_safe
        .map(|d| (format!("d_safe = {d:.2} m"), RED, d))
        .into_iter()
        .collect();
    let Some(r) = cuboid else {
        let frame = time_panel(
            &cx,
            &body,
            "",
            "distance [m]",
            s.t,
            (t0, t1),
            (0.0, y_hi),
            &series,
            &lines,
        )?;
        root.present().map_err(|e| cx.draw(e))?;
        return Ok(vec![frame]);
    };
    let (top, bottom) = body.split_vertically(body.dim_in_pixel().1 / 2);
    let args = (s.t, (t0, t1));
    let f_top = time_panel(
        &cx,
        &top,
        "closest pair",
        "distance [m]",
        args.0,
        args.1,
        (0.0, y_hi),
        &series,
        &[],
    )?;
    let f_bottom = components_panel(&cx, &bottom, s, args.1, r)?;
    root.present().map_err(|e| cx.draw(e))?;
    Ok(vec![f_top, f_bottom])
}

/// The closest active pair's |Δ| per axis against the cuboid's `r` (paper Fig. 2/4, bottom).
fn components_panel(
    cx: &Ctx,
    area: &super::Area,
    s: &DistanceSeries,
    t_range: (f64, f64),
    r: [f64; 3],
) -> Result<Frame, PlotError> {
    let cols = [
        RGBColor(214, 39, 40),
        RGBColor(44, 160, 44),
        RGBColor(31, 119, 180),
    ];
    let axes = ["|Δx|", "|Δy|", "|Δz|"];
    let series: Vec<(String, RGBColor, Vec<f64>)> = (0..3)
        .map(|k| {
            let v = s.active_dxyz.iter().map(|c| c[k]).collect();
            (axes[k].to_string(), cols[k], v)
        })
        .collect();
    let lines: Vec<(String, RGBColor, f64)> = if r[0] == r[1] && r[1] == r[2] {
        // Equal edges would hide each other: one grey line.
        vec![(
            format!("r = {} (all axes)", r[0]),
            RGBColor(90, 90, 90),
            r[0],
        )]
    } else {
        (0..3)
            .map(|k| (format!("r{} = {}", ["x", "y", "z"][k], r[k]), cols[k], r[k]))
            .collect()
    };
    let r_max = r
        .iter()
        .copied()
        .filter(|x| x.is_finite())
        .fold(0.0, f64::max);
    let y_hi = if r_max > 0.0 { 1.15 * r_max } else { 1.0 };
    time_panel(
        cx,
        area,
        "closest active pair, per axis (inside the cuboid)",
        "|Δ| [m]",
        s.t,
        t_range,
        (0.0, y_hi),
        &series,
        &lines,
    )
}
