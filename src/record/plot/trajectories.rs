//! `trajectories.png`: the drones' paths in three projections, and which colour is which drone.
//!
//! * Each panel is at equal scale on both axes when their spans are comparable (the smaller at
//!   least half the larger); otherwise each axis is fitted to its own data, with a span of at
//!   least [`MIN_SPAN_M`], and the caption says "not to scale". A flat flight's x-z and y-z
//!   panels thus show the height on a 1 m axis, not a flat line on the x-y panel's ±10 m.
//! * A strip on the right names the drones in their colours (the config's vehicle names); above
//!   [`LEGEND_MAX`] drones it is a colour bar along the config order, with the first, middle and
//!   last names.

use std::path::Path;

use plotters::prelude::*;

use super::{color, finite3, label, ramp, range, runs, stationary, Area, Ctx, Frame, PlotError};
use super::{segments, Chart2d, FONT};

/// Most drones named one by one in the legend; more get a colour bar.
pub const LEGEND_MAX: usize = 24;

/// Smallest axis span of a panel fitted to its own data (m).
pub const MIN_SPAN_M: f64 = 1.0;

/// Width of the legend strip (px).
const LEGEND_W: u32 = 220;

/// The axis ranges of a panel from its data on each axis, and whether they are to scale.
pub(super) fn panel_ranges(
    a: impl Iterator<Item = f64>,
    b: impl Iterator<Item = f64>,
) -> ((f64, f64), (f64, f64), bool) {
    let (a0, a1) = range(a, 0.06, MIN_SPAN_M);
    let (b0, b1) = range(b, 0.06, MIN_SPAN_M);
    let (sa, sb) = (a1 - a0, b1 - b0);
    if sa.min(sb) < 0.5 * sa.max(sb) {
        return ((a0, a1), (b0, b1), false);
    }
    // Equal scale: give both axes the larger span (the panel is about square).
    let half = 0.5 * sa.max(sb);
    let (ca, cb) = (0.5 * (a0 + a1), 0.5 * (b0 + b1));
    ((ca - half, ca + half), (cb - half, cb + half), true)
}

/// Drone trajectories in three projections (x-y, x-z, y-z), each drone a coloured line with a
/// circle at its start and a square at its end, named in the legend strip by `names` (the
/// config's names, in the order of `drones`); leader paths in black, stationary leaders (goals)
/// as black crosses. Returns the three panels' frames.
pub fn trajectories_png(
    path: &Path,
    title: &str,
    drones: &[Vec<[f64; 3]>],
    names: &[String],
    leaders: &[Vec<[f64; 3]>],
) -> Result<Vec<Frame>, PlotError> {
    let cx = Ctx { path };
    let root = BitMapBackend::new(path, (1800 + LEGEND_W, 680)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| cx.draw(e))?;
    let body = root
        .titled(title, (FONT, 30).into_font())
        .map_err(|e| cx.draw(e))?;
    let (plots, strip) = body.split_horizontally(1800);
    let panels = plots.split_evenly((1, 3));
    let proj: [(usize, usize, &str); 3] = [(0, 1, "x-y (top)"), (0, 2, "x-z"), (1, 2, "y-z")];
    let mut frames = Vec::with_capacity(3);
    for (panel, &(a, b, name)) in panels.iter().zip(proj.iter()) {
        frames.push(projection(&cx, panel, drones, leaders, (a, b, name))?);
    }
    legend_strip(&strip, names, drones.len()).map_err(|e| cx.draw(e))?;
    root.present().map_err(|e| cx.draw(e))?;
    Ok(frames)
}

/// One projection panel: axes `a` (horizontal) and `b` of the ENU position.
fn projection(
    cx: &Ctx,
    panel: &Area,
    drones: &[Vec<[f64; 3]>],
    leaders: &[Vec<[f64; 3]>],
    (a, b, name): (usize, usize, &str),
) -> Result<Frame, PlotError> {
    let axes = ["x [m]", "y [m]", "z [m]"];
    let all = || {
        drones
            .iter()
            .chain(leaders.iter())
            .flat_map(|d| d.iter())
            .filter(|p| finite3(p))
    };
    let (ra, rb, to_scale) = panel_ranges(all().map(|p| p[a]), all().map(|p| p[b]));
    let caption = match to_scale {
        true => name.to_string(),
        false => format!("{name} (not to scale)"),
    };
    let mut chart = ChartBuilder::on(panel)
        .caption(caption, (FONT, 22))
        .margin(12)
        .x_label_area_size(45)
        .y_label_area_size(55)
        .build_cartesian_2d(ra.0..ra.1, rb.0..rb.1)
        .map_err(|e| cx.draw(e))?;
    chart
        .configure_mesh()
        .x_desc(axes[a])
        .y_desc(axes[b])
        .label_style((FONT, 15))
        .axis_desc_style((FONT, 17))
        .light_line_style(RGBColor(235, 235, 235))
        .draw()
        .map_err(|e| cx.draw(e))?;
    for (i, d) in drones.iter().enumerate() {
        let col = color(i, drones.len());
        let style = ShapeStyle::from(&col).stroke_width(2);
        for r in runs(d.iter().map(|p| (p[a], p[b]))) {
            chart
                .draw_series(segments(r, style))
                .map_err(|e| cx.draw(e))?;
        }
        let fin: Vec<&[f64; 3]> = d.iter().filter(|p| finite3(p)).collect();
        if let (Some(s), Some(e)) = (fin.first(), fin.last()) {
            chart
                .draw_series(std::iter::once(Circle::new((s[a], s[b]), 5, col.filled())))
                .map_err(|e| cx.draw(e))?;
            chart
                .draw_series(std::iter::once(
                    EmptyElement::at((e[a], e[b]))
                        + Rectangle::new([(-5, -5), (5, 5)], col.filled()),
                ))
                .map_err(|e| cx.draw(e))?;
        }
    }
    for l in leaders {
        draw_leader(&mut chart, l, a, b).map_err(|e| cx.draw(e))?;
    }
    // Legend of the markers in the first panel only.
    if a == 0 && b == 1 {
        legend_markers(&mut chart, !drones.is_empty(), !leaders.is_empty())
            .map_err(|e| cx.draw(e))?;
    }
    Ok(Frame::of(&chart.plotting_area().strip_coord_spec()))
}

