//! Fuzz/property test of the GCS face: hostile datagrams (crate `swarm-fuzzgen`) go through the
//! real `Task::on_datagram` (decode, signing, `allowed_sysids`, targets, set-points, commands and
//! the mission protocol), in process, with the task's replies read back from a loopback sink.
//! Mission messages come in random orders, counts, sequence numbers and duplicates, and now and
//! then the upload timer fires (the upload's last request is made a second older, then the task's
//! retry step runs, as its 10 Hz tick does).
//!
//! Every input is counted into one outcome class; no input may panic; the mission state machine
//! stays valid (an upload has 1..=max items announced, fewer received, bounded retries; a stored
//! mission is non-empty, bounded and every waypoint passes the limits); requests and replies stay
//! bounded and every reply is a valid (signed, with a key) frame.
//!
//! CI runs 5 * 10^4 inputs per test; `SWARM_FUZZ_INPUTS=10000000 cargo test --release --lib
//! service::gcs::fuzz -- --nocapture` is the benchmark (docs/performance.md, "Fuzzing").

use std::net::{SocketAddr, UdpSocket};
use std::sync::atomic::Ordering;
use std::sync::Arc;

use mavlink::dialects::common::*;
use mavlink::{MAVLinkMessageRaw, MavlinkReader, Message};
use swarm_fuzzgen::{drive, inputs_from_env, seed_from_env, Generator, Kind, Rng, Tally, PANIC};
use tokio::sync::mpsc;
use tokio::time::{Duration, Instant};

use super::mission::Upload;
use super::requests::{Limits, Request};
use super::socket::{Refused, Task};
use super::{GcsCounters, GcsSettings};
use crate::link::signing::{Signing, SigningKey};

const OWN: u8 = 250;
const SWARM: u8 = 191;
const LEADERS: [u8; 2] = [25, 26];
const KEY: [u8; 32] = [0x61; 32];
const MAX_ITEMS: u16 = 8;

fn limits() -> Limits {
    Limits {
        geofence: Some(([-30.0, -30.0, -1.0], [30.0, 30.0, 20.0])),
        ground_z: vec![0.0, 0.5],
        min_height_m: 0.5,
        max_range_m: 100.0,
    }
}

const COMMANDS: [MavCmd; 7] = [
    MavCmd::MAV_CMD_MISSION_START,
    MavCmd::MAV_CMD_NAV_TAKEOFF,
    MavCmd::MAV_CMD_NAV_LAND,
    MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
    MavCmd::MAV_CMD_DO_PAUSE_CONTINUE,
    MavCmd::MAV_CMD_DO_SET_MODE,
    MavCmd::MAV_CMD_NAV_WAYPOINT,
];

