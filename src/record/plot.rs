//! PNG plots of a run, drawn with `plotters` on its bitmap backend.
//!
//! The API takes plain data (slices of numbers) so that the simulator, the service's log
//! replays and the Monte Carlo sweep can all call it without sharing types. Missing data are
//! `NaN`: lines are broken at non-finite samples (gaps), axis ranges are computed from the
//! finite samples only, and empty or all-`NaN` inputs give an empty, labelled chart rather than
//! an error or a panic.
//!
//! * [`trajectories_png`]: x-y, x-z, y-z projections side by side, equal scale in each panel.
//! * [`min_distance_png`]: the closest pair's distance and its |Δx|, |Δy|, |Δz| (paper Fig. 2/4).
//! * [`thrust_png`]: every drone's thrust over time (paper Fig. 5).
//! * [`histogram_png`]: a histogram of one figure of merit (Monte Carlo sweeps).

use std::path::Path;

use plotters::coord::types::RangedCoordf64;
use plotters::coord::Shift;
use plotters::prelude::*;

/// What can go wrong drawing a plot.
#[derive(Debug, thiserror::Error)]
pub enum PlotError {
    #[error("plot {path}: {message}")]
    Draw { path: String, message: String },
    #[error("plot {path}: {message}")]
    Input { path: String, message: String },
}

type Area<'a> = DrawingArea<BitMapBackend<'a>, Shift>;

/// Tableau-10 colours for drones (then plotters' 99-colour palette).
const TAB10: [RGBColor; 10] = [
    RGBColor(31, 119, 180),
    RGBColor(255, 127, 14),
    RGBColor(44, 160, 44),
    RGBColor(214, 39, 40),
    RGBColor(148, 103, 189),
    RGBColor(140, 86, 75),
    RGBColor(227, 119, 194),
    RGBColor(127, 127, 127),
    RGBColor(188, 189, 34),
    RGBColor(23, 190, 207),
];

fn color(i: usize) -> RGBColor {
    if i < TAB10.len() {
        TAB10[i]
    } else {
        let c = Palette99::pick(i).to_rgba();
        RGBColor(c.0, c.1, c.2)
    }
}

const FONT: &str = "sans-serif";

struct Ctx<'p> {
    path: &'p Path,
}

impl Ctx<'_> {
    fn draw<E: std::fmt::Display>(&self, e: E) -> PlotError {
        PlotError::Draw {
            path: self.path.display().to_string(),
            message: e.to_string(),
        }
    }
    fn input(&self, message: impl Into<String>) -> PlotError {
        PlotError::Input {
            path: self.path.display().to_string(),
            message: message.into(),
        }
    }
}

/// Finite min/max of an iterator, padded by `pad` of the span (at least `min_span` wide);
/// `(-1, 1)` when there is no finite value.
fn range(values: impl Iterator<Item = f64>, pad: f64, min_span: f64) -> (f64, f64) {
    let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
    for x in values.filter(|x| x.is_finite()) {
        lo = lo.min(x);
        hi = hi.max(x);
    }
    if !lo.is_finite() {
        return (-1.0, 1.0);
    }
    let span = (hi - lo).max(min_span);
    let mid = 0.5 * (lo + hi);
    let half = 0.5 * span * (1.0 + 2.0 * pad);
    (mid - half, mid + half)
}

/// Split a sampled curve into runs of finite points (NaN = gap).
fn runs(points: impl Iterator<Item = (f64, f64)>) -> Vec<Vec<(f64, f64)>> {
    let mut out: Vec<Vec<(f64, f64)>> = vec![Vec::new()];
    for (x, y) in points {
        if x.is_finite() && y.is_finite() {
            if let Some(last) = out.last_mut() {
                last.push((x, y));
            }
        } else if out.last().is_some_and(|r| !r.is_empty()) {
            out.push(Vec::new());
        }
    }
    out.retain(|r| !r.is_empty());
    out
}

fn finite3(p: &[f64; 3]) -> bool {
    p.iter().all(|x| x.is_finite())
}

/// Is a path a single point (a stationary leader)?
fn stationary(path: &[[f64; 3]]) -> Option<[f64; 3]> {
    let mut it = path.iter().filter(|p| finite3(p));
    let first = *it.next()?;
    it.all(|p| (0..3).all(|k| (p[k] - first[k]).abs() < 1e-9))
        .then_some(first)
}

