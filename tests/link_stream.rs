//! The link over byte streams: TCP as a client (`tcp://`, with a host name), TCP as a listener
//! (`tcpin:`) and a serial port (a pseudo-terminal pair opened here with `openpty`). Each test runs
//! a small fake vehicle written with rust-mavlink's stream reader and checks the handshake (our
//! HEARTBEAT, the vehicle's HEARTBEAT and telemetry in the snapshot), an acknowledged command and a
//! set-point round trip.

use std::time::Duration;

use mavlink::dialects::common::*;
use mavlink::{AsyncMavlinkReader, MAVLinkV2MessageRaw, MavHeader};
use swarmctl::config::Endpoint;
use swarmctl::link::{self, LinkHandle, LinkSettings, Px4Mode, RateSetpoint, VehicleTarget};
use tokio::io::{AsyncRead, AsyncWrite, AsyncWriteExt};
use tokio::net::{TcpListener, TcpStream};
use tokio::sync::{mpsc, watch};
use tokio::time::timeout;

const SYSID: u8 = 9;
const WAIT: Duration = Duration::from_secs(5);

fn encode(seq: u8, msg: &MavMessage) -> Vec<u8> {
    let mut raw = MAVLinkV2MessageRaw::new();
    let header = MavHeader {
        system_id: SYSID as u32,
        component_id: 1,
        sequence: seq,
    };
    raw.serialize_message(header, msg);
    raw.raw_bytes().to_vec()
}

fn heartbeat() -> MavMessage {
    MavMessage::HEARTBEAT(HEARTBEAT_DATA {
        custom_mode: Px4Mode::OFFBOARD.to_custom_mode(),
        mavtype: MavType::MAV_TYPE_QUADROTOR,
        autopilot: MavAutopilot::MAV_AUTOPILOT_PX4,
        base_mode: MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
        system_status: MavState::MAV_STATE_ACTIVE,
        mavlink_version: 3,
    })
}

fn position() -> MavMessage {
    MavMessage::LOCAL_POSITION_NED(LOCAL_POSITION_NED_DATA {
        time_boot_ms: 500,
        x: 1.0,
        y: 2.0,
        z: -3.0,
        ..Default::default()
    })
}

/// A fake vehicle on one stream: sends HEARTBEAT and LOCAL_POSITION_NED every 50 ms, answers
/// every COMMAND_LONG with ACCEPTED and reports every message it hears (with its header).
fn fake_vehicle<S>(stream: S) -> mpsc::UnboundedReceiver<(MavHeader, MavMessage)>
where
    S: AsyncRead + AsyncWrite + Send + 'static,
{
    let (rd, mut wr) = tokio::io::split(stream);
    let (tx, rx) = mpsc::unbounded_channel();
    let (ack_tx, mut ack_rx) = mpsc::unbounded_channel::<MavMessage>();
    tokio::spawn(async move {
        let mut reader = AsyncMavlinkReader::new(rd);
        loop {
            let Ok((h, msg)) = reader.read_any_message::<MavMessage>().await else {
                return;
            };
            if let MavMessage::COMMAND_LONG(c) = &msg {
                let _ = ack_tx.send(MavMessage::COMMAND_ACK(COMMAND_ACK_DATA {
                    command: c.command,
                    result: MavResult::MAV_RESULT_ACCEPTED,
                }));
            }
            if tx.send((h, msg)).is_err() {
                return;
            }
        }
    });
    tokio::spawn(async move {
        let mut tick = tokio::time::interval(Duration::from_millis(50));
        let mut seq = 0u8;
        loop {
            let msgs = tokio::select! {
                _ = tick.tick() => vec![heartbeat(), position()],
                a = ack_rx.recv() => match a { Some(a) => vec![a], None => return },
            };
            for m in msgs {
                seq = seq.wrapping_add(1);
                let bytes = encode(seq, &m);
                if wr.write_all(&bytes).await.is_err() || wr.flush().await.is_err() {
                    return;
                }
            }
        }
    });
    rx
}

fn open(endpoint: Endpoint) -> (LinkHandle, watch::Sender<bool>) {
    let (stop, stop_rx) = watch::channel(false);
    let settings = LinkSettings {
        heartbeat_period: Duration::from_millis(100),
        command_retry_interval: Duration::from_millis(100),
        ..LinkSettings::default()
    };
    let target = VehicleTarget {
        name: "s9".into(),
        sysid: SYSID,
        endpoint,
    };
    let link = link::spawn(target, settings, None, stop_rx).expect("link opens");
    (link, stop)
}

