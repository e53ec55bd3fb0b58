//! Fuzz/property test of the vehicle link's receive path: hostile datagrams (crate
//! `swarm-fuzzgen`) are sent over loopback UDP to a real link (`udpin:127.0.0.1:0`), whose
//! receiver task splits, checks (signing included), filters and folds them into the snapshot and
//! the COMMAND_ACK fan-out. The socket is the link's only entry, and the test waits for the
//! snapshot update each datagram causes (the receiver publishes one per datagram), so every input
//! is processed and counted once. No input may stop the receiver; the snapshot stays finite.
//!
//! CI runs 2 * 10^4 inputs per test; `SWARM_FUZZ_INPUTS=10000000 cargo test --release --lib
//! link::fuzz -- --nocapture` is the benchmark (docs/performance.md, "Fuzzing").

use std::net::{SocketAddr, UdpSocket};
use std::time::Duration;

use mavlink::dialects::common::*;
use swarm_fuzzgen::{inputs_from_env, seed_from_env, Generator, Kind, Rng, Tally, PANIC};
use tokio::sync::broadcast::error::TryRecvError;

use super::{signing::SigningKey, spawn, LinkHandle, LinkSettings, Snapshot, VehicleTarget};
use crate::config::Endpoint;

const SYSID: u8 = 7;
const KEY: [u8; 32] = [0x37; 32];

const ACK_COMMANDS: [MavCmd; 5] = [
    MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
    MavCmd::MAV_CMD_DO_SET_MODE,
    MavCmd::MAV_CMD_NAV_LAND,
    MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL,
    MavCmd::MAV_CMD_REQUEST_MESSAGE,
];

const RESULTS: [MavResult; 4] = [
    MavResult::MAV_RESULT_ACCEPTED,
    MavResult::MAV_RESULT_TEMPORARILY_REJECTED,
    MavResult::MAV_RESULT_DENIED,
    MavResult::MAV_RESULT_IN_PROGRESS,
];

/// What a vehicle sends, with hostile values now and then.
fn message(r: &mut Rng) -> MavMessage {
    match r.below(6) {
        0 | 1 => MavMessage::LOCAL_POSITION_NED(LOCAL_POSITION_NED_DATA {
            time_boot_ms: r.u32(),
            x: r.f32_hostile(-50.0, 50.0),
            y: r.f32_hostile(-50.0, 50.0),
            z: r.f32_hostile(-20.0, 1.0),
            vx: r.f32_hostile(-5.0, 5.0),
            vy: r.f32_hostile(-5.0, 5.0),
            vz: r.f32_hostile(-5.0, 5.0),
        }),
        2 => MavMessage::ATTITUDE_QUATERNION(ATTITUDE_QUATERNION_DATA {
            time_boot_ms: r.u32(),
            q1: r.f32_hostile(-1.0, 1.0),
            q2: r.f32_hostile(-1.0, 1.0),
            q3: r.f32_hostile(-1.0, 1.0),
            q4: r.f32_hostile(-1.0, 1.0),
            rollspeed: r.f32_hostile(-3.0, 3.0),
            pitchspeed: r.f32_hostile(-3.0, 3.0),
            yawspeed: r.f32_hostile(-3.0, 3.0),
        }),
        3 => MavMessage::HEARTBEAT(HEARTBEAT_DATA {
            custom_mode: r.u32(),
            mavtype: MavType::MAV_TYPE_QUADROTOR,
            autopilot: *r.pick(&[
                MavAutopilot::MAV_AUTOPILOT_PX4,
                MavAutopilot::MAV_AUTOPILOT_INVALID,
                MavAutopilot::MAV_AUTOPILOT_GENERIC,
            ]),
            base_mode: MavModeFlag::from_bits_truncate(r.u8()),
            system_status: *r.pick(&[MavState::MAV_STATE_STANDBY, MavState::MAV_STATE_ACTIVE]),
            mavlink_version: r.u8(),
        }),
        4 => MavMessage::EXTENDED_SYS_STATE(EXTENDED_SYS_STATE_DATA {
            vtol_state: MavVtolState::MAV_VTOL_STATE_UNDEFINED,
            landed_state: *r.pick(&[
                MavLandedState::MAV_LANDED_STATE_ON_GROUND,
                MavLandedState::MAV_LANDED_STATE_IN_AIR,
                MavLandedState::MAV_LANDED_STATE_LANDING,
            ]),
        }),
        _ => MavMessage::COMMAND_ACK(COMMAND_ACK_DATA {
            command: *r.pick(&ACK_COMMANDS),
            result: *r.pick(&RESULTS),
        }),
    }
}

fn finite(v: Option<nalgebra::Vector3<f64>>) -> bool {
    v.is_none_or(|v| v.iter().all(|x| x.is_finite()))
}

