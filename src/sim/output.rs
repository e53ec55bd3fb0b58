//! Files of a run: `summary.json`, `timeseries.csv` and the PNG plots.

use std::io::Write;
use std::path::Path;

use super::record::{Recorder, Summary};
use super::{plot, SimError};

fn io(e: impl std::fmt::Display, what: &Path) -> SimError {
    SimError::Output(format!("{}: {e}", what.display()))
}

/// `timeseries.csv`: t, then per drone (suffix `_<index>`) position, velocity, roll/pitch/yaw in
/// degrees, body rates, thrust and tracking error; then the active collision rows and the closest
/// pair's distance and |Δx|, |Δy|, |Δz|, and the same minima over active pairs only; then (safe
/// mode, issue 7) the active envelope rows in total and per class (thrust, tilt, rate), the rows
/// switched on/off since the last tick, and the smallest envelope margins over the drones
/// (thrust in m g, tilt in degrees, roll/pitch rate in rad/s; NaN without `[envelope]`).
pub fn write_timeseries(rec: &Recorder, path: &Path) -> Result<(), SimError> {
    let f = std::fs::File::create(path).map_err(|e| io(e, path))?;
    let mut w = std::io::BufWriter::new(f);
    let mut header = vec!["t".to_string()];
    for i in 0..rec.n {
        for c in [
            "x",
            "y",
            "z",
            "vx",
            "vy",
            "vz",
            "roll_deg",
            "pitch_deg",
            "yaw_deg",
            "p",
            "q",
            "r",
            "thrust_n",
            "tracking_error_m",
        ] {
            header.push(format!("{c}_{i}"));
        }
    }
    for c in [
        "active_collision_rows",
        "closest_m",
        "closest_dx_m",
        "closest_dy_m",
        "closest_dz_m",
        "active_min_m",
        "active_min_dx_m",
        "active_min_dy_m",
        "active_min_dz_m",
        "active_envelope_rows",
        "active_thrust_rows",
        "active_tilt_rows",
        "active_rate_rows",
        "active_set_changes",
        "min_thrust_margin_mg",
        "min_tilt_margin_deg",
        "min_rate_margin_rad_s",
    ] {
        header.push(c.into());
    }
    writeln!(w, "{}", header.join(",")).map_err(|e| io(e, path))?;
    let mut line = String::new();
    for s in &rec.samples {
        use std::fmt::Write as _;
        line.clear();
        let _ = write!(line, "{:.4}", s.t);
        for i in 0..rec.n {
            for v in s.pos[i]
                .iter()
                .chain(&s.vel[i])
                .chain(&s.rpy_deg[i])
                .chain(&s.rates[i])
            {
                let _ = write!(line, ",{v:.6}");
            }
            let _ = write!(line, ",{:.6},{:.6}", s.thrust[i], s.tracking_error[i]);
        }
        let _ = write!(line, ",{}", s.stats.collision_rows);
        for v in [
            s.closest,
            s.closest_dxyz[0],
            s.closest_dxyz[1],
            s.closest_dxyz[2],
            s.active_min,
        ]
        .iter()
        .chain(&s.active_min_dxyz)
        {
            let _ = write!(line, ",{v:.6}");
        }
        let st = &s.stats;
        let _ = write!(
            line,
            ",{},{},{},{},{}",
            st.envelope_rows, st.thrust_rows, st.tilt_rows, st.rate_rows, st.set_changes
        );
        for v in s.margins {
            let _ = write!(line, ",{v:.6}");
        }
        writeln!(w, "{line}").map_err(|e| io(e, path))?;
    }
    w.flush().map_err(|e| io(e, path))
}

pub fn write_summary(summary: &Summary, path: &Path) -> Result<(), SimError> {
    let text = serde_json::to_string_pretty(summary).map_err(|e| io(e, path))?;
    std::fs::write(path, text + "\n").map_err(|e| io(e, path))
}

