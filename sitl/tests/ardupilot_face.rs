//! The ArduCopter face, driven by sim time (no sockets, no wall clock): heartbeat and mode
//! numbers, GUIDED, arming, NAV_TAKEOFF, the two meanings of the thrust field, GUID_TIMEOUT,
//! LAND and the parameter protocol.

use mavlink::dialects::common::*;
use nalgebra::Vector3;
use swarm_sitl::ardupilot::{mode, Face, Guided};
use swarm_sitl::options::{Physics, SitlParams, SpawnKind, VehicleSpec};
use swarm_sitl::vehicle::{Mode, Vehicle};

const DT: f64 = 0.001;
const SYSID: u8 = 3;

fn vehicle() -> Vehicle {
    let spec = VehicleSpec {
        sysid: SYSID,
        spawn_ned: Vector3::new(0.0, 0.0, 0.0),
        start_ned: Vector3::new(0.0, 0.0, -3.0),
        bind: "127.0.0.1:0".parse().unwrap(),
        send_to: None,
        origin: None,
        autopilot: Face::Ardupilot,
        physics: Physics {
            mass: 5.0,
            inertia: [0.5, 0.5, 1.0],
            g: 9.8,
            max_thrust_n: 98.0,
        },
    };
    let p = SitlParams {
        spawn: SpawnKind::Ground,
        ..Default::default()
    };
    Vehicle::new(&spec, &p, 0)
}

fn cmd(command: MavCmd, p: [f32; 7]) -> MavMessage {
    MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
        param1: p[0],
        param2: p[1],
        param3: p[2],
        param4: p[3],
        param5: p[4],
        param6: p[5],
        param7: p[6],
        command,
        target_system: SYSID,
        target_component: 1,
        confirmation: 0,
    })
}

fn ack(v: &mut Vehicle, t: f64, command: MavCmd, p: [f32; 7]) -> MavResult {
    v.handle(t, &cmd(command, p))
        .iter()
        .find_map(|m| match m {
            MavMessage::COMMAND_ACK(a) => Some(a.result),
            _ => None,
        })
        .expect("COMMAND_ACK")
}

fn set_mode(v: &mut Vehicle, t: f64, number: u32) -> MavResult {
    let p = [1.0, number as f32, 0.0, 0.0, 0.0, 0.0, 0.0];
    ack(v, t, MavCmd::MAV_CMD_DO_SET_MODE, p)
}

fn arm(v: &mut Vehicle, t: f64) -> MavResult {
    let p = [1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0];
    ack(v, t, MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, p)
}

fn heartbeat(v: &Vehicle) -> HEARTBEAT_DATA {
    match v.heartbeat() {
        MavMessage::HEARTBEAT(h) => h,
        _ => unreachable!(),
    }
}

/// A body-rate target (attitude ignored) with `thrust`.
fn rates_target(thrust: f32) -> MavMessage {
    MavMessage::SET_ATTITUDE_TARGET(SET_ATTITUDE_TARGET_DATA {
        thrust,
        target_system: SYSID,
        target_component: 1,
        type_mask: AttitudeTargetTypemask::ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE,
        q: [1.0, 0.0, 0.0, 0.0],
        ..Default::default()
    })
}

/// Step for `secs` from `t`, sending `target` at 50 Hz if given; returns the end time.
fn fly(v: &mut Vehicle, t: f64, secs: f64, target: Option<f32>) -> f64 {
    let mut t = t;
    for k in 0..(secs / DT).round() as u64 {
        if let (Some(th), 0) = (target, k % 20) {
            v.handle(t, &rates_target(th));
        }
        v.step(t, DT);
        t += DT;
    }
    t
}

fn param_set(v: &mut Vehicle, t: f64, name: &str, value: f32) -> Option<PARAM_VALUE_DATA> {
    let m = MavMessage::PARAM_SET(PARAM_SET_DATA {
        param_value: value,
        target_system: SYSID,
        target_component: 1,
        param_id: name.into(),
        param_type: MavParamType::MAV_PARAM_TYPE_INT32,
    });
    v.handle(t, &m).into_iter().find_map(|m| match m {
        MavMessage::PARAM_VALUE(p) => Some(p),
        _ => None,
    })
}

