//! The loop's transitions without a socket: GCS commands, the phase machine, a tick's actions.

use std::time::Duration;

use mavlink::dialects::common::{MavMessage, MavModeFlag, MavSeverity, MavState};
use nalgebra::{UnitQuaternion, Vector3};
use tokio::time::Instant;

use super::actions::{Action, Event, From, Telemetry};
use super::plan::plan_ahead_s;
use super::state::{Control, Flow, Status};
use super::tick::TickInput;
use crate::link::{HeartbeatInfo, LinkError, LinkId, MavCmd, MavLandedState, MavResult, Snapshot};
use crate::service::gcs::{Request, SwarmCommand, Waypoint};
use crate::service::mission::Phase;
use crate::service::settings::ServiceSettings;

use MavResult::*;

fn control(file: &str) -> Control {
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("configs")
        .join(file);
    let cfg = crate::config::load(&path).expect("shipped config loads");
    let settings = ServiceSettings::from_config(&cfg).expect("service settings");
    let first: Vec<_> = cfg
        .vehicles
        .iter()
        .map(|v| Some(Vector3::from(v.spawn)))
        .collect();
    Control::new(&cfg, settings, 50.0, None, &first).expect("control state")
}

/// The GCS-driven config (three vehicles wait on the ground).
fn gcs_control() -> Control {
    control("missions-sitl.toml")
}

fn actions(c: &mut Control) -> Vec<Action> {
    c.out.take()
}

/// The swarm acks of a batch of actions.
fn acks(a: &[Action]) -> Vec<(MavCmd, MavResult)> {
    a.iter()
        .filter_map(|a| match a {
            Action::Ack {
                from: From::Swarm,
                cmd,
                result,
            } => Some((*cmd, *result)),
            _ => None,
        })
        .collect()
}

fn texts(a: &[Action]) -> Vec<String> {
    a.iter()
        .filter_map(|a| match a {
            Action::Text { text, .. } => Some(text.clone()),
            _ => None,
        })
        .collect()
}

/// Run the plans queued in `a` as the driver does (off the tick) and hand them back.
fn run_plans(c: &mut Control, a: &[Action]) {
    for a in a {
        if let Action::Plan(job) = a {
            let planned = job.as_ref().clone().run();
            c.on_event(Event::Planned(planned), Instant::now())
                .expect("the plan is picked up");
        }
    }
}

fn command(c: &mut Control, cmd: SwarmCommand, t: f64) -> Vec<Action> {
    c.on_swarm_command(cmd, t).expect("no transfer error");
    actions(c)
}

/// Every vehicle armed in OFFBOARD and the state in `phase`.
fn flying(c: &mut Control, phase: Phase) {
    for v in c.vehicles.iter_mut() {
        v.status = Status::Controlled;
    }
    c.brought_up = c.vehicles.len();
    c.phase = phase;
}

const ARM: MavCmd = MavCmd::MAV_CMD_COMPONENT_ARM_DISARM;

#[test]
fn arm_starts_the_bring_up_from_idle_only() {
    let mut c = gcs_control();
    assert_eq!(c.phase, Phase::Idle);
    let a = command(&mut c, SwarmCommand::Arm, 0.1);
    assert_eq!(acks(&a), [(ARM, MAV_RESULT_IN_PROGRESS)]);
    assert_eq!(c.phase, Phase::BringUp);
    assert!(c.pending.arm);
    c.phase = Phase::Ready;
    assert_eq!(
        acks(&command(&mut c, SwarmCommand::Arm, 0.2)),
        [(ARM, MAV_RESULT_ACCEPTED)]
    );
    c.phase = Phase::Landing;
    assert_eq!(
        acks(&command(&mut c, SwarmCommand::Arm, 0.3)),
        [(ARM, MAV_RESULT_DENIED)]
    );
}

#[test]
fn takeoff_from_ready_climbs_to_the_height_above_spawn() {
    let mut c = gcs_control();
    let tk = MavCmd::MAV_CMD_NAV_TAKEOFF;
    flying(&mut c, Phase::Ready);
    let a = command(&mut c, SwarmCommand::Takeoff { height: 2.5 }, 3.0);
    assert_eq!(acks(&a), [(tk, MAV_RESULT_IN_PROGRESS)]);
    assert_eq!(c.phase, Phase::Takeoff { t0: 3.0 });
    run_plans(&mut c, &a);
    c.advance_phase(3.0 + plan_ahead_s(c.vehicles.len()))
        .unwrap();
    for v in &c.vehicles {
        let goal = v.transfer.as_ref().expect("take-off transfer").goal;
        assert!((goal.z - (v.cfg.spawn[2] + 2.5)).abs() < 1e-12);
    }
    // From idle it is remembered for after the bring-up; while landing it is refused.
    let mut c = gcs_control();
    let a = command(&mut c, SwarmCommand::Takeoff { height: 2.0 }, 0.5);
    assert_eq!(acks(&a), [(tk, MAV_RESULT_IN_PROGRESS)]);
    assert_eq!((c.phase, c.takeoff_height), (Phase::BringUp, Some(2.0)));
    c.phase = Phase::Landing;
    let a = command(&mut c, SwarmCommand::Takeoff { height: 2.0 }, 0.6);
    assert_eq!(acks(&a), [(tk, MAV_RESULT_TEMPORARILY_REJECTED)]);
}