/// Wait for the first message from the link that `pick` accepts.
async fn heard<T>(
    rx: &mut mpsc::UnboundedReceiver<(MavHeader, MavMessage)>,
    mut pick: impl FnMut(&MavHeader, &MavMessage) -> Option<T>,
) -> T {
    timeout(WAIT, async {
        loop {
            let (h, m) = rx.recv().await.expect("the fake vehicle's stream ended");
            // A pty echoes until the link puts it in raw mode: skip the fake's own frames.
            if h.system_id == SYSID as u32 {
                continue;
            }
            if let Some(t) = pick(&h, &m) {
                return t;
            }
        }
    })
    .await
    .expect("the link never sent the expected message")
}

/// Handshake, telemetry, a command and a set-point, through whatever stream the fake sits on.
async fn round_trip(link: &LinkHandle, rx: &mut mpsc::UnboundedReceiver<(MavHeader, MavMessage)>) {
    let hb = heard(rx, |h, m| match m {
        MavMessage::HEARTBEAT(hb) => Some((h.system_id, hb.mavtype)),
        _ => None,
    })
    .await;
    assert_eq!(hb, (250, MavType::MAV_TYPE_GCS));
    let info = link.wait_heartbeat(WAIT).await.expect("vehicle heartbeat");
    assert!(info.offboard);
    let mut snaps = link.subscribe();
    let s = timeout(WAIT, snaps.wait_for(|s| s.position.is_some()))
        .await
        .expect("telemetry")
        .expect("link open");
    // NED (1, 2, -3) is ENU (2, 1, 3).
    let p = s.position.unwrap();
    assert!(
        (p - nalgebra::Vector3::new(2.0, 1.0, 3.0)).norm() < 1e-6,
        "{p}"
    );
    drop(s);
    link.arm().await.expect("arm acknowledged over the stream");
    let sp = RateSetpoint {
        rates_frd: [0.1, -0.2, 0.3],
        thrust: 0.625,
    };
    link.send_attitude_target(sp).unwrap();
    let got = heard(rx, |_, m| match m {
        MavMessage::SET_ATTITUDE_TARGET(a) => Some(a.clone()),
        _ => None,
    })
    .await;
    assert_eq!(got.target_system, SYSID);
    assert_eq!(got.thrust, 0.625);
    assert_eq!(
        [got.body_roll_rate, got.body_pitch_rate, got.body_yaw_rate],
        sp.rates_frd
    );
    let stats = link.stats();
    assert!(stats.setpoints >= 1 && stats.send_errors == 0, "{stats:?}");
}

#[tokio::test]
async fn tcp_client_with_a_host_name_flies_a_round_trip_and_reconnects() {
    let listener = TcpListener::bind("127.0.0.1:0").await.unwrap();
    let port = listener.local_addr().unwrap().port();
    let endpoint = Endpoint::parse(&format!("tcp://localhost:{port}")).unwrap();
    assert_eq!(endpoint.to_string(), format!("tcpout:127.0.0.1:{port}"));
    let (link, _stop) = open(endpoint);
    let (conn, _) = timeout(WAIT, listener.accept()).await.unwrap().unwrap();
    let mut rx = fake_vehicle(conn);
    round_trip(&link, &mut rx).await;

    // The vehicle drops the connection: the link connects again and set-points flow again.
    drop(rx);
    let (conn, _) = timeout(WAIT, listener.accept())
        .await
        .expect("the link reconnects")
        .unwrap();
    let mut rx = fake_vehicle(conn);
    let mut tries = 0;
    let got = loop {
        link.send_attitude_target(RateSetpoint {
            rates_frd: [0.0; 3],
            thrust: 0.25 + tries as f32 * 1e-3,
        })
        .unwrap();
        let r = timeout(Duration::from_millis(200), async {
            loop {
                if let Some((_, MavMessage::SET_ATTITUDE_TARGET(a))) = rx.recv().await {
                    return a;
                }
            }
        })
        .await;
        tries += 1;
        match r {
            Ok(a) => break a,
            Err(_) => assert!(tries < 50, "no set-point after the reconnection"),
        }
    };
    assert!(got.thrust >= 0.25);
}

#[tokio::test]
async fn tcp_listener_talks_to_the_vehicle_that_connects() {
    let (link, _stop) = open(Endpoint::parse("tcpin:127.0.0.1:0").unwrap());
    let addr = link.local_addr();
    assert_ne!(addr.port(), 0);
    let conn = TcpStream::connect(addr).await.unwrap();
    let mut rx = fake_vehicle(conn);
    round_trip(&link, &mut rx).await;
}

