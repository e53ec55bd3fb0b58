//! Integration tests of `swarmctl::link` over real UDP on 127.0.0.1, against a small fake vehicle
//! written here with rust-mavlink (not swarm-sitl), so that a frame or sign error in the link cannot
//! hide behind a simulator that shares it.

use std::collections::VecDeque;
use std::net::SocketAddr;
use std::sync::{Arc, Mutex};
use std::time::Duration;

use mavlink::dialects::common::*;
use mavlink::{MAVLinkV2MessageRaw, MavHeader, MavlinkReader, MavlinkVersion};
use nalgebra::{UnitQuaternion, Vector3};
use rand::{RngCore, SeedableRng};
use swarmctl::config::Endpoint;
use swarmctl::link::{
    self, LinkError, LinkHandle, LinkSettings, Px4Mode, RateSetpoint, Tlog, VehicleTarget,
};
use tokio::net::UdpSocket;
use tokio::sync::{mpsc, watch};
use tokio::time::{timeout, Instant};

const SYSID: u8 = 7;
const WAIT: Duration = Duration::from_secs(3);

// ---------------------------------------------------------------------------------------------
// The fake vehicle
// ---------------------------------------------------------------------------------------------

/// How the fake answers one COMMAND_LONG: `None` = stay silent (lost packet).
type Answer = Option<MavResult>;

struct Policy {
    scripted: Vec<(MavCmd, VecDeque<Answer>)>,
    default: Answer,
}

struct FakeVehicle {
    sock: Arc<UdpSocket>,
    sysid: u8,
    peer: Arc<Mutex<Option<SocketAddr>>>,
    policy: Arc<Mutex<Policy>>,
    rx: mpsc::UnboundedReceiver<(MavHeader, MavMessage)>,
    seq: Mutex<u8>,
}

fn encode(sysid: u8, compid: u8, seq: u8, msg: &MavMessage) -> Vec<u8> {
    let mut raw = MAVLinkV2MessageRaw::new();
    raw.serialize_message(
        MavHeader {
            system_id: sysid as u32,
            component_id: compid,
            sequence: seq,
        },
        msg,
    );
    raw.raw_bytes().to_vec()
}

impl FakeVehicle {
    async fn bind(sysid: u8) -> FakeVehicle {
        let sock = Arc::new(UdpSocket::bind("127.0.0.1:0").await.unwrap());
        let peer = Arc::new(Mutex::new(None));
        let policy = Arc::new(Mutex::new(Policy {
            scripted: vec![],
            default: Some(MavResult::MAV_RESULT_ACCEPTED),
        }));
        let (tx, rx) = mpsc::unbounded_channel();
        {
            let (sock, peer, policy) = (sock.clone(), peer.clone(), policy.clone());
            tokio::spawn(async move {
                let mut buf = vec![0u8; 65536];
                let mut seq = 0u8;
                loop {
                    let Ok((n, from)) = sock.recv_from(&mut buf).await else {
                        return;
                    };
                    *peer.lock().unwrap() = Some(from);
                    let mut reader = MavlinkReader::new(&buf[..n]);
                    while let Ok((h, msg)) = reader.read_message::<MavMessage>(MavlinkVersion::V2) {
                        if let MavMessage::COMMAND_LONG(c) = &msg {
                            let answer = {
                                let mut p = policy.lock().unwrap();
                                let default = p.default;
                                p.scripted
                                    .iter_mut()
                                    .find(|(cmd, q)| *cmd == c.command && !q.is_empty())
                                    .and_then(|(_, q)| q.pop_front())
                                    .unwrap_or(default)
                            };
                            if let (Some(result), true) = (answer, c.target_system == sysid) {
                                let ack = MavMessage::COMMAND_ACK(COMMAND_ACK_DATA {
                                    command: c.command,
                                    result,
                                });
                                seq = seq.wrapping_add(1);
                                let _ = sock.send_to(&encode(sysid, 1, seq, &ack), from).await;
                            }
                        }
                        if tx.send((h, msg)).is_err() {
                            return;
                        }
                    }
                }
            });
        }
        FakeVehicle {
            sock,
            sysid,
            peer,
            policy,
            rx,
            seq: Mutex::new(100),
        }
    }

    fn addr(&self) -> SocketAddr {
        self.sock.local_addr().unwrap()
    }

    fn script(&self, cmd: MavCmd, answers: &[Answer]) {
        self.policy
            .lock()
            .unwrap()
            .scripted
            .push((cmd, answers.iter().copied().collect()));
    }

    fn set_default(&self, answer: Answer) {
        self.policy.lock().unwrap().default = answer;
    }

    async fn wait_peer(&self) -> SocketAddr {
        let t0 = Instant::now();
        loop {
            if let Some(p) = *self.peer.lock().unwrap() {
                return p;
            }
            assert!(
                t0.elapsed() < WAIT,
                "the link never spoke to the fake vehicle"
            );
            tokio::time::sleep(Duration::from_millis(5)).await;
        }
    }