/// Drone trajectories in three projections (x-y, x-z, y-z), each drone a coloured line with a
/// circle at its start and a square at its end; leader paths in black, stationary leaders
/// (goals) as black crosses. Each panel has equal scale on both axes.
pub fn trajectories_png(
    path: &Path,
    title: &str,
    drones: &[Vec<[f64; 3]>],
    leaders: &[Vec<[f64; 3]>],
) -> Result<(), PlotError> {
    let cx = Ctx { path };
    let root = BitMapBackend::new(path, (1800, 680)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| cx.draw(e))?;
    let body = root
        .titled(title, (FONT, 30).into_font())
        .map_err(|e| cx.draw(e))?;
    let panels = body.split_evenly((1, 3));
    let proj: [(usize, usize, &str); 3] = [(0, 1, "x-y (top)"), (0, 2, "x-z"), (1, 2, "y-z")];
    let names = ["x [m]", "y [m]", "z [m]"];
    for (panel, &(a, b, name)) in panels.iter().zip(proj.iter()) {
        let all = || {
            drones
                .iter()
                .chain(leaders.iter())
                .flat_map(|d| d.iter())
                .filter(|p| finite3(p))
        };
        let (xa0, xa1) = range(all().map(|p| p[a]), 0.06, 1.0);
        let (xb0, xb1) = range(all().map(|p| p[b]), 0.06, 1.0);
        // Equal scale: give both axes the larger span (the panel is about square).
        let half = 0.5 * (xa1 - xa0).max(xb1 - xb0);
        let (ca, cb) = (0.5 * (xa0 + xa1), 0.5 * (xb0 + xb1));
        let mut chart = ChartBuilder::on(panel)
            .caption(name, (FONT, 22))
            .margin(12)
            .x_label_area_size(45)
            .y_label_area_size(55)
            .build_cartesian_2d((ca - half)..(ca + half), (cb - half)..(cb + half))
            .map_err(|e| cx.draw(e))?;
        chart
            .configure_mesh()
            .x_desc(names[a])
            .y_desc(names[b])
            .label_style((FONT, 15))
            .axis_desc_style((FONT, 17))
            .light_line_style(RGBColor(235, 235, 235))
            .draw()
            .map_err(|e| cx.draw(e))?;
        for (i, d) in drones.iter().enumerate() {
            let col = color(i);
            let style = ShapeStyle::from(&col).stroke_width(2);
            for r in runs(d.iter().map(|p| (p[a], p[b]))) {
                chart
                    .draw_series(LineSeries::new(r, style))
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
            if let Some(p) = stationary(l) {
                chart
                    .draw_series(std::iter::once(Cross::new(
                        (p[a], p[b]),
                        7,
                        BLACK.stroke_width(2),
                    )))
                    .map_err(|e| cx.draw(e))?;
                continue;
            }
            let style = BLACK.stroke_width(2);
            for r in runs(l.iter().map(|p| (p[a], p[b]))) {
                chart
                    .draw_series(DashedLineSeries::new(r, 8, 4, style))
                    .map_err(|e| cx.draw(e))?;
            }
            if let Some(e) = l.iter().rev().find(|p| finite3(p)) {
                chart
                    .draw_series(std::iter::once(Cross::new(
                        (e[a], e[b]),
                        7,
                        BLACK.stroke_width(2),
                    )))
                    .map_err(|e| cx.draw(e))?;
            }
        }
        // Legend of the markers in the first panel only.
        if a == 0 && b == 1 {
            legend_markers(&mut chart, !drones.is_empty(), !leaders.is_empty())
                .map_err(|e| cx.draw(e))?;
        }
    }
    root.present().map_err(|e| cx.draw(e))
}

type Chart2d<'a, 'b> =
    ChartContext<'a, BitMapBackend<'b>, Cartesian2d<RangedCoordf64, RangedCoordf64>>;

/// Legend entries for the start/end markers and the leader glyphs (errors as text).
fn legend_markers<'a, 'b: 'a>(
    chart: &mut Chart2d<'a, 'b>,
    drones: bool,
    leaders: bool,
) -> Result<(), String> {
    legend_inner(chart, drones, leaders).map_err(|e| e.to_string())
}

