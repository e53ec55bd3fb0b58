//! QGroundControl `.plan` files as leader paths: `swarmctl run CONFIG --plan LEADER=FILE`
//! (repeatable; also `demo`).
//!
//! A `.plan` is QGroundControl's JSON mission file: `{"fileType": "Plan", "mission": {"items":
//! [...], "hoverSpeed", "cruiseSpeed", "plannedHomePosition", ...}, "geoFence", "rallyPoints"}`.
//! Its simple items become the waypoints of the named leader (a `waypoints` trajectory, C⁴
//! rest-to-rest segments):
//!
//! | item | becomes |
//! |---|---|
//! | MAV_CMD_NAV_TAKEOFF (22) | a waypoint at its position (swarmctl's own take-off climbs to the start points first) |
//! | MAV_CMD_NAV_WAYPOINT (16) | a waypoint; param1 = hold time (one value for the whole plan) |
//! | MAV_CMD_NAV_LOITER_TIME (19) | a waypoint held param1 seconds |
//! | MAV_CMD_DO_CHANGE_SPEED (178) | the path's speed, param2 m/s (one value for the whole plan) |
//! | MAV_CMD_NAV_LAND (21), MAV_CMD_NAV_RETURN_TO_LAUNCH (20) | the end of the plan: the swarm lands as `[mission]` says, in its landing slots |
//!
//! Anything else (other commands, complex items such as surveys) is refused naming the item.
//! Positions go through the frames of [`crate::service::gcs::item_frame`]: global frames need
//! `[origin]` (the plan's `plannedHomePosition` is **not** used as one: the local frame's
//! origin is the config's, so that the vehicles, the leaders and the map agree), relative
//! altitudes are above the origin. The leader starts at its first vehicle's start point
//! (`[[vehicle]] position`) and flies through the plan's points in order; acceptance radii are
//! not used (the vehicles track the path itself). The mission lasts at least until the plan's
//! end plus [`SETTLE_S`]: `[sim] t_end` is raised to that unless `[mission] duration_s` is set.

use std::path::{Path, PathBuf};

use mavlink::dialects::common::MavFrame;
use nalgebra::Vector3;
use serde::Deserialize;
use tracing::{info, warn};

use crate::config::{Config, Origin, Trajectory};
use crate::leader::Leader;
use crate::service::gcs::item_frame;

/// Time the mission keeps flying after a plan's last point (s).
pub const SETTLE_S: f64 = 5.0;
/// Acceleration limit of a plan's path (m/s²), the `waypoints` default.
pub const PLAN_ACCEL: f64 = 2.0;
/// Speed of a plan with neither DO_CHANGE_SPEED nor `hoverSpeed`/`cruiseSpeed` (m/s).
pub const DEFAULT_SPEED: f64 = 2.0;
/// Longest hold accepted (s).
const MAX_HOLD_S: f64 = 3600.0;

/// What is wrong with a `--plan` or its file. Every variant names the file (or the argument),
/// and item errors the item.
#[derive(Debug, thiserror::Error)]
pub enum PlanError {
    #[error("--plan {arg}: {what}")]
    Arg { arg: String, what: String },
    #[error("plan {file}: cannot read: {source}")]
    Io {
        file: PathBuf,
        source: std::io::Error,
    },
    #[error("plan {file}: not a QGroundControl plan: {what}")]
    Format { file: PathBuf, what: String },
    #[error("plan {file}: mission.items[{index}]{jump}: {what}")]
    Item {
        file: PathBuf,
        index: usize,
        /// ` (doJumpId N)` when the item has one.
        jump: String,
        what: String,
    },
    #[error("plan {file}: leader `{leader}`: {what}")]
    Leader {
        file: PathBuf,
        leader: String,
        what: String,
    },
}

/// The file as QGroundControl writes it (only what swarmctl reads; the rest is ignored).
#[derive(Debug, Deserialize)]
#[serde(rename_all = "camelCase")]
struct PlanFile {
    file_type: String,
    mission: MissionPart,
}

#[derive(Debug, Deserialize)]
#[serde(rename_all = "camelCase")]
struct MissionPart {
    #[serde(default)]
    cruise_speed: Option<f64>,
    #[serde(default)]
    hover_speed: Option<f64>,
    items: Vec<serde_json::Value>,
}