    async fn send_raw_to(&self, to: SocketAddr, bytes: &[u8]) {
        self.sock.send_to(bytes, to).await.unwrap();
    }

    fn frame_from(&self, sysid: u8, msg: &MavMessage) -> Vec<u8> {
        let mut s = self.seq.lock().unwrap();
        *s = s.wrapping_add(1);
        encode(sysid, 1, *s, msg)
    }

    async fn send_to(&self, to: SocketAddr, msg: &MavMessage) {
        let f = self.frame_from(self.sysid, msg);
        self.send_raw_to(to, &f).await;
    }

    async fn send(&self, msg: &MavMessage) {
        let to = self.wait_peer().await;
        self.send_to(to, msg).await;
    }

    /// Next received message satisfying `pred` (others are discarded).
    async fn recv_where<T>(
        &mut self,
        mut pred: impl FnMut(&MavHeader, &MavMessage) -> Option<T>,
    ) -> T {
        let deadline = Instant::now() + WAIT;
        loop {
            let got = tokio::time::timeout_at(deadline, self.rx.recv())
                .await
                .expect("fake vehicle: expected message did not arrive")
                .expect("fake vehicle receiver ended");
            if let Some(t) = pred(&got.0, &got.1) {
                return t;
            }
        }
    }

    async fn next_command(&mut self) -> COMMAND_LONG_DATA {
        self.recv_where(|_, m| match m {
            MavMessage::COMMAND_LONG(c) => Some(c.clone()),
            _ => None,
        })
        .await
    }

    /// Drain what has arrived so far (after a short quiet period) and return the COMMAND_LONGs.
    async fn drain_commands(&mut self, quiet: Duration) -> Vec<COMMAND_LONG_DATA> {
        let mut out = vec![];
        while let Ok(Some((_, m))) = timeout(quiet, self.rx.recv()).await {
            if let MavMessage::COMMAND_LONG(c) = m {
                out.push(c);
            }
        }
        out
    }
}

fn heartbeat(custom_mode: u32, armed: bool) -> MavMessage {
    let mut base = MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED;
    if armed {
        base |= MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED;
    }
    MavMessage::HEARTBEAT(HEARTBEAT_DATA {
        custom_mode,
        mavtype: MavType::MAV_TYPE_QUADROTOR,
        autopilot: MavAutopilot::MAV_AUTOPILOT_PX4,
        base_mode: base,
        system_status: MavState::MAV_STATE_ACTIVE,
        mavlink_version: 3,
    })
}

fn local_position(t: u32, p: [f32; 3], v: [f32; 3]) -> MavMessage {
    MavMessage::LOCAL_POSITION_NED(LOCAL_POSITION_NED_DATA {
        time_boot_ms: t,
        x: p[0],
        y: p[1],
        z: p[2],
        vx: v[0],
        vy: v[1],
        vz: v[2],
    })
}

fn attitude(t: u32, q: &UnitQuaternion<f64>, rates: [f32; 3]) -> MavMessage {
    MavMessage::ATTITUDE_QUATERNION(ATTITUDE_QUATERNION_DATA {
        time_boot_ms: t,
        q1: q.w as f32,
        q2: q.i as f32,
        q3: q.j as f32,
        q4: q.k as f32,
        rollspeed: rates[0],
        pitchspeed: rates[1],
        yawspeed: rates[2],
    })
}

// ---------------------------------------------------------------------------------------------
// Link helpers
// ---------------------------------------------------------------------------------------------

fn fast_settings() -> LinkSettings {
    LinkSettings {
        command_attempts: 3,
        command_retry_interval: Duration::from_millis(80),
        arm_backoff: Duration::from_millis(20),
        arm_backoff_max: Duration::from_millis(40),
        ..LinkSettings::default()
    }
}

struct Rig {
    link: LinkHandle,
    stop: watch::Sender<bool>,
}

fn open(
    name: &str,
    sysid: u8,
    endpoint: Endpoint,
    settings: LinkSettings,
    tlog: Option<Tlog>,
) -> Rig {
    let (stop, stop_rx) = watch::channel(false);
    let link = link::spawn(
        VehicleTarget {
            name: name.into(),
            sysid,
            endpoint,
        },
        settings,
        tlog,
        stop_rx,
    )
    .expect("link opens");
    Rig { link, stop }
}

async fn rig_with_fake(settings: LinkSettings) -> (Rig, FakeVehicle) {
    let fake = FakeVehicle::bind(SYSID).await;
    let rig = open("x7", SYSID, Endpoint::UdpOut(fake.addr()), settings, None);
    fake.wait_peer().await;
    (rig, fake)
}

async fn wait_snapshot(
    link: &LinkHandle,
    mut pred: impl FnMut(&link::Snapshot) -> bool,
) -> link::Snapshot {
    let mut rx = link.subscribe();
    let s = timeout(WAIT, rx.wait_for(|s| pred(s)))
        .await
        .expect("snapshot condition not reached")
        .expect("link closed");
    *s
}

