//! The SITL's ground truth (`swarm-sitl --truth FILE`), read back to judge a flight independently
//! of the telemetry the controller saw.
//!
//! The file is CSV with at least the columns `t, sysid, x, y, z` (NED, m); positions are turned
//! into ENU here through [`crate::model::frames`].

use std::collections::BTreeMap;
use std::path::Path;

use nalgebra::Vector3;
use serde::Serialize;

use crate::model::frames;

/// One vehicle's true track: (t, ENU position).
pub type Track = Vec<(f64, Vector3<f64>)>;

#[derive(Debug, thiserror::Error)]
pub enum TruthError {
    #[error("{file}: {message}")]
    Bad { file: String, message: String },
}

/// Tracks by sysid.
pub fn read(path: &Path) -> Result<BTreeMap<u8, Track>, TruthError> {
    let bad = |message: String| TruthError::Bad {
        file: path.display().to_string(),
        message,
    };
    let text = std::fs::read_to_string(path).map_err(|e| bad(e.to_string()))?;
    let mut lines = text.lines();
    let header: Vec<&str> = lines
        .next()
        .ok_or_else(|| bad("empty file".into()))?
        .split(',')
        .collect();
    let col = |name: &str| {
        header
            .iter()
            .position(|h| h.trim() == name)
            .ok_or_else(|| bad(format!("no column `{name}`")))
    };
    let (ct, cs, cx, cy, cz) = (col("t")?, col("sysid")?, col("x")?, col("y")?, col("z")?);
    let mut out: BTreeMap<u8, Track> = BTreeMap::new();
    for (k, line) in lines.enumerate() {
        let f: Vec<&str> = line.split(',').collect();
        let num = |c: usize| -> Result<f64, TruthError> {
            f.get(c)
                .and_then(|s| s.trim().parse().ok())
                .ok_or_else(|| bad(format!("line {}: bad field {c}", k + 2)))
        };
        let sysid = num(cs)? as u8;
        let ned = Vector3::new(num(cx)?, num(cy)?, num(cz)?);
        out.entry(sysid)
            .or_default()
            .push((num(ct)?, frames::ned_to_enu(ned)));
    }
    Ok(out)
}

/// What the truth says of a flight. Vehicles are named by the config's names, as in every other
/// output ([`crate::record::names`]).
#[derive(Debug, Clone, Serialize)]
pub struct TruthSummary {
    /// Closest approach of any two vehicles while both were above `min_height_m`.
    pub min_pair_distance_m: Option<f64>,
    pub t_min_pair_distance_s: Option<f64>,
    pub pair: Option<(String, String)>,
    /// Highest altitude reached per vehicle (m, ENU z).
    pub max_height_m: BTreeMap<String, f64>,
    /// Final position per vehicle (ENU).
    pub final_position: BTreeMap<String, [f64; 3]>,
}

/// The name of the vehicle with `sysid` in `names`, else `sysid N`.
pub fn name_of(names: &BTreeMap<u8, String>, sysid: u8) -> String {
    names
        .get(&sysid)
        .cloned()
        .unwrap_or_else(|| format!("sysid {sysid}"))
}

/// Closest approach among airborne vehicles (samples matched by time; tracks are written at a
/// common rate by one process, so equal indices are equal times up to a tick). `names` maps the
/// sysids to the config's vehicle names.
pub fn summarize(
    tracks: &BTreeMap<u8, Track>,
    min_height_m: f64,
    names: &BTreeMap<u8, String>,
) -> TruthSummary {
    let name = |k: &u8| name_of(names, *k);
    let ids: Vec<u8> = tracks.keys().copied().collect();
    let mut best: Option<(f64, f64, (u8, u8))> = None;
    for (a, &i) in ids.iter().enumerate() {
        for &j in &ids[a + 1..] {
            let (ti, tj) = (&tracks[&i], &tracks[&j]);
            let mut k2 = 0;
            for &(t, p) in ti {
                while k2 + 1 < tj.len() && tj[k2 + 1].0 <= t {
                    k2 += 1;
                }
                let Some(&(t2, q)) = tj.get(k2) else { break };
                if (t2 - t).abs() > 0.05 || p.z < min_height_m || q.z < min_height_m {
                    continue;
                }
                let d = (p - q).norm();
                if best.is_none_or(|b| d < b.0) {
                    best = Some((d, t, (i, j)));
                }
            }
        }
    }
    TruthSummary {
        min_pair_distance_m: best.map(|b| b.0),
        t_min_pair_distance_s: best.map(|b| b.1),
        pair: best.map(|b| (name(&b.2 .0), name(&b.2 .1))),
        max_height_m: tracks
            .iter()
            .map(|(k, tr)| (name(k), tr.iter().map(|x| x.1.z).fold(f64::MIN, f64::max)))
            .collect(),
        final_position: tracks
            .iter()
            .filter_map(|(k, tr)| tr.last().map(|x| (name(k), [x.1.x, x.1.y, x.1.z])))
            .collect(),
    }
}