#[test]
fn land_depends_on_the_phase() {
    let land = MavCmd::MAV_CMD_NAV_LAND;
    let mut c = gcs_control();
    assert_eq!(
        acks(&command(&mut c, SwarmCommand::Land, 0.1)),
        [(land, MAV_RESULT_ACCEPTED)]
    );
    assert_eq!(c.phase, Phase::Done);

    // Armed on the ground: a disarm sweep in the background, nothing waits for it.
    let mut c = gcs_control();
    flying(&mut c, Phase::Ready);
    let a = command(&mut c, SwarmCommand::Land, 2.0);
    assert!(a.iter().any(|a| matches!(a, Action::AbortBringUp)));
    assert_eq!((c.phase, c.aborting), (Phase::Done, 1));

    // In the mission: approach to the landing slots, acked when down.
    let mut c = gcs_control();
    flying(&mut c, Phase::Mission { t0: 5.0 });
    let a = command(&mut c, SwarmCommand::Land, 9.0);
    assert_eq!(acks(&a), [(land, MAV_RESULT_IN_PROGRESS)]);
    assert_eq!(c.phase, Phase::Approach { t0: 9.0 });
    assert!(c.pending.land);
    run_plans(&mut c, &a);
    c.advance_phase(9.0 + plan_ahead_s(c.vehicles.len()))
        .unwrap();
    assert!(c.planning.is_none());
    assert!(c.vehicles.iter().all(|v| v.transfer.is_some()));
}

#[test]
fn disarm_is_refused_in_flight_unless_forced() {
    let mut c = gcs_control();
    c.phase = Phase::BringUp;
    let a = command(&mut c, SwarmCommand::Disarm { force: false }, 1.0);
    assert_eq!(acks(&a), [(ARM, MAV_RESULT_TEMPORARILY_REJECTED)]);

    flying(&mut c, Phase::Mission { t0: 5.0 });
    let a = command(&mut c, SwarmCommand::Disarm { force: false }, 6.0);
    assert_eq!(acks(&a), [(ARM, MAV_RESULT_DENIED)]);
    assert!(texts(&a)[0].contains("disarm refused in flight"));
    assert!(!a.iter().any(|a| matches!(a, Action::Disarm { .. })));

    let a = command(&mut c, SwarmCommand::Disarm { force: true }, 6.1);
    assert_eq!(acks(&a), [(ARM, MAV_RESULT_ACCEPTED)]);
    let disarms = a
        .iter()
        .filter(|a| matches!(a, Action::Disarm { force: true, .. }))
        .count();
    assert_eq!(disarms, c.vehicles.len());
    assert_eq!(c.phase, Phase::Landing);
    assert!(c.vehicles.iter().all(|v| v.status == Status::Landing));
}

#[test]
fn disarm_when_ready_goes_back_to_idle() {
    let mut c = gcs_control();
    flying(&mut c, Phase::Ready);
    c.bring_up_started = true;
    let a = command(&mut c, SwarmCommand::Disarm { force: false }, 4.0);
    assert_eq!(acks(&a), [(ARM, MAV_RESULT_ACCEPTED)]);
    assert!(a.iter().any(|a| matches!(a, Action::AbortBringUp)));
    assert_eq!(
        (c.phase, c.brought_up, c.bring_up_started),
        (Phase::Idle, 0, false)
    );
    assert!(c.vehicles.iter().all(|v| v.status == Status::Streaming));
}

#[test]
fn pause_and_continue_only_in_the_mission() {
    let pc = MavCmd::MAV_CMD_DO_PAUSE_CONTINUE;
    let mut c = gcs_control();
    let a = command(&mut c, SwarmCommand::Pause, 1.0);
    assert_eq!(acks(&a), [(pc, MAV_RESULT_DENIED)]);
    assert!(texts(&a)[0].contains("only in the mission (now idle)"));

    flying(&mut c, Phase::Mission { t0: 5.0 });
    assert_eq!(
        acks(&command(&mut c, SwarmCommand::Pause, 6.0)),
        [(pc, MAV_RESULT_ACCEPTED)]
    );
    assert!(c.ctl.iter().all(|l| l.paused));
    assert_eq!(
        acks(&command(&mut c, SwarmCommand::Continue, 7.0)),
        [(pc, MAV_RESULT_ACCEPTED)]
    );
    assert!(c.ctl.iter().all(|l| !l.paused));
}