fn close(a: f64, b: f64) -> bool {
    (a - b).abs() < 1e-6
}

// ---------------------------------------------------------------------------------------------
// Telemetry
// ---------------------------------------------------------------------------------------------

#[tokio::test]
async fn telemetry_is_converted_to_enu_flu() {
    let (rig, fake) = rig_with_fake(fast_settings()).await;
    // NED/FRD: nose east (yaw +90°) and rolled right wing down by 0.3 rad.
    let q_ned = UnitQuaternion::from_euler_angles(0.3, 0.0, std::f64::consts::FRAC_PI_2);
    fake.send(&heartbeat(Px4Mode::OFFBOARD.to_custom_mode(), true))
        .await;
    fake.send(&local_position(1234, [1.0, 2.0, -3.0], [4.0, 5.0, -6.0]))
        .await;
    fake.send(&attitude(1240, &q_ned, [0.1, 0.2, 0.3])).await;
    fake.send(&MavMessage::EXTENDED_SYS_STATE(EXTENDED_SYS_STATE_DATA {
        vtol_state: MavVtolState::MAV_VTOL_STATE_UNDEFINED,
        landed_state: MavLandedState::MAV_LANDED_STATE_IN_AIR,
    }))
    .await;
    let s = wait_snapshot(&rig.link, |s| {
        s.position.is_some()
            && s.attitude.is_some()
            && s.landed_state.is_some()
            && s.heartbeat.is_some()
    })
    .await;

    let p = s.position.unwrap();
    assert!(
        (p - Vector3::new(2.0, 1.0, 3.0)).norm() < 1e-6,
        "ENU position {p:?}"
    );
    let v = s.velocity.unwrap();
    assert!(
        (v - Vector3::new(5.0, 4.0, 6.0)).norm() < 1e-6,
        "ENU velocity {v:?}"
    );
    // Nose east is ENU yaw 0, so the FLU→ENU attitude is a pure +0.3 rad roll about x
    // (right wing down = left wing up: FLU +y tilts up).
    let q = s.attitude.unwrap();
    let expected = UnitQuaternion::from_axis_angle(&Vector3::x_axis(), 0.3);
    assert!(q.angle_to(&expected) < 1e-5, "attitude {q:?}");
    let nose = q * Vector3::x();
    assert!(
        (nose - Vector3::x()).norm() < 1e-5,
        "nose points east: {nose:?}"
    );
    let left = q * Vector3::y();
    assert!(left.z > 0.25, "left wing up: {left:?}");
    let w = s.rates_flu.unwrap();
    assert!(
        close(w.x, 0.1f32 as f64) && close(w.y, -(0.2f32 as f64)) && close(w.z, -(0.3f32 as f64)),
        "FLU rates {w:?}"
    );
    assert_eq!(s.position_time_boot_ms, 1234);
    assert_eq!(s.attitude_time_boot_ms, 1240);
    assert_eq!(s.time_boot_ms, 1240);
    assert!(s.attitude_received >= s.position_age_ref);
    assert_eq!(
        s.landed_state,
        Some(MavLandedState::MAV_LANDED_STATE_IN_AIR)
    );
    let hb = s.heartbeat.unwrap();
    assert!(hb.armed && hb.offboard);
    assert_eq!((hb.px4_main_mode, hb.px4_sub_mode), (6, 0));
    assert_eq!(s.packets, 4);
    assert_eq!(s.bad_packets, 0);

    // A later heartbeat: AUTO.LOITER, disarmed.
    fake.send(&heartbeat(Px4Mode::HOLD.to_custom_mode(), false))
        .await;
    let s = wait_snapshot(&rig.link, |s| s.heartbeat.is_some_and(|h| !h.armed)).await;
    let hb = s.heartbeat.unwrap();
    assert!(!hb.offboard);
    assert_eq!(hb.px4_mode(), Px4Mode::HOLD);
    assert_eq!((hb.px4_main_mode, hb.px4_sub_mode), (4, 3));
    drop(rig.stop);
}

#[tokio::test]
async fn other_system_ids_are_ignored() {
    let (rig, fake) = rig_with_fake(fast_settings()).await;
    let to = fake.wait_peer().await;
    let stray = fake.frame_from(99, &local_position(1, [9.0, 9.0, 9.0], [0.0; 3]));
    fake.send_raw_to(to, &stray).await;
    fake.send(&heartbeat(0, false)).await;
    let s = wait_snapshot(&rig.link, |s| s.heartbeat.is_some()).await;
    assert!(
        s.position.is_none(),
        "a frame from sysid 99 must not update vehicle 7"
    );
    assert_eq!(s.ignored_packets, 1);
    assert_eq!(s.packets, 1);
}

