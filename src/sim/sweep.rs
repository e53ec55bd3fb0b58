//! `swarmctl sweep`: Monte Carlo validation of a flight before it flies.
//!
//! Run `k` (k = 0 .. N−1, the *seed*) flies the config with
//! * every drone's start displaced by an independent uniform offset in `[−offset, offset]` per
//!   axis (ChaCha8 seeded with `k`; `offset = 0` leaves the starts as written), and
//! * where the config asks for random starts (`[swarm] random_cube = { seed = s, … }`), the cube
//!   drawn with seed `s + k` (so run 0 is the config as written).
//!
//! The runs are independent and go in parallel on all cores (rayon). Each yields the figures of
//! [`SweepRun`]; [`SweepReport::summary`] gives their distributions, and [`write`](fn@write) writes
//! `sweep.json` (`{"runs": […], "summary": {…}, "provenance": {…}}`) plus histograms of closest
//! approach and tilt. [`sweep_seeds`] flies a contiguous range of the seeds only (one shard of a
//! sweep spread over machines); [`super::shard`] says which range a shard has and merges the
//! shards' `sweep.json` back into the one the whole sweep writes.
//!
//! **Settled / deadlock.** A drone with a leader of its own is settled when it stays within 5 cm of
//! that leader; drones sharing a leader (a formation) cannot all reach it, so each must stay within
//! 5 cm of its *formation place* (where it is at the end) and the group's centroid must end within
//! 5 cm of the leader. `settle_5cm_s` is the first time after which that holds to the end; a run
//! that never settles is a deadlock (or a divergence, reported separately).

use std::ops::Range;
use std::path::Path;

use nalgebra::Vector3;
use rand::{Rng, SeedableRng};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use super::shard::Provenance;
use super::{run, RunOptions, SimError};
use crate::config::{random_cube, Config};
use crate::record::verdict::{self, null_as_nan, Check, Reason, VerdictAcc};
use crate::record::{plot, Limits, Recorder, Sample, Scenario, Verdict};

/// Tolerance of "settled" (m).
pub const SETTLE_TOL_M: f64 = 0.05;

/// What one seeded run gave. Thrust in units of m g. The figures of a run that stopped on an error
/// are NaN, written `null` (and read back as NaN).
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct SweepRun {
    pub seed: u64,
    pub closest_m: Option<f64>,
    pub closest_after_1s_m: Option<f64>,
    pub settled: bool,
    pub settle_5cm_s: Option<f64>,
    #[serde(deserialize_with = "null_as_nan")]
    pub max_tilt_deg: f64,
    #[serde(deserialize_with = "null_as_nan")]
    pub min_thrust_mg: f64,
    #[serde(deserialize_with = "null_as_nan")]
    pub max_thrust_mg: f64,
    /// Largest |p| or |q| (rad/s).
    #[serde(deserialize_with = "null_as_nan")]
    pub max_rate_rad_s: f64,
    /// Rows switched on or off during the last 5 s (0: the active set has come to rest).
    pub chatter: usize,
    /// The simulator's error if the run diverged.
    pub error: Option<String>,
    /// Pass or fail, and why ([`crate::record::verdict`]).
    pub verdict: Verdict,
}

/// Order statistics of one figure over the runs that have it.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct Distribution {
    pub n: usize,
    pub min: f64,
    pub p5: f64,
    pub median: f64,
    pub p95: f64,
    pub max: f64,
    pub mean: f64,
}

impl Distribution {
    pub fn of(values: impl IntoIterator<Item = f64>) -> Option<Distribution> {
        let mut v: Vec<f64> = values.into_iter().filter(|x| x.is_finite()).collect();
        if v.is_empty() {
            return None;
        }
        v.sort_by(f64::total_cmp);
        let q = |p: f64| v[((p * (v.len() - 1) as f64).round() as usize).min(v.len() - 1)];
        Some(Distribution {
            n: v.len(),
            min: v[0],
            p5: q(0.05),
            median: q(0.5),
            p95: q(0.95),
            max: v[v.len() - 1],
            mean: v.iter().sum::<f64>() / v.len() as f64,
        })
    }
}

