//! Start-up that tolerates a lossy radio.
//!
//! Every bring-up step has its usual window (`[link] heartbeat_timeout_s` for the heartbeat and
//! the first state, the link's command retransmissions for an ACK). A vehicle that misses a
//! window while it is still sending valid frames from its system id (any message, not only a
//! HEARTBEAT, within the last `heartbeat_timeout_s`) is alive behind a lossy link: it is waited
//! for again, each extension logged at info level, up to `[link] startup_timeout_s` per step. A
//! vehicle that sends nothing valid fails at the first window, with an error naming it and its
//! endpoint. The same patience applies to the OFFBOARD and arm commands of the bring-up (OFFBOARD
//! is also tried again when temporarily rejected) and to NAV_LAND, whose loss would leave a
//! vehicle in the air.

use std::future::Future;
use std::time::Duration;

use nalgebra::Vector3;
use tokio::time::Instant;
use tracing::{info, warn};

use super::{futures_join_all, ServiceError};
use crate::config::Config;
use crate::link::{LinkError, LinkHandle};
use crate::service::settings::ServiceSettings;

/// How long a bring-up step waits for a vehicle that is heard.
#[derive(Debug, Clone, Copy)]
pub(super) struct Patience {
    /// One window: the original timeout of a step, and how recent a frame must be for the
    /// vehicle to count as heard.
    pub window: Duration,
    /// Total limit of one step for a vehicle that is heard.
    pub limit: Duration,
}

impl Patience {
    pub fn from_settings(s: &ServiceSettings) -> Patience {
        Patience {
            window: s.link.heartbeat_timeout(),
            limit: s.link.startup_timeout(),
        }
    }
}

/// A valid frame from the vehicle arrived within `window`.
fn heard(l: &LinkHandle, window: Duration) -> bool {
    l.snapshot()
        .last_heard
        .is_some_and(|t| t.elapsed() <= window)
}

/// Heartbeats (all at once: any silent vehicle stops the start-up before anything is armed),
/// telemetry rates, then every vehicle's first position and attitude, which it returns.
pub(super) async fn bring_links_up(
    cfg: &Config,
    links: &[LinkHandle],
    settings: &ServiceSettings,
) -> Result<Vec<Option<Vector3<f64>>>, ServiceError> {
    let p = Patience::from_settings(settings);
    let waits = links.iter().map(|l| {
        let l = l.clone();
        async move { wait_heartbeat(&l, p).await }
    });
    let results = futures_join_all(waits).await;
    let failures: Vec<LinkError> = results.into_iter().filter_map(|r| r.err()).collect();
    if !failures.is_empty() {
        return Err(ServiceError::NoHeartbeat(failures));
    }
    for (l, v) in links.iter().zip(&cfg.vehicles) {
        let dialect = l.check_autopilot()?;
        info!(vehicle = %l.target().name, network = %v.network, sysid = l.target().sysid, autopilot = dialect.name(), "heartbeat received");
    }
    // What the autopilot needs before it takes setpoints (ArduPilot: GUID_OPTIONS bit 3), for
    // every vehicle before any is armed.
    let preps = links.iter().map(|l| {
        let l = l.clone();
        async move { l.prepare_for_setpoints().await }
    });
    if let Some(e) = futures_join_all(preps)
        .await
        .into_iter()
        .find_map(|r| r.err())
    {
        return Err(ServiceError::Link(e));
    }
    // Telemetry rates (an autopilot that refuses keeps its defaults: warn only).
    let reqs = links.iter().map(|l| {
        let l = l.clone();
        async move { l.request_telemetry().await }
    });
    for (l, r) in links.iter().zip(futures_join_all(reqs).await) {
        if let Err(e) = r {
            warn!(vehicle = %l.target().name, "telemetry rate request: {e}");
        }
    }
    for (l, v) in links.iter().zip(&cfg.vehicles) {
        first_state(l, p)
            .await
            .map_err(|timeout| ServiceError::NoTelemetry {
                vehicle: l.target().name.clone(),
                network: v.network.clone(),
                sysid: l.target().sysid,
                timeout,
            })?;
    }
    Ok(links.iter().map(|l| l.snapshot().position).collect())
}

/// A fresh autopilot heartbeat, waiting window after window while the vehicle is heard.
async fn wait_heartbeat(l: &LinkHandle, p: Patience) -> Result<(), LinkError> {
    let mut waited = Duration::ZERO;
    loop {
        let window = p.window.min(p.limit.saturating_sub(waited));
        match l.wait_heartbeat(window).await {
            Ok(_) => return Ok(()),
            Err(LinkError::NoHeartbeat {
                link,
                packets,
                bad,
                signing,
                ..
            }) => {
                waited += window;
                if waited >= p.limit || !heard(l, p.window) {
                    return Err(LinkError::NoHeartbeat {
                        link,
                        timeout: waited,
                        packets,
                        bad,
                        signing,
                    });
                }
                info!(
                    link = %link,
                    packets,
                    waited_s = waited.as_secs_f64(),
                    limit_s = p.limit.as_secs_f64(),
                    "no heartbeat yet, but the vehicle sends valid frames: waiting longer"
                );
            }
            Err(e) => return Err(e),
        }
    }
}