/// A `SimpleItem`; `params` are QGroundControl's seven (null where NaN). `doJumpId` is read from
/// the raw item (to name it in errors), `autoContinue` is not used: a leader's path does not pause.
#[derive(Debug, Deserialize)]
#[serde(rename_all = "camelCase")]
struct SimpleItem {
    command: u32,
    frame: u32,
    params: Vec<Option<f64>>,
}

/// A plan read and converted: the points (ENU), the hold at each, the path's speed.
#[derive(Debug, Clone, PartialEq)]
pub struct PlanPath {
    pub points: Vec<Vector3<f64>>,
    /// Hold at every point but the last (s).
    pub hold_s: f64,
    pub speed: f64,
}

/// The names of the commands QGroundControl writes most, for the messages.
fn command_name(c: u32) -> Option<&'static str> {
    Some(match c {
        16 => "NAV_WAYPOINT",
        17 => "NAV_LOITER_UNLIM",
        18 => "NAV_LOITER_TURNS",
        19 => "NAV_LOITER_TIME",
        20 => "NAV_RETURN_TO_LAUNCH",
        21 => "NAV_LAND",
        22 => "NAV_TAKEOFF",
        31 => "NAV_LOITER_TO_ALT",
        84 => "NAV_VTOL_TAKEOFF",
        85 => "NAV_VTOL_LAND",
        93 => "NAV_DELAY",
        112 => "CONDITION_DELAY",
        177 => "DO_JUMP",
        178 => "DO_CHANGE_SPEED",
        183 => "DO_SET_SERVO",
        189 => "DO_LAND_START",
        195 => "DO_SET_ROI_LOCATION",
        197 => "DO_SET_ROI_NONE",
        201 => "DO_SET_ROI",
        203 => "DO_DIGICAM_CONTROL",
        205 => "DO_MOUNT_CONTROL",
        206 => "DO_SET_CAM_TRIGG_DIST",
        530 => "SET_CAMERA_MODE",
        1000 => "DO_GIMBAL_MANAGER_PITCHYAW",
        2000 => "IMAGE_START_CAPTURE",
        2500 => "VIDEO_START_CAPTURE",
        3000 => "DO_VTOL_TRANSITION",
        _ => return None,
    })
}

/// The MAVLink frames a plan item may name (the *_INT ones are deprecated synonyms, still written).
#[allow(deprecated)]
fn frame_of(n: u32) -> Option<MavFrame> {
    use MavFrame::*;
    Some(match n {
        0 => MAV_FRAME_GLOBAL,
        1 => MAV_FRAME_LOCAL_NED,
        2 => MAV_FRAME_MISSION,
        3 => MAV_FRAME_GLOBAL_RELATIVE_ALT,
        5 => MAV_FRAME_GLOBAL_INT,
        6 => MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
        10 => MAV_FRAME_GLOBAL_TERRAIN_ALT,
        11 => MAV_FRAME_GLOBAL_TERRAIN_ALT_INT,
        _ => return None,
    })
}

/// Read and convert `file` (global frames through `origin`).
pub fn load(file: &Path, origin: Option<&Origin>) -> Result<PlanPath, PlanError> {
    let text = std::fs::read_to_string(file).map_err(|source| PlanError::Io {
        file: file.to_path_buf(),
        source,
    })?;
    parse(&text, file, origin)
}

/// Convert the text of a plan; `file` names it in errors.
pub fn parse(text: &str, file: &Path, origin: Option<&Origin>) -> Result<PlanPath, PlanError> {
    let format = |what: String| PlanError::Format {
        file: file.to_path_buf(),
        what,
    };
    let plan: PlanFile = serde_json::from_str(text).map_err(|e| format(e.to_string()))?;
    if plan.file_type != "Plan" {
        return Err(format(format!(
            "fileType is `{}`, expected `Plan`",
            plan.file_type
        )));
    }
    let mut conv = Converter {
        file,
        origin,
        points: Vec::new(),
        speed: None,
        ended: None,
    };
    for (index, item) in plan.mission.items.iter().enumerate() {
        conv.item(index, item)?;
    }
    if conv.points.is_empty() {
        return Err(format(
            "mission.items has no waypoint (NAV_TAKEOFF, NAV_WAYPOINT or NAV_LOITER_TIME)".into(),
        ));
    }
    let hold_s = conv.one_hold()?;
    let speed = match conv.speed {
        Some((s, _)) => s,
        None => [plan.mission.hover_speed, plan.mission.cruise_speed]
            .into_iter()
            .flatten()
            .find(|s| s.is_finite() && *s > 0.0)
            .unwrap_or(DEFAULT_SPEED),
    };
    Ok(PlanPath {
        points: conv.points.into_iter().map(|(p, ..)| p).collect(),
        hold_s,
        speed,
    })
}