#[tokio::test]
async fn bad_bytes_are_counted_and_ignored() {
    let (rig, fake) = rig_with_fake(fast_settings()).await;
    let to = fake.wait_peer().await;
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(5);
    // 1: random bytes.
    let mut junk = vec![0u8; 200];
    rng.fill_bytes(&mut junk);
    fake.send_raw_to(to, &junk).await;
    // 2: a heartbeat with a corrupted CRC.
    let mut bad_crc = fake.frame_from(SYSID, &heartbeat(0, true));
    let n = bad_crc.len();
    bad_crc[n - 2] ^= 0x55;
    fake.send_raw_to(to, &bad_crc).await;
    // 3: a truncated frame.
    let good = fake.frame_from(SYSID, &heartbeat(0, true));
    fake.send_raw_to(to, &good[..good.len() - 4]).await;
    // 4: an oversized datagram: a frame header claiming 255 bytes then 2000 bytes of junk.
    let mut big = vec![0xfd, 0xff, 0, 0, 1, SYSID, 1, 0, 0, 0];
    big.resize(2000, 0xab);
    fake.send_raw_to(to, &big).await;
    // 5: a valid frame with a NaN position.
    fake.send(&local_position(5, [f32::NAN, 0.0, 0.0], [0.0; 3]))
        .await;
    // Then a good heartbeat: still decoded.
    fake.send(&heartbeat(Px4Mode::POSCTL.to_custom_mode(), false))
        .await;
    let s = wait_snapshot(&rig.link, |s| s.heartbeat.is_some()).await;
    assert_eq!(s.bad_packets, 5);
    assert_eq!(s.packets, 2);
    assert!(s.position.is_none());
    assert_eq!(s.heartbeat.unwrap().px4_mode(), Px4Mode::POSCTL);
    assert!(!rig.link.is_closed());
}

#[tokio::test]
async fn link_loss_follows_the_last_packet() {
    let settings = LinkSettings {
        link_loss_timeout: Duration::from_millis(400),
        ..fast_settings()
    };
    let (rig, fake) = rig_with_fake(settings).await;
    fake.send(&heartbeat(0, false)).await;
    let s = wait_snapshot(&rig.link, |s| s.last_heard.is_some()).await;
    let t = s.last_heard.unwrap();
    assert!(!rig.link.is_lost(t + Duration::from_millis(399)));
    assert!(rig.link.is_lost(t + Duration::from_millis(401)));
    assert!(rig.link.heartbeat_alive(t + Duration::from_secs(2)));
    assert!(!rig.link.heartbeat_alive(t + Duration::from_secs(4)));
}

// ---------------------------------------------------------------------------------------------
// Setpoints and our heartbeat
// ---------------------------------------------------------------------------------------------

fn attitude_target(h: &MavHeader, m: &MavMessage) -> Option<(MavHeader, SET_ATTITUDE_TARGET_DATA)> {
    match m {
        MavMessage::SET_ATTITUDE_TARGET(a) => Some((*h, a.clone())),
        _ => None,
    }
}

#[tokio::test]
async fn set_attitude_target_fields_are_exact() {
    let (rig, mut fake) = rig_with_fake(fast_settings()).await;
    rig.link
        .send_attitude_target(RateSetpoint {
            rates_frd: [0.1, -0.2, 0.3],
            thrust: 0.55,
        })
        .unwrap();
    let (h, a) = fake.recv_where(attitude_target).await;
    assert_eq!((h.system_id, h.component_id), (250, 190));
    assert_eq!((a.target_system, a.target_component), (SYSID, 1));
    assert_eq!(
        a.type_mask.bits(),
        128,
        "attitude ignored, rates and thrust used"
    );
    assert_eq!(
        [a.body_roll_rate, a.body_pitch_rate, a.body_yaw_rate],
        [0.1, -0.2, 0.3]
    );
    assert_eq!(a.thrust, 0.55);
    let t_first = a.time_boot_ms;
    assert!(t_first < 60_000);

    rig.link
        .send_attitude_target(RateSetpoint {
            rates_frd: [0.0; 3],
            thrust: 1.7,
        })
        .unwrap();
    let (_, a) = fake.recv_where(attitude_target).await;
    assert_eq!(a.thrust, 1.0, "thrust clamps to 1");
    assert!(a.time_boot_ms >= t_first);

    // Non-finite values are refused before anything leaves.
    let err = rig
        .link
        .send_attitude_target(RateSetpoint {
            rates_frd: [f32::NAN, 0.0, 0.0],
            thrust: 0.5,
        })
        .unwrap_err();
    assert!(matches!(err, LinkError::InvalidSetpoint { .. }), "{err}");
    assert!(err.to_string().contains("\"x7\""), "{err}");
    assert!(rig
        .link
        .send_attitude_target(RateSetpoint {
            rates_frd: [0.0; 3],
            thrust: f32::INFINITY
        })
        .is_err());
    rig.link
        .send_attitude_target(RateSetpoint {
            rates_frd: [0.0; 3],
            thrust: -0.2,
        })
        .unwrap();
    let (_, a) = fake.recv_where(attitude_target).await;
    assert_eq!(
        a.thrust, 0.0,
        "the next frame is the valid one, clamped to 0"
    );
    assert_eq!(a.body_roll_rate, 0.0);
    assert!(rig.link.stats().setpoints >= 3);
}

