//! The mission protocol with global-frame items: converted through `[origin]`, refused without
//! one (MISSION_ACK with the error, the leader and item named), terrain frames refused.

// QGroundControl sends the (deprecated) *_INT frames.
#![allow(deprecated)]

use std::net::UdpSocket;
use std::sync::Arc;

use mavlink::dialects::common::{
    MavCmd, MavFrame, MavMessage, MavMissionResult, MISSION_COUNT_DATA, MISSION_ITEM_INT_DATA,
};
use mavlink::{MavlinkReader, Message};
use nalgebra::Vector3;
use tokio::sync::mpsc;
use tokio::time::Instant;

use super::requests::Limits;
use super::socket::{Refused, Task};
use super::{GcsCounters, GcsSettings};
use crate::config::Origin;

const OWN: u8 = 250;
const LEADER: u8 = 25;
const ZURICH: Origin = Origin {
    lat_deg: 47.397742,
    lon_deg: 8.545594,
    alt_m: 488.0,
};

/// A GCS task with one leader (`lead1`, component 25) that answers into `sink`.
async fn task(origin: Option<Origin>) -> (Task, UdpSocket) {
    let sink = UdpSocket::bind("127.0.0.1:0").expect("bind the sink");
    sink.set_nonblocking(true).expect("non-blocking sink");
    let std_sock = UdpSocket::bind("127.0.0.1:0").expect("bind the GCS socket");
    std_sock.set_nonblocking(true).expect("non-blocking");
    let sock = tokio::net::UdpSocket::from_std(std_sock).expect("register with tokio");
    sock.writable().await.expect("GCS socket writable");
    let (req_tx, _requests) = mpsc::channel(8);
    let t = Task {
        sock,
        peer: Some(sink.local_addr().expect("sink address")),
        learn_peer: false,
        own_sysid: OWN,
        swarm_compid: 191,
        leader_compids: vec![Some(LEADER)],
        leader_names: vec!["lead1".into()],
        limits: Limits {
            geofence: None,
            ground_z: vec![0.0],
            min_height_m: 0.5,
            max_range_m: 1000.0,
        },
        settings: GcsSettings::default(),
        links: Vec::new(),
        tap: None,
        tlog: None,
        origin,
        req_tx,
        counters: Arc::new(GcsCounters::default()),
        start: Instant::now(),
        seq_own: [0u8; 256],
        seq_vehicle: Vec::new(),
        fwd: Vec::new(),
        missions: vec![None],
        uploads: vec![None],
        last_bad_text: None,
        signing: None,
        allowed: None,
        refused_logged: Refused::default(),
    };
    (t, sink)
}

/// Upload one item; returns the MISSION_ACK result and the STATUSTEXTs sent.
fn upload(
    t: &mut Task,
    sink: &UdpSocket,
    frame: MavFrame,
    x: i32,
    y: i32,
    z: f32,
) -> (MavMissionResult, Vec<String>) {
    let count = MISSION_COUNT_DATA {
        count: 1,
        target_system: OWN,
        target_component: LEADER,
    };
    t.on_mission_message(255, 190, MavMessage::MISSION_COUNT(count));
    let item = MISSION_ITEM_INT_DATA {
        param1: 0.0,
        param2: 0.5,
        x,
        y,
        z,
        seq: 0,
        command: MavCmd::MAV_CMD_NAV_WAYPOINT,
        target_system: OWN,
        target_component: LEADER,
        frame,
        autocontinue: 1,
        ..Default::default()
    };
    t.on_mission_message(255, 190, MavMessage::MISSION_ITEM_INT(item));
    let (mut ack, mut texts) = (None, Vec::new());
    let mut buf = [0u8; 2048];
    while let Ok((n, _)) = sink.recv_from(&mut buf) {
        let mut r = MavlinkReader::new(&buf[..n]);
        let raw = r.read_any_raw_message::<MavMessage>().expect("a frame");
        match MavMessage::parse(raw.version(), raw.message_id(), raw.payload()).expect("decodes") {
            MavMessage::MISSION_ACK(a) => ack = Some(a.mavtype),
            MavMessage::STATUSTEXT(s) => texts.push(s.text.to_str().unwrap_or("").to_string()),
            _ => {}
        }
    }
    (ack.expect("a MISSION_ACK"), texts)
}