/// The items' walk: points with their hold and item index, the one hold, the one speed, and
/// where the plan ended (NAV_LAND / RTL).
struct Converter<'a> {
    file: &'a Path,
    origin: Option<&'a Origin>,
    /// Each point, its hold (none: NAV_TAKEOFF, which takes the plan's), its item and the
    /// item's ` (doJumpId N)`.
    points: Vec<(Vector3<f64>, Option<f64>, usize, String)>,
    speed: Option<(f64, usize)>,
    ended: Option<usize>,
}

impl Converter<'_> {
    fn item(&mut self, index: usize, v: &serde_json::Value) -> Result<(), PlanError> {
        let jump = v
            .get("doJumpId")
            .and_then(|j| j.as_i64())
            .map_or(String::new(), |j| format!(" (doJumpId {j})"));
        let err = |what: String| PlanError::Item {
            file: self.file.to_path_buf(),
            index,
            jump: jump.clone(),
            what,
        };
        match v.get("type").and_then(|t| t.as_str()) {
            Some("SimpleItem") => {}
            Some("ComplexItem") => {
                let kind = v
                    .get("complexItemType")
                    .and_then(|t| t.as_str())
                    .unwrap_or("unknown");
                return Err(err(format!(
                    "complex item `{kind}` is not supported (only simple items: waypoints, \
                     take-off, loiter time, change speed, land)"
                )));
            }
            Some(t) => return Err(err(format!("item type `{t}` is not supported"))),
            None => return Err(err("has no `type`".into())),
        }
        let it: SimpleItem = serde_json::from_value(v.clone()).map_err(|e| err(e.to_string()))?;
        if let Some(end) = self.ended {
            return Err(err(format!(
                "comes after the plan's end (NAV_LAND or RETURN_TO_LAUNCH at mission.items[{end}])"
            )));
        }
        if it.params.len() != 7 {
            return Err(err(format!(
                "params has {} values, 7 expected",
                it.params.len()
            )));
        }
        let name = command_name(it.command).unwrap_or("unknown");
        match it.command {
            16 | 19 | 22 => {
                let p = self.position(&it).map_err(err)?;
                let hold = match it.command {
                    16 => Some(it.params[0].unwrap_or(0.0)),
                    19 => Some(
                        it.params[0]
                            .ok_or_else(|| err("params[0] (loiter time) is null".into()))?,
                    ),
                    _ => None,
                };
                if let Some(h) = hold.filter(|h| !(h.is_finite() && (0.0..=MAX_HOLD_S).contains(h)))
                {
                    return Err(err(format!("hold time {h} s is not in [0, {MAX_HOLD_S}]")));
                }
                self.points.push((p, hold, index, jump.clone()));
            }
            178 => {
                let s = it.params[1].unwrap_or(-1.0);
                if s == -1.0 {
                    return Ok(()); // -1: no change
                }
                if !(s.is_finite() && s > 0.0) {
                    return Err(err(format!("speed {s} m/s must be > 0")));
                }
                match self.speed {
                    Some((s0, i0)) if s0 != s => {
                        return Err(err(format!(
                            "speed {s} m/s differs from {s0} m/s at mission.items[{i0}]: a \
                             leader's path has one speed"
                        )))
                    }
                    _ => self.speed = Some((s, index)),
                }
            }
            20 | 21 => self.ended = Some(index),
            c => {
                return Err(err(format!("command {c} ({name}) is not supported")));
            }
        }
        Ok(())
    }

    /// The item's position, ENU: params 4, 5, 6 in its frame.
    fn position(&self, it: &SimpleItem) -> Result<Vector3<f64>, String> {
        let frame =
            frame_of(it.frame).ok_or_else(|| format!("frame {} is not supported", it.frame))?;
        let names = ["latitude / x", "longitude / y", "altitude / z"];
        let mut c = [0.0; 3];
        for (k, v) in c.iter_mut().enumerate() {
            *v = it.params[4 + k]
                .ok_or_else(|| format!("params[{}] ({}) is null", 4 + k, names[k]))?;
        }
        item_frame::to_enu(frame, c[0], c[1], c[2], self.origin).map_err(|e| e.to_string())
    }

    /// The plan's hold: holds apply at every point but the last, so those must agree (the
    /// last point's is not used); the first that differs is named.
    fn one_hold(&self) -> Result<f64, PlanError> {
        let n = self.points.len();
        let mut first: Option<(f64, usize)> = None;
        for (_, h, i, jump) in &self.points[..n.saturating_sub(1)] {
            let Some(h) = *h else { continue };
            match first {
                None => first = Some((h, *i)),
                Some((h0, i0)) if h0 != h => {
                    return Err(PlanError::Item {
                        file: self.file.to_path_buf(),
                        index: *i,
                        jump: jump.clone(),
                        what: format!(
                            "holds {h} s but mission.items[{i0}] holds {h0} s: a leader holds \
                             the same time at every waypoint"
                        ),
                    })
                }
                Some(_) => {}
            }
        }
        Ok(first.map_or(0.0, |(h, _)| h))
    }
}