type DrawResult = Result<(), String>;

/// A leader: a cross if it stays put, else a dashed black path with a cross at its end.
fn draw_leader(chart: &mut Chart2d<'_, '_>, l: &[[f64; 3]], a: usize, b: usize) -> DrawResult {
    let s = |e: DrawingAreaErrorKind<_>| e.to_string();
    let cross = |p: &[f64; 3]| Cross::new((p[a], p[b]), 7, BLACK.stroke_width(2));
    if let Some(p) = stationary(l) {
        chart.draw_series(std::iter::once(cross(&p))).map_err(s)?;
        return Ok(());
    }
    for r in runs(l.iter().map(|p| (p[a], p[b]))) {
        chart
            .draw_series(DashedLineSeries::new(r, 8, 4, BLACK.stroke_width(2)))
            .map_err(s)?;
    }
    if let Some(e) = l.iter().rev().find(|p| finite3(p)) {
        chart.draw_series(std::iter::once(cross(e))).map_err(s)?;
    }
    Ok(())
}

/// The strip right of the panels: every drone's name in its colour, or a colour bar.
fn legend_strip(strip: &Area, names: &[String], n: usize) -> DrawResult {
    let s = |e: DrawingAreaErrorKind<_>| e.to_string();
    if n == 0 {
        return Ok(());
    }
    let font = (FONT, 15).into_font();
    let head = format!("drones ({n})");
    strip
        .draw(&Text::new(head, (10, 60), (FONT, 17).into_font()))
        .map_err(s)?;
    if n <= LEGEND_MAX {
        for i in 0..n {
            let y = 90 + 22 * i as i32;
            let col = color(i, n);
            strip
                .draw(&PathElement::new(
                    vec![(10, y + 8), (38, y + 8)],
                    col.stroke_width(3),
                ))
                .map_err(s)?;
            strip
                .draw(&Text::new(label(names, i), (46, y), font.clone()))
                .map_err(s)?;
        }
        return Ok(());
    }
    // A colour bar from the first drone (top) to the last, in config order.
    let (top, bottom) = (90, 560);
    for y in top..bottom {
        let f = (y - top) as f64 / (bottom - top - 1) as f64;
        strip
            .draw(&Rectangle::new([(10, y), (38, y + 1)], ramp(f).filled()))
            .map_err(s)?;
    }
    for (k, y) in [(0, top), (n / 2, (top + bottom) / 2), (n - 1, bottom - 14)] {
        strip
            .draw(&Text::new(label(names, k), (46, y), font.clone()))
            .map_err(s)?;
    }
    strip
        .draw(&Text::new("config order", (10, bottom + 14), font))
        .map_err(s)?;
    Ok(())
}

/// Legend entries for the start/end markers and the leader glyphs (errors as text).
fn legend_markers<'a, 'b: 'a>(
    chart: &mut Chart2d<'a, 'b>,
    drones: bool,
    leaders: bool,
) -> DrawResult {
    let s = |e: DrawingAreaErrorKind<_>| e.to_string();
    let grey = RGBColor(90, 90, 90);
    // Series of no points: only their legend glyphs show.
    let off = std::iter::empty::<(f64, f64)>();
    if drones {
        chart
            .draw_series(LineSeries::new(off.clone(), grey))
            .map_err(s)?
            .label("start")
            .legend(move |(x, y)| Circle::new((x + 10, y), 5, grey.filled()));
        chart
            .draw_series(LineSeries::new(off.clone(), grey))
            .map_err(s)?
            .label("end")
            .legend(move |(x, y)| Rectangle::new([(x + 5, y - 5), (x + 15, y + 5)], grey.filled()));
    }
    if leaders {
        chart
            .draw_series(LineSeries::new(off.clone(), BLACK))
            .map_err(s)?
            .label("leader path")
            .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], BLACK.stroke_width(2)));
        chart
            .draw_series(LineSeries::new(off, BLACK))
            .map_err(s)?
            .label("leader goal")
            .legend(|(x, y)| Cross::new((x + 10, y), 6, BLACK.stroke_width(2)));
    }
    if drones || leaders {
        chart
            .configure_series_labels()
            .position(SeriesLabelPosition::UpperRight)
            .background_style(WHITE.mix(0.85))
            .border_style(RGBColor(180, 180, 180))
            .label_font((FONT, 15))
            .draw()
            .map_err(s)?;
    }
    Ok(())
}
