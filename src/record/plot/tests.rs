use super::*;
use std::path::PathBuf;

/// A fresh directory under the target's temp dir, unique per test.
fn out_dir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("swarmctl-plot-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// Decode a PNG: (width, height, number of distinct colours, fraction of non-white pixels).
fn inspect(path: &Path) -> (u32, u32, usize, f64) {
    let file = std::fs::File::open(path).unwrap();
    let decoder = png::Decoder::new(std::io::BufReader::new(file));
    let mut reader = decoder.read_info().unwrap();
    let mut buf = vec![0; reader.output_buffer_size()];
    let info = reader.next_frame(&mut buf).unwrap();
    let ch = info.color_type.samples();
    let px = &buf[..info.buffer_size()];
    let mut colours = std::collections::HashSet::new();
    let mut non_white = 0usize;
    for p in px.chunks(ch) {
        colours.insert(p.to_vec());
        if p.iter().take(3).any(|&c| c < 250) {
            non_white += 1;
        }
    }
    let n = (info.width * info.height) as f64;
    (info.width, info.height, colours.len(), non_white as f64 / n)
}

/// Decode a PNG into (width, height, RGB pixel at (x, y)).
fn pixels(path: &Path) -> (u32, u32, impl Fn(i32, i32) -> [u8; 3]) {
    let file = std::fs::File::open(path).unwrap();
    let decoder = png::Decoder::new(std::io::BufReader::new(file));
    let mut reader = decoder.read_info().unwrap();
    let mut buf = vec![0; reader.output_buffer_size()];
    let info = reader.next_frame(&mut buf).unwrap();
    let ch = info.color_type.samples();
    let (w, h) = (info.width, info.height);
    buf.truncate(info.buffer_size());
    let at = move |x: i32, y: i32| {
        let k = (y as usize * w as usize + x as usize) * ch;
        [buf[k], buf[k + 1], buf[k + 2]]
    };
    (w, h, at)
}

fn rgb(c: RGBColor) -> [u8; 3] {
    [c.0, c.1, c.2]
}

fn names(n: usize) -> Vec<String> {
    (0..n).map(|i| format!("uav-{}", i + 1)).collect()
}

fn assert_plot(path: &Path, w: u32, h: u32) -> usize {
    let (pw, ph, colours, ink) = inspect(path);
    assert_eq!((pw, ph), (w, h), "{}", path.display());
    assert!(colours > 8, "{}: only {colours} colours", path.display());
    assert!(
        ink > 0.01 && ink < 0.6,
        "{}: ink fraction {ink}",
        path.display()
    );
    colours
}

type Paths = Vec<Vec<[f64; 3]>>;

fn spiral_data() -> (Paths, Paths) {
    let mut drones = Vec::new();
    for i in 0..10 {
        let ph = i as f64 * 0.6;
        drones.push(
            (0..400)
                .map(|k| {
                    let t = k as f64 * 0.05;
                    [
                        3.0 * (ph + 0.2 * t).cos() + 0.1 * t,
                        3.0 * (ph + 0.2 * t).sin() - 0.4 * t,
                        0.4 * t + i as f64 * 0.2,
                    ]
                })
                .collect(),
        );
    }
    let leader: Vec<[f64; 3]> = (0..400)
        .map(|k| {
            let s = k as f64 / 399.0;
            [2.5 * s, -8.5 * s, 8.0 * s]
        })
        .collect();
    let goal = vec![[4.0, 4.0, 0.0]; 50];
    (drones, vec![leader, goal])
}

#[test]
fn trajectories_plot_is_drawn() {
    let d = out_dir("traj");
    let (mut drones, leaders) = spiral_data();
    // A gap and an all-NaN drone must not break it.
    drones[3][100] = [f64::NAN; 3];
    drones.push(vec![[f64::NAN; 3]; 5]);
    drones.push(Vec::new());
    let p = d.join("trajectories.png");
    let frames =
        trajectories_png(&p, "spiral10: trajectories", &drones, &names(12), &leaders).unwrap();
    assert_eq!(frames.len(), 3);
    assert_plot(&p, 2020, 680);
    // Empty input: still a valid, labelled image.
    let p2 = d.join("empty.png");
    trajectories_png(&p2, "empty", &[], &[], &[]).unwrap();
    let (w, h, colours, _) = inspect(&p2);
    assert_eq!((w, h), (2020, 680));
    assert!(colours > 2);
}

/// Is there a horizontal run of at least `len` pixels of colour `c` in rows `ys`, columns `xs`?
fn has_run(
    at: &impl Fn(i32, i32) -> [u8; 3],
    c: [u8; 3],
    xs: std::ops::Range<i32>,
    ys: std::ops::Range<i32>,
    len: i32,
) -> Option<i32> {
    ys.into_iter().find(|&y| {
        let mut run = 0;
        xs.clone().any(|x| {
            run = if at(x, y) == c { run + 1 } else { 0 };
            run >= len
        })
    })
}

#[test]
fn the_legend_has_an_entry_per_drone_in_its_colour_with_its_name() {
    let d = out_dir("legend");
    let (drones, leaders) = spiral_data();
    let p = d.join("t.png");
    trajectories_png(&p, "spiral10", &drones, &names(drones.len()), &leaders).unwrap();
    let (w, h, at) = pixels(&p);
    let (w, h) = (w as i32, h as i32);
    let mut rows = Vec::new();
    for i in 0..drones.len() {
        // A swatch of the drone's colour in the strip right of the panels...
        let y = has_run(&at, rgb(color(i, drones.len())), 1800..w, 0..h, 20)
            .unwrap_or_else(|| panic!("no legend swatch for drone {i}"));
        // ... and its name written right of it (dark text pixels).
        let text = (1840..w).any(|x| (y - 10..y + 4).any(|yy| at(x, yy).iter().all(|&c| c < 120)));
        assert!(text, "no name beside the swatch of drone {i}");
        rows.push(y);
    }
    // One entry per drone, each on a row of its own, in order.
    assert!(rows.windows(2).all(|r| r[1] > r[0]), "{rows:?}");
    // A large swarm gets a colour bar: the ramp's two ends are there.
    let many: Vec<Vec<[f64; 3]>> = (0..60)
        .map(|i| vec![[i as f64, 0.0, 1.0], [i as f64, 5.0, 2.0]])
        .collect();
    let p = d.join("many.png");
    trajectories_png(&p, "many", &many, &names(60), &[]).unwrap();
    let (w, h, at) = pixels(&p);
    for c in [ramp(0.0), ramp(1.0)] {
        assert!(has_run(&at, rgb(c), 1800..w as i32, 0..h as i32, 25).is_some());
    }
}

#[test]
fn a_flat_panel_gets_a_small_range_and_a_round_one_stays_to_scale() {
    // A flat flight: x over 20 m, z constant at 5 m.
    let xs = [-10.0, 0.0, 10.0];
    let (rx, rz, to_scale) = trajectories::panel_ranges(xs.into_iter(), [5.0; 3].into_iter());
    assert!(!to_scale);
    assert!(rx.0 < -10.0 && rx.1 > 10.0, "{rx:?}");
    assert!(rz.0 < 5.0 && rz.1 > 5.0 && rz.1 - rz.0 < 1.5, "{rz:?}");
    // x-y of a circle: equal scale.
    let (ra, rb, to_scale) =
        trajectories::panel_ranges(xs.into_iter(), [-8.0, 0.0, 9.0].into_iter());
    assert!(to_scale);
    assert!(((ra.1 - ra.0) - (rb.1 - rb.0)).abs() < 1e-12);
}

#[test]
fn clipping_keeps_the_inside_and_cuts_at_the_edges() {
    let pts = [(0.0, 0.5), (1.0, 3.0), (2.0, 0.5), (3.0, 0.5)];
    let parts = clip(&pts, (0.0, 3.0), (0.0, 1.0));
    assert_eq!(parts.len(), 2, "{parts:?}");
    assert_eq!(parts[0][0], (0.0, 0.5));
    assert!((parts[0][1].1 - 1.0).abs() < 1e-12 && parts[0][1].0 > 0.0);
    assert!((parts[1][0].1 - 1.0).abs() < 1e-12);
    assert_eq!(*parts[1].last().unwrap(), (3.0, 0.5));
    assert!(parts.iter().flatten().all(|p| p.1 <= 1.0 && p.1 >= 0.0));
    assert!(clip(&[(0.0, 5.0), (1.0, 6.0)], (0.0, 1.0), (0.0, 1.0)).is_empty());
}

/// Closest-pair data of a swap: the pair changes, its components jump, a spike at 8 s.
fn distance_data() -> (Vec<f64>, Vec<f64>, Vec<f64>, Vec<[f64; 3]>) {
    let t: Vec<f64> = (0..2000).map(|k| k as f64 * 0.01).collect();
    let (mut closest, mut dist, mut comp) = (Vec::new(), Vec::new(), Vec::new());
    for &tt in &t {
        let a = 1.0 + (-tt / 3.0).exp();
        closest.push(a * 2.0);
        if (5.4..8.0).contains(&tt) {
            dist.push(f64::NAN);
            comp.push([f64::NAN; 3]);
        } else {
            let spike = if (8.0..8.05).contains(&tt) { 40.0 } else { 1.0 };
            // |Δy| drops to 0 and back every other sample from 10 s on: the sharp turns of a
            // closest pair that keeps changing (a thick line's mitred corners would stick out).
            let flicker = if tt >= 10.0 && (tt * 100.0).round() as i64 % 2 == 0 {
                0.0
            } else {
                1.0
            };
            comp.push([a * spike, 0.8 * a * flicker, 1.2 * a]);
            dist.push((a * a * (1.0 + 0.64 + 1.44)).sqrt());
        }
    }
    (t, closest, dist, comp)
}

#[test]
fn min_distance_plot_has_gaps_and_thresholds() {
    let d = out_dir("mind");
    let (t, closest, dist, comp) = distance_data();
    let s = DistanceSeries {
        t: &t,
        closest: &closest,
        active: &dist,
        active_dxyz: &comp,
    };
    let p = d.join("min_distance.png");
    let sep = Separation::Cuboid { r: [2.0; 3] };
    let frames = min_distance_png(&p, "swap8: closest pair", &s, Some(sep)).unwrap();
    assert_eq!(
        frames.len(),
        2,
        "distance and its components in cuboid mode"
    );
    let with = assert_plot(&p, 1200, 900);
    // All NaN and mismatched lengths: no panic.
    let p2 = d.join("nan.png");
    let none = DistanceSeries {
        t: &t,
        closest: &[],
        active: &[f64::NAN; 10],
        active_dxyz: &[],
    };
    min_distance_png(&p2, "nothing", &none, None).unwrap();
    let (_, _, without, _) = inspect(&p2);
    assert!(
        with > without,
        "data should add colours ({with} vs {without})"
    );
}

#[test]
fn lines_stay_inside_their_frames() {
    let d = out_dir("clip");
    let (t, closest, dist, comp) = distance_data();
    let s = DistanceSeries {
        t: &t,
        closest: &closest,
        active: &dist,
        active_dxyz: &comp,
    };
    let p = d.join("m.png");
    // The |Δx| spike (40 m) is far above the panel's 1.15 r.
    let frames = min_distance_png(
        &p,
        "clip",
        &s,
        Some(Separation::Cuboid { r: [2.0, 3.0, 4.0] }),
    )
    .unwrap();
    let (w, h, at) = pixels(&p);
    let series = [
        RGBColor(214, 39, 40),
        RGBColor(44, 160, 44),
        RGBColor(31, 119, 180),
    ]
    .map(rgb);
    let mut inside = 0;
    for y in 0..h as i32 {
        for x in 0..w as i32 {
            if !series.contains(&at(x, y)) {
                continue;
            }
            // Two pixels of slack: the lines are two pixels wide.
            assert!(
                frames.iter().any(|f| f.contains(x, y, 2)),
                "series pixel at ({x}, {y}) outside the frames {frames:?}"
            );
            inside += 1;
        }
    }
    assert!(inside > 1000, "the components were drawn ({inside} pixels)");
}

#[test]
fn sphere_mode_draws_d_safe_and_no_components() {
    let d = out_dir("sphere");
    let (t, closest, dist, comp) = distance_data();
    let s = DistanceSeries {
        t: &t,
        closest: &closest,
        active: &dist,
        active_dxyz: &comp,
    };
    let p = d.join("m.png");
    let d_safe = 1.5;
    let frames = min_distance_png(&p, "sphere", &s, Some(Separation::Sphere { d_safe })).unwrap();
    assert_eq!(frames.len(), 1, "one panel, no |Δ| components");
    let (_, _, at) = pixels(&p);
    let f = frames[0];
    // The dashed red line at d_safe: the y axis runs from 0 to 1.1 × the largest value (4 m).
    let y_hi = 1.1 * 4.0;
    let y = f.y0 + ((1.0 - d_safe / y_hi) * (f.y1 - f.y0) as f64).round() as i32;
    let red = rgb(RGBColor(200, 0, 0));
    let on_line = (f.x0..f.x1)
        .filter(|&x| (y - 2..=y + 2).any(|yy| at(x, yy) == red))
        .count();
    assert!(
        on_line as f64 > 0.4 * (f.x1 - f.x0) as f64,
        "d_safe line: {on_line} red pixels of {} at y = {y}",
        f.x1 - f.x0
    );
    // The cuboid's r is not drawn in sphere mode, nor d_safe in cuboid mode.
    let p2 = d.join("c.png");
    let frames = min_distance_png(&p2, "c", &s, Some(Separation::Cuboid { r: [1.5; 3] })).unwrap();
    let (_, _, at) = pixels(&p2);
    let f = frames[0];
    let red_top = (f.x0..f.x1)
        .flat_map(|x| (f.y0..f.y1).map(move |y| (x, y)))
        .filter(|&(x, y)| at(x, y) == red)
        .count();
    assert_eq!(red_top, 0, "no d_safe line in cuboid mode");
}

#[test]
fn thrust_plot_is_drawn() {
    let d = out_dir("thrust");
    let t: Vec<f64> = (0..1000).map(|k| k as f64 * 0.02).collect();
    let thrust: Vec<Vec<f64>> = (0..8)
        .map(|i| {
            t.iter()
                .map(|&tt| 49.0 + (5.0 + i as f64) * (-tt / 2.0).exp() * (3.0 * tt).sin())
                .collect()
        })
        .collect();
    let p = d.join("thrust.png");
    thrust_png(&p, "swap8: thrust", &t, &thrust, &names(8), Some(49.0)).unwrap();
    assert_plot(&p, 1200, 600);
    thrust_png(&d.join("e.png"), "empty", &[], &[], &[], None).unwrap();
}

#[test]
fn histogram_plot_is_drawn() {
    use rand::{Rng, SeedableRng};
    let d = out_dir("hist");
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
    let mut vals: Vec<f64> = (0..500)
        .map(|_| (0..6).map(|_| rng.gen::<f64>()).sum::<f64>() / 3.0)
        .collect();
    vals.push(f64::NAN);
    let p = d.join("hist.png");
    histogram_png(
        &p,
        "min pair distance over 500 runs",
        "distance [m]",
        &vals,
        30,
    )
    .unwrap();
    assert_plot(&p, 1000, 650);
    // Degenerate inputs.
    histogram_png(&d.join("one.png"), "one", "x", &[1.0, 1.0], 10).unwrap();
    histogram_png(&d.join("none.png"), "none", "x", &[f64::NAN], 10).unwrap();
    assert!(histogram_png(&d.join("zero.png"), "zero", "x", &[1.0], 0).is_err());
}

#[test]
fn unwritable_path_is_an_error() {
    let p = Path::new("/nonexistent-dir-swarmctl/x.png");
    assert!(histogram_png(p, "t", "x", &[1.0, 2.0], 3).is_err());
}