/// `--plan LEADER=FILE`, split.
fn split_arg(arg: &str) -> Result<(&str, &str), PlanError> {
    match arg.split_once('=') {
        Some((l, f)) if !l.is_empty() && !f.is_empty() => Ok((l, f)),
        _ => Err(PlanError::Arg {
            arg: arg.into(),
            what: "expected LEADER=FILE (a [[leader]] name and a QGroundControl .plan file)".into(),
        }),
    }
}

/// Replace each named leader's trajectory by its plan's path, and make the mission last until
/// the plans end ([`SETTLE_S`] after).
pub fn apply(mut cfg: Config, args: &[String]) -> Result<Config, PlanError> {
    let waits = cfg
        .raw
        .mission
        .as_ref()
        .and_then(|m| m.get("wait_for_gcs"))
        .and_then(|v| v.as_bool())
        .unwrap_or(false);
    let duration_set = cfg
        .raw
        .mission
        .as_ref()
        .is_some_and(|m| m.get("duration_s").is_some());
    for arg in args {
        let (leader, file) = split_arg(arg)?;
        let file = PathBuf::from(file);
        let bad = |what: String| PlanError::Leader {
            file: file.clone(),
            leader: leader.into(),
            what,
        };
        if waits {
            return Err(bad(
                "[mission] wait_for_gcs = true flies no configured leader path".into(),
            ));
        }
        let Some(k) = cfg.leaders.iter().position(|l| l.name == leader) else {
            let known: Vec<_> = cfg.leaders.iter().map(|l| l.name.as_str()).collect();
            return Err(bad(format!(
                "no [[leader]] of that name (known: {known:?})"
            )));
        };
        let path = load(&file, cfg.origin.as_ref())?;
        let start = cfg
            .vehicles
            .iter()
            .find(|v| v.leader == k)
            .map_or(path.points[0], |v| Vector3::from(v.position));
        let points = std::iter::once(start)
            .chain(path.points.iter().copied())
            .map(|p| [p.x, p.y, p.z])
            .collect();
        let l = &mut cfg.leaders[k];
        l.trajectory = Trajectory::Waypoints {
            points,
            speed: path.speed,
            accel: PLAN_ACCEL,
            hold: path.hold_s,
        };
        let end = Leader::from_config(l)
            .map_err(|e| bad(e.to_string()))?
            .end_time();
        info!(leader, file = %file.display(), points = path.points.len(), speed = path.speed,
              hold_s = path.hold_s, arrives_s = end, "plan loaded");
        if end + SETTLE_S > cfg.t_end {
            if duration_set {
                warn!(
                    leader,
                    arrives_s = end,
                    "[mission] duration_s may end the mission before the plan"
                );
            } else {
                cfg.t_end = end + SETTLE_S;
                info!(t_end = cfg.t_end, "mission lengthened to the plan's end");
            }
        }
    }
    Ok(cfg)
}

#[cfg(test)]
mod tests;
