//! The `.plan` loader: the hand-written QGroundControl plan of `tests/fixtures`, and broken plans
//! that must name the file and the item.

use std::path::{Path, PathBuf};

use nalgebra::Vector3;

use super::*;

const ZURICH: Origin = Origin {
    lat_deg: 47.397742,
    lon_deg: 8.545594,
    alt_m: 488.0,
};

fn fixture(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/fixtures")
        .join(name)
}

/// A plan of `items` (JSON text of the item list).
fn plan_with(items: &str) -> String {
    format!(
        r#"{{"fileType": "Plan", "version": 1, "groundStation": "QGroundControl",
            "mission": {{"version": 2, "firmwareType": 12, "vehicleType": 2, "cruiseSpeed": 15,
            "hoverSpeed": 3, "plannedHomePosition": [47.397742, 8.545594, 488], "items": [{items}]}},
            "geoFence": {{}}, "rallyPoints": {{}}}}"#
    )
}

fn waypoint(jump: u32, cmd: u32, frame: u32, params: &str) -> String {
    format!(
        r#"{{"type": "SimpleItem", "command": {cmd}, "frame": {frame}, "params": [{params}],
            "autoContinue": true, "doJumpId": {jump}, "AMSLAltAboveTerrain": null,
            "Altitude": 5, "AltitudeMode": 1}}"#
    )
}

fn err(items: &str, origin: Option<&Origin>) -> String {
    parse(&plan_with(items), Path::new("x.plan"), origin)
        .unwrap_err()
        .to_string()
}

#[test]
fn the_fixture_plan_converts_through_the_origin() {
    let p = load(&fixture("square.plan"), Some(&ZURICH)).unwrap();
    // Take-off at the origin 5 m up, then three waypoints held 1 s, ENU (east, north, up).
    let want = [
        Vector3::new(0.0, 0.0, 5.0),
        Vector3::new(8.0, 0.0, 5.0),
        Vector3::new(8.0, 8.0, 6.0),
        Vector3::new(0.0, 8.0, 5.0),
    ];
    assert_eq!(p.points.len(), want.len());
    for (got, w) in p.points.iter().zip(want) {
        // The file's 8 decimals of a degree are a millimetre.
        assert!((got - w).norm() < 0.005, "{got} vs {w}");
    }
    assert_eq!(p.hold_s, 1.0);
    assert_eq!(p.speed, 3.0, "DO_CHANGE_SPEED");
}

#[test]
fn broken_plans_name_the_file_and_the_item() {
    let wp = waypoint(1, 16, 3, "0, 0, 0, null, 47.3978, 8.5457, 5");
    // Bad JSON: the parser's line and column.
    let e = parse(
        "{\"fileType\": \"Plan\",",
        Path::new("x.plan"),
        Some(&ZURICH),
    )
    .unwrap_err()
    .to_string();
    assert!(
        e.starts_with("plan x.plan: not a QGroundControl plan: "),
        "{e}"
    );
    // Not a plan.
    let e = parse(
        &plan_with(&wp).replace("\"Plan\"", "\"GeoFence\""),
        Path::new("x.plan"),
        None,
    )
    .unwrap_err()
    .to_string();
    assert!(e.contains("fileType is `GeoFence`"), "{e}");
    // An unknown command, named by number and name.
    let roi = waypoint(4, 201, 2, "0, 0, 0, 0, 0, 0, 0");
    let items = [wp.clone(), wp.clone(), wp.clone(), roi].join(",");
    assert_eq!(
        err(&items, Some(&ZURICH)),
        "plan x.plan: mission.items[3] (doJumpId 4): command 201 (DO_SET_ROI) is not supported"
    );
    // Missing params: too few, a null position, none at all.
    let short = waypoint(2, 16, 3, "0, 0, 0, null, 47.3978, 8.5457");
    let e = err(&[wp.clone(), short].join(","), Some(&ZURICH));
    assert!(
        e.contains("mission.items[1] (doJumpId 2): params has 6 values"),
        "{e}"
    );
    let null = waypoint(2, 16, 3, "0, 0, 0, null, null, 8.5457, 5");
    let e = err(&null, Some(&ZURICH));
    assert!(
        e.contains("mission.items[0] (doJumpId 2): params[4] (latitude / x) is null"),
        "{e}"
    );
    let e = err(
        r#"{"type": "SimpleItem", "command": 16, "frame": 3}"#,
        Some(&ZURICH),
    );
    assert!(
        e.contains("mission.items[0]: missing field `params`"),
        "{e}"
    );
    // A global item without an origin.
    let e = err(&wp, None);
    assert!(
        e.contains("mission.items[0] (doJumpId 1): frame") && e.contains("[origin]"),
        "{e}"
    );
    // Terrain altitude.
    let e = err(
        &waypoint(1, 16, 10, "0, 0, 0, null, 47.3978, 8.5457, 5"),
        Some(&ZURICH),
    );
    assert!(e.contains("terrain"), "{e}");
    // A complex item (survey).
    let survey = r#"{"type": "ComplexItem", "complexItemType": "survey", "version": 5}"#;
    let e = err(&[wp.clone(), survey.to_string()].join(","), Some(&ZURICH));
    assert!(
        e.contains("mission.items[1]: complex item `survey` is not supported"),
        "{e}"
    );
    // Two holds, two speeds, items after the landing.
    let held = waypoint(3, 16, 3, "2, 0, 0, null, 47.3979, 8.5457, 5");
    let e = err(
        &[wp.clone(), wp.clone(), held.clone(), wp.clone()].join(","),
        Some(&ZURICH),
    );
    assert!(
        e.contains("mission.items[2] (doJumpId 3): holds 2 s but mission.items[0] holds 0 s"),
        "{e}"
    );
    // ... but the last point's hold is not used.
    assert!(parse(
        &plan_with(&[wp.clone(), held.clone()].join(",")),
        Path::new("x.plan"),
        Some(&ZURICH)
    )
    .is_ok());
    let fast = waypoint(5, 178, 2, "1, 5, -1, 0, 0, 0, 0");
    let slow = waypoint(6, 178, 2, "1, 4, -1, 0, 0, 0, 0");
    let e = err(&[fast, wp.clone(), slow].join(","), Some(&ZURICH));
    assert!(
        e.contains("mission.items[2] (doJumpId 6): speed 4 m/s differs"),
        "{e}"
    );
    let land = waypoint(7, 21, 3, "0, 0, 0, null, 47.3978, 8.5457, 0");
    let e = err(&[wp.clone(), land, wp.clone()].join(","), Some(&ZURICH));
    assert!(
        e.contains("mission.items[2] (doJumpId 1): comes after the plan's end"),
        "{e}"
    );
    // No waypoint at all.
    let e = err("", Some(&ZURICH));
    assert!(e.contains("no waypoint"), "{e}");
}