#[test]
fn goto_and_mission_start_wait_for_the_mission() {
    let mut c = gcs_control();
    let p = Vector3::new(1.0, 2.0, 3.0);
    c.on_request(Request::Goto { leader: 1, p }, 1.0).unwrap();
    let a = actions(&mut c);
    assert!(matches!(
        &a[..],
        [Action::Text {
            from: From::Leader(1),
            ..
        }]
    ));
    assert!(c.ctl[1].goal.is_none());

    let wp = Waypoint {
        p,
        hold_s: 1.0,
        accept_m: 0.5,
    };
    let start = Request::StartMission {
        compid: 101,
        first: 0,
        missions: vec![(1, vec![wp])],
    };
    c.on_request(start.clone(), 1.0).unwrap();
    let a = actions(&mut c);
    let rejected = a.iter().any(|a| {
        matches!(
            a,
            Action::Ack {
                from: From::Comp(101),
                result: MAV_RESULT_TEMPORARILY_REJECTED,
                ..
            }
        )
    });
    assert!(rejected, "{a:?}");

    // In the mission the set-point re-plans the leader and is echoed.
    flying(&mut c, Phase::Mission { t0: 5.0 });
    c.on_request(Request::Goto { leader: 1, p }, 6.0).unwrap();
    let a = actions(&mut c);
    assert!(
        matches!(&a[..], [Action::LeaderMsg(1, m)] if matches!(**m, MavMessage::POSITION_TARGET_LOCAL_NED(_)))
    );
    assert_eq!(c.ctl[1].goal, Some(p));
    c.on_request(start, 6.0).unwrap();
    let a = actions(&mut c);
    assert!(a.iter().any(|a| matches!(
        a,
        Action::Ack {
            result: MAV_RESULT_ACCEPTED,
            ..
        }
    )));
    assert!(c.ctl[1].mission.is_some());
}

#[test]
fn bring_up_starts_once_and_waits_for_a_disarm_sweep() {
    let mut c = control("swap8-sitl.toml");
    assert_eq!(c.phase, Phase::BringUp);
    c.advance_phase(0.5).unwrap();
    assert!(!actions(&mut c)
        .iter()
        .any(|a| matches!(a, Action::BringUp(_))));
    c.aborting = 1;
    c.advance_phase(1.5).unwrap();
    assert!(!actions(&mut c)
        .iter()
        .any(|a| matches!(a, Action::BringUp(_))));
    c.aborting = 0;
    c.advance_phase(1.6).unwrap();
    let n = actions(&mut c)
        .iter()
        .filter(|a| matches!(a, Action::BringUp(_)))
        .count();
    assert_eq!(n, c.vehicles.len());
    c.advance_phase(1.7).unwrap();
    assert!(!actions(&mut c)
        .iter()
        .any(|a| matches!(a, Action::BringUp(_))));
    // Every vehicle armed: without a GCS the take-off starts at once.
    c.brought_up = c.vehicles.len();
    c.advance_phase(2.0).unwrap();
    assert_eq!(c.phase, Phase::Takeoff { t0: 2.0 });

    // With a GCS it waits in Ready, and answers a pending arm.
    let mut c = gcs_control();
    command(&mut c, SwarmCommand::Arm, 0.1);
    c.brought_up = c.vehicles.len();
    c.advance_phase(2.0).unwrap();
    assert_eq!(c.phase, Phase::Ready);
    assert_eq!(acks(&actions(&mut c)), [(ARM, MAV_RESULT_ACCEPTED)]);
}

#[test]
fn takeoff_ends_at_the_start_points_and_approach_lands_each_vehicle() {
    let mut c = control("swap8-sitl.toml");
    flying(&mut c, Phase::BringUp);
    c.advance_phase(2.0).unwrap();
    assert_eq!(c.phase, Phase::Takeoff { t0: 2.0 });
    let a = actions(&mut c);
    run_plans(&mut c, &a);
    c.advance_phase(2.0 + plan_ahead_s(c.vehicles.len()))
        .unwrap();
    c.advance_phase(3.0).unwrap();
    assert_eq!(c.phase, Phase::Takeoff { t0: 2.0 }, "still climbing");
    for v in c.vehicles.iter_mut() {
        v.last_p = v.transfer.as_ref().unwrap().goal;
    }
    c.advance_phase(1e3).unwrap();
    assert_eq!(c.phase, Phase::Mission { t0: 1e3 });
    assert_eq!(c.mission_started_at, Some(1e3));

    let end = 1e3 + c.duration;
    c.advance_phase(end).unwrap();
    assert_eq!(c.phase, Phase::Approach { t0: end });
    let a = actions(&mut c);
    run_plans(&mut c, &a);
    c.advance_phase(end + plan_ahead_s(c.vehicles.len()))
        .unwrap();
    for v in c.vehicles.iter_mut().skip(1) {
        v.last_p = v.transfer.as_ref().unwrap().goal;
    }
    actions(&mut c);
    c.advance_phase(end + 1e3).unwrap();
    let lands = actions(&mut c)
        .iter()
        .filter(|a| matches!(a, Action::Land(_)))
        .count();
    assert_eq!(
        lands,
        c.vehicles.len() - 1,
        "the one off its slot still flies"
    );
    assert_eq!(c.vehicles[0].status, Status::Controlled);
    c.advance_phase(end + 1e3 + 9.0).unwrap();
    assert!(
        matches!(&actions(&mut c)[..], [Action::Land(0), ..]),
        "grace over"
    );
    assert_eq!(c.phase, Phase::Landing);
}

