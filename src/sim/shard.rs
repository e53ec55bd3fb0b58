//! A sweep spread over machines: shards, provenance and the merge.
//!
//! `swarmctl sweep … --seeds N --shard K/S` flies shard `K` of `S` (1-based): the contiguous seed
//! range `[(K−1)·N/S, K·N/S)` (integer division), each seed the run the whole sweep flies for it.
//! Every `sweep.json` carries a [`Provenance`]: the swarmctl version and the SHA-256 of the binary
//! and of the config file's bytes, the sweep's seed count and offset, the seed range the file
//! holds and the shard it is. [`merge`] reads the `sweep.json` of all `S` shards, refuses shards of
//! different sweeps (another binary, config, offset, seed count or shard count), a missing or
//! repeated shard and runs that are not exactly the shard's seeds, and joins the runs in seed order
//! and recomputes the summary from them: the merged `sweep.json` is the one the unsharded sweep
//! writes, but for `provenance.merged_shards` (`S`, 0 for a sweep flown in one piece).

use std::ops::Range;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};

use super::sweep::{summarize_runs, SweepReport, SweepRun};

/// `--shard K/S`: shard `index` (1-based) of `count`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct Shard {
    pub index: usize,
    pub count: usize,
}

/// A `--shard` value that is not `K/S` with `1 <= K <= S`, or more shards than seeds.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("--shard {value}: {why}")]
pub struct ShardError {
    pub value: String,
    pub why: String,
}

impl Shard {
    /// Parse `K/S`.
    pub fn parse(value: &str) -> Result<Shard, ShardError> {
        let bad = |why: &str| ShardError {
            value: value.to_string(),
            why: why.to_string(),
        };
        let (k, s) = value
            .split_once('/')
            .ok_or_else(|| bad("expected K/S, e.g. 2/4 (shard 2 of 4)"))?;
        let k: usize = k.trim().parse().map_err(|_| bad("K is not a number"))?;
        let s: usize = s.trim().parse().map_err(|_| bad("S is not a number"))?;
        if s == 0 || k == 0 || k > s {
            return Err(bad("K must be between 1 and S, and S at least 1"));
        }
        Ok(Shard { index: k, count: s })
    }

    /// The seeds of this shard of `seeds`: `[(K−1)·N/S, K·N/S)`. Errors when a shard would be
    /// empty (more shards than seeds).
    pub fn seeds(&self, seeds: usize) -> Result<Range<u64>, ShardError> {
        if self.count > seeds {
            return Err(ShardError {
                value: format!("{}/{}", self.index, self.count),
                why: format!("{} shards of {seeds} seeds leave some empty", self.count),
            });
        }
        let at = |k: usize| (k * seeds / self.count) as u64;
        Ok(at(self.index - 1)..at(self.index))
    }
}

/// Which binary flew which config's which seeds: what "the same verdicts wherever it runs"
/// rests on.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Provenance {
    /// The version of the `swarmctl` that flew the runs.
    pub swarmctl_version: String,
    /// SHA-256 (hex) of that binary's bytes; `None` when it could not be read.
    pub swarmctl_sha256: Option<String>,
    /// SHA-256 (hex) of the config file's bytes.
    pub config_sha256: String,
    /// `--seeds` of the whole sweep and its `--offset` (m).
    pub seeds_total: usize,
    pub offset_m: f64,
    /// The seeds of this file's runs: `seed_start .. seed_end` (end excluded).
    pub seed_start: u64,
    pub seed_end: u64,
    /// The shard this file is (`None`: the whole sweep).
    pub shard: Option<Shard>,
    /// How many shard files were merged into this one (0: flown in one piece).
    pub merged_shards: usize,
}

/// SHA-256 of `bytes`, lower-case hex.
pub fn sha256_hex(bytes: &[u8]) -> String {
    Sha256::digest(bytes)
        .iter()
        .map(|b| format!("{b:02x}"))
        .collect()
}

/// Why shards could not be merged; every message names the file(s).
#[derive(Debug, thiserror::Error)]
pub enum MergeError {
    #[error("sweep-merge: no shard folders given")]
    NoInput,
    #[error("{path}: cannot read: {source}")]
    Read {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("{path}: not a sweep.json: {msg}")]
    Parse { path: PathBuf, msg: String },
    #[error("{path}: no provenance.shard: not written by `swarmctl sweep --shard K/S`")]
    NotAShard { path: PathBuf },
    #[error("{path}: {field} is {b}, but {a} in {first}: shards of different sweeps")]
    Mismatch {
        field: &'static str,
        first: PathBuf,
        a: String,
        path: PathBuf,
        b: String,
    },
    #[error("shard {index}/{count} is in both {a} and {b}")]
    Repeated {
        index: usize,
        count: usize,
        a: PathBuf,
        b: PathBuf,
    },
    #[error("shard {index}/{count} missing (given: {given})")]
    Missing {
        index: usize,
        count: usize,
        given: String,
    },
    #[error("{path}: {why}")]
    Runs { path: PathBuf, why: String },
}

/// The part of a shard's `sweep.json` the merge reads.
#[derive(Deserialize)]
struct ShardFile {
    runs: Vec<SweepRun>,
    summary: ShardSummary,
    provenance: Option<Provenance>,
}