/// A message for the GCS face. `next` is the sequence number a coherent upload would send next:
/// most items follow it, so uploads complete as well as fail.
#[allow(deprecated)]
fn message(r: &mut Rng, next: &mut u16) -> MavMessage {
    let target_system = r.id(&[OWN]);
    let target_component = r.id(&[LEADERS[0], LEADERS[1], SWARM, 0]);
    let seq = if r.chance(70) {
        *next
    } else {
        r.below(10) as u16
    };
    let hold = if r.chance(80) {
        r.f32_hostile(0.0, 3.0)
    } else {
        r.f32_hostile(-1e4, 1e4)
    };
    let accept = r.f32_hostile(0.0, 2.0);
    let (x, y, z) = (
        r.f32_hostile(-25.0, 25.0),
        r.f32_hostile(-25.0, 25.0),
        r.f32_hostile(-12.0, 0.0),
    );
    let command = if r.chance(90) {
        MavCmd::MAV_CMD_NAV_WAYPOINT
    } else {
        *r.pick(&COMMANDS)
    };
    let frame = if r.chance(90) {
        MavFrame::MAV_FRAME_LOCAL_NED
    } else {
        MavFrame::MAV_FRAME_GLOBAL
    };
    match r.below(14) {
        0 | 1 => {
            *next = 0;
            let count = match r.below(10) {
                0 => r.u16(),
                1 => 0,
                2 => MAX_ITEMS + 1,
                _ => 1 + r.below(5) as u16,
            };
            MavMessage::MISSION_COUNT(MISSION_COUNT_DATA {
                count,
                target_system,
                target_component,
            })
        }
        2..=4 => {
            *next = seq.wrapping_add(1);
            MavMessage::MISSION_ITEM_INT(MISSION_ITEM_INT_DATA {
                param1: hold,
                param2: accept,
                param3: 0.0,
                param4: f32::NAN,
                x: if x.is_finite() {
                    (x * 1e4) as i32
                } else {
                    r.u32() as i32
                },
                y: if y.is_finite() {
                    (y * 1e4) as i32
                } else {
                    r.u32() as i32
                },
                z,
                seq,
                command,
                target_system,
                target_component,
                frame,
                current: r.u8(),
                autocontinue: r.u8(),
            })
        }
        5 => {
            *next = seq.wrapping_add(1);
            MavMessage::MISSION_ITEM(MISSION_ITEM_DATA {
                param1: hold,
                param2: accept,
                param3: 0.0,
                param4: 0.0,
                x,
                y,
                z,
                seq,
                command,
                target_system,
                target_component,
                frame,
                current: 0,
                autocontinue: 1,
            })
        }
        6 => MavMessage::MISSION_REQUEST_INT(MISSION_REQUEST_INT_DATA {
            seq: r.below(10) as u16,
            target_system,
            target_component,
        }),
        7 => MavMessage::MISSION_REQUEST(MISSION_REQUEST_DATA {
            seq: r.below(10) as u16,
            target_system,
            target_component,
        }),
        8 => MavMessage::MISSION_REQUEST_LIST(MISSION_REQUEST_LIST_DATA {
            target_system,
            target_component,
        }),
        9 => MavMessage::MISSION_CLEAR_ALL(MISSION_CLEAR_ALL_DATA {
            target_system,
            target_component,
        }),
        10 | 11 => {
            let command = *r.pick(&COMMANDS);
            let mut p = [0f32; 7];
            for v in p.iter_mut() {
                *v = r.f32_hostile(-2.0, 3.0);
            }
            if r.chance(50) {
                p[0] = *r.pick(&[0.0, 1.0, 2.0]);
                p[1] = *r.pick(&[0.0, super::FORCE_DISARM_MAGIC]);
                p[6] = r.f32_hostile(0.0, 10.0);
            }
            MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
                param1: p[0],
                param2: p[1],
                param3: p[2],
                param4: p[3],
                param5: p[4],
                param6: p[5],
                param7: p[6],
                command,
                target_system,
                target_component,
                confirmation: 0,
            })
        }
        12 => MavMessage::SET_POSITION_TARGET_LOCAL_NED(SET_POSITION_TARGET_LOCAL_NED_DATA {
            time_boot_ms: r.u32(),
            x,
            y,
            z,
            target_system,
            target_component,
            coordinate_frame: frame,
            type_mask: if r.chance(80) {
                PositionTargetTypemask::empty()
            } else {
                PositionTargetTypemask::from_bits_truncate(r.u16())
            },
            ..Default::default()
        }),
        _ => MavMessage::HEARTBEAT(HEARTBEAT_DATA {
            mavtype: MavType::MAV_TYPE_GCS,
            ..Default::default()
        }),
    }
}

/// The task under test, its request channel and the sink its replies go to.
struct Face {
    task: Task,
    requests: mpsc::Receiver<Request>,
    sink: UdpSocket,
    sink_addr: SocketAddr,
    signed: bool,
    timeouts: u64,
    replies_total: u64,
    /// Uploads that ended with a stored mission (at most one per leader per input).
    completed: u64,
    buf: Vec<u8>,
}

impl Face {
    async fn new(signed: bool, allowed: Option<Vec<u8>>) -> Face {
        let sink = UdpSocket::bind("127.0.0.1:0").expect("bind the sink");
        sink.set_nonblocking(true).expect("non-blocking sink");
        let sink_addr = sink.local_addr().expect("sink address");
        let std_sock = UdpSocket::bind("127.0.0.1:0").expect("bind the GCS socket");
        std_sock.set_nonblocking(true).expect("non-blocking");
        let sock = tokio::net::UdpSocket::from_std(std_sock).expect("register with tokio");
        // The task's non-blocking sends need the reactor to have seen the socket writable once
        // (the real task awaits in its select loop; these tests call it synchronously).
        sock.writable().await.expect("GCS socket writable");
        let key = signed.then(|| SigningKey::from_bytes(KEY));
        let settings = GcsSettings {
            max_mission_items: MAX_ITEMS,
            signing_key: key.clone(),
            allowed_sysids: allowed.clone(),
            ..Default::default()
        };
        let (req_tx, requests) = mpsc::channel(64);
        let task = Task {
            sock,
            peer: None,
            learn_peer: true,
            own_sysid: OWN,
            swarm_compid: SWARM,
            leader_compids: LEADERS.iter().map(|c| Some(*c)).collect(),
            leader_names: vec!["a".into(), "b".into()],
            limits: limits(),
            settings,
            links: Vec::new(),
            tap: None,
            tlog: None,
            origin: None,
            req_tx,
            counters: Arc::new(GcsCounters::default()),
            start: Instant::now(),
            seq_own: [0u8; 256],
            seq_vehicle: Vec::new(),
            fwd: Vec::new(),
            missions: vec![None; 2],
            uploads: vec![None; 2],
            last_bad_text: None,
            signing: key.as_ref().map(|k| Arc::new(Signing::new(k))),
            allowed,
            refused_logged: Refused::default(),
        };
        Face {
            task,
            requests,
            sink,
            sink_addr,
            signed,
            timeouts: 0,
            replies_total: 0,
            completed: 0,
            buf: vec![0u8; 65_536],
        }
    }