/// The distributions and counts of a sweep.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct SweepSummary {
    pub config: String,
    pub seeds: usize,
    pub offset_m: f64,
    pub random_starts: bool,
    /// Runs that stopped on an error or whose verdict is a divergence or a non-finite state.
    pub diverged: usize,
    /// Runs that did not settle (and did not diverge).
    pub deadlocks: usize,
    /// Runs whose active set still changed in the last 5 s.
    pub chatter_runs: usize,
    pub closest_m: Option<Distribution>,
    pub closest_after_1s_m: Option<Distribution>,
    pub settle_5cm_s: Option<Distribution>,
    pub max_tilt_deg: Option<Distribution>,
    pub min_thrust_mg: Option<Distribution>,
    pub max_thrust_mg: Option<Distribution>,
    pub max_rate_rad_s: Option<Distribution>,
    pub chatter: Option<Distribution>,
    /// Seeds whose verdict is "fail".
    pub failed_seeds: Vec<u64>,
    /// "fail" if any run failed; per check, the worst reason over the runs (its message starts
    /// with the seed).
    pub verdict: Verdict,
}

/// `sweep.json`.
#[derive(Debug, Clone, Serialize)]
pub struct SweepReport {
    pub runs: Vec<SweepRun>,
    pub summary: SweepSummary,
    /// Which binary flew which config's which seeds (`swarmctl sweep` always writes it).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub provenance: Option<Provenance>,
}

/// The scenario of run `seed`: random starts re-drawn (if the config has them), offsets added.
pub fn scenario_for_seed(cfg: &Config, seed: u64, offset: f64) -> Result<Scenario, SimError> {
    let mut cfg = cfg.clone();
    if let Some(sw) = &cfg.raw.swarm {
        let rc = &sw.random_cube;
        let c = rc.center.unwrap_or([0.0; 3]);
        let pts = random_cube(sw.count, rc.edge, rc.seed.wrapping_add(seed));
        for (v, p) in cfg.vehicles.iter_mut().zip(pts) {
            v.position = [p[0] + c[0], p[1] + c[1], p[2] + c[2]];
        }
    }
    let mut sc = Scenario::from_config(&cfg)?;
    if offset > 0.0 {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        for s in &mut sc.initial {
            let d = Vector3::from_fn(|_, _| rng.gen_range(-offset..=offset));
            s.p += d;
        }
    }
    Ok(sc)
}

/// First time after which every drone stays settled (module docs), and whether the end state
/// passes the formation checks.
pub fn settle_time(rec: &Recorder, leader_of: &[usize]) -> (Option<f64>, bool) {
    let Some(last) = rec.samples.last() else {
        return (None, false);
    };
    let n_leaders = last.leaders.len();
    let mut count = vec![0usize; n_leaders];
    for &k in leader_of {
        count[k] += 1;
    }
    // Formation groups end at rest with the centroid on the leader.
    let mut ok = true;
    for (k, &c) in count.iter().enumerate() {
        if c < 2 {
            continue;
        }
        let mut cen = Vector3::zeros();
        for (i, _) in leader_of.iter().enumerate().filter(|(_, &l)| l == k) {
            cen += Vector3::from(last.pos[i]) / c as f64;
        }
        if (cen - Vector3::from(last.leaders[k])).norm() > SETTLE_TOL_M {
            ok = false;
        }
    }
    let err = |x: &Sample, i: usize| {
        let k = leader_of[i];
        let target = if count[k] >= 2 {
            last.pos[i]
        } else {
            x.leaders[k]
        };
        (Vector3::from(x.pos[i]) - Vector3::from(target)).norm()
    };
    let mut last_bad = None;
    for x in &rec.samples {
        if (0..rec.n).any(|i| err(x, i) > SETTLE_TOL_M) {
            last_bad = Some(x.t);
        }
    }
    let t = match last_bad {
        None => Some(0.0),
        Some(t) if t < last.t => Some(t + rec.dt),
        Some(_) => None,
    };
    (t, ok && t.is_some())
}

/// The verdict of a run that stopped on `e`: a non-finite state names its drone, any other error
/// fails the run as it is.
fn error_verdict(e: &SimError, names: &[String]) -> Verdict {
    if let SimError::Diverged { t, drone } = e {
        let mut acc = VerdictAcc::new(Limits::unjudged(names.to_vec()));
        acc.halt(*t, *drone);
        return acc.finish();
    }
    Verdict::from_reasons(vec![Reason {
        check: Check::Error,
        who: String::new(),
        t_s: f64::NAN,
        first_t_s: f64::NAN,
        value: f64::NAN,
        limit: f64::NAN,
        unit: String::new(),
        message: e.to_string(),
    }])
}