#[test]
fn landing_ends_when_down_or_on_timeout() {
    let land = MavCmd::MAV_CMD_NAV_LAND;
    let mut c = gcs_control();
    c.phase = Phase::Landing;
    c.landing_since = Some(10.0);
    c.pending.land = true;
    c.advance_phase(11.0).unwrap();
    assert_eq!(c.phase, Phase::Landing);
    for v in c.vehicles.iter_mut() {
        (v.outcome.landed, v.outcome.disarmed) = (true, true);
    }
    c.advance_phase(12.0).unwrap();
    assert_eq!(c.phase, Phase::Done);
    assert_eq!(acks(&actions(&mut c)), [(land, MAV_RESULT_ACCEPTED)]);

    let mut c = gcs_control();
    c.phase = Phase::Landing;
    c.landing_since = Some(10.0);
    c.pending.land = true;
    c.advance_phase(10.0 + c.settings.mission.land_timeout_s + 0.1)
        .unwrap();
    assert_eq!(c.phase, Phase::Done);
    let a = actions(&mut c);
    assert_eq!(acks(&a), [(land, MAV_RESULT_FAILED)]);
    assert!(texts(&a).iter().any(|t| t.contains("land timeout")));
}

#[test]
fn waypoint_reached_then_next_after_the_hold() {
    let mut c = gcs_control();
    flying(&mut c, Phase::Mission { t0: 0.0 });
    let here = c
        .vehicles
        .iter()
        .find(|v| v.cfg.leader == 0)
        .unwrap()
        .last_p;
    let wp = |p| Waypoint {
        p,
        hold_s: 2.0,
        accept_m: 0.5,
    };
    let far = here + Vector3::new(0.0, 0.0, 1.0);
    let missions = vec![(0, vec![wp(here), wp(far)])];
    let start = Request::StartMission {
        compid: 100,
        first: 3,
        missions,
    };
    c.on_request(start, 1.0).unwrap();
    actions(&mut c);
    c.advance_phase(1.0).unwrap();
    let reached = actions(&mut c).iter().any(|a| {
        matches!(a, Action::LeaderMsg(0, m) if matches!(**m, MavMessage::MISSION_ITEM_REACHED(ref r) if r.seq == 3))
    });
    assert!(reached);
    c.advance_phase(2.0).unwrap();
    assert!(actions(&mut c).is_empty(), "holding");
    c.advance_phase(3.1).unwrap();
    let next = actions(&mut c).iter().any(|a| {
        matches!(a, Action::LeaderMsg(0, m) if matches!(**m, MavMessage::MISSION_CURRENT(ref r) if r.seq == 4))
    });
    assert!(next);
}

fn heartbeat(armed: bool, at: Instant) -> HeartbeatInfo {
    HeartbeatInfo {
        base_mode: MavModeFlag::empty(),
        custom_mode: 0,
        system_status: MavState::MAV_STATE_STANDBY,
        mavtype: mavlink::dialects::common::MavType::MAV_TYPE_QUADROTOR,
        autopilot: mavlink::dialects::common::MavAutopilot::MAV_AUTOPILOT_PX4,
        armed,
        px4_main_mode: 0,
        px4_sub_mode: 0,
        offboard: false,
        received: at,
    }
}

fn telemetry(c: &Control, at: Instant, lost: bool) -> Vec<Telemetry> {
    c.vehicles
        .iter()
        .map(|v| Telemetry {
            snap: Snapshot {
                received: at,
                time_boot_ms: 0,
                position: Some(Vector3::from(v.cfg.spawn)),
                velocity: Some(Vector3::zeros()),
                attitude: Some(UnitQuaternion::identity()),
                rates_flu: Some(Vector3::zeros()),
                position_age_ref: at,
                position_time_boot_ms: 0,
                attitude_received: at,
                attitude_time_boot_ms: 0,
                heartbeat: Some(heartbeat(false, at)),
                landed_state: Some(MavLandedState::MAV_LANDED_STATE_ON_GROUND),
                last_heard: Some(at),
                bad_packets: 0,
                packets: 1,
                ignored_packets: 0,
                reboots: 0,
            },
            lost,
        })
        .collect()
}

fn tick(c: &mut Control, t: f64, tel: &[Telemetry], events: Vec<Event>) -> (Flow, Vec<Action>) {
    let input = TickInput {
        t,
        now: Instant::now(),
        telemetry: tel,
        events,
        requests: Vec::new(),
        interrupt: false,
    };
    let flow = c.tick(input);
    (flow, actions(c))
}

#[test]
fn a_tick_returns_one_setpoint_per_streaming_vehicle() {
    let mut c = control("swap8-sitl.toml");
    let tel = telemetry(&c, Instant::now(), false);
    let (flow, a) = tick(&mut c, 0.1, &tel, vec![]);
    assert!(matches!(flow, Flow::Continue));
    let mut sp: Vec<usize> = a
        .iter()
        .filter_map(|a| match a {
            Action::Setpoint(i, s) => Some((*i, s)).filter(|(_, s)| s.thrust.is_finite()),
            _ => None,
        })
        .map(|(i, _)| i)
        .collect();
    sp.sort();
    assert_eq!(sp, (0..c.vehicles.len()).collect::<Vec<_>>());
    assert!(a.iter().any(|a| matches!(a, Action::View(_))));
}