fn e7(deg: f64) -> i32 {
    (deg * 1e7).round() as i32
}

#[tokio::test(flavor = "current_thread")]
async fn global_items_are_converted_through_the_origin() {
    let (mut t, sink) = task(Some(ZURICH)).await;
    let g = ZURICH.to_global([12.0, -7.0, 0.0]); // 12 m north, 7 m west
    let frame = MavFrame::MAV_FRAME_GLOBAL_RELATIVE_ALT_INT;
    let (r, _) = upload(&mut t, &sink, frame, e7(g.lat_deg), e7(g.lon_deg), 4.0);
    assert_eq!(r, MavMissionResult::MAV_MISSION_ACCEPTED);
    let w = t.missions[0].as_ref().expect("stored")[0];
    // degE7 is 1.1 cm of latitude: the point comes back within that.
    assert!(
        (w.p - Vector3::new(-7.0, 12.0, 4.0)).norm() < 0.02,
        "{}",
        w.p
    );
    // The same point with its altitude AMSL.
    let frame = MavFrame::MAV_FRAME_GLOBAL_INT;
    let (r, _) = upload(&mut t, &sink, frame, e7(g.lat_deg), e7(g.lon_deg), 492.0);
    assert_eq!(r, MavMissionResult::MAV_MISSION_ACCEPTED);
    let w2 = t.missions[0].as_ref().expect("stored")[0];
    assert!((w2.p - w.p).norm() < 1e-3, "{} vs {}", w2.p, w.p);
    // Terrain altitude: refused, naming the leader and the item.
    let frame = MavFrame::MAV_FRAME_GLOBAL_TERRAIN_ALT_INT;
    let (r, texts) = upload(&mut t, &sink, frame, e7(g.lat_deg), e7(g.lon_deg), 4.0);
    assert_eq!(r, MavMissionResult::MAV_MISSION_UNSUPPORTED_FRAME);
    let text = texts.concat();
    assert!(
        text.contains("lead1: mission item 0 rejected") && text.contains("terrain"),
        "{text}"
    );
    // Too far away for `[gcs] max_range_m`: refused.
    let far = ZURICH.to_global([5000.0, 0.0, 0.0]);
    let (r, _) = upload(
        &mut t,
        &sink,
        MavFrame::MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
        e7(far.lat_deg),
        e7(far.lon_deg),
        4.0,
    );
    assert_eq!(r, MavMissionResult::MAV_MISSION_INVALID);
}

#[tokio::test(flavor = "current_thread")]
async fn global_items_without_an_origin_say_it_is_needed() {
    let (mut t, sink) = task(None).await;
    let frame = MavFrame::MAV_FRAME_GLOBAL_RELATIVE_ALT_INT;
    let (r, texts) = upload(&mut t, &sink, frame, e7(47.3978), e7(8.5457), 4.0);
    assert_eq!(r, MavMissionResult::MAV_MISSION_UNSUPPORTED_FRAME);
    let text = texts.concat();
    assert!(
        text.contains("lead1: mission item 0 rejected") && text.contains("[origin]"),
        "{text}"
    );
    assert!(t.missions[0].is_none());
    // Local items still load without one.
    let (r, _) = upload(
        &mut t,
        &sink,
        MavFrame::MAV_FRAME_LOCAL_NED,
        40_000,
        0,
        -3.0,
    );
    assert_eq!(r, MavMissionResult::MAV_MISSION_ACCEPTED);
    let w = t.missions[0].as_ref().expect("stored")[0];
    assert_eq!(w.p, Vector3::new(0.0, 4.0, 3.0));
}