#[tokio::test]
async fn setpoints_latest_wins_without_blocking() {
    let (rig, mut fake) = rig_with_fake(fast_settings()).await;
    let n = 2000;
    for i in 1..=n {
        rig.link
            .send_attitude_target(RateSetpoint {
                rates_frd: [0.0; 3],
                thrust: i as f32 / n as f32,
            })
            .unwrap();
    }
    let mut received = 0;
    let mut last = 0.0f32;
    while last != 1.0 {
        let (_, a) = fake.recv_where(attitude_target).await;
        assert!(
            a.thrust > last,
            "setpoints arrive in order, never an older one after a newer"
        );
        last = a.thrust;
        received += 1;
    }
    assert!(received <= n);
    let sent = rig.link.stats().setpoints;
    assert!(sent >= 1 && sent <= n as u64, "{sent}");
}

#[tokio::test]
async fn link_sends_a_gcs_heartbeat() {
    let (_rig, mut fake) = rig_with_fake(fast_settings()).await;
    let (h, hb) = fake
        .recv_where(|h, m| match m {
            MavMessage::HEARTBEAT(hb) => Some((*h, hb.clone())),
            _ => None,
        })
        .await;
    assert_eq!((h.system_id, h.component_id), (250, 190));
    assert_eq!(hb.mavtype, MavType::MAV_TYPE_GCS);
    assert_eq!(hb.autopilot, MavAutopilot::MAV_AUTOPILOT_INVALID);
}

// ---------------------------------------------------------------------------------------------
// Commands
// ---------------------------------------------------------------------------------------------

#[tokio::test]
async fn lost_commands_are_retransmitted_with_confirmation() {
    let (rig, mut fake) = rig_with_fake(fast_settings()).await;
    fake.script(
        MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
        &[None, None, Some(MavResult::MAV_RESULT_ACCEPTED)],
    );
    rig.link
        .arm()
        .await
        .expect("armed after two lost transmissions");
    let cmds = fake.drain_commands(Duration::from_millis(200)).await;
    assert_eq!(cmds.len(), 3, "{cmds:?}");
    for (i, c) in cmds.iter().enumerate() {
        assert_eq!(c.command, MavCmd::MAV_CMD_COMPONENT_ARM_DISARM);
        assert_eq!(c.confirmation, i as u8);
        assert_eq!((c.target_system, c.target_component), (SYSID, 1));
        assert_eq!(c.param1, 1.0);
    }
}

/// PX4 answers OFFBOARD with TEMPORARILY_REJECTED until it has seen a second of setpoints; a
/// loaded host can make it say so once or twice, so the request is retried like arming.
#[tokio::test]
async fn offboard_retries_temporarily_rejected_then_accepts() {
    let (rig, mut fake) = rig_with_fake(fast_settings()).await;
    let tr = Some(MavResult::MAV_RESULT_TEMPORARILY_REJECTED);
    fake.script(
        MavCmd::MAV_CMD_DO_SET_MODE,
        &[tr, tr, Some(MavResult::MAV_RESULT_ACCEPTED)],
    );
    rig.link
        .set_mode(Px4Mode::OFFBOARD)
        .await
        .expect("OFFBOARD on the third attempt");
    let cmds = fake.drain_commands(Duration::from_millis(200)).await;
    assert_eq!(cmds.len(), 3);
    assert!(cmds
        .iter()
        .all(|c| c.command == MavCmd::MAV_CMD_DO_SET_MODE && c.confirmation == 0));
    // Another mode is not retried: its refusal is final.
    fake.script(MavCmd::MAV_CMD_DO_SET_MODE, &[tr]);
    let err = rig.link.set_mode(Px4Mode::POSCTL).await.unwrap_err();
    assert!(err.to_string().contains("after 1 attempt(s)"), "{err}");
}

#[tokio::test]
async fn arm_retries_temporarily_rejected_then_accepts() {
    let (rig, mut fake) = rig_with_fake(fast_settings()).await;
    let tr = Some(MavResult::MAV_RESULT_TEMPORARILY_REJECTED);
    fake.script(
        MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
        &[tr, tr, Some(MavResult::MAV_RESULT_ACCEPTED)],
    );
    rig.link.arm().await.expect("armed on the third attempt");
    let cmds = fake.drain_commands(Duration::from_millis(200)).await;
    assert_eq!(cmds.len(), 3);
    // Each attempt is a new command (confirmation 0), not a retransmission.
    assert!(cmds.iter().all(|c| c.confirmation == 0 && c.param1 == 1.0));
}