    fn counts(&self) -> [u64; 6] {
        let c = &self.task.counters;
        let refused = self.task.signing.as_ref().map_or(0, |s| s.stats().total());
        [
            c.received.load(Ordering::Relaxed),
            c.bad.load(Ordering::Relaxed),
            c.wrong_target.load(Ordering::Relaxed),
            c.rejected.load(Ordering::Relaxed),
            c.not_allowed.load(Ordering::Relaxed),
            refused,
        ]
    }

    /// Read back every reply: each datagram is one valid frame from our system.
    fn replies(&mut self) -> u64 {
        let mut n = 0;
        while let Ok((len, _)) = self.sink.recv_from(&mut self.buf) {
            let d = &self.buf[..len];
            let mut reader = MavlinkReader::new(d);
            let raw = reader
                .read_any_raw_message::<MavMessage>()
                .expect("a reply is a valid frame");
            assert_eq!(raw.system_id(), OWN as u32);
            if let MAVLinkMessageRaw::V2(v2) = &raw {
                let signed = v2.incompatibility_flags() & mavlink::consts::v2::IFLAG_SIGNED != 0;
                assert_eq!(signed, self.signed, "replies are signed exactly with a key");
            }
            MavMessage::parse(raw.version(), raw.message_id(), raw.payload())
                .expect("a reply decodes");
            n += 1;
        }
        n
    }

    /// The upload timer: make every upload's last request a second older and run the retries.
    fn timeout(&mut self) {
        for u in self.task.uploads.iter_mut().flatten() {
            if let Some(t) = u.last_request.checked_sub(Duration::from_millis(1001)) {
                u.last_request = t;
            }
        }
        self.task.upload_retries();
        self.timeouts += 1;
    }

    fn check_state(&self) {
        let l = limits();
        for (k, u) in self.task.uploads.iter().enumerate() {
            if let Some(Upload {
                count,
                items,
                retries,
                ..
            }) = u
            {
                assert!((1..=MAX_ITEMS).contains(count), "upload count {count}");
                assert!(items.len() < *count as usize, "upload {k} full but open");
                assert!(items.capacity() <= MAX_ITEMS as usize, "items buffer grew");
                assert!(*retries <= 5, "retries {retries}");
            }
        }
        for (k, m) in self.task.missions.iter().enumerate() {
            if let Some(m) = m {
                assert!(
                    !m.is_empty() && m.len() <= MAX_ITEMS as usize,
                    "{} items",
                    m.len()
                );
                for w in m {
                    assert!(l.check(k, w.p).is_ok(), "stored waypoint {w:?}");
                    assert!(w.hold_s.is_finite() && (0.0..=3600.0).contains(&w.hold_s));
                    assert!(w.accept_m.is_finite() && w.accept_m > 0.0);
                }
            }
        }
    }

    /// Drain the requests the loop would take, checking each.
    fn take_requests(&mut self) -> u64 {
        let l = limits();
        let mut n = 0;
        while let Ok(r) = self.requests.try_recv() {
            n += 1;
            match r {
                Request::Goto { leader, p } => assert!(l.check(leader, p).is_ok(), "{p:?}"),
                Request::StartMission { missions, .. } => {
                    assert!(!missions.is_empty());
                    for (k, m) in missions {
                        assert!(!m.is_empty() && m.iter().all(|w| l.check(k, w.p).is_ok()));
                    }
                }
                Request::Swarm(super::SwarmCommand::Takeoff { height }) => {
                    assert!(height.is_finite() && height >= l.min_height_m)
                }
                Request::Swarm(_) => {}
            }
        }
        n
    }

