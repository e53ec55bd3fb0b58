//! PNG plots of a run, drawn with `plotters` on its bitmap backend.
//!
//! The API takes plain data (slices of numbers) so that the simulator, the service's log
//! replays and the Monte Carlo sweep can all call it without sharing types. Missing data are
//! `NaN`: lines are broken at non-finite samples (gaps), axis ranges are computed from the
//! finite samples only, and empty or all-`NaN` inputs give an empty, labelled chart rather than
//! an error or a panic.
//!
//! * [`trajectories_png`]: x-y, x-z, y-z projections side by side, with a legend of the
//!   drones' names (a colour bar above [`LEGEND_MAX`] drones); module `trajectories`.
//! * [`min_distance_png`]: the closest pair's distance against `d_safe` (sphere model), or
//!   against the cuboid `r` with the closest active pair's |Δx|, |Δy|, |Δz| (paper Fig. 2/4);
//!   module `distance`.
//! * [`thrust_png`]: every drone's thrust over time (paper Fig. 5), named as in the legend.
//! * [`histogram_png`]: a histogram of one figure of merit (Monte Carlo sweeps).
//!
//! Every line is clipped to its chart's frame (nothing is drawn over the tick labels), and the
//! drawing functions return the frames they drew, in pixels, so tests can check that.

use std::path::Path;

use plotters::coord::types::RangedCoordf64;
use plotters::coord::Shift;
use plotters::prelude::*;

mod distance;
mod trajectories;

pub use distance::{min_distance_png, DistanceSeries, Separation};
pub use trajectories::{trajectories_png, LEGEND_MAX};

/// What can go wrong drawing a plot.
#[derive(Debug, thiserror::Error)]
pub enum PlotError {
    #[error("plot {path}: {message}")]
    Draw { path: String, message: String },
    #[error("plot {path}: {message}")]
    Input { path: String, message: String },
}

type Area<'a> = DrawingArea<BitMapBackend<'a>, Shift>;

type Chart2d<'a, 'b> =
    ChartContext<'a, BitMapBackend<'b>, Cartesian2d<RangedCoordf64, RangedCoordf64>>;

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

/// The colour of drone `i` of `n` drawn: Tableau-10, then plotters' palette, up to
/// [`LEGEND_MAX`] drones; beyond, a ramp from dark blue to yellow along the drones' order
/// (the colour bar of the trajectory plot reads it).
fn color(i: usize, n: usize) -> RGBColor {
    if n > LEGEND_MAX {
        ramp(i as f64 / (n.max(2) - 1) as f64)
    } else if i < TAB10.len() {
        TAB10[i]
    } else {
        let c = Palette99::pick(i).to_rgba();
        RGBColor(c.0, c.1, c.2)
    }
}

/// A viridis-like ramp at `s` in [0, 1] (linear between five anchors).
fn ramp(s: f64) -> RGBColor {
    const A: [(f64, f64, f64); 5] = [
        (68.0, 1.0, 84.0),
        (59.0, 82.0, 139.0),
        (33.0, 145.0, 140.0),
        (94.0, 201.0, 98.0),
        (253.0, 231.0, 37.0),
    ];
    let s = if s.is_finite() {
        s.clamp(0.0, 1.0)
    } else {
        0.0
    };
    let x = s * (A.len() - 1) as f64;
    let k = (x.floor() as usize).min(A.len() - 2);
    let f = x - k as f64;
    let lerp = |a: f64, b: f64| (a + f * (b - a)).round() as u8;
    let (a, b) = (A[k], A[k + 1]);
    RGBColor(lerp(a.0, b.0), lerp(a.1, b.1), lerp(a.2, b.2))
}

/// A chart's frame (its plotting area) in pixels: `x0..x1` × `y0..y1`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Frame {
    pub x0: i32,
    pub x1: i32,
    pub y0: i32,
    pub y1: i32,
}

impl Frame {
    fn of(area: &DrawingArea<BitMapBackend<'_>, Shift>) -> Frame {
        let (x, y) = area.get_pixel_range();
        Frame {
            x0: x.start,
            x1: x.end,
            y0: y.start,
            y1: y.end,
        }
    }

    /// Whether pixel (x, y) is inside the frame grown by `margin` pixels.
    pub fn contains(&self, x: i32, y: i32, margin: i32) -> bool {
        x >= self.x0 - margin
            && x < self.x1 + margin
            && y >= self.y0 - margin
            && y < self.y1 + margin
    }
}

/// A thick polyline as separate two-point segments: plotters mitres the corners of a thick path,
/// and at a sharp turn (a closest pair that changes, a drone that stops to land) the mitre sticks
/// out far past the points, out of the frame and over the tick labels.
fn segments(
    points: Vec<(f64, f64)>,
    style: ShapeStyle,
) -> impl Iterator<Item = PathElement<(f64, f64)>> {
    let n = points.len();
    (1..n).map(move |k| PathElement::new(vec![points[k - 1], points[k]], style))
}