#[test]
fn a_failed_bring_up_disarms_and_stops() {
    let mut c = control("swap8-sitl.toml");
    let tel = telemetry(&c, Instant::now(), false);
    let link = LinkId {
        name: c.vehicles[0].cfg.name.clone(),
        sysid: 1,
        endpoint: c.vehicles[0].cfg.endpoint.clone().unwrap().into(),
    };
    let err = LinkError::Closed { link };
    let (flow, a) = tick(&mut c, 2.0, &tel, vec![Event::BroughtUp(0, Err(err))]);
    assert!(matches!(
        flow,
        Flow::Failed(super::ServiceError::BringUp(_))
    ));
    assert!(a.iter().any(|a| matches!(a, Action::AbortBringUp)));
}

#[test]
fn a_lost_link_makes_an_obstacle_and_is_told_to_the_gcs() {
    let mut c = control("swap8-sitl.toml");
    flying(&mut c, Phase::Mission { t0: 0.0 });
    let mut tel = telemetry(&c, Instant::now(), false);
    tel[2].lost = true;
    let (_, a) = tick(&mut c, 1.0, &tel, vec![]);
    assert!(matches!(c.vehicles[2].status, Status::Lost { .. }));
    assert!(c.vehicles[2].outcome.was_lost);
    let lost = a.iter().any(|a| {
        matches!(a, Action::Text { severity: MavSeverity::MAV_SEVERITY_CRITICAL, text, .. } if text.contains("link lost"))
    });
    assert!(lost, "{a:?}");
    assert!(!a.iter().any(|a| matches!(a, Action::Setpoint(2, _))));
    let tel = telemetry(&c, Instant::now(), false);
    let (_, a) = tick(&mut c, 1.1, &tel, vec![]);
    assert_eq!(
        c.vehicles[2].status,
        Status::Landing,
        "back, but not in OFFBOARD"
    );
    assert!(texts(&a).iter().any(|t| t.contains("link back")));
}

/// A heartbeat that says OFFBOARD and armed.
fn offboard_heartbeat(at: Instant) -> HeartbeatInfo {
    HeartbeatInfo {
        offboard: true,
        ..heartbeat(true, at)
    }
}

#[test]
fn a_lost_vehicle_comes_back_only_on_a_heartbeat_sent_after_the_loss() {
    let mut c = control("swap8-sitl.toml");
    flying(&mut c, Phase::Mission { t0: 0.0 });
    let t0 = Instant::now();
    let mut tel = telemetry(&c, t0, false);
    tel[2].lost = true;
    tick_at(&mut c, 1.0, t0 + Duration::from_secs(1), &tel, vec![]);
    assert!(matches!(c.vehicles[2].status, Status::Lost { .. }));
    // Telemetry again, but the heartbeat is the one kept from before the loss (it still says
    // OFFBOARD and armed): not enough to be flown again.
    let now = t0 + Duration::from_secs(3);
    let mut tel = telemetry(&c, now, false);
    tel[2].snap.heartbeat = Some(offboard_heartbeat(t0));
    let a = tick_at(&mut c, 3.0, now, &tel, vec![]);
    assert!(matches!(c.vehicles[2].status, Status::Lost { .. }));
    assert!(!a.iter().any(|a| matches!(a, Action::Setpoint(2, _))));
    // A fresh one that says OFFBOARD and armed in flight: flown again.
    let now = t0 + Duration::from_secs(4);
    let mut tel = telemetry(&c, now, false);
    tel[2].snap.heartbeat = Some(offboard_heartbeat(now));
    tick_at(&mut c, 4.0, now, &tel, vec![]);
    assert_eq!(c.vehicles[2].status, Status::Controlled);
}

#[test]
fn a_vehicle_that_rebooted_is_released_and_not_flown_again() {
    let mut c = control("swap8-sitl.toml");
    flying(&mut c, Phase::Mission { t0: 0.0 });
    let t0 = Instant::now();
    let mut tel = telemetry(&c, t0, false);
    for tm in &mut tel {
        tm.snap.heartbeat = Some(offboard_heartbeat(t0));
    }
    tel[4].snap.reboots = 1;
    let a = tick_at(&mut c, 1.0, t0, &tel, vec![]);
    assert_eq!(c.vehicles[4].status, Status::Landing);
    assert!(c.vehicles[4].outcome.rebooted);
    assert!(texts(&a).iter().any(|t| t.contains("rebooted")));
    assert!(!a.iter().any(|a| matches!(a, Action::Setpoint(4, _))));
    // Its new boot reports OFFBOARD and armed again: it stays released.
    let now = t0 + Duration::from_secs(1);
    let mut tel = telemetry(&c, now, false);
    for tm in &mut tel {
        tm.snap.heartbeat = Some(offboard_heartbeat(now));
    }
    tel[4].snap.reboots = 1;
    let a = tick_at(&mut c, 2.0, now, &tel, vec![]);
    assert_eq!(c.vehicles[4].status, Status::Landing);
    assert!(!a.iter().any(|a| matches!(a, Action::Setpoint(4, _))));
    assert_eq!(c.vehicles[3].status, Status::Controlled);
}