/// GUIDED, armed, on the ground.
fn guided_armed() -> Vehicle {
    let mut v = vehicle();
    assert_eq!(
        set_mode(&mut v, 0.0, mode::GUIDED),
        MavResult::MAV_RESULT_ACCEPTED
    );
    assert_eq!(arm(&mut v, 0.0), MavResult::MAV_RESULT_ACCEPTED);
    v
}

#[test]
fn heartbeat_is_ardupilotmega_with_copter_mode_numbers() {
    let mut v = vehicle();
    let h = heartbeat(&v);
    assert_eq!(h.autopilot, MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA);
    assert_eq!(h.custom_mode, mode::STABILIZE);
    assert!(h
        .base_mode
        .contains(MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED));
    assert_eq!(
        set_mode(&mut v, 0.0, mode::GUIDED),
        MavResult::MAV_RESULT_ACCEPTED
    );
    assert_eq!(heartbeat(&v).custom_mode, mode::GUIDED);
    assert_eq!(v.mode_name(), "GUIDED");
    // SET_MODE carries the number in custom_mode.
    #[allow(deprecated)]
    let out = v.handle(
        0.0,
        &MavMessage::SET_MODE(SET_MODE_DATA {
            custom_mode: mode::LAND,
            target_system: SYSID,
            base_mode: MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
        }),
    );
    assert!(out.iter().any(|m| matches!(m, MavMessage::COMMAND_ACK(a)
        if a.result == MavResult::MAV_RESULT_ACCEPTED)));
    assert_eq!(heartbeat(&v).custom_mode, mode::LAND);
    // A PX4 mode number pair means nothing here: main mode 6 is not a Copter mode the face flies.
    assert_eq!(set_mode(&mut v, 0.0, 6), MavResult::MAV_RESULT_UNSUPPORTED);
    assert_eq!(
        set_mode(&mut v, 0.0, mode::GUIDED_NOGPS),
        MavResult::MAV_RESULT_ACCEPTED
    );
    assert_eq!(heartbeat(&v).custom_mode, mode::GUIDED_NOGPS);
    assert_eq!(v.mode(), Mode::Guided);
}

#[test]
fn nav_takeoff_in_guided_climbs_by_itself_then_holds() {
    let mut v = vehicle();
    let p = [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 4.0];
    // Not armed, not GUIDED: refused.
    assert_eq!(
        ack(&mut v, 0.0, MavCmd::MAV_CMD_NAV_TAKEOFF, p),
        MavResult::MAV_RESULT_FAILED
    );
    let mut v = guided_armed();
    assert_eq!(
        ack(&mut v, 0.0, MavCmd::MAV_CMD_NAV_TAKEOFF, p),
        MavResult::MAV_RESULT_ACCEPTED
    );
    assert_eq!(v.guided(), Guided::Takeoff);
    let t = fly(&mut v, 0.0, 8.0, None);
    assert_eq!(v.guided(), Guided::Hold);
    assert!(
        (v.plant.state.p.z + 4.0).abs() < 0.3,
        "{}",
        v.plant.state.p.z
    );
    fly(&mut v, t, 3.0, None);
    assert!((v.plant.state.p.z + 4.0).abs() < 0.2, "holds 4 m");
    assert_eq!(heartbeat(&v).custom_mode, mode::GUIDED);
}

