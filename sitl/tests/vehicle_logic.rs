//! PX4-like commander and MAVLink face, driven by sim time (no sockets, no wall clock).

use mavlink::dialects::common::*;
use mavlink::Message;
use nalgebra::Vector3;
use swarm_sitl::options::{Physics, SitlParams, SpawnKind, VehicleSpec};
use swarm_sitl::vehicle::{px4, Failsafe, Mode, Vehicle};

const DT: f64 = 0.001;
const SYSID: u8 = 7;

fn spec() -> VehicleSpec {
    VehicleSpec {
        sysid: SYSID,
        spawn_ned: Vector3::new(1.0, -2.0, 0.0),
        start_ned: Vector3::new(1.0, -2.0, -3.0),
        bind: "127.0.0.1:0".parse().unwrap(),
        send_to: None,
        origin: None,
        autopilot: Default::default(),
        physics: Physics {
            mass: 5.0,
            inertia: [0.5, 0.5, 1.0],
            g: 9.8,
            max_thrust_n: 98.0,
        },
    }
}

fn vehicle(spawn: SpawnKind, tweak: impl FnOnce(&mut SitlParams)) -> Vehicle {
    let mut p = SitlParams {
        spawn,
        ..Default::default()
    };
    tweak(&mut p);
    Vehicle::new(&spec(), &p, 0)
}