#[test]
fn an_interrupt_before_take_off_disarms_and_ends() {
    let mut c = gcs_control();
    let tel = telemetry(&c, Instant::now(), false);
    let input = TickInput {
        t: 0.5,
        now: Instant::now(),
        telemetry: &tel,
        events: vec![],
        requests: vec![],
        interrupt: true,
    };
    assert!(matches!(c.tick(input), Flow::Done));
    assert!(c.interrupted);
    assert!(actions(&mut c)
        .iter()
        .any(|a| matches!(a, Action::AbortBringUp)));
}

fn tick_at(
    c: &mut Control,
    t: f64,
    now: Instant,
    tel: &[Telemetry],
    ev: Vec<Event>,
) -> Vec<Action> {
    let input = TickInput {
        t,
        now,
        telemetry: tel,
        events: ev,
        requests: Vec::new(),
        interrupt: false,
    };
    assert!(matches!(c.tick(input), Flow::Continue));
    actions(c)
}

/// A vehicle whose autopilot leaves OFFBOARD in flight (pilot, offboard-loss failsafe) is
/// released: no more setpoints, no NAV_LAND, an obstacle to the others, and the run is not a
/// success. A heartbeat that still shows the old mode just after the bring-up is not taken as
/// leaving.
#[test]
fn a_vehicle_that_leaves_offboard_is_released_not_fought() {
    let mut c = control("swap8-sitl.toml");
    flying(&mut c, Phase::Mission { t0: 0.0 });
    c.vehicles[3].status = Status::Streaming;
    c.brought_up -= 1;
    let t0 = Instant::now();
    let hb = |main: u8, at: Instant| HeartbeatInfo {
        px4_main_mode: main,
        offboard: main == 6,
        ..heartbeat(true, at)
    };
    let mut tel = telemetry(&c, t0, false);
    for x in tel.iter_mut() {
        x.snap.heartbeat = Some(hb(6, t0));
    }
    tel[3].snap.heartbeat = Some(hb(3, t0));
    tick_at(&mut c, 1.0, t0, &tel, vec![Event::BroughtUp(3, Ok(()))]);
    assert_eq!(c.vehicles[3].status, Status::Controlled);

    let soon = t0 + std::time::Duration::from_millis(500);
    tel[3].snap.heartbeat = Some(hb(3, soon));
    let a = tick_at(&mut c, 1.5, soon, &tel, vec![]);
    assert_eq!(c.vehicles[3].status, Status::Controlled, "{a:?}");
    assert!(a.iter().any(|a| matches!(a, Action::Setpoint(3, _))));

    let later = t0 + std::time::Duration::from_secs(2);
    tel[3].snap.heartbeat = Some(hb(3, later));
    let a = tick_at(&mut c, 3.0, later, &tel, vec![]);
    assert_eq!(c.vehicles[3].status, Status::Landing);
    assert!(c.vehicles[3].outcome.left_offboard);
    assert!(
        texts(&a).iter().any(|t| t.contains("left OFFBOARD")),
        "{a:?}"
    );
    assert!(!a
        .iter()
        .any(|a| matches!(a, Action::Setpoint(3, _) | Action::Land(3))));
    assert!(a.iter().any(|a| matches!(a, Action::Setpoint(0, _))));
    assert_eq!(c.vehicles[0].status, Status::Controlled);
}

#[test]
fn the_takeoff_is_planned_off_the_tick_and_equals_the_tick_s_own_plan() {
    use crate::service::mission::Transfer;
    let mut c = control("show100-sitl.toml");
    flying(&mut c, Phase::BringUp);
    for v in c.vehicles.iter_mut() {
        v.last_p = Vector3::from(v.cfg.spawn);
        v.transfer = None;
    }
    let n = c.vehicles.len();
    let (t, tj) = (2.0, 2.0 + plan_ahead_s(n));
    let m = &c.settings.mission;
    let (speed, accel) = (m.takeoff_speed, m.takeoff_accel);
    let expected: Vec<Transfer> = c
        .vehicles
        .iter()
        .map(|v| {
            let goal = Vector3::from(v.cfg.position);
            Transfer::from_rest(tj, v.last_p, goal, speed, accel).unwrap()
        })
        .collect();

    // The tick that starts the take-off plans nothing: it queues one job for every vehicle.
    c.advance_phase(t).unwrap();
    assert_eq!(c.phase, Phase::Takeoff { t0: t });
    assert!(c.vehicles.iter().all(|v| v.transfer.is_none()));
    let a = actions(&mut c);
    assert_eq!(a.iter().filter(|a| matches!(a, Action::Plan(_))).count(), 1);
    // Ticks while it plans, and once it is back before the join: every vehicle holds.
    c.advance_phase(t + 0.1).unwrap();
    run_plans(&mut c, &a);
    c.advance_phase(tj - 0.01).unwrap();
    assert!(c.vehicles.iter().all(|v| v.transfer.is_none()));
    assert!(!actions(&mut c).iter().any(|a| matches!(a, Action::Plan(_))));
    // At the join: the transitions the tick would have planned, starting then.
    c.advance_phase(tj).unwrap();
    assert!(c.planning.is_none());
    assert_eq!(c.phase, Phase::Takeoff { t0: t }, "climbing");
    for (v, e) in c.vehicles.iter().zip(&expected) {
        let tr = v.transfer.as_ref().expect("take-off transfer");
        assert_eq!((&tr.leader, tr.goal), (&e.leader, e.goal), "{}", v.cfg.name);
        assert_eq!(tr.eval(tj).p[0], v.last_p);
    }
}