/// `trajectories.png`, `min_distance.png`, `thrust.png`.
pub fn write_plots(rec: &Recorder, dir: &Path) -> Result<(), SimError> {
    let t: Vec<f64> = rec.samples.iter().map(|s| s.t).collect();
    let drones: Vec<Vec<[f64; 3]>> = (0..rec.n)
        .map(|i| rec.samples.iter().map(|s| s.pos[i]).collect())
        .collect();
    let n_leaders = rec.samples.first().map_or(0, |s| s.leaders.len());
    let leaders: Vec<Vec<[f64; 3]>> = (0..n_leaders)
        .map(|k| rec.samples.iter().map(|s| s.leaders[k]).collect())
        .collect();
    let p = dir.join("trajectories.png");
    plot::trajectories_png(
        &p,
        &format!("{}: trajectories", rec.name),
        &drones,
        &leaders,
    )
    .map_err(|e| io(e, &p))?;
    let dist: Vec<f64> = rec.samples.iter().map(|s| s.active_min).collect();
    let comp: Vec<[f64; 3]> = rec.samples.iter().map(|s| s.active_min_dxyz).collect();
    let p = dir.join("min_distance.png");
    plot::min_distance_png(
        &p,
        &format!("{}: closest active pair", rec.name),
        &t,
        &dist,
        &comp,
        Some(rec.r),
        None,
    )
    .map_err(|e| io(e, &p))?;
    let thrust: Vec<Vec<f64>> = (0..rec.n)
        .map(|i| rec.samples.iter().map(|s| s.thrust[i]).collect())
        .collect();
    let p = dir.join("thrust.png");
    let hover = rec.mg.first().copied();
    plot::thrust_png(&p, &format!("{}: thrust", rec.name), &t, &thrust, hover)
        .map_err(|e| io(e, &p))?;
    Ok(())
}

/// Write every output of a run into `dir` (created if needed).
pub fn write_all(rec: &Recorder, summary: &Summary, dir: &Path) -> Result<(), SimError> {
    std::fs::create_dir_all(dir).map_err(|e| io(e, dir))?;
    write_summary(summary, &dir.join("summary.json"))?;
    write_timeseries(rec, &dir.join("timeseries.csv"))?;
    write_plots(rec, dir)
}

/// A short human summary.
pub fn human(summary: &Summary) -> String {
    let f =
        |o: Option<f64>, unit: &str| o.map_or("never".to_string(), |v| format!("{v:.3} {unit}"));
    format!(
        "{name}: {n} drones, {steps} steps of {dt} s ({t:.1} s)\n\
         closest approach      {dmin} at t = {tmin}\n\
         collision rows        last active {last}, peak {peak}, mean {mean:.1}\n\
         tracking settled 1 cm {settled}; centroid error {cerr:.2e} m\n\
         max tilt {tilt:.1}°, thrust range [{fmin:.2}, {fmax:.2}] N, final thrust error ≤ {ferr:.2e} N\n\
         control step          {us:.1} µs mean{safe}",
        name = summary.scenario,
        n = summary.n,
        steps = summary.steps,
        dt = summary.dt,
        t = summary.t_end,
        dmin = f(summary.min_pair_distance_m, "m"),
        tmin = f(summary.t_min_pair_distance_s, "s"),
        last = f(summary.last_collision_active_s, "s"),
        peak = summary.max_active_rows,
        mean = summary.mean_active_rows,
        settled = f(summary.tracking_settled_1cm_s, "s"),
        cerr = summary.centroid_tracking_error_m,
        tilt = summary.max_tilt_deg,
        fmin = summary.min_thrust_n,
        fmax = summary.max_thrust_n,
        ferr = summary.max_final_thrust_error_n,
        us = summary.control_us_per_step,
        safe = if summary.safe_mode {
            format!(
                "\nsafe mode             closest after 1 s {c1}; thrust [{a:.2}, {b:.2}] m g; \
                 max |p|,|q| {pq:.2} rad/s; envelope rows peak {pe}, mean {me:.2}; \
                 set changes in last 5 s {ch}; second solves on {ss} ticks",
                c1 = f(summary.closest_after_1s_m, "m"),
                a = summary.min_thrust_mg,
                b = summary.max_thrust_mg,
                pq = summary.max_roll_pitch_rate_rad_s,
                pe = summary.max_envelope_rows,
                me = summary.mean_envelope_rows,
                ch = summary.active_set_changes_last_5s,
                ss = summary.second_solve_ticks,
            )
        } else {
            String::new()
        },
    )
}