/// The first position and attitude; `Err` carries how long it waited.
async fn first_state(l: &LinkHandle, p: Patience) -> Result<(), Duration> {
    let mut rx = l.subscribe();
    let mut waited = Duration::ZERO;
    loop {
        let window = p.window.min(p.limit.saturating_sub(waited));
        let ok = tokio::time::timeout(
            window,
            rx.wait_for(|s| s.position.is_some() && s.attitude.is_some()),
        )
        .await;
        match ok {
            Ok(Ok(_)) => return Ok(()),
            Ok(Err(_)) => return Err(waited),
            Err(_) => {
                waited += window;
                if waited >= p.limit || !heard(l, p.window) {
                    return Err(waited);
                }
                info!(link = %l.id(), waited_s = waited.as_secs_f64(), limit_s = p.limit.as_secs_f64(),
                    "no position/attitude yet, but the vehicle sends valid frames: waiting longer");
            }
        }
    }
}

/// Run a command step again while it ends without an ACK and the vehicle is still heard, up
/// to `p.limit` in total; any other outcome is returned as it is. (A TEMPORARILY_REJECTED
/// answer is retried one level down, by the link's back-off: [`LinkHandle::arm`] and
/// [`LinkHandle::set_px4_mode`].)
pub(super) async fn patiently<F, Fut>(
    l: &LinkHandle,
    p: Patience,
    what: &str,
    step: F,
) -> Result<(), LinkError>
where
    F: Fn() -> Fut,
    Fut: Future<Output = Result<(), LinkError>>,
{
    let start = Instant::now();
    loop {
        let r = step().await;
        if !matches!(r, Err(LinkError::CommandTimeout { .. })) {
            return r;
        }
        if start.elapsed() >= p.limit || !heard(l, p.window) {
            return r;
        }
        info!(
            link = %l.id(),
            step = what,
            waited_s = start.elapsed().as_secs_f64(),
            limit_s = p.limit.as_secs_f64(),
            "no COMMAND_ACK, but the vehicle sends valid frames: sending again"
        );
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::Endpoint;
    use crate::link::{LinkSettings, VehicleTarget};
    use mavlink::dialects::common::*;
    use mavlink::{MAVLinkV2MessageRaw, MavHeader};
    use std::sync::atomic::{AtomicU32, Ordering};
    use std::sync::Arc;
    use tokio::net::UdpSocket;
    use tokio::sync::watch;

    const SYSID: u8 = 4;

    fn frame(msg: &MavMessage) -> Vec<u8> {
        let mut raw = MAVLinkV2MessageRaw::new();
        let h = MavHeader {
            system_id: SYSID as u32,
            component_id: 1,
            sequence: 0,
        };
        raw.serialize_message(h, msg);
        raw.raw_bytes().to_vec()
    }

    fn heartbeat() -> MavMessage {
        MavMessage::HEARTBEAT(HEARTBEAT_DATA {
            custom_mode: 0,
            mavtype: MavType::MAV_TYPE_QUADROTOR,
            autopilot: MavAutopilot::MAV_AUTOPILOT_PX4,
            base_mode: MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
            system_status: MavState::MAV_STATE_ACTIVE,
            mavlink_version: 3,
        })
    }

    fn system_time() -> MavMessage {
        MavMessage::SYSTEM_TIME(SYSTEM_TIME_DATA::default())
    }

    /// A vehicle on 127.0.0.1 that, once it has heard the link, sends a valid non-heartbeat
    /// frame every 20 ms (if `chatty`) and its first HEARTBEAT after `heartbeat_after`.
    async fn fake(chatty: bool, heartbeat_after: Option<Duration>) -> std::net::SocketAddr {
        let sock = UdpSocket::bind("127.0.0.1:0").await.unwrap();
        let addr = sock.local_addr().unwrap();
        tokio::spawn(async move {
            let mut buf = [0u8; 2048];
            let Ok((_, peer)) = sock.recv_from(&mut buf).await else {
                return;
            };
            let start = Instant::now();
            loop {
                if chatty {
                    let _ = sock.send_to(&frame(&system_time()), peer).await;
                }
                if heartbeat_after.is_some_and(|d| start.elapsed() >= d) {
                    let _ = sock.send_to(&frame(&heartbeat()), peer).await;
                }
                tokio::time::sleep(Duration::from_millis(20)).await;
            }
        });
        addr
    }

    fn link(addr: std::net::SocketAddr) -> (LinkHandle, watch::Sender<bool>) {
        let (stop, rx) = watch::channel(false);
        let settings = LinkSettings {
            heartbeat_timeout: Duration::from_millis(300),
            heartbeat_period: Duration::from_millis(50),
            ..LinkSettings::default()
        };
        let target = VehicleTarget {
            name: "drone4".into(),
            sysid: SYSID,
            endpoint: Endpoint::UdpOut(addr),
        };
        (
            crate::link::spawn(target, settings, None, rx).unwrap(),
            stop,
        )
    }

    const P: Patience = Patience {
        window: Duration::from_millis(300),
        limit: Duration::from_secs(3),
    };

    #[tokio::test]
    async fn a_vehicle_that_sends_other_frames_is_waited_for_past_the_window() {
        let (l, _stop) = link(fake(true, Some(Duration::from_millis(900))).await);
        let t0 = Instant::now();
        wait_heartbeat(&l, P).await.unwrap();
        assert!(
            t0.elapsed() > P.window,
            "the heartbeat came after the first window"
        );
    }

    #[tokio::test]
    async fn a_silent_vehicle_fails_at_the_first_window_naming_it_and_its_endpoint() {
        let addr = fake(false, None).await;
        let (l, _stop) = link(addr);
        let err = wait_heartbeat(&l, P).await.unwrap_err();
        let LinkError::NoHeartbeat { timeout, .. } = &err else {
            panic!("{err}");
        };
        assert_eq!(*timeout, P.window);
        let msg = err.to_string();
        assert!(
            msg.contains("drone4") && msg.contains(&addr.to_string()),
            "{msg}"
        );
    }

    #[tokio::test]
    async fn a_chatty_vehicle_without_heartbeat_fails_at_the_total_limit() {
        let (l, _stop) = link(fake(true, None).await);
        let p = Patience {
            limit: Duration::from_millis(900),
            ..P
        };
        let err = wait_heartbeat(&l, p).await.unwrap_err();
        let LinkError::NoHeartbeat {
            timeout, packets, ..
        } = err
        else {
            panic!("{err}");
        };
        assert_eq!(timeout, p.limit);
        assert!(packets > 0);
    }

    fn no_ack(l: &LinkHandle) -> LinkError {
        LinkError::CommandTimeout {
            link: l.id().clone(),
            command: MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
            attempts: 6,
            waited: Duration::from_millis(1),
        }
    }

    #[tokio::test]
    async fn a_lost_ack_is_sent_again_while_the_vehicle_is_heard() {
        let (l, _stop) = link(fake(true, Some(Duration::ZERO)).await);
        wait_heartbeat(&l, P).await.unwrap();
        let calls = Arc::new(AtomicU32::new(0));
        let r = patiently(&l, P, "arm", || {
            let n = calls.fetch_add(1, Ordering::Relaxed);
            let e = no_ack(&l);
            async move {
                match n {
                    0 | 1 => Err(e),
                    _ => Ok(()),
                }
            }
        })
        .await;
        assert!(r.is_ok(), "{r:?}");
        assert_eq!(calls.load(Ordering::Relaxed), 3);
    }

    fn temporarily_rejected(l: &LinkHandle) -> LinkError {
        LinkError::CommandRejected {
            link: l.id().clone(),
            command: MavCmd::MAV_CMD_DO_SET_MODE,
            result: MavResult::MAV_RESULT_TEMPORARILY_REJECTED,
            attempts: 1,
            hint: String::new(),
        }
    }

    #[tokio::test]
    async fn a_rejection_is_returned_as_it_is() {
        let (l, _stop) = link(fake(true, Some(Duration::ZERO)).await);
        wait_heartbeat(&l, P).await.unwrap();
        let calls = AtomicU32::new(0);
        let r = patiently(&l, P, "OFFBOARD", || {
            calls.fetch_add(1, Ordering::Relaxed);
            let e = temporarily_rejected(&l);
            async move { Err(e) }
        })
        .await;
        assert!(matches!(r, Err(LinkError::CommandRejected { .. })), "{r:?}");
        assert_eq!(calls.load(Ordering::Relaxed), 1);
    }

    #[tokio::test]
    async fn a_lost_ack_from_a_silent_vehicle_is_not_retried() {
        let (l, _stop) = link(fake(false, None).await);
        let calls = AtomicU32::new(0);
        let r = patiently(&l, P, "arm", || {
            calls.fetch_add(1, Ordering::Relaxed);
            let e = no_ack(&l);
            async move { Err(e) }
        })
        .await;
        assert!(matches!(r, Err(LinkError::CommandTimeout { .. })));
        assert_eq!(calls.load(Ordering::Relaxed), 1);
    }
}