fn sat(target: u8, rates: [f32; 3], thrust: f32) -> MavMessage {
    MavMessage::SET_ATTITUDE_TARGET(SET_ATTITUDE_TARGET_DATA {
        body_roll_rate: rates[0],
        body_pitch_rate: rates[1],
        body_yaw_rate: rates[2],
        thrust,
        target_system: target,
        target_component: 1,
        type_mask: AttitudeTargetTypemask::ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE,
        q: [1.0, 0.0, 0.0, 0.0],
        ..Default::default()
    })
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

fn ack_of(out: &[MavMessage]) -> Option<MavResult> {
    out.iter().find_map(|m| match m {
        MavMessage::COMMAND_ACK(a) => Some(a.result),
        _ => None,
    })
}

fn set_mode(v: &mut Vehicle, t: f64, main: u8, sub: u8) -> Option<MavResult> {
    ack_of(&v.handle(
        t,
        &cmd(
            MavCmd::MAV_CMD_DO_SET_MODE,
            [1.0, main as f32, sub as f32, 0.0, 0.0, 0.0, 0.0],
        ),
    ))
}

fn arm(v: &mut Vehicle, t: f64, on: bool, force: bool) -> Option<MavResult> {
    let p2 = if force { px4::FORCE_MAGIC } else { 0.0 };
    ack_of(&v.handle(
        t,
        &cmd(
            MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
            [on as u8 as f32, p2, 0.0, 0.0, 0.0, 0.0, 0.0],
        ),
    ))
}

/// Run from `t` for `secs`, streaming `stream` at `hz` (if any); returns the end time.
fn fly(v: &mut Vehicle, t: f64, secs: f64, stream: Option<([f32; 3], f32)>, hz: f64) -> f64 {
    let n = (secs / DT).round() as u64;
    let every = (1.0 / (hz * DT)).round().max(1.0) as u64;
    let mut t = t;
    for k in 0..n {
        if let Some((r, th)) = stream {
            if k % every == 0 {
                v.handle(t, &sat(SYSID, r, th));
            }
        }
        v.step(t, DT);
        t += DT;
    }
    t
}

fn heartbeat(v: &Vehicle) -> HEARTBEAT_DATA {
    match v.heartbeat() {
        MavMessage::HEARTBEAT(h) => h,
        _ => unreachable!(),
    }
}

#[test]
fn offboard_needs_a_one_second_stream_over_2_hz() {
    let mut v = vehicle(SpawnKind::Airborne, |_| {});
    assert_eq!(
        set_mode(&mut v, 0.0, px4::MAIN_OFFBOARD, 0),
        Some(MavResult::MAV_RESULT_TEMPORARILY_REJECTED)
    );
    // Only 0.5 s of stream: still refused.
    let t = fly(&mut v, 0.0, 0.5, Some(([0.0; 3], 0.5)), 20.0);
    assert_eq!(
        set_mode(&mut v, t, px4::MAIN_OFFBOARD, 0),
        Some(MavResult::MAV_RESULT_TEMPORARILY_REJECTED)
    );
    // 2 Hz exactly (gaps of 0.5 s) is not "> 2 Hz".
    let mut w = vehicle(SpawnKind::Airborne, |_| {});
    let tw = fly(&mut w, 0.0, 1.6, Some(([0.0; 3], 0.5)), 2.0);
    assert_eq!(
        set_mode(&mut w, tw, px4::MAIN_OFFBOARD, 0),
        Some(MavResult::MAV_RESULT_TEMPORARILY_REJECTED)
    );
    let t = fly(&mut v, t, 0.7, Some(([0.0; 3], 0.5)), 20.0);
    assert_eq!(
        set_mode(&mut v, t, px4::MAIN_OFFBOARD, 0),
        Some(MavResult::MAV_RESULT_ACCEPTED)
    );
    let hb = heartbeat(&v);
    assert_eq!(hb.custom_mode, 6 << 16);
    assert!(hb
        .base_mode
        .contains(MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED));
}

#[test]
fn offboard_loss_holds_then_lands_then_disarms() {
    let mut v = vehicle(SpawnKind::Airborne, |p| {
        p.failsafe_hold_s = 2.0;
        p.offboard_loss_timeout_s = 0.7;
    });
    let t = fly(&mut v, 0.0, 1.2, Some(([0.0; 3], 0.5)), 50.0);
    assert_eq!(
        set_mode(&mut v, t, px4::MAIN_OFFBOARD, 0),
        Some(MavResult::MAV_RESULT_ACCEPTED)
    );
    let t = fly(&mut v, t, 1.0, Some(([0.0; 3], 0.5)), 50.0);
    let last_sp = t - 0.02;
    let p_stop = v.plant.state.p;
    // Before the timeout: still offboard.
    let mut t = fly(&mut v, t, 0.6, None, 1.0);
    assert_eq!(v.mode(), Mode::Offboard);
    while t < last_sp + 0.7 + 0.1 && v.mode() == Mode::Offboard {
        t = fly(&mut v, t, 0.001, None, 1.0);
    }
    assert_eq!(
        v.mode(),
        Mode::Posctl,
        "left offboard within timeout + 0.1 s"
    );
    assert!(matches!(v.failsafe(), Failsafe::Hold { .. }));
    assert_eq!(
        arm(&mut v, t, true, false),
        Some(MavResult::MAV_RESULT_ACCEPTED)
    ); // already armed
    let mut worst: f64 = 0.0;
    while v.mode() == Mode::Posctl && t < 10.0 {
        t = fly(&mut v, t, 0.01, None, 1.0);
        worst = worst.max((v.plant.state.p - p_stop).norm());
    }
    assert!(worst < 0.5, "hold error {worst}");
    assert_eq!(v.mode(), Mode::Land);
    let t_land = t;
    while v.armed() && t < t_land + 30.0 {
        t = fly(&mut v, t, 0.01, None, 1.0);
    }
    assert!(!v.armed(), "disarmed after landing");
    assert!(v.plant.is_on_ground());
    assert!((v.plant.state.p.z - 0.0).abs() < 1e-9);
    assert!(!heartbeat(&v)
        .base_mode
        .contains(MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED));
    let ess = v.telemetry(t + 1.0).into_iter().find_map(|m| match m {
        MavMessage::EXTENDED_SYS_STATE(e) => Some(e.landed_state),
        _ => None,
    });
    assert_eq!(ess, Some(MavLandedState::MAV_LANDED_STATE_ON_GROUND));
}

#[test]
fn arming_refused_in_offboard_without_signal() {
    let mut v = vehicle(SpawnKind::Ground, |_| {});
    let t = fly(&mut v, 0.0, 1.2, Some(([0.0; 3], 0.0)), 20.0);
    assert_eq!(
        set_mode(&mut v, t, px4::MAIN_OFFBOARD, 0),
        Some(MavResult::MAV_RESULT_ACCEPTED)
    );
    let t = fly(&mut v, t, 1.5, None, 1.0);
    assert_eq!(
        v.mode(),
        Mode::Offboard,
        "disarmed vehicles do not failsafe"
    );
    assert_eq!(
        arm(&mut v, t, true, false),
        Some(MavResult::MAV_RESULT_TEMPORARILY_REJECTED)
    );
    let t = fly(&mut v, t, 1.2, Some(([0.0; 3], 0.0)), 20.0);
    assert_eq!(
        arm(&mut v, t, true, false),
        Some(MavResult::MAV_RESULT_ACCEPTED)
    );
    assert!(v.armed());
}

#[test]
fn disarmed_vehicle_ignores_thrust() {
    let mut v = vehicle(SpawnKind::Ground, |_| {});
    let t = fly(&mut v, 0.0, 1.2, Some(([0.0; 3], 0.9)), 50.0);
    set_mode(&mut v, t, px4::MAIN_OFFBOARD, 0);
    fly(&mut v, t, 1.0, Some(([0.0; 3], 0.9)), 50.0);
    assert!(v.plant.is_on_ground());
    assert_eq!(v.plant.state.f, 0.0);
}

#[test]
fn bad_values_are_ignored_counted_and_rates_clamp() {
    let mut v = vehicle(SpawnKind::Airborne, |_| {});
    v.handle(0.0, &sat(SYSID, [0.1, 0.0, 0.0], 0.5));
    let good = v.setpoint();
    for m in [
        sat(SYSID, [f32::NAN, 0.0, 0.0], 0.5),
        sat(SYSID, [0.0, f32::INFINITY, 0.0], 0.5),
        sat(SYSID, [0.0, 0.0, 0.0], f32::NAN),
        sat(SYSID, [0.0, 0.0, 0.0], 1.5),
        sat(SYSID, [0.0, 0.0, 0.0], -0.1),
    ] {
        v.handle(0.01, &m);
    }
    assert_eq!(v.counters.bad_values, 5);
    assert_eq!(v.setpoint(), good);
    v.handle(0.02, &sat(SYSID + 1, [1.0, 0.0, 0.0], 0.2));
    assert_eq!(v.counters.wrong_target, 1);
    assert_eq!(v.setpoint(), good);
    v.handle(0.03, &sat(SYSID, [1e6, -1e6, 1e6], 0.5));
    assert_eq!(v.counters.clamped, 1);
    assert_eq!(v.setpoint().rates, Vector3::new(25.0, -25.0, 10.0));
    // Command for another system: no ack at all.
    let mut c = cmd(MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, [0.0; 7]);
    if let MavMessage::COMMAND_LONG(ref mut d) = c {
        d.target_system = 99;
    }
    assert!(ack_of(&v.handle(0.04, &c)).is_none());
    assert_eq!(v.counters.wrong_target, 2);
}

#[test]
fn command_acks_like_px4() {
    let mut v = vehicle(SpawnKind::Airborne, |_| {});
    // Disarm in the air: refused; forced: accepted.
    assert_eq!(
        arm(&mut v, 0.0, false, false),
        Some(MavResult::MAV_RESULT_TEMPORARILY_REJECTED)
    );
    assert!(v.armed());
    assert_eq!(
        ack_of(&v.handle(
            0.0,
            &cmd(
                MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
                [2.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]
            )
        )),
        Some(MavResult::MAV_RESULT_DENIED)
    );
    assert_eq!(
        ack_of(&v.handle(0.0, &cmd(MavCmd::MAV_CMD_DO_SET_SERVO, [1.0; 7]))),
        Some(MavResult::MAV_RESULT_UNSUPPORTED)
    );
    assert_eq!(
        set_mode(&mut v, 0.0, 1, 0),
        Some(MavResult::MAV_RESULT_UNSUPPORTED)
    ); // MANUAL
    let out = v.handle(
        0.0,
        &cmd(
            MavCmd::MAV_CMD_REQUEST_MESSAGE,
            [148.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
        ),
    );
    assert_eq!(ack_of(&out), Some(MavResult::MAV_RESULT_ACCEPTED));
    assert!(out
        .iter()
        .any(|m| matches!(m, MavMessage::AUTOPILOT_VERSION(_))));
    let out = v.handle(
        0.0,
        &cmd(
            MavCmd::MAV_CMD_REQUEST_MESSAGE,
            [242.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
        ),
    );
    let home = out.iter().find_map(|m| match m {
        MavMessage::HOME_POSITION(h) => Some((h.x, h.y, h.z)),
        _ => None,
    });
    assert_eq!(home, Some((1.0, -2.0, 0.0)));
    assert_eq!(
        arm(&mut v, 0.0, false, true),
        Some(MavResult::MAV_RESULT_ACCEPTED)
    );
    assert!(!v.armed());
}

#[test]
fn message_interval_changes_stream_rate() {
    let mut v = vehicle(SpawnKind::Airborne, |_| {});
    let r = ack_of(&v.handle(
        0.0,
        &cmd(
            MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL,
            [30.0, 100_000.0, 0.0, 0.0, 0.0, 0.0, 0.0],
        ),
    ));
    assert_eq!(r, Some(MavResult::MAV_RESULT_ACCEPTED));
    let r = ack_of(&v.handle(
        0.0,
        &cmd(
            MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL,
            [32.0, -1.0, 0.0, 0.0, 0.0, 0.0, 0.0],
        ),
    ));
    assert_eq!(r, Some(MavResult::MAV_RESULT_ACCEPTED));
    let (mut att, mut lpos, mut attq) = (0, 0, 0);
    let mut t = 0.0;
    for _ in 0..2000 {
        t += DT;
        for m in v.telemetry(t) {
            match m {
                MavMessage::ATTITUDE(_) => att += 1,
                MavMessage::LOCAL_POSITION_NED(_) => lpos += 1,
                MavMessage::ATTITUDE_QUATERNION(_) => attq += 1,
                _ => {}
            }
        }
    }
    assert!((19..=21).contains(&att), "ATTITUDE {att} in 2 s at 10 Hz");
    assert_eq!(lpos, 0);
    assert!(
        (99..=101).contains(&attq),
        "ATTITUDE_QUATERNION {attq} in 2 s at 50 Hz"
    );
}

#[test]
fn takeoff_then_land_from_the_ground() {
    let mut v = vehicle(SpawnKind::Ground, |p| p.land_speed_mps = 1.0);
    assert_eq!(
        ack_of(&v.handle(
            0.0,
            &cmd(
                MavCmd::MAV_CMD_NAV_TAKEOFF,
                [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 2.0]
            )
        )),
        Some(MavResult::MAV_RESULT_TEMPORARILY_REJECTED),
        "disarmed"
    );
    assert_eq!(
        arm(&mut v, 0.0, true, false),
        Some(MavResult::MAV_RESULT_ACCEPTED)
    );
    assert_eq!(
        ack_of(&v.handle(
            0.0,
            &cmd(
                MavCmd::MAV_CMD_NAV_TAKEOFF,
                [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 2.0]
            )
        )),
        Some(MavResult::MAV_RESULT_ACCEPTED)
    );
    let t = fly(&mut v, 0.0, 8.0, None, 1.0);
    assert_eq!(v.mode(), Mode::Loiter);
    let p = v.plant.state.p;
    assert!(
        (p.z + 2.0).abs() < 0.2 && (p.xy() - Vector3::new(1.0, -2.0, 0.0).xy()).norm() < 0.2,
        "{p:?}"
    );
    assert_eq!(
        ack_of(&v.handle(t, &cmd(MavCmd::MAV_CMD_NAV_LAND, [0.0; 7]))),
        Some(MavResult::MAV_RESULT_ACCEPTED)
    );
    let t = fly(&mut v, t, 8.0, None, 1.0);
    assert!(v.plant.is_on_ground() && !v.armed(), "t = {t}");
}

#[test]
fn hold_compensates_mass_mismatch_and_wind() {
    let mut v = vehicle(SpawnKind::Airborne, |p| {
        p.mass_scale = 1.2;
        p.wind = [2.0, -1.0, 0.0];
        p.gust = Some(swarm_sitl::options::Gust {
            std_n: 0.5,
            tau_s: 1.0,
        });
    });
    let p0 = v.plant.state.p;
    fly(&mut v, 0.0, 15.0, None, 1.0);
    let e = (v.plant.state.p - p0).norm();
    assert!(e < 0.3, "hold error {e}");
}

#[test]
fn an_origin_adds_global_position_gps_and_home_on_the_map() {
    let plain = vehicle(SpawnKind::Airborne, |_| {});
    let mut plain = plain;
    let ids = |out: &[MavMessage]| out.iter().map(|m| m.message_id()).collect::<Vec<_>>();
    let out = plain.telemetry(0.0);
    assert!(
        !ids(&out).iter().any(|id| [24, 33, 242].contains(id)),
        "{:?}",
        ids(&out)
    );

    let origin = swarm_config::Origin {
        lat_deg: 47.397742,
        lon_deg: 8.545594,
        alt_m: 488.0,
    };
    let spec = VehicleSpec {
        origin: Some(origin),
        ..spec()
    };
    let p = SitlParams {
        spawn: SpawnKind::Airborne,
        ..Default::default()
    };
    let mut v = Vehicle::new(&spec, &p, 0);
    let out = v.telemetry(0.0);
    let gpi = out
        .iter()
        .find_map(|m| match m {
            MavMessage::GLOBAL_POSITION_INT(g) => Some(g.clone()),
            _ => None,
        })
        .expect("GLOBAL_POSITION_INT");
    // The airborne spawn is at start_ned = (1, -2, -3): 3 m above home, 491 m AMSL.
    let g = origin.to_global([1.0, -2.0, -3.0]);
    assert_eq!(swarm_config::Origin::to_e7(g), (gpi.lat, gpi.lon));
    assert_eq!((gpi.alt, gpi.relative_alt), (491_000, 3_000));
    assert!(out.iter().any(|m| matches!(m, MavMessage::GPS_RAW_INT(r)
        if r.fix_type == GpsFixType::GPS_FIX_TYPE_3D_FIX && r.lat == gpi.lat)));
    let home = out
        .iter()
        .find_map(|m| match m {
            MavMessage::HOME_POSITION(h) => Some(h.clone()),
            _ => None,
        })
        .expect("HOME_POSITION");
    let h = origin.to_global([1.0, -2.0, 0.0]);
    assert_eq!(
        swarm_config::Origin::to_e7(h),
        (home.latitude, home.longitude)
    );
    assert_eq!(home.altitude, 488_000);
}