fn legend_inner<'a, 'b: 'a>(
    chart: &mut Chart2d<'a, 'b>,
    drones: bool,
    leaders: bool,
) -> Result<(), DrawingAreaErrorKind<<BitMapBackend<'b> as DrawingBackend>::ErrorType>> {
    let grey = RGBColor(90, 90, 90);
    // Anchor far outside the plot so only the legend glyphs show.
    let off = std::iter::empty::<(f64, f64)>();
    if drones {
        chart
            .draw_series(LineSeries::new(off.clone(), grey))?
            .label("start")
            .legend(move |(x, y)| Circle::new((x + 10, y), 5, grey.filled()));
        chart
            .draw_series(LineSeries::new(off.clone(), grey))?
            .label("end")
            .legend(move |(x, y)| Rectangle::new([(x + 5, y - 5), (x + 15, y + 5)], grey.filled()));
    }
    if leaders {
        chart
            .draw_series(LineSeries::new(off.clone(), BLACK))?
            .label("leader path")
            .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], BLACK.stroke_width(2)));
        chart
            .draw_series(LineSeries::new(off, BLACK))?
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
            .draw()?;
    }
    Ok(())
}

/// Minimum pair distance and its components over time (paper Fig. 2/4): top panel the
/// Euclidean distance (and the safety distance, dashed), bottom panel |Δx|, |Δy|, |Δz| with the
/// collision thresholds r (dashed, same colours). `NaN` samples (no active pair) are gaps.
pub fn min_distance_png(
    path: &Path,
    title: &str,
    t: &[f64],
    dist: &[f64],
    comp: &[[f64; 3]],
    thresholds: Option<[f64; 3]>,
    safety_m: Option<f64>,
) -> Result<(), PlotError> {
    let cx = Ctx { path };
    let root = BitMapBackend::new(path, (1200, 900)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| cx.draw(e))?;
    let body = root
        .titled(title, (FONT, 28).into_font())
        .map_err(|e| cx.draw(e))?;
    let (top, bottom) = body.split_vertically(body.dim_in_pixel().1 / 2);
    let (t0, t1) = range(t.iter().copied(), 0.0, 1e-6);

    // Top: Euclidean distance.
    let y_hi = dist
        .iter()
        .copied()
        .chain(safety_m)
        .filter(|x| x.is_finite())
        .fold(0.0f64, f64::max);
    let y_hi = if y_hi > 0.0 { y_hi * 1.1 } else { 1.0 };
    let series = vec![("min pair distance".to_string(), BLACK, dist.to_vec())];
    let lines: Vec<(String, RGBColor, f64)> = safety_m
        .filter(|s| s.is_finite())
        .map(|s| (format!("safety {s:.2} m"), RGBColor(200, 0, 0), s))
        .into_iter()
        .collect();
    time_panel(
        &cx,
        &top,
        "closest pair",
        "distance [m]",
        t,
        (t0, t1),
        (0.0, y_hi),
        &series,
        &lines,
    )?;

    // Bottom: components.
    let comp_cols = [
        RGBColor(214, 39, 40),
        RGBColor(44, 160, 44),
        RGBColor(31, 119, 180),
    ];
    let axes = ["|Δx|", "|Δy|", "|Δz|"];
    let series: Vec<(String, RGBColor, Vec<f64>)> = (0..3)
        .map(|k| {
            (
                axes[k].to_string(),
                comp_cols[k],
                comp.iter().map(|c| c[k]).collect(),
            )
        })
        .collect();
    let lines: Vec<(String, RGBColor, f64)> = match thresholds {
        // Equal thresholds would hide each other: one grey line.
        Some(r) if r[0].is_finite() && r[0] == r[1] && r[1] == r[2] => {
            vec![(
                format!("r = {} (all axes)", r[0]),
                RGBColor(90, 90, 90),
                r[0],
            )]
        }
        Some(r) => (0..3)
            .filter(|&k| r[k].is_finite())
            .map(|k| {
                (
                    format!("r{} = {}", ["x", "y", "z"][k], r[k]),
                    comp_cols[k],
                    r[k],
                )
            })
            .collect(),
        None => Vec::new(),
    };
    let y_hi = comp
        .iter()
        .flat_map(|c| c.iter().copied())
        .chain(lines.iter().map(|l| l.2))
        .filter(|x| x.is_finite())
        .fold(0.0f64, f64::max);
    let y_hi = if y_hi > 0.0 { y_hi * 1.1 } else { 1.0 };
    time_panel(
        &cx,
        &bottom,
        "its components",
        "|Δ| [m]",
        t,
        (t0, t1),
        (0.0, y_hi),
        &series,
        &lines,
    )?;
    root.present().map_err(|e| cx.draw(e))
}

