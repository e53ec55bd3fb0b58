//! A measurement, not a check (ignored by default): 100 links in one process, each fed
//! LOCAL_POSITION_NED + ATTITUDE_QUATERNION at 100 Hz by its own fake vehicle socket and sending
//! a setpoint per sample. Prints the process CPU time per second of wall time.
//!
//! Run: `cargo test --release --test link_scale -- --ignored --nocapture`

use std::time::Duration;

use mavlink::dialects::common::*;
use mavlink::{MAVLinkV2MessageRaw, MavHeader};
use swarmctl::config::Endpoint;
use swarmctl::link::{self, LinkSettings, RateSetpoint, VehicleTarget};
use tokio::net::UdpSocket;
use tokio::sync::watch;

fn frame(sysid: u8, seq: u8, msg: &MavMessage) -> Vec<u8> {
    let mut raw = MAVLinkV2MessageRaw::new();
    raw.serialize_message(
        MavHeader {
            system_id: sysid as u32,
            component_id: 1,
            sequence: seq,
        },
        msg,
    );
    raw.raw_bytes().to_vec()
}

fn cpu_seconds() -> f64 {
    let stat = std::fs::read_to_string("/proc/self/stat").unwrap_or_default();
    let after = stat.rsplit(')').next().unwrap_or("");
    let f: Vec<&str> = after.split_whitespace().collect();
    let ticks = |i: usize| f.get(i).and_then(|v| v.parse::<f64>().ok()).unwrap_or(0.0);
    // Fields 14 and 15 (utime, stime) are at 11 and 12 after the ')'.
    (ticks(11) + ticks(12)) / 100.0
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
#[ignore]
async fn hundred_links_at_100_hz() {
    let n = 100u8;
    let (_stop_tx, stop) = watch::channel(false);
    let mut links = vec![];
    let mut fakes = vec![];
    for i in 0..n {
        let fake = UdpSocket::bind("127.0.0.1:0").await.unwrap();
        let sysid = i + 1;
        let l = link::spawn(
            VehicleTarget {
                name: format!("v{sysid}"),
                sysid,
                endpoint: Endpoint::UdpIn("127.0.0.1:0".parse().unwrap()),
            },
            LinkSettings::default(),
            None,
            stop.clone(),
        )
        .unwrap();
        fakes.push((fake, l.local_addr(), sysid));
        links.push(l);
    }
    let t_run = Duration::from_secs(3);
    let senders: Vec<_> = fakes
        .into_iter()
        .map(|(sock, to, sysid)| {
            tokio::spawn(async move {
                let mut tick = tokio::time::interval(Duration::from_millis(10));
                let mut seq = 0u8;
                let t0 = tokio::time::Instant::now();
                while t0.elapsed() < t_run {
                    tick.tick().await;
                    let t = t0.elapsed().as_millis() as u32;
                    for m in [
                        MavMessage::LOCAL_POSITION_NED(LOCAL_POSITION_NED_DATA {
                            time_boot_ms: t,
                            ..Default::default()
                        }),
                        MavMessage::ATTITUDE_QUATERNION(ATTITUDE_QUATERNION_DATA {
                            time_boot_ms: t,
                            q1: 1.0,
                            ..Default::default()
                        }),
                    ] {
                        seq = seq.wrapping_add(1);
                        let _ = sock.send_to(&frame(sysid, seq, &m), to).await;
                    }
                }
            })
        })
        .collect();
    let loop_links = links.clone();
    let control = tokio::spawn(async move {
        let mut tick = tokio::time::interval(Duration::from_millis(10));
        let t0 = tokio::time::Instant::now();
        while t0.elapsed() < t_run {
            tick.tick().await;
            for l in &loop_links {
                let _ = l.snapshot();
                let _ = l.send_attitude_target(RateSetpoint {
                    rates_frd: [0.0; 3],
                    thrust: 0.5,
                });
            }
        }
    });
    let cpu0 = cpu_seconds();
    let wall0 = std::time::Instant::now();
    for s in senders {
        s.await.unwrap();
    }
    control.await.unwrap();
    let wall = wall0.elapsed().as_secs_f64();
    let cpu = cpu_seconds() - cpu0;
    let packets: u64 = links.iter().map(|l| l.snapshot().packets).sum();
    let bad: u64 = links.iter().map(|l| l.snapshot().bad_packets).sum();
    let setpoints: u64 = links.iter().map(|l| l.stats().setpoints).sum();
    println!(
        "100 links: {packets} packets in, {setpoints} setpoints out, {bad} bad, in {wall:.2} s wall, \
         {cpu:.2} s CPU ({:.0} % of one core, fake senders and control loop included)",
        100.0 * cpu / wall
    );
    assert!(packets > 0);
}