/// Fly one seeded run and measure it; `safety_distance_m` is `[safety] safety_distance_m`.
pub fn run_one(cfg: &Config, seed: u64, offset: f64, safety_distance_m: Option<f64>) -> SweepRun {
    let failed = |e: SimError, names: &[String]| SweepRun {
        seed,
        closest_m: None,
        closest_after_1s_m: None,
        settled: false,
        settle_5cm_s: None,
        max_tilt_deg: f64::NAN,
        min_thrust_mg: f64::NAN,
        max_thrust_mg: f64::NAN,
        max_rate_rad_s: f64::NAN,
        chatter: 0,
        error: Some(e.to_string()),
        verdict: error_verdict(&e, names),
    };
    let sc = match scenario_for_seed(cfg, seed, offset) {
        Ok(s) => s,
        Err(e) => return failed(e, &[]),
    };
    let leader_of = sc.leader_of.clone();
    let limits = Limits::new(cfg, &sc, safety_distance_m);
    let names = sc.names.clone();
    let rec = match run(sc, RunOptions::default()) {
        Ok(r) => r,
        Err(e) => return failed(e, &names),
    };
    let s = rec.summary(&leader_of);
    let (settle, settled) = settle_time(&rec, &leader_of);
    SweepRun {
        seed,
        closest_m: s.min_pair_distance_m,
        closest_after_1s_m: s.closest_after_1s_m,
        settled,
        settle_5cm_s: settle,
        max_tilt_deg: s.max_tilt_deg,
        min_thrust_mg: s.min_thrust_mg,
        max_thrust_mg: s.max_thrust_mg,
        max_rate_rad_s: s.max_roll_pitch_rate_rad_s,
        chatter: s.active_set_changes_last_5s,
        error: None,
        verdict: verdict::of_samples(limits, &rec.samples),
    }
}

/// Options of [`sweep`].
#[derive(Debug, Clone, Copy)]
pub struct SweepOptions {
    pub seeds: usize,
    /// Half-width of the uniform start offset per axis (m).
    pub offset: f64,
    /// `[safety] safety_distance_m` of the config, which the verdict judges separation by.
    pub safety_distance_m: Option<f64>,
}

/// The overall verdict: per check, the worst reason over the runs, its message led by the seed.
fn overall(runs: &[SweepRun]) -> Verdict {
    let mut worst: Vec<(Check, &SweepRun, &Reason)> = Vec::new();
    for r in runs {
        for x in &r.verdict.reasons {
            match worst.iter_mut().find(|w| w.0 == x.check) {
                Some(w) if verdict::worse(x, w.2) => *w = (x.check, r, x),
                Some(_) => {}
                None => worst.push((x.check, r, x)),
            }
        }
    }
    Verdict::from_reasons(
        worst
            .into_iter()
            .map(|(_, r, x)| {
                let mut x = x.clone();
                x.message = format!("seed {}: {}", r.seed, x.message);
                x
            })
            .collect(),
    )
}

/// Run the sweep (seeds `0 .. opts.seeds`) in parallel (rayon's global pool: all cores).
pub fn sweep(cfg: &Config, opts: SweepOptions) -> SweepReport {
    sweep_seeds(cfg, 0..opts.seeds as u64, opts)
}

/// Run the seeds `seeds` only (`opts.seeds` is not read), in parallel; the runs come in seed
/// order, and each is the run [`sweep`] flies for that seed.
pub fn sweep_seeds(cfg: &Config, seeds: Range<u64>, opts: SweepOptions) -> SweepReport {
    // Runs finish out of order on the pool: the bar counts them, the last seed done is its message.
    let pb = crate::progress::bar(seeds.end.saturating_sub(seeds.start), "sweep");
    let runs: Vec<SweepRun> = seeds
        .into_par_iter()
        .map(|seed| {
            let run = run_one(cfg, seed, opts.offset, opts.safety_distance_m);
            pb.set_message(format!("seed {seed} done"));
            pb.inc(1);
            run
        })
        .collect();
    pb.finish_and_clear();
    let summary = summarize(cfg, &runs, opts);
    SweepReport {
        runs,
        summary,
        provenance: None,
    }
}

pub fn summarize(cfg: &Config, runs: &[SweepRun], opts: SweepOptions) -> SweepSummary {
    let label = cfg.file.display().to_string();
    summarize_runs(&label, cfg.raw.swarm.is_some(), runs, opts.offset)
}