/// One time-series chart: `series` as solid lines broken at NaN, `hlines` dashed.
#[allow(clippy::too_many_arguments)]
fn time_panel(
    cx: &Ctx,
    area: &Area,
    caption: &str,
    ylabel: &str,
    t: &[f64],
    (t0, t1): (f64, f64),
    (y0, y1): (f64, f64),
    series: &[(String, RGBColor, Vec<f64>)],
    hlines: &[(String, RGBColor, f64)],
) -> Result<(), PlotError> {
    let mut chart = ChartBuilder::on(area)
        .caption(caption, (FONT, 20))
        .margin(12)
        .x_label_area_size(45)
        .y_label_area_size(65)
        .build_cartesian_2d(t0..t1, y0..y1)
        .map_err(|e| cx.draw(e))?;
    chart
        .configure_mesh()
        .x_desc("t [s]")
        .y_desc(ylabel)
        .label_style((FONT, 15))
        .axis_desc_style((FONT, 17))
        .light_line_style(RGBColor(235, 235, 235))
        .draw()
        .map_err(|e| cx.draw(e))?;
    let mut labelled = false;
    for (name, col, ys) in series {
        let col = *col;
        let style = ShapeStyle::from(&col).stroke_width(2);
        let rs = runs(t.iter().copied().zip(ys.iter().copied()));
        if rs.is_empty() {
            continue;
        }
        for (k, r) in rs.into_iter().enumerate() {
            let s = chart
                .draw_series(LineSeries::new(r, style))
                .map_err(|e| cx.draw(e))?;
            if k == 0 && !name.is_empty() {
                s.label(name.as_str()).legend(move |(x, y)| {
                    PathElement::new(vec![(x, y), (x + 20, y)], col.stroke_width(2))
                });
                labelled = true;
            }
        }
    }
    for (name, col, y) in hlines {
        let col = *col;
        chart
            .draw_series(DashedLineSeries::new(
                vec![(t0, *y), (t1, *y)],
                10,
                6,
                col.stroke_width(2),
            ))
            .map_err(|e| cx.draw(e))?
            .label(name.as_str())
            .legend(move |(x, yy)| {
                plotters::element::DashedPathElement::new(
                    vec![(x, yy), (x + 20, yy)],
                    5,
                    3,
                    col.stroke_width(2),
                )
            });
        labelled = true;
    }
    if labelled {
        chart
            .configure_series_labels()
            .position(SeriesLabelPosition::UpperRight)
            .background_style(WHITE.mix(0.85))
            .border_style(RGBColor(180, 180, 180))
            .label_font((FONT, 15))
            .draw()
            .map_err(|e| cx.draw(e))?;
    }
    Ok(())
}

/// Every drone's collective thrust over time (paper Fig. 5), with the hover thrust `m g`
/// dashed. `thrust[i][k]` is drone i at `t[k]`.
pub fn thrust_png(
    path: &Path,
    title: &str,
    t: &[f64],
    thrust: &[Vec<f64>],
    hover_n: Option<f64>,
) -> Result<(), PlotError> {
    let cx = Ctx { path };
    let root = BitMapBackend::new(path, (1200, 600)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| cx.draw(e))?;
    let body = root
        .titled(title, (FONT, 28).into_font())
        .map_err(|e| cx.draw(e))?;
    let (t0, t1) = range(t.iter().copied(), 0.0, 1e-6);
    let (y0, y1) = range(
        thrust.iter().flat_map(|s| s.iter().copied()).chain(hover_n),
        0.05,
        1.0,
    );
    let series: Vec<(String, RGBColor, Vec<f64>)> = thrust
        .iter()
        .enumerate()
        .map(|(i, s)| {
            let name = if thrust.len() <= 12 {
                format!("drone {i}")
            } else {
                String::new()
            };
            (name, color(i), s.clone())
        })
        .collect();
    let lines: Vec<(String, RGBColor, f64)> = hover_n
        .filter(|h| h.is_finite())
        .map(|h| (format!("m g = {h:.2} N"), BLACK, h))
        .into_iter()
        .collect();
    time_panel(
        &cx,
        &body,
        "",
        "thrust f_t [N]",
        t,
        (t0, t1),
        (y0, y1),
        &series,
        &lines,
    )?;
    root.present().map_err(|e| cx.draw(e))
}