#[test]
fn thrust_field_is_a_climb_rate_until_guid_options_bit_3_is_set() {
    // GUID_OPTIONS = 0: 0.5 means "hold altitude", whatever the vehicle's hover thrust.
    let mut v = guided_armed();
    let p = [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 3.0];
    ack(&mut v, 0.0, MavCmd::MAV_CMD_NAV_TAKEOFF, p);
    let t = fly(&mut v, 0.0, 6.0, None);
    let z0 = v.plant.state.p.z;
    let t = fly(&mut v, t, 3.0, Some(0.5));
    assert_eq!(v.guided(), Guided::Targets);
    assert!(
        (v.plant.state.p.z - z0).abs() < 0.3,
        "0.5 holds: {z0} → {}",
        v.plant.state.p.z
    );
    // 0.75: climb at half WPNAV_SPEED_UP (1.25 m/s).
    fly(&mut v, t, 2.0, Some(0.75));
    assert!(
        (-v.plant.state.v.z - 1.25).abs() < 0.2,
        "vz {}",
        v.plant.state.v.z
    );

    // GUID_OPTIONS = 8: 0.5 is half of the maximum thrust, i.e. 2 × 0.5 × m g / 98 N, a climb
    // (hover is m g / max thrust = 0.5 here, so 0.6 climbs and 0.4 falls).
    let mut v = guided_armed();
    let echo = param_set(&mut v, 0.0, "GUID_OPTIONS", 8.0).expect("PARAM_VALUE echo");
    assert_eq!(echo.param_value, 8.0);
    assert_eq!(v.param("GUID_OPTIONS"), Some(8.0));
    let t = fly(&mut v, 0.0, 2.0, Some(0.6));
    assert!(v.plant.state.p.z < -0.5, "0.6 of max thrust lifts off");
    let vz = v.plant.state.v.z;
    fly(&mut v, t, 0.5, Some(0.3));
    // 0.3 of 98 N on 5 kg: 4 m/s² down against 2 m/s² up before.
    assert!(
        v.plant.state.v.z - vz > 1.5,
        "0.3 of max thrust decelerates: {vz} → {}",
        v.plant.state.v.z
    );
}

#[test]
fn guid_timeout_holds_in_guided() {
    let mut v = guided_armed();
    param_set(&mut v, 0.0, "GUID_OPTIONS", 8.0).unwrap();
    let t = fly(&mut v, 0.0, 2.0, Some(0.52));
    assert_eq!(v.guided(), Guided::Targets);
    // No target for longer than GUID_TIMEOUT (3 s): hold, still GUIDED, no failsafe mode.
    let t = fly(&mut v, t, 2.9, None);
    assert_eq!(
        v.guided(),
        Guided::Targets,
        "the last target still holds before 3 s"
    );
    let t = fly(&mut v, t, 0.2, None);
    assert_eq!(v.guided(), Guided::Hold);
    assert_eq!(heartbeat(&v).custom_mode, mode::GUIDED);
    let t = fly(&mut v, t, 6.0, None);
    let z = v.plant.state.p.z;
    assert!(z < -1.0, "still in the air: {z}");
    fly(&mut v, t, 3.0, None);
    assert!(
        (v.plant.state.p.z - z).abs() < 0.2,
        "holds: {z} → {}",
        v.plant.state.p.z
    );
    assert!(v.plant.state.v.norm() < 0.2);
    assert!(v.armed());
}

#[test]
fn targets_outside_guided_are_ignored_and_land_disarms() {
    let mut v = vehicle();
    v.handle(0.0, &rates_target(0.9));
    assert_eq!(
        v.counters.setpoints, 0,
        "STABILIZE ignores attitude targets"
    );
    let mut v = guided_armed();
    param_set(&mut v, 0.0, "GUID_OPTIONS", 8.0).unwrap();
    let t = fly(&mut v, 0.0, 2.0, Some(0.6));
    assert_eq!(
        set_mode(&mut v, t, mode::LAND),
        MavResult::MAV_RESULT_ACCEPTED
    );
    let t = fly(&mut v, t, 15.0, Some(0.9));
    assert!(v.plant.is_on_ground(), "LAND ignores the targets and lands");
    assert!(!v.armed(), "LAND disarms on the ground");
    let _ = t;
}

#[test]
fn parameters_read_and_unknown_names_get_no_answer() {
    let mut v = vehicle();
    let read = MavMessage::PARAM_REQUEST_READ(PARAM_REQUEST_READ_DATA {
        param_index: -1,
        target_system: SYSID,
        target_component: 1,
        param_id: "GUID_TIMEOUT".into(),
    });
    let out = v.handle(0.0, &read);
    let Some(MavMessage::PARAM_VALUE(p)) = out.first() else {
        panic!("{out:?}");
    };
    assert_eq!(
        (p.param_value, p.param_id.to_str().unwrap()),
        (3.0, "GUID_TIMEOUT")
    );
    assert!(param_set(&mut v, 0.0, "NO_SUCH_PARAM", 1.0).is_none());
    let list = MavMessage::PARAM_REQUEST_LIST(PARAM_REQUEST_LIST_DATA {
        target_system: SYSID,
        target_component: 1,
    });
    assert_eq!(v.handle(0.0, &list).len(), 4);
}