#[derive(Deserialize)]
struct ShardSummary {
    config: String,
    random_starts: bool,
}

/// One read shard.
struct Read {
    path: PathBuf,
    file: ShardFile,
    prov: Provenance,
    shard: Shard,
}

fn read(dir: &Path) -> Result<Read, MergeError> {
    let path = if dir.is_dir() {
        dir.join("sweep.json")
    } else {
        dir.to_path_buf()
    };
    let text = std::fs::read_to_string(&path).map_err(|source| MergeError::Read {
        path: path.clone(),
        source,
    })?;
    let file: ShardFile = serde_json::from_str(&text).map_err(|e| MergeError::Parse {
        path: path.clone(),
        msg: e.to_string(),
    })?;
    let Some(prov) = file.provenance.clone() else {
        return Err(MergeError::NotAShard { path });
    };
    let Some(shard) = prov.shard else {
        return Err(MergeError::NotAShard { path });
    };
    Ok(Read {
        path,
        file,
        prov,
        shard,
    })
}

/// Fields that must agree between shards of one sweep, as text for the message.
fn identity(r: &Read) -> [(&'static str, String); 7] {
    let p = &r.prov;
    [
        ("provenance.swarmctl_version", p.swarmctl_version.clone()),
        (
            "provenance.swarmctl_sha256",
            format!("{:?}", p.swarmctl_sha256),
        ),
        ("provenance.config_sha256", p.config_sha256.clone()),
        ("provenance.seeds_total", p.seeds_total.to_string()),
        ("provenance.offset_m", format!("{:?}", p.offset_m)),
        ("provenance.shard.count", r.shard.count.to_string()),
        ("summary.config", r.file.summary.config.clone()),
    ]
}

/// Check `r`'s runs are exactly the seeds of its shard, in order.
fn check_runs(r: &Read) -> Result<(), MergeError> {
    let bad = |why: String| MergeError::Runs {
        path: r.path.clone(),
        why,
    };
    let want = r
        .shard
        .seeds(r.prov.seeds_total)
        .map_err(|e| bad(e.to_string()))?;
    if (r.prov.seed_start..r.prov.seed_end) != want {
        return Err(bad(format!(
            "provenance says seeds {}..{}, shard {}/{} of {} seeds is {}..{}",
            r.prov.seed_start,
            r.prov.seed_end,
            r.shard.index,
            r.shard.count,
            r.prov.seeds_total,
            want.start,
            want.end
        )));
    }
    let got: Vec<u64> = r.file.runs.iter().map(|x| x.seed).collect();
    if !got.iter().copied().eq(want.clone()) {
        return Err(bad(format!(
            "runs are not seeds {}..{} in order (got {} runs, first {:?})",
            want.start,
            want.end,
            got.len(),
            got.first()
        )));
    }
    Ok(())
}

/// Merge the shards in `dirs` (each a shard's output folder or its `sweep.json`) into the report
/// of the whole sweep (module docs).
pub fn merge(dirs: &[PathBuf]) -> Result<SweepReport, MergeError> {
    let mut shards = Vec::with_capacity(dirs.len());
    for d in dirs {
        shards.push(read(d)?);
    }
    let Some(first) = shards.first() else {
        return Err(MergeError::NoInput);
    };
    let id0 = identity(first);
    for r in &shards[1..] {
        for ((field, a), (_, b)) in id0.iter().zip(identity(r)) {
            if *a != b {
                return Err(MergeError::Mismatch {
                    field,
                    first: first.path.clone(),
                    a: a.clone(),
                    path: r.path.clone(),
                    b,
                });
            }
        }
    }
    let count = first.shard.count;
    let mut slots: Vec<Option<&Read>> = vec![None; count];
    for r in &shards {
        check_runs(r)?;
        let slot = &mut slots[r.shard.index - 1];
        if let Some(a) = slot {
            return Err(MergeError::Repeated {
                index: r.shard.index,
                count,
                a: a.path.clone(),
                b: r.path.clone(),
            });
        }
        *slot = Some(r);
    }
    let mut ordered = Vec::with_capacity(count);
    for (k, s) in slots.iter().enumerate() {
        match s {
            Some(r) => ordered.push(*r),
            None => {
                let given: Vec<String> = shards
                    .iter()
                    .map(|r| format!("{}/{}", r.shard.index, count))
                    .collect();
                return Err(MergeError::Missing {
                    index: k + 1,
                    count,
                    given: given.join(", "),
                });
            }
        }
    }
    Ok(joined(&ordered))
}

/// The report of the whole sweep from its shards, in shard order (checked by [`merge`]).
fn joined(ordered: &[&Read]) -> SweepReport {
    let first = ordered[0];
    let runs: Vec<SweepRun> = ordered
        .iter()
        .flat_map(|r| r.file.runs.iter().cloned())
        .collect();
    let summary = summarize_runs(
        &first.file.summary.config,
        first.file.summary.random_starts,
        &runs,
        first.prov.offset_m,
    );
    let provenance = Provenance {
        seed_start: 0,
        seed_end: first.prov.seeds_total as u64,
        shard: None,
        merged_shards: ordered.len(),
        ..first.prov.clone()
    };
    SweepReport {
        runs,
        summary,
        provenance: Some(provenance),
    }
}