#[tokio::test]
async fn arm_gives_up_after_repeated_temporary_rejections() {
    let settings = LinkSettings {
        arm_attempts: 3,
        ..fast_settings()
    };
    let (rig, mut fake) = rig_with_fake(settings).await;
    fake.set_default(Some(MavResult::MAV_RESULT_TEMPORARILY_REJECTED));
    let err = rig.link.arm().await.unwrap_err();
    match &err {
        LinkError::CommandRejected {
            result, attempts, ..
        } => {
            assert_eq!(*result, MavResult::MAV_RESULT_TEMPORARILY_REJECTED);
            assert_eq!(*attempts, 3);
        }
        other => panic!("unexpected {other}"),
    }
    assert!(err.to_string().contains("giving up"), "{err}");
    assert_eq!(
        fake.drain_commands(Duration::from_millis(200)).await.len(),
        3
    );
}

#[tokio::test]
async fn arm_denied_is_a_clear_error_without_retry() {
    let (rig, mut fake) = rig_with_fake(fast_settings()).await;
    fake.script(
        MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
        &[Some(MavResult::MAV_RESULT_DENIED)],
    );
    let err = rig.link.arm().await.unwrap_err();
    let msg = err.to_string();
    assert!(
        matches!(
            err,
            LinkError::CommandRejected {
                result: MavResult::MAV_RESULT_DENIED,
                ..
            }
        ),
        "{msg}"
    );
    assert!(msg.contains("denied"), "{msg}");
    assert!(msg.contains("\"x7\"") && msg.contains("sysid 7"), "{msg}");
    assert!(msg.contains(&format!("udpout:{}", fake.addr())), "{msg}");
    assert_eq!(
        fake.drain_commands(Duration::from_millis(300)).await.len(),
        1,
        "no retry after DENIED"
    );
}

#[tokio::test]
async fn unanswered_command_times_out_naming_the_vehicle() {
    let (rig, mut fake) = rig_with_fake(fast_settings()).await;
    fake.set_default(None);
    let t0 = Instant::now();
    let err = rig.link.set_mode(Px4Mode::OFFBOARD).await.unwrap_err();
    let msg = err.to_string();
    match &err {
        LinkError::CommandTimeout {
            command, attempts, ..
        } => {
            assert_eq!(*command, MavCmd::MAV_CMD_DO_SET_MODE);
            assert_eq!(*attempts, 3);
        }
        other => panic!("unexpected {other}"),
    }
    assert!(t0.elapsed() >= Duration::from_millis(3 * 80));
    assert!(
        msg.contains("\"x7\"") && msg.contains(&format!("udpout:{}", fake.addr())),
        "{msg}"
    );
    let cmds = fake.drain_commands(Duration::from_millis(200)).await;
    let conf: Vec<u8> = cmds.iter().map(|c| c.confirmation).collect();
    assert_eq!(conf, vec![0, 1, 2]);
}

#[tokio::test]
async fn px4_helpers_encode_their_parameters() {
    let (rig, mut fake) = rig_with_fake(fast_settings()).await;
    let l = &rig.link;

    l.set_px4_mode(6, 0).await.unwrap();
    let c = fake.next_command().await;
    assert_eq!(c.command, MavCmd::MAV_CMD_DO_SET_MODE);
    assert_eq!([c.param1, c.param2, c.param3], [1.0, 6.0, 0.0]);

    l.set_mode(Px4Mode::HOLD).await.unwrap();
    let c = fake.next_command().await;
    assert_eq!([c.param1, c.param2, c.param3], [1.0, 4.0, 3.0]);

    l.set_mode(Px4Mode::LAND).await.unwrap();
    let c = fake.next_command().await;
    assert_eq!([c.param2, c.param3], [4.0, 6.0]);

    l.disarm(true).await.unwrap();
    let c = fake.next_command().await;
    assert_eq!(c.command, MavCmd::MAV_CMD_COMPONENT_ARM_DISARM);
    assert_eq!([c.param1, c.param2], [0.0, 21196.0]);

    l.disarm(false).await.unwrap();
    let c = fake.next_command().await;
    assert_eq!([c.param1, c.param2], [0.0, 0.0]);

    l.land().await.unwrap();
    let c = fake.next_command().await;
    assert_eq!(c.command, MavCmd::MAV_CMD_NAV_LAND);
    assert!(c.param4.is_nan());

    l.request_message_interval(32, 100.0).await.unwrap();
    let c = fake.next_command().await;
    assert_eq!(c.command, MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL);
    assert_eq!([c.param1, c.param2], [32.0, 10_000.0]);
    assert!(l.request_message_interval(32, -1.0).await.is_err());

    l.request_telemetry().await.unwrap();
    let mut got = vec![];
    for _ in 0..3 {
        let c = fake.next_command().await;
        got.push((c.param1 as u32, c.param2));
    }
    got.sort_by_key(|g| g.0);
    assert_eq!(got, vec![(31, 10_000.0), (32, 10_000.0), (245, 500_000.0)]);

    // A refused mode change is an error carrying the result.
    fake.script(
        MavCmd::MAV_CMD_DO_SET_MODE,
        &[Some(MavResult::MAV_RESULT_DENIED)],
    );
    let err = l.set_mode(Px4Mode::OFFBOARD).await.unwrap_err();
    assert!(err.to_string().contains("OFFBOARD refused"), "{err}");
    // The generic call returns whatever the vehicle answered.
    fake.script(
        MavCmd::MAV_CMD_DO_SET_MODE,
        &[Some(MavResult::MAV_RESULT_UNSUPPORTED)],
    );
    let r = l
        .command_long(
            MavCmd::MAV_CMD_DO_SET_MODE,
            [1.0, 6.0, 0.0, 0.0, 0.0, 0.0, 0.0],
        )
        .await;
    assert_eq!(r.unwrap(), MavResult::MAV_RESULT_UNSUPPORTED);
}