#[test]
fn local_frame_items_need_no_origin() {
    let items = [
        waypoint(1, 16, 1, "3, 0, 0, null, 4, 2, -3"),
        waypoint(2, 19, 1, "3, 0, 0, null, 0, 2, -3"),
        waypoint(3, 16, 1, "0, 0, 0, null, 0, 0, -3"),
    ]
    .join(",");
    let p = parse(&plan_with(&items), Path::new("x.plan"), None).unwrap();
    assert_eq!(p.points[0], Vector3::new(2.0, 4.0, 3.0));
    assert_eq!(p.hold_s, 3.0, "NAV_WAYPOINT and NAV_LOITER_TIME hold alike");
    assert_eq!(p.speed, 3.0, "hoverSpeed");
}

#[test]
fn apply_replaces_the_leader_and_lengthens_the_mission() {
    let cfg = crate::config::load(fixture("plan-sitl.toml")).unwrap();
    let plan = fixture("square.plan");
    let arg = format!("lead1={}", plan.display());
    let out = apply(cfg.clone(), std::slice::from_ref(&arg)).unwrap();
    let Trajectory::Waypoints {
        points,
        speed,
        hold,
        ..
    } = &out.leaders[0].trajectory
    else {
        panic!("not a waypoint path: {:?}", out.leaders[0].trajectory)
    };
    assert_eq!(points[0], [0.0, 0.0, 5.0], "starts at drone1's start point");
    assert_eq!(points.len(), 5);
    assert_eq!((*speed, *hold), (3.0, 1.0));
    let end = Leader::from_config(&out.leaders[0]).unwrap().end_time();
    assert_eq!(out.t_end, end + SETTLE_S);
    assert!(out.t_end > cfg.t_end);
    assert_eq!(out.leaders[1].trajectory, cfg.leaders[1].trajectory);
    // Errors: the argument, the leader, the file.
    let e = apply(cfg.clone(), &["lead1".into()])
        .unwrap_err()
        .to_string();
    assert!(e.starts_with("--plan lead1: expected LEADER=FILE"), "{e}");
    let e = apply(cfg.clone(), &[format!("nobody={}", plan.display())])
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("leader `nobody`: no [[leader]] of that name"),
        "{e}"
    );
    let e = apply(cfg.clone(), &["lead1=missing.plan".into()])
        .unwrap_err()
        .to_string();
    assert!(e.starts_with("plan missing.plan: cannot read"), "{e}");
    // Without the origin the global items are refused, naming the item.
    let mut no_origin = cfg;
    no_origin.origin = None;
    let e = apply(no_origin, std::slice::from_ref(&arg))
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("mission.items[0] (doJumpId 1)") && e.contains("[origin]"),
        "{e}"
    );
}