/// Histogram of the finite `values` in `bins` equal bins, with n, mean, median and min in the
/// caption. No finite value gives an empty chart saying so.
pub fn histogram_png(
    path: &Path,
    title: &str,
    xlabel: &str,
    values: &[f64],
    bins: usize,
) -> Result<(), PlotError> {
    let cx = Ctx { path };
    if bins == 0 {
        return Err(cx.input("histogram needs at least one bin"));
    }
    let mut v: Vec<f64> = values.iter().copied().filter(|x| x.is_finite()).collect();
    v.sort_by(f64::total_cmp);
    let (lo, hi) = match (v.first(), v.last()) {
        (Some(&a), Some(&b)) if b > a => (a, b),
        (Some(&a), Some(_)) => (a - 0.5, a + 0.5),
        _ => (0.0, 1.0),
    };
    let width = (hi - lo) / bins as f64;
    let mut counts = vec![0usize; bins];
    for &x in &v {
        let k = (((x - lo) / width) as usize).min(bins - 1);
        counts[k] += 1;
    }
    let caption = if v.is_empty() {
        format!("no finite values ({} given)", values.len())
    } else {
        let mean = v.iter().sum::<f64>() / v.len() as f64;
        let median = if v.len() % 2 == 1 {
            v[v.len() / 2]
        } else {
            0.5 * (v[v.len() / 2 - 1] + v[v.len() / 2])
        };
        format!(
            "n = {}, min = {:.4}, median = {:.4}, mean = {:.4}, max = {:.4}",
            v.len(),
            v[0],
            median,
            mean,
            v[v.len() - 1]
        )
    };
    let root = BitMapBackend::new(path, (1000, 650)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| cx.draw(e))?;
    let body = root
        .titled(title, (FONT, 28).into_font())
        .map_err(|e| cx.draw(e))?;
    let c_max = counts.iter().copied().max().unwrap_or(0).max(1) as f64;
    let mut chart = ChartBuilder::on(&body)
        .caption(caption, (FONT, 17))
        .margin(12)
        .x_label_area_size(45)
        .y_label_area_size(60)
        .build_cartesian_2d(lo..hi, 0.0..c_max * 1.1)
        .map_err(|e| cx.draw(e))?;
    chart
        .configure_mesh()
        .x_desc(xlabel)
        .y_desc("count")
        .y_label_formatter(&|y| format!("{y:.0}"))
        .label_style((FONT, 15))
        .axis_desc_style((FONT, 17))
        .light_line_style(RGBColor(235, 235, 235))
        .draw()
        .map_err(|e| cx.draw(e))?;
    let fill = TAB10[0];
    chart
        .draw_series(
            counts
                .iter()
                .enumerate()
                .filter(|(_, &c)| c > 0)
                .map(|(k, &c)| {
                    let x0 = lo + k as f64 * width;
                    Rectangle::new([(x0, 0.0), (x0 + width, c as f64)], fill.mix(0.8).filled())
                }),
        )
        .map_err(|e| cx.draw(e))?;
    chart
        .draw_series(
            counts
                .iter()
                .enumerate()
                .filter(|(_, &c)| c > 0)
                .map(|(k, &c)| {
                    let x0 = lo + k as f64 * width;
                    Rectangle::new([(x0, 0.0), (x0 + width, c as f64)], BLACK.stroke_width(1))
                }),
        )
        .map_err(|e| cx.draw(e))?;
    root.present().map_err(|e| cx.draw(e))
}

#[cfg(test)]
mod tests;
