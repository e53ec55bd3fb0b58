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
    trajectories_png(&p, "spiral10: trajectories", &drones, &leaders).unwrap();
    assert_plot(&p, 1800, 680);
    // Empty input: still a valid, labelled image.
    let p2 = d.join("empty.png");
    trajectories_png(&p2, "empty", &[], &[]).unwrap();
    let (w, h, colours, _) = inspect(&p2);
    assert_eq!((w, h), (1800, 680));
    assert!(colours > 2);
}

#[test]
fn min_distance_plot_has_gaps_and_thresholds() {
    let d = out_dir("mind");
    let t: Vec<f64> = (0..2000).map(|k| k as f64 * 0.01).collect();
    let mut dist = Vec::new();
    let mut comp = Vec::new();
    for &tt in &t {
        if (5.4..8.0).contains(&tt) {
            dist.push(f64::NAN);
            comp.push([f64::NAN; 3]);
        } else {
            let a = 1.0 + (-tt / 3.0).exp();
            comp.push([a, 0.8 * a, 1.2 * a]);
            dist.push((a * a * (1.0 + 0.64 + 1.44)).sqrt());
        }
    }
    let p = d.join("min_distance.png");
    min_distance_png(
        &p,
        "swap8: closest pair",
        &t,
        &dist,
        &comp,
        Some([2.0, 2.0, 2.0]),
        Some(0.8),
    )
    .unwrap();
    let with = assert_plot(&p, 1200, 900);
    // All NaN and mismatched lengths: no panic.
    let p2 = d.join("nan.png");
    min_distance_png(&p2, "nothing", &t, &[f64::NAN; 10], &[], None, None).unwrap();
    let (_, _, without, _) = inspect(&p2);
    assert!(
        with > without,
        "data should add colours ({with} vs {without})"
    );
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
    thrust_png(&p, "swap8: thrust", &t, &thrust, Some(49.0)).unwrap();
    assert_plot(&p, 1200, 600);
    thrust_png(&d.join("e.png"), "empty", &[], &[], None).unwrap();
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