#[tokio::test]
async fn no_heartbeat_times_out_naming_vehicle_and_endpoint() {
    // A socket that never answers.
    let silent = UdpSocket::bind("127.0.0.1:0").await.unwrap();
    let endpoint = Endpoint::UdpOut(silent.local_addr().unwrap());
    let rig = open("ghost", 42, endpoint.clone(), fast_settings(), None);
    let err = rig
        .link
        .wait_heartbeat(Duration::from_millis(300))
        .await
        .unwrap_err();
    let msg = err.to_string();
    assert!(matches!(err, LinkError::NoHeartbeat { .. }), "{msg}");
    assert!(
        msg.contains("\"ghost\"") && msg.contains("sysid 42"),
        "{msg}"
    );
    assert!(msg.contains(&endpoint.to_string()), "{msg}");
    assert!(msg.contains("no HEARTBEAT"), "{msg}");
}

#[tokio::test]
async fn wait_heartbeat_returns_the_vehicle_state() {
    let (rig, fake) = rig_with_fake(fast_settings()).await;
    fake.send(&heartbeat(Px4Mode::TAKEOFF.to_custom_mode(), true))
        .await;
    let hb = rig.link.wait_heartbeat(WAIT).await.unwrap();
    assert_eq!(hb.px4_mode(), Px4Mode::TAKEOFF);
    assert!(hb.armed);
    assert_eq!(hb.autopilot, MavAutopilot::MAV_AUTOPILOT_PX4);
}

#[tokio::test]
async fn a_dead_link_does_not_block_another() {
    let silent = UdpSocket::bind("127.0.0.1:0").await.unwrap();
    let dead = open(
        "dead",
        9,
        Endpoint::UdpOut(silent.local_addr().unwrap()),
        LinkSettings::default(), // 6 × 250 ms before it gives up
        None,
    );
    let (alive, mut fake) = rig_with_fake(fast_settings()).await;
    let dead_link = dead.link.clone();
    let pending = tokio::spawn(async move { dead_link.arm().await });
    tokio::time::sleep(Duration::from_millis(20)).await;
    // The dead link's command is pending; its setpoints and the live link proceed.
    dead.link
        .send_attitude_target(RateSetpoint {
            rates_frd: [0.0; 3],
            thrust: 0.5,
        })
        .unwrap();
    alive.link.arm().await.unwrap();
    alive
        .link
        .send_attitude_target(RateSetpoint {
            rates_frd: [0.0; 3],
            thrust: 0.4,
        })
        .unwrap();
    let (_, a) = fake.recv_where(attitude_target).await;
    assert_eq!(a.thrust, 0.4);
    assert!(
        !pending.is_finished(),
        "the dead link's arm is still retrying"
    );
    let err = pending.await.unwrap().unwrap_err();
    assert!(
        matches!(err, LinkError::CommandTimeout { attempts: 6, .. }),
        "{err}"
    );
    assert!(err.to_string().contains("\"dead\""));
}

// ---------------------------------------------------------------------------------------------
// udpin
// ---------------------------------------------------------------------------------------------

#[tokio::test]
async fn udpin_replies_to_the_vehicle_that_spoke() {
    let rig = open(
        "in1",
        SYSID,
        Endpoint::UdpIn("127.0.0.1:0".parse().unwrap()),
        fast_settings(),
        None,
    );
    let listen = rig.link.local_addr();
    assert_ne!(listen.port(), 0);
    assert!(rig.link.peer().is_none());
    // Before the vehicle speaks, sends are dropped and counted.
    rig.link
        .send_attitude_target(RateSetpoint {
            rates_frd: [0.0; 3],
            thrust: 0.3,
        })
        .unwrap();
    let t0 = Instant::now();
    while rig.link.stats().no_peer == 0 {
        assert!(t0.elapsed() < WAIT);
        tokio::time::sleep(Duration::from_millis(5)).await;
    }

    let mut fake = FakeVehicle::bind(SYSID).await;
    fake.send_to(listen, &heartbeat(Px4Mode::HOLD.to_custom_mode(), false))
        .await;
    let hb = rig.link.wait_heartbeat(WAIT).await.unwrap();
    assert_eq!(hb.px4_mode(), Px4Mode::HOLD);
    assert_eq!(rig.link.peer(), Some(fake.addr()));

    rig.link
        .send_attitude_target(RateSetpoint {
            rates_frd: [0.0, 0.0, -0.1],
            thrust: 0.6,
        })
        .unwrap();
    let (_, a) = fake.recv_where(attitude_target).await;
    assert_eq!((a.thrust, a.body_yaw_rate), (0.6, -0.1));
    rig.link.arm().await.unwrap();
    assert_eq!(
        fake.next_command().await.command,
        MavCmd::MAV_CMD_COMPONENT_ARM_DISARM
    );
}