#[tokio::test]
async fn a_tcp_listener_on_a_busy_port_fails_naming_the_vehicle() {
    let busy = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
    let e = Endpoint::TcpIn(busy.local_addr().unwrap());
    let (stop, stop_rx) = watch::channel(false);
    let target = VehicleTarget {
        name: "s9".into(),
        sysid: SYSID,
        endpoint: e.clone(),
    };
    let err = link::spawn(target, LinkSettings::default(), None, stop_rx).unwrap_err();
    let m = err.to_string();
    assert!(
        m.contains("vehicle \"s9\" (sysid 9)") && m.contains(&e.to_string()),
        "{m}"
    );
    drop(stop);
}

/// A pseudo-terminal pair: the master end (the fake vehicle's side) and the path of the slave end
/// (the serial device the link opens).
#[cfg(unix)]
fn pty_pair() -> (std::fs::File, String) {
    use std::os::fd::FromRawFd;
    let (mut master, mut slave) = (0, 0);
    let mut name = [0 as libc::c_char; 128];
    // SAFETY: openpty writes two descriptors and a NUL-terminated name into the buffers given.
    let rc = unsafe {
        libc::openpty(
            &mut master,
            &mut slave,
            name.as_mut_ptr(),
            std::ptr::null(),
            std::ptr::null(),
        )
    };
    assert_eq!(rc, 0, "openpty: {}", std::io::Error::last_os_error());
    // SAFETY: `name` is NUL-terminated by openpty.
    let path = unsafe { std::ffi::CStr::from_ptr(name.as_ptr()) }
        .to_string_lossy()
        .into_owned();
    // SAFETY: both descriptors were just opened by openpty and are owned here only. The slave is
    // kept open for the test's life (leaked), so the master never reads EIO between the link's
    // opens; raw mode on it (no echo, no line editing) is set by the serial port opened on it.
    let master = unsafe { std::fs::File::from_raw_fd(master) };
    let _keep_slave_open =
        std::mem::ManuallyDrop::new(unsafe { std::fs::File::from_raw_fd(slave) });
    (master, path)
}

/// [`fake_vehicle`] on the pty master, with two plain threads (a blocking read on a pty cannot be
/// cancelled, so it must not sit in the runtime, whose shutdown would wait for it).
#[cfg(unix)]
fn fake_vehicle_on_pty(master: std::fs::File) -> mpsc::UnboundedReceiver<(MavHeader, MavMessage)> {
    use std::io::Write;
    let (tx, rx) = mpsc::unbounded_channel();
    let (ack_tx, ack_rx) = std::sync::mpsc::channel::<MavMessage>();
    let mut writer = master.try_clone().unwrap();
    std::thread::spawn(move || {
        let mut reader = mavlink::MavlinkReader::new(master);
        loop {
            let Ok((h, msg)) = reader.read_any_message::<MavMessage>() else {
                // A read error on the pty: stop with the test, else try again.
                if tx.is_closed() {
                    return;
                }
                std::thread::sleep(Duration::from_millis(5));
                continue;
            };
            if let MavMessage::COMMAND_LONG(c) = &msg {
                let _ = ack_tx.send(MavMessage::COMMAND_ACK(COMMAND_ACK_DATA {
                    command: c.command,
                    result: MavResult::MAV_RESULT_ACCEPTED,
                }));
            }
            if tx.send((h, msg)).is_err() {
                return;
            }
        }
    });
    std::thread::spawn(move || {
        let mut seq = 0u8;
        loop {
            let mut msgs = vec![heartbeat(), position()];
            msgs.extend(ack_rx.try_iter());
            for m in msgs {
                seq = seq.wrapping_add(1);
                if writer.write_all(&encode(seq, &m)).is_err() {
                    return;
                }
            }
            std::thread::sleep(Duration::from_millis(50));
        }
    });
    rx
}

#[cfg(unix)]
#[tokio::test]
async fn serial_port_through_a_pty_pair_flies_a_round_trip() {
    let (master, path) = pty_pair();
    let endpoint = Endpoint::parse(&format!("serial://{path}:57600")).unwrap();
    assert_eq!(
        endpoint,
        Endpoint::Serial {
            path: path.as_str().into(),
            baud: 57600
        }
    );
    let (link, _stop) = open(endpoint);
    let mut rx = fake_vehicle_on_pty(master);
    round_trip(&link, &mut rx).await;
}