/// The outcome class of one datagram, from what changed in the snapshot, the acks and signing.
fn outcome(a: &Snapshot, b: &Snapshot, acks: usize, refused: u64) -> &'static str {
    let state =
        b.received != a.received || b.heartbeat != a.heartbeat || b.landed_state != a.landed_state;
    if acks > 0 {
        "ack"
    } else if state {
        "state"
    } else if b.packets > a.packets && b.bad_packets > a.bad_packets {
        "rejected_value"
    } else if b.packets > a.packets {
        "unused_msg"
    } else if refused > 0 {
        "signing_refused"
    } else if b.ignored_packets > a.ignored_packets {
        "other_sysid"
    } else if b.bad_packets > a.bad_packets {
        "bad"
    } else {
        "empty"
    }
}

/// Send every input to the link and classify what it did. A receiver that stops answering (the
/// only way a panic in its task shows) ends the run as [`PANIC`].
async fn drive_link(link: &LinkHandle, n: u64, signed: bool, seed: u64) -> Tally {
    let mut gen = Generator::new(seed, &[(SYSID, 1), (SYSID, 0)], message);
    if signed {
        gen = gen.with_signing(KEY);
    }
    let tx = UdpSocket::bind("127.0.0.1:0").expect("bind the fuzz sender");
    let to: SocketAddr = link.local_addr();
    let mut snap = link.subscribe();
    let mut acks = link.inner.acks.subscribe();
    let mut tally = Tally::default();
    let start = std::time::Instant::now();
    for _ in 0..n {
        let input = gen.next_input();
        let before = *snap.borrow_and_update();
        let refused_before = link.signing_stats().map_or(0, |s| s.total());
        tx.send_to(&input.bytes, to).expect("loopback send");
        let done = tokio::time::timeout(Duration::from_secs(5), snap.changed()).await;
        if !matches!(done, Ok(Ok(()))) || link.is_closed() {
            let hex = input.bytes.iter().map(|b| format!("{b:02x}")).collect();
            tally.first_panic = Some((input.kind, hex, "receiver stopped".into()));
            tally.add(input.kind, PANIC);
            break;
        }
        let after = *snap.borrow_and_update();
        let mut n_acks = 0;
        loop {
            match acks.try_recv() {
                Ok(_) => n_acks += 1,
                Err(TryRecvError::Lagged(k)) => n_acks += k as usize,
                Err(_) => break,
            }
        }
        let refused = link.signing_stats().map_or(0, |s| s.total()) - refused_before;
        assert!(
            finite(after.position) && finite(after.velocity) && finite(after.rates_flu),
            "non-finite snapshot after {:?}: {after:?}",
            input.kind
        );
        assert!(after
            .attitude
            .is_none_or(|q| q.coords.iter().all(|x| x.is_finite())));
        let frames =
            (after.packets - before.packets) + (after.ignored_packets - before.ignored_packets);
        assert!(
            frames as usize <= input.bytes.len() / 8 + 1,
            "more frames than bytes allow"
        );
        tally.add(input.kind, outcome(&before, &after, n_acks, refused));
    }
    tally.seconds = start.elapsed().as_secs_f64();
    tally
}

async fn run(signed: bool, seed: u64) -> Tally {
    let n = inputs_from_env(20_000);
    let settings = LinkSettings {
        signing: signed.then(|| SigningKey::from_bytes(KEY)),
        // Our own heartbeats go to the fuzz sender, which never reads them.
        heartbeat_period: Duration::from_secs(3600),
        ..Default::default()
    };
    let target = VehicleTarget {
        name: "fuzz".into(),
        sysid: SYSID,
        endpoint: Endpoint::UdpIn("127.0.0.1:0".parse().unwrap()),
    };
    let (_stop_tx, stop_rx) = tokio::sync::watch::channel(false);
    let link = spawn(target, settings, None, stop_rx).expect("spawn the link");
    let tally = drive_link(&link, n, signed, seed_from_env(seed)).await;
    println!("vehicle link (signed: {signed}): {}", tally.report());
    assert_eq!(tally.outcome(PANIC), 0, "{:?}", tally.first_panic);
    assert_eq!(tally.total(), n, "every input counted once");
    let s = link.snapshot();
    assert!(s.packets > 0 && s.bad_packets > 0 && s.ignored_packets > 0);
    for class in ["ack", "state", "rejected_value", "other_sysid", "bad"] {
        assert!(tally.outcome(class) > 0, "no input was {class}");
    }
    for kind in [Kind::WrongCrcExtra, Kind::Truncated] {
        assert_eq!(
            tally.get(kind, "state") + tally.get(kind, "ack"),
            0,
            "{kind:?}"
        );
    }
    tally
}

#[tokio::test(flavor = "current_thread")]
async fn vehicle_link_survives_hostile_datagrams() {
    run(false, 0x11_4c01).await;
}

#[tokio::test(flavor = "current_thread")]
async fn vehicle_link_survives_hostile_datagrams_signed() {
    let t = run(true, 0x11_4c02).await;
    assert!(t.outcome("signing_refused") > 0);
    // Nothing that is not correctly signed and fresh reaches the snapshot or the acks.
    for kind in [
        Kind::Unsigned,
        Kind::BadSignature,
        Kind::ValidV1,
        Kind::Duplicated,
    ] {
        for class in [
            "state",
            "ack",
            "rejected_value",
            "unused_msg",
            "other_sysid",
        ] {
            assert_eq!(t.get(kind, class), 0, "{kind:?} {class}");
        }
    }
}