// ---------------------------------------------------------------------------------------------
// Shutdown and tlog
// ---------------------------------------------------------------------------------------------

#[tokio::test]
async fn shutdown_stops_the_link() {
    let (rig, _fake) = rig_with_fake(fast_settings()).await;
    rig.stop.send(true).unwrap();
    timeout(WAIT, rig.link.join())
        .await
        .expect("tasks stop on shutdown");
    assert!(rig.link.is_closed());
    let err = rig
        .link
        .send_attitude_target(RateSetpoint {
            rates_frd: [0.0; 3],
            thrust: 0.5,
        })
        .unwrap_err();
    assert!(matches!(err, LinkError::Closed { .. }));
    let err = rig.link.arm().await.unwrap_err();
    assert!(matches!(err, LinkError::Closed { .. }), "{err}");
}

#[tokio::test]
async fn tlog_records_both_directions_and_parses_back() {
    let path = std::path::Path::new(env!("CARGO_TARGET_TMPDIR")).join("link_udp_test.tlog");
    let tlog = Tlog::create(&path).unwrap();
    let t_start = link::tlog::now_us();
    let fake = FakeVehicle::bind(SYSID).await;
    let rig = open(
        "x7",
        SYSID,
        Endpoint::UdpOut(fake.addr()),
        fast_settings(),
        Some(tlog.clone()),
    );
    fake.wait_peer().await;
    fake.send(&heartbeat(Px4Mode::OFFBOARD.to_custom_mode(), true))
        .await;
    fake.send(&local_position(77, [1.0, 2.0, -3.0], [0.0; 3]))
        .await;
    wait_snapshot(&rig.link, |s| s.position.is_some()).await;
    rig.link
        .send_attitude_target(RateSetpoint {
            rates_frd: [0.25, 0.0, 0.0],
            thrust: 0.5,
        })
        .unwrap();
    rig.link.arm().await.unwrap();
    rig.stop.send(true).unwrap();
    rig.link.join().await;
    tlog.close().await.unwrap();
    let t_end = link::tlog::now_us();
    assert_eq!(tlog.dropped(), 0);

    let records = link::tlog::read_file(&path).unwrap();
    assert_eq!(records.len() as u64, tlog.recorded());
    assert!(records.iter().all(|r| r.t_us >= t_start && r.t_us <= t_end));
    assert!(records
        .iter()
        .all(|r| r.version == MavlinkVersion::V2 && r.frame[0] == 0xfd));
    let has = |sysid: u32, f: &dyn Fn(&MavMessage) -> bool| {
        records
            .iter()
            .any(|r| r.header.system_id == sysid && f(&r.message))
    };
    assert!(has(
        250,
        &|m| matches!(m, MavMessage::HEARTBEAT(h) if h.mavtype == MavType::MAV_TYPE_GCS)
    ));
    assert!(has(
        SYSID as u32,
        &|m| matches!(m, MavMessage::HEARTBEAT(h) if h.autopilot == MavAutopilot::MAV_AUTOPILOT_PX4)
    ));
    assert!(has(
        SYSID as u32,
        &|m| matches!(m, MavMessage::LOCAL_POSITION_NED(p) if p.time_boot_ms == 77)
    ));
    assert!(has(
        250,
        &|m| matches!(m, MavMessage::SET_ATTITUDE_TARGET(a) if a.body_roll_rate == 0.25)
    ));
    assert!(has(250, &|m| matches!(m, MavMessage::COMMAND_LONG(_))));
    assert!(has(SYSID as u32, &|m| matches!(
        m,
        MavMessage::COMMAND_ACK(_)
    )));

    // A corrupted file is reported, not misread.
    let mut bytes = std::fs::read(&path).unwrap();
    bytes[8 + 3] ^= 0xff; // inside the first frame
    assert!(link::tlog::parse(&bytes).is_err());

    // If pymavlink is installed, it must read the same number of messages.
    let py = std::process::Command::new("python3")
        .arg("-c")
        .arg(format!(
            "from pymavlink import mavutil\nm = mavutil.mavlink_connection({:?})\nn = 0\nwhile m.recv_match() is not None:\n    n += 1\nprint(n)",
            path.display().to_string()
        ))
        .output();
    if let Ok(out) = py {
        if out.status.success() {
            let n: usize = String::from_utf8_lossy(&out.stdout).trim().parse().unwrap();
            assert_eq!(n, records.len(), "pymavlink reads the tlog");
        } else {
            eprintln!("pymavlink not available, skipped its check");
        }
    }
}