/// The summary of `runs` (in seed order) of the config labelled `config`, from the runs alone:
/// what [`super::shard::merge`] recomputes over the shards' runs.
pub fn summarize_runs(
    config: &str,
    random_starts: bool,
    runs: &[SweepRun],
    offset: f64,
) -> SweepSummary {
    let ok: Vec<&SweepRun> = runs.iter().filter(|r| r.error.is_none()).collect();
    let d = |f: &dyn Fn(&SweepRun) -> Option<f64>| Distribution::of(ok.iter().filter_map(|r| f(r)));
    SweepSummary {
        config: config.to_string(),
        seeds: runs.len(),
        offset_m: offset,
        random_starts,
        diverged: runs
            .iter()
            .filter(|r| {
                r.error.is_some() || r.verdict.reasons.iter().any(|x| x.check.is_divergence())
            })
            .count(),
        deadlocks: ok.iter().filter(|r| !r.settled).count(),
        chatter_runs: ok.iter().filter(|r| r.chatter > 0).count(),
        closest_m: d(&|r| r.closest_m),
        closest_after_1s_m: d(&|r| r.closest_after_1s_m),
        settle_5cm_s: d(&|r| r.settle_5cm_s),
        max_tilt_deg: d(&|r| Some(r.max_tilt_deg)),
        min_thrust_mg: d(&|r| Some(r.min_thrust_mg)),
        max_thrust_mg: d(&|r| Some(r.max_thrust_mg)),
        max_rate_rad_s: d(&|r| Some(r.max_rate_rad_s)),
        chatter: d(&|r| Some(r.chatter as f64)),
        failed_seeds: runs
            .iter()
            .filter(|r| !r.verdict.passed())
            .map(|r| r.seed)
            .collect(),
        verdict: overall(runs),
    }
}

/// The distribution table printed by `swarmctl sweep`.
pub fn table(s: &SweepSummary) -> String {
    use std::fmt::Write as _;
    let mut out = String::new();
    let _ = writeln!(
        out,
        "{}: {} runs, start offset ±{} m per axis{}",
        s.config,
        s.seeds,
        s.offset_m,
        if s.random_starts {
            ", random starts"
        } else {
            ""
        }
    );
    let _ = writeln!(
        out,
        "diverged {}   deadlocks (not settled within 5 cm) {}   runs with active-set changes in the last 5 s {}",
        s.diverged, s.deadlocks, s.chatter_runs
    );
    let _ = writeln!(
        out,
        "failed runs {} of {}{}",
        s.failed_seeds.len(),
        s.seeds,
        if s.failed_seeds.is_empty() {
            String::new()
        } else {
            format!(" (seeds {:?})", s.failed_seeds)
        }
    );
    let _ = writeln!(
        out,
        "{:<26}{:>6}{:>10}{:>10}{:>10}{:>10}{:>10}{:>10}",
        "figure", "n", "min", "p5", "median", "p95", "max", "mean"
    );
    let rows: [(&str, &Option<Distribution>); 8] = [
        ("closest approach [m]", &s.closest_m),
        ("closest after 1 s [m]", &s.closest_after_1s_m),
        ("settle 5 cm [s]", &s.settle_5cm_s),
        ("max tilt [deg]", &s.max_tilt_deg),
        ("min thrust [m g]", &s.min_thrust_mg),
        ("max thrust [m g]", &s.max_thrust_mg),
        ("max |p|,|q| [rad/s]", &s.max_rate_rad_s),
        ("chatter (last 5 s)", &s.chatter),
    ];
    for (name, d) in rows {
        match d {
            Some(d) => {
                let _ = writeln!(
                    out,
                    "{name:<26}{:>6}{:>10.3}{:>10.3}{:>10.3}{:>10.3}{:>10.3}{:>10.3}",
                    d.n, d.min, d.p5, d.median, d.p95, d.max, d.mean
                );
            }
            None => {
                let _ = writeln!(out, "{name:<26}{:>6}", 0);
            }
        }
    }
    let _ = writeln!(out, "{}", s.verdict.human());
    out
}

/// Histogram of one figure over the runs (the shared `record::plot` style).
fn histogram(path: &Path, title: &str, xlabel: &str, values: &[f64]) -> Result<(), String> {
    plot::histogram_png(path, title, xlabel, values, 20).map_err(|e| e.to_string())
}

/// Write `sweep.json` and the histograms into `dir` (created if needed).
pub fn write(report: &SweepReport, dir: &Path) -> Result<(), SimError> {
    let io =
        |e: &dyn std::fmt::Display, p: &Path| SimError::Output(format!("{}: {e}", p.display()));
    std::fs::create_dir_all(dir).map_err(|e| io(&e, dir))?;
    let p = dir.join("sweep.json");
    let text = serde_json::to_string_pretty(report).map_err(|e| io(&e, &p))?;
    std::fs::write(&p, text + "\n").map_err(|e| io(&e, &p))?;
    let closest: Vec<f64> = report.runs.iter().filter_map(|r| r.closest_m).collect();
    let tilt: Vec<f64> = report.runs.iter().map(|r| r.max_tilt_deg).collect();
    histogram(
        &dir.join("closest_hist.png"),
        "closest approach per run",
        "distance [m]",
        &closest,
    )
    .map_err(SimError::Output)?;
    histogram(
        &dir.join("tilt_hist.png"),
        "max tilt per run",
        "tilt [deg]",
        &tilt,
    )
    .map_err(SimError::Output)
}