    fn feed(&mut self, bytes: &[u8], fire_timer: bool) -> &'static str {
        // The timer fires between datagrams; what it does is checked but not counted as the
        // input's outcome.
        if fire_timer {
            self.timeout();
            self.take_requests();
            self.replies_total += self.replies();
            self.check_state();
        }
        let a = self.counts();
        let open: Vec<bool> = self.task.uploads.iter().map(|u| u.is_some()).collect();
        self.task.on_datagram(bytes, self.sink_addr);
        let b = self.counts();
        for (k, was_open) in open.into_iter().enumerate() {
            if was_open && self.task.uploads[k].is_none() && self.task.missions[k].is_some() {
                self.completed += 1;
            }
        }
        let requests = self.take_requests();
        let replies = self.replies();
        self.replies_total += replies;
        self.check_state();
        // One datagram holds at most len/8 frames; each earns a few replies at most.
        assert!(
            replies <= 4 * (bytes.len() as u64 / 8 + 1) + 4,
            "{replies} replies"
        );
        let d = |i: usize| b[i] - a[i];
        if requests > 0 {
            "request"
        } else if d(3) > 0 {
            "rejected"
        } else if d(4) > 0 {
            "not_allowed"
        } else if d(2) > 0 {
            "wrong_target"
        } else if replies > 0 {
            "answered"
        } else if d(0) > 0 {
            "ignored"
        } else if d(5) > 0 {
            "signing_refused"
        } else if d(1) > 0 {
            "bad"
        } else {
            "empty"
        }
    }
}

async fn run(seed: u64, signed: bool, allowed: Option<Vec<u8>>) -> Tally {
    let n = inputs_from_env(50_000);
    let mut next = 0u16;
    let mut gen = Generator::new(seed_from_env(seed), &[(255, 190), (1, 1)], move |r| {
        message(r, &mut next)
    });
    if signed {
        gen = gen.with_signing(KEY);
    }
    let mut face = Face::new(signed, allowed).await;
    let mut timer = Rng::new(seed ^ 0x7133);
    let tally = drive(n, &mut gen, |input| {
        face.feed(&input.bytes, timer.chance(3))
    });
    println!(
        "GCS face (signed: {signed}, timer fired {} times, {} uploads completed): {}",
        face.timeouts,
        face.completed,
        tally.report()
    );
    assert!(face.completed > 0, "no mission upload completed");
    assert_eq!(tally.outcome(PANIC), 0, "panic: {:?}", tally.first_panic);
    assert_eq!(tally.total(), n, "every input counted once");
    let c = &face.task.counters;
    assert_eq!(c.dropped.load(Ordering::Relaxed), 0, "replies dropped");
    assert_eq!(
        c.sent.load(Ordering::Relaxed),
        face.replies_total,
        "every frame sent arrived, valid"
    );
    for class in ["request", "rejected", "wrong_target", "answered", "bad"] {
        assert!(tally.outcome(class) > 0, "no input was {class}");
    }
    for kind in [Kind::WrongCrcExtra, Kind::Truncated] {
        assert_eq!(tally.get(kind, "request"), 0, "{kind:?}");
    }
    tally
}

#[tokio::test(flavor = "current_thread")]
async fn gcs_face_survives_hostile_datagrams() {
    run(0x6c5_0001, false, None).await;
}

#[tokio::test(flavor = "current_thread")]
async fn gcs_face_survives_hostile_datagrams_signed_and_allowed() {
    let t = run(0x6c5_0002, true, Some(vec![255])).await;
    assert!(t.outcome("signing_refused") > 0 && t.outcome("not_allowed") > 0);
    for kind in [
        Kind::Unsigned,
        Kind::BadSignature,
        Kind::ValidV1,
        Kind::Duplicated,
    ] {
        for class in [
            "request",
            "rejected",
            "answered",
            "not_allowed",
            "wrong_target",
        ] {
            assert_eq!(t.get(kind, class), 0, "{kind:?} {class}");
        }
    }
}

/// A MAVLink 2 frame may carry a 32-bit sender system id. Truncated to 8 bits, 511 would pass
/// for 255 and get past `allowed_sysids = [255]`; such a frame is not ours to serve: it is
/// counted bad and never acted on.
#[tokio::test(flavor = "current_thread")]
async fn a_32_bit_sysid_is_not_an_allowed_8_bit_one() {
    let mut face = Face::new(false, Some(vec![255])).await;
    let land = MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
        command: MavCmd::MAV_CMD_NAV_LAND,
        target_system: OWN,
        target_component: SWARM,
        ..Default::default()
    });
    let frame = |system_id: u32| {
        let mut raw = mavlink::MAVLinkV2MessageRaw::new();
        let header = mavlink::MavHeader {
            system_id,
            component_id: 190,
            sequence: 0,
        };
        raw.serialize_message(header, &land);
        raw.raw_bytes().to_vec()
    };
    assert_eq!(face.feed(&frame(255), false), "request", "the allowed GCS");
    let bad_before = face.task.counters.bad.load(Ordering::Relaxed);
    assert_eq!(face.feed(&frame(256 + 255), false), "bad");
    assert_eq!(
        face.task.counters.bad.load(Ordering::Relaxed),
        bad_before + 1
    );
    assert_eq!(face.feed(&frame(256 + 7), false), "bad");
}