/// The 100-vehicle show in mid-mission (every leader moving), each vehicle on its leader.
fn show_in_mid_mission() -> (Control, f64, f64) {
    let mut c = control("show100-sitl.toml");
    let t0 = 30.0;
    flying(&mut c, Phase::Mission { t0 });
    let tm = 0.5 * c.leaders[0].end_time();
    for v in c.vehicles.iter_mut() {
        v.transfer = None;
    }
    for i in 0..c.vehicles.len() {
        let k = c.vehicles[i].cfg.leader;
        c.vehicles[i].last_p = c.leaders[k].eval(tm).p[0];
    }
    (c, t0, t0 + tm)
}

#[test]
fn the_approach_is_planned_off_the_tick_and_equals_the_tick_s_own_plan() {
    use crate::service::mission::{assign_slots, Transfer};
    let (mut c, t0, t) = show_in_mid_mission();
    let n = c.vehicles.len();
    assert_eq!(n, 100);
    let moving = c
        .leaders
        .iter()
        .filter(|l| l.eval(t - t0).p[1].norm() > 0.5)
        .count();
    assert!(moving > 50, "the leaders move ({moving} of {n})");
    // What the tick would plan synchronously, from the same state, joining at `tj`.
    let tj = t + plan_ahead_s(n);
    let m = &c.settings.mission;
    let here: Vec<_> = c.vehicles.iter().map(|v| v.last_p).collect();
    let slots: Vec<_> = c
        .vehicles
        .iter()
        .map(|v| Vector3::from(v.cfg.spawn))
        .collect();
    let slot_of = assign_slots(&here, &slots);
    let expected: Vec<Transfer> = (0..n)
        .map(|i| {
            let s = slots[slot_of[i]];
            let goal = Vector3::new(s.x, s.y, s.z + m.land_approach_height_m);
            let leader = &c.leaders[c.vehicles[i].cfg.leader];
            Transfer::from_leader(leader, tj, t0, goal, m.takeoff_speed, m.takeoff_accel).unwrap()
        })
        .collect();

    // The tick that starts the approach plans nothing: it queues one job for every vehicle,
    // and the vehicles keep following their leaders on the mission clock.
    let a = command(&mut c, SwarmCommand::Land, t);
    assert_eq!(c.phase, Phase::Approach { t0: t });
    assert!(c.vehicles.iter().all(|v| v.transfer.is_none()));
    assert_eq!(c.mission_t0(), Some(t0));
    let jobs: Vec<_> = a
        .iter()
        .filter_map(|a| match a {
            Action::Plan(job) => Some(job.as_ref().clone()),
            _ => None,
        })
        .collect();
    assert_eq!(jobs.len(), 1);
    assert_eq!((jobs[0].items.len(), jobs[0].t), (n, tj));
    // Ticks while it plans: nobody lands, nothing is re-planned.
    c.advance_phase(t + 0.5).unwrap();
    let later = actions(&mut c);
    assert!(!later
        .iter()
        .any(|a| matches!(a, Action::Land(_) | Action::Plan(_))));

    // Planned off the tick and back before the join: the switch waits for the join time.
    run_plans(&mut c, &a);
    c.advance_phase(tj - 0.01).unwrap();
    assert!(c.vehicles.iter().all(|v| v.transfer.is_none()));
    assert_eq!(c.mission_t0(), Some(t0));
    c.advance_phase(tj + 0.01).unwrap();
    assert!(c.planning.is_none());
    assert_eq!(c.mission_t0(), None);
    // The same transitions, piece for piece, joining each leader C⁴ where the vehicle is.
    for (v, e) in c.vehicles.iter().zip(&expected) {
        let tr = v.transfer.as_ref().expect("approach transfer");
        assert_eq!(tr.leader, e.leader, "{}", v.cfg.name);
        assert_eq!(tr.goal, e.goal);
        assert_eq!(tr.offset.to_bits(), e.offset.to_bits());
        let (ours, lead) = (tr.eval(tj), c.leaders[v.cfg.leader].eval(tj - t0));
        for k in 0..5 {
            assert!((ours.p[k] - lead.p[k]).norm() < 1e-9, "{} d{k}", v.cfg.name);
        }
    }
}