/// The parts of a polyline inside the box `x` × `y` (segments cut at its edges, Liang–Barsky):
/// a line that leaves the box ends at its edge, and comes back where it re-enters.
fn clip(points: &[(f64, f64)], x: (f64, f64), y: (f64, f64)) -> Vec<Vec<(f64, f64)>> {
    let inside = |p: (f64, f64)| p.0 >= x.0 && p.0 <= x.1 && p.1 >= y.0 && p.1 <= y.1;
    let mut out: Vec<Vec<(f64, f64)>> = Vec::new();
    let mut cur: Vec<(f64, f64)> = Vec::new();
    if let [p] = points {
        if inside(*p) {
            return vec![vec![*p]];
        }
    }
    for w in points.windows(2) {
        let (a, b) = (w[0], w[1]);
        let (dx, dy) = (b.0 - a.0, b.1 - a.1);
        let (mut t0, mut t1) = (0.0f64, 1.0f64);
        let mut keep = true;
        for (p, q) in [
            (-dx, a.0 - x.0),
            (dx, x.1 - a.0),
            (-dy, a.1 - y.0),
            (dy, y.1 - a.1),
        ] {
            if p == 0.0 {
                if q < 0.0 {
                    keep = false;
                }
            } else {
                let r = q / p;
                if p < 0.0 {
                    t0 = t0.max(r);
                } else {
                    t1 = t1.min(r);
                }
            }
        }
        if !keep || t0 > t1 {
            if !cur.is_empty() {
                out.push(std::mem::take(&mut cur));
            }
            continue;
        }
        let at = |t: f64| (a.0 + t * dx, a.1 + t * dy);
        if cur.is_empty() || t0 > 0.0 {
            if !cur.is_empty() {
                out.push(std::mem::take(&mut cur));
            }
            cur.push(at(t0));
        }
        cur.push(at(t1));
        if t1 < 1.0 {
            out.push(std::mem::take(&mut cur));
        }
    }
    if !cur.is_empty() {
        out.push(cur);
    }
    out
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

/// One time-series chart: `series` as solid lines broken at NaN, `hlines` dashed, all clipped
/// to the frame; returns the frame.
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
) -> Result<Frame, PlotError> {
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
        let rs: Vec<Vec<(f64, f64)>> = runs(t.iter().copied().zip(ys.iter().copied()))
            .iter()
            .flat_map(|r| clip(r, (t0, t1), (y0, y1)))
            .collect();
        for (k, r) in rs.into_iter().enumerate() {
            let s = chart
                .draw_series(segments(r, style))
                .map_err(|e| cx.draw(e))?;
            if k == 0 && !name.is_empty() {
                s.label(name.as_str()).legend(move |(x, y)| {
                    PathElement::new(vec![(x, y), (x + 20, y)], col.stroke_width(2))
                });
                labelled = true;
            }
        }
    }
    for (name, col, y) in hlines.iter().filter(|h| h.2 >= y0 && h.2 <= y1) {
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
    Ok(Frame::of(&chart.plotting_area().strip_coord_spec()))
}

/// Most drones named in the thrust plot's legend; more are coloured as in the trajectory plot.
const THRUST_LEGEND_MAX: usize = 12;

/// Every drone's collective thrust over time (paper Fig. 5), with the hover thrust `m g`
/// dashed. `thrust[i][k]` is drone `names[i]` at `t[k]`; the legend names them (up to 12, else
/// the colours are those of the trajectory plot's legend or colour bar).
pub fn thrust_png(
    path: &Path,
    title: &str,
    t: &[f64],
    thrust: &[Vec<f64>],
    names: &[String],
    hover_n: Option<f64>,
) -> Result<Frame, PlotError> {
    let cx = Ctx { path };
    let root = BitMapBackend::new(path, (1200, 600)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| cx.draw(e))?;
    let title = if thrust.len() > THRUST_LEGEND_MAX {
        format!("{title} (colours as in trajectories.png)")
    } else {
        title.to_string()
    };
    let body = root
        .titled(&title, (FONT, 28).into_font())
        .map_err(|e| cx.draw(e))?;
    let (t0, t1) = range(t.iter().copied(), 0.0, 1e-6);
    let (y0, y1) = range(
        thrust.iter().flat_map(|s| s.iter().copied()).chain(hover_n),
        0.05,
        1.0,
    );
    let n = thrust.len();
    let series: Vec<(String, RGBColor, Vec<f64>)> = thrust
        .iter()
        .enumerate()
        .map(|(i, s)| {
            let name = match n <= THRUST_LEGEND_MAX {
                true => label(names, i),
                false => String::new(),
            };
            (name, color(i, n), s.clone())
        })
        .collect();
    let lines: Vec<(String, RGBColor, f64)> = hover_n
        .filter(|h| h.is_finite())
        .map(|h| (format!("m g = {h:.2} N"), BLACK, h))
        .into_iter()
        .collect();
    let frame = time_panel(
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
    root.present().map_err(|e| cx.draw(e))?;
    Ok(frame)
}

/// Drone `i`'s name, or the config's default (`drone{i+1}`) when none is given.
fn label(names: &[String], i: usize) -> String {
    names
        .get(i)
        .cloned()
        .unwrap_or_else(|| format!("drone{}", i + 1))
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