#[test]
fn an_approach_back_too_late_is_planned_again_further_ahead() {
    let (mut c, _, t) = show_in_mid_mission();
    let a = command(&mut c, SwarmCommand::Land, t);
    let ahead = plan_ahead_s(c.vehicles.len());
    run_plans(&mut c, &a);
    let late = t + ahead + 2.0 * super::plan::LATE_S;
    c.advance_phase(late).unwrap();
    assert!(c.vehicles.iter().all(|v| v.transfer.is_none()));
    let again: Vec<_> = actions(&mut c)
        .into_iter()
        .filter(|a| matches!(a, Action::Plan(_)))
        .collect();
    match again.as_slice() {
        [Action::Plan(job)] => assert_eq!(job.t, late + 2.0 * ahead),
        other => panic!("one new plan expected, got {other:?}"),
    }
    // The first plan's answer is stale now; the second one is switched to at its join.
    run_plans(&mut c, &a);
    c.advance_phase(late + 2.0 * ahead).unwrap();
    assert!(c.planning.is_some());
    run_plans(&mut c, &again);
    c.advance_phase(late + 2.0 * ahead).unwrap();
    assert!(c.planning.is_none());
    assert!(c.vehicles.iter().all(|v| v.transfer.is_some()));
}

#[test]
fn an_approach_planned_when_an_interrupt_lands_the_swarm_is_dropped() {
    let (mut c, _, t) = show_in_mid_mission();
    let a = command(&mut c, SwarmCommand::Land, t);
    c.on_interrupt(t + 0.1);
    assert_eq!(c.phase, Phase::Landing);
    run_plans(&mut c, &a);
    c.advance_phase(t + 10.0).unwrap();
    assert!(c.vehicles.iter().all(|v| v.transfer.is_none()));
    // A second NAV_LAND while the first is planned does not queue another plan.
    let (mut c, _, t) = show_in_mid_mission();
    command(&mut c, SwarmCommand::Land, t);
    let again = command(&mut c, SwarmCommand::Land, t + 0.1);
    assert!(!again.iter().any(|a| matches!(a, Action::Plan(_))));
}

/// swap8-sitl on the ground at its spawn points, ticked from 0.5 s to 2.5 s (the verdict judges
/// separation from 1 s on); `moved` puts vehicle 1 this far from vehicle 0 from `at` on.
fn judged_run(moved: Option<(f64, f64)>) -> super::RunReport {
    let mut c = control("swap8-sitl.toml");
    let mut tel = telemetry(&c, Instant::now(), false);
    for k in 0..40 {
        let t = 0.5 + 0.05 * k as f64;
        if let Some((d, _)) = moved.filter(|(_, at)| t >= *at) {
            let p0 = tel[0].snap.position.unwrap();
            tel[1].snap.position = Some(p0 + Vector3::new(d, 0.0, 0.0));
        }
        tick(&mut c, t, &tel, vec![]);
    }
    super::report(c)
}

#[test]
fn a_run_is_judged_by_the_verdict_of_sim_on_its_telemetry() {
    let clean = judged_run(None);
    assert!(clean.success());
    assert_eq!(clean.verdict.result, "pass", "{:?}", clean.verdict);
    assert!(clean.passed());
    // Closer than half of d_safe (3 m) after the first second: fail, naming the pair.
    let close = judged_run(Some((1.0, 1.5)));
    assert!(close.success(), "the mission itself completed");
    assert!(!close.passed());
    let r = &close.verdict.reasons;
    assert_eq!(r.len(), 1, "{r:?}");
    assert_eq!(r[0].check, crate::record::verdict::Check::Separation);
    assert!(
        r[0].who.contains("drone1") && r[0].who.contains("drone2"),
        "{}",
        r[0].who
    );
    assert!((r[0].value - 1.0).abs() < 1e-9);
    let json = serde_json::to_value(close.run_summary("swap8")).unwrap();
    assert_eq!(json["verdict"]["result"], "fail");
    assert_eq!(json["verdict"]["reasons"][0]["check"], "separation");
    // Separation is judged from the first second on, as in `sim`.
    let early = judged_run(Some((1.0, 0.5)));
    assert!(early.verdict.reasons[0].t_s >= 1.0);
}

#[test]
fn a_run_s_failed_outcomes_are_verdict_reasons_counted_per_check() {
    use crate::record::verdict::Check;
    let c = control("swap8-sitl.toml");
    let mut o: Vec<super::VehicleOutcome> = c.vehicles.iter().map(|v| v.outcome.clone()).collect();
    for x in o.iter_mut() {
        (x.landed, x.disarmed) = (true, true);
    }
    assert!(super::report::run_verdict(None, &o).passed());
    o[1].was_lost = true;
    o[2].rebooted = true;
    o[3].left_offboard = true;
    o[4].events.push("land (approach timeout)".into());
    o[5].events.push("land (geofence)".into());
    o[6].landed = false;
    o[7].events.push("land (interrupt)".into());
    let v = super::report::run_verdict(None, &o);
    let checks: Vec<Check> = v.reasons.iter().map(|r| r.check).collect();
    assert_eq!(
        checks,
        [
            Check::VehicleLost,
            Check::Released,
            Check::Geofence,
            Check::SlotNotReached,
            Check::NotDown
        ]
    );
    let released = &v.reasons[1];
    assert_eq!((released.who.as_str(), released.value), ("drone3", 2.0));
    assert!(
        released.message.contains("and 1 more"),
        "{}",
        released.message
    );
    assert!(v.reasons[4].message.contains("drone7"));
    assert_eq!(v.result, "fail");
}
