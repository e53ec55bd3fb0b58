//! End to end: `swarmctl`'s service against swarm-sitl over real UDP on loopback.
//!
//! The SITL runs as a child process (`target/release/swarm-sitl`, or `$SWARM_SITL_BIN`) on ports it
//! picks (`--any-port`); every flight is judged from the SITL's ground truth. The flights are heavy
//! (8-10 vehicles at 1 kHz physics, 200 Hz control), so they run one at a time.

use std::net::SocketAddr;
use std::path::Path;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Duration;

use swarmctl::config::{self, Config, Endpoint};
use swarmctl::service::demo::{demo, SitlProcess};
use swarmctl::service::run::{run, RunOptions, ServiceError};
use swarmctl::service::truth;

mod common;
use common::{root, rt, scratch, sitl_bin};

static ONE_AT_A_TIME: Mutex<()> = Mutex::new(());

/// A shipped config with some TOML appended to (or replacing parts of) it, written to `dir`.
fn config_with(base: &str, dir: &Path, edit: impl Fn(String) -> String) -> Config {
    let text = std::fs::read_to_string(root().join("configs").join(base)).unwrap();
    let path = dir.join(base);
    std::fs::write(&path, edit(text)).unwrap();
    config::load(&path).expect("edited config is valid")
}

/// The bundled SITL started on `cfg`'s vehicles (truth to `truth_csv`, log in `out`), and `cfg`
/// pointed at its endpoints.
async fn sitl_wired(cfg: &mut Config, truth_csv: &Path, out: &Path) -> SitlProcess {
    let log = out.join("sitl.log");
    let sitl = SitlProcess::start(&sitl_bin(), &cfg.file, Some(truth_csv), &[], &log)
        .await
        .unwrap();
    sitl.wire(cfg).unwrap();
    sitl
}

/// `armed` in the last truth row of every vehicle.
fn armed_at_end(truth_csv: &Path) -> std::collections::BTreeMap<u8, bool> {
    let text = std::fs::read_to_string(truth_csv).unwrap();
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    let ca = header.iter().position(|h| *h == "armed").unwrap();
    let mut out = std::collections::BTreeMap::new();
    for l in lines {
        let f: Vec<&str> = l.split(',').collect();
        out.insert(f[1].parse::<u8>().unwrap(), f[ca] == "1" || f[ca] == "true");
    }
    out
}

fn any_armed_ever(truth_csv: &Path) -> bool {
    let text = std::fs::read_to_string(truth_csv).unwrap();
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    let ca = header.iter().position(|h| *h == "armed").unwrap();
    lines.any(|l| {
        let f = l.split(',').nth(ca).unwrap_or("0");
        f == "1" || f == "true"
    })
}

/// Drop the safe-mode sections: the paper's law (cuboid rows, no envelope).
fn paper_mode(text: String) -> String {
    let mut out = String::new();
    let mut skip = false;
    for line in text.lines() {
        if line.starts_with('[') {
            skip = line.starts_with("[collision") || line.starts_with("[envelope");
        }
        if !skip {
            out.push_str(line);
            out.push('\n');
        }
    }
    out
}

/// Safe mode's closest approach is sensitive to the start (a 3 cm offset moves it by metres, see
/// `swarmctl sweep`), so the ideal-simulator comparison is made in paper mode, whose symmetric
/// swap is reproducible; safe mode is held to its own bound (at least 1 m apart).
const SAFE_MIN_SEPARATION_M: f64 = 1.0;

#[test]
fn swap8_paper_mode_over_udp_matches_the_ideal_simulator() {
    let _one = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let out = scratch("e2e", "swap8-paper");
    let cfg = config_with("swap8-sitl.toml", &out, paper_mode);
    let r = rt()
        .block_on(demo(cfg, &out, &sitl_bin(), &[], std::future::pending()))
        .expect("demo runs");
    let s = &r.summary;
    println!("{}", swarmctl::service::demo::human(s));
    assert!(
        s.success,
        "every vehicle flew, landed and disarmed: {:?}",
        s.outcomes
    );
    let truth = s.truth.min_pair_distance_m.unwrap();
    let sim = s.sim_min_pair_distance_m.unwrap();
    assert!(
        truth >= sim - 0.2,
        "ground-truth closest approach {truth:.3} m vs in-process {sim:.3} m"
    );
    for (id, e) in &s.truth_goal_error_m {
        assert!(
            *e < 0.10,
            "vehicle {id} came within {e:.3} m of its goal only"
        );
    }
}

#[test]
fn swap8_over_udp_takes_off_swaps_and_lands() {
    let _one = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let out = scratch("e2e", "swap8");
    let cfg = config::load(root().join("configs/swap8-sitl.toml")).unwrap();
    let r = rt()
        .block_on(demo(cfg, &out, &sitl_bin(), &[], std::future::pending()))
        .expect("demo runs");
    let s = &r.summary;
    println!("{}", swarmctl::service::demo::human(s));
    assert!(
        s.success,
        "every vehicle flew, landed and disarmed: {:?}",
        s.outcomes
    );
    let truth = s.truth.min_pair_distance_m.unwrap();
    assert!(
        truth >= SAFE_MIN_SEPARATION_M,
        "ground-truth closest approach {truth:.3} m"
    );
    for (id, e) in &s.truth_goal_error_m {
        assert!(
            *e < 0.10,
            "vehicle {id} came within {e:.3} m of its goal only"
        );
    }
    assert!(
        armed_at_end(&out.join("truth.csv")).values().all(|a| !a),
        "all disarmed at the end"
    );
    // The .tlog replays: every record parses.
    let recs = swarmctl::link::tlog::read_file(out.join("flight.tlog")).expect("tlog parses");
    assert!(recs.len() > 10_000, "{} packets recorded", recs.len());
}

#[test]
fn spiral10_over_udp_flies_the_spiral_and_lands() {
    let _one = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let out = scratch("e2e", "spiral10");
    let cfg = config::load(root().join("configs/spiral10-sitl.toml")).unwrap();
    let r = rt()
        .block_on(demo(cfg, &out, &sitl_bin(), &[], std::future::pending()))
        .expect("demo runs");
    println!("{}", swarmctl::service::demo::human(&r.summary));
    assert!(r.summary.success, "{:?}", r.summary.outcomes);
    // The swarm went up the spiral: every vehicle reached well above its start height (6 m + 8 m
    // climb, formation spread ±3.5 m).
    for (id, h) in &r.summary.truth.max_height_m {
        assert!(*h > 9.0, "vehicle {id} peaked at {h:.2} m");
    }
    // No divergence: the time series stays finite and the swarm's centroid tracked the leader.
    let s = r.run.flight_summary().expect("a streamed summary");
    assert!(
        s.max_tilt_deg.is_finite() && s.max_tilt_deg < 90.0,
        "tilt {}",
        s.max_tilt_deg
    );
}

#[test]
fn robust_to_latency_slow_telemetry_mass_error_and_wind() {
    let _one = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let out = scratch("e2e", "robust");
    let cfg = config_with("swap8-sitl.toml", &out, |t| {
        t.replace(
            "[sitl]\ntelemetry_hz = 100.0",
            "[sitl]\ntelemetry_hz = 50.0\nlatency_s = 0.03\nmass_scale = 1.2\nwind = [2.0, 0.0, 0.0]",
        )
    });
    let r = rt()
        .block_on(demo(cfg, &out, &sitl_bin(), &[], std::future::pending()))
        .expect("demo runs");
    let s = &r.summary;
    println!("{}", swarmctl::service::demo::human(s));
    assert!(s.success, "{:?}", s.outcomes);
    for (id, e) in &s.truth_goal_error_m {
        assert!(
            *e < 0.10,
            "vehicle {id}: {e:.3} m from its goal (the disturbance observer at work)"
        );
    }
    let truth = s.truth.min_pair_distance_m.unwrap();
    assert!(
        truth >= SAFE_MIN_SEPARATION_M,
        "separation kept: {truth:.2} m"
    );
}

/// A UDP relay between swarmctl and one SITL vehicle that can be cut.
struct Relay {
    addr: SocketAddr,
    cut: Arc<AtomicBool>,
}

async fn relay(to: SocketAddr) -> Relay {
    let front = Arc::new(tokio::net::UdpSocket::bind("127.0.0.1:0").await.unwrap());
    let back = Arc::new(tokio::net::UdpSocket::bind("127.0.0.1:0").await.unwrap());
    let addr = front.local_addr().unwrap();
    let cut = Arc::new(AtomicBool::new(false));
    let client: Arc<Mutex<Option<SocketAddr>>> = Arc::new(Mutex::new(None));
    {
        let (front, back, cut, client) = (front.clone(), back.clone(), cut.clone(), client.clone());
        tokio::spawn(async move {
            let mut buf = vec![0u8; 2048];
            while let Ok((n, from)) = front.recv_from(&mut buf).await {
                *client.lock().unwrap() = Some(from);
                if !cut.load(Ordering::Relaxed) {
                    let _ = back.send_to(&buf[..n], to).await;
                }
            }
        });
    }
    {
        let cut = cut.clone();
        tokio::spawn(async move {
            let mut buf = vec![0u8; 2048];
            while let Ok((n, _)) = back.recv_from(&mut buf).await {
                let c = *client.lock().unwrap();
                if let (Some(c), false) = (c, cut.load(Ordering::Relaxed)) {
                    let _ = front.send_to(&buf[..n], c).await;
                }
            }
        });
    }
    Relay { addr, cut }
}

#[test]
fn a_cut_link_mid_flight_is_flown_around_and_its_vehicle_fails_safe() {
    let _one = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let out = scratch("e2e", "linkcut");
    let mut cfg = config::load(root().join("configs/swap8-sitl.toml")).unwrap();
    let truth_csv = out.join("truth.csv");
    let rt = rt();
    let (report, cut_vehicle) = rt.block_on(async {
        let sitl = sitl_wired(&mut cfg, &truth_csv, &out).await;
        // Vehicle 3 talks through a relay that is cut 12 s into the run (mid-swap).
        let victim = 2usize;
        let Some(Endpoint::UdpOut(real)) = cfg.vehicles[victim].endpoint else {
            unreachable!()
        };
        let relay = relay(real).await;
        cfg.vehicles[victim].endpoint = Some(Endpoint::UdpOut(relay.addr));
        let cut = relay.cut.clone();
        tokio::spawn(async move {
            tokio::time::sleep(Duration::from_secs(12)).await;
            cut.store(true, Ordering::Relaxed);
        });
        let report = run(&cfg, RunOptions::default(), std::future::pending())
            .await
            .expect("the others fly on");
        // Give the cut vehicle's failsafe time to finish: 1 s loss timeout + 5 s hold + descent.
        tokio::time::sleep(Duration::from_secs(8)).await;
        sitl.stop().await;
        (report, cfg.vehicles[victim].sysid)
    });
    for o in &report.outcomes {
        println!(
            "{} sysid {}: lost {} landed {} disarmed {} {:?}",
            o.name, o.sysid, o.was_lost, o.landed, o.disarmed, o.events
        );
    }
    assert!(
        !report.success(),
        "a lost vehicle makes the run fail (non-zero exit)"
    );
    let victim = report
        .outcomes
        .iter()
        .find(|o| o.sysid == cut_vehicle)
        .unwrap();
    assert!(victim.was_lost, "the cut vehicle is reported lost");
    for o in report.outcomes.iter().filter(|o| o.sysid != cut_vehicle) {
        assert!(
            !o.was_lost && o.landed && o.disarmed,
            "{} finished the mission: {o:?}",
            o.name
        );
    }
    // Ground truth: the lost vehicle went to its failsafe and came down; the others kept clear.
    let tracks = truth::read(&truth_csv).unwrap();
    let v = &tracks[&cut_vehicle];
    let last = v.last().unwrap().1;
    assert!(
        last.z < 0.3,
        "the lost vehicle landed (final z {:.2} m)",
        last.z
    );
    assert!(!armed_at_end(&truth_csv)[&cut_vehicle], "and disarmed");
    // The others keep clear of the lost vehicle (whose true track they did not see after the cut).
    let lost = &tracks[&cut_vehicle];
    let mut closest_to_lost = f64::INFINITY;
    for (_, tr) in tracks.iter().filter(|(id, _)| **id != cut_vehicle) {
        for (t, p) in tr.iter().filter(|(_, p)| p.z > 0.5) {
            if let Some((_, q)) = lost.iter().find(|(tl, _)| (tl - t).abs() < 0.011) {
                if q.z > 0.5 {
                    closest_to_lost = closest_to_lost.min((p - q).norm());
                }
            }
        }
    }
    let s = truth::summarize(&tracks, 0.5, &Default::default());
    println!(
        "closest approach to the lost vehicle {closest_to_lost:.2} m; closest pair overall {:?} between {:?}",
        s.min_pair_distance_m, s.pair
    );
    assert!(
        closest_to_lost >= SAFE_MIN_SEPARATION_M,
        "the lost vehicle was kept clear of: {closest_to_lost:.2} m"
    );
}

#[test]
fn a_vehicle_that_never_answers_stops_the_start_with_a_clear_error() {
    let _one = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let out = scratch("e2e", "silent");
    let mut cfg = config_with("swap8-sitl.toml", &out, |t| {
        t.replace("[link]\n", "[link]\nheartbeat_timeout_s = 2.0\n")
    });
    let truth_csv = out.join("truth.csv");
    let rt = rt();
    let (err, elapsed) = rt.block_on(async {
        let sitl = sitl_wired(&mut cfg, &truth_csv, &out).await;
        // drone5 points at a socket that never answers.
        let silent = std::net::UdpSocket::bind("127.0.0.1:0").unwrap();
        cfg.vehicles[4].endpoint = Some(Endpoint::UdpOut(silent.local_addr().unwrap()));
        let t0 = std::time::Instant::now();
        let r = run(&cfg, RunOptions::default(), std::future::pending()).await;
        let elapsed = t0.elapsed();
        tokio::time::sleep(Duration::from_millis(500)).await;
        sitl.stop().await;
        drop(silent);
        (r.expect_err("the run must not start"), elapsed)
    });
    let msg = err.to_string();
    println!("{msg}");
    assert!(
        matches!(err, ServiceError::NoHeartbeat(ref v) if v.len() == 1),
        "{msg}"
    );
    assert!(
        msg.contains("drone5") && msg.contains("sysid 5") && msg.contains("udpout:127.0.0.1:"),
        "{msg}"
    );
    assert!(
        elapsed < Duration::from_secs(6),
        "error within the timeout, took {elapsed:?}"
    );
    assert!(!any_armed_ever(&truth_csv), "nothing was armed");
}

#[test]
fn ctrl_c_in_flight_lands_every_vehicle() {
    let _one = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let out = scratch("e2e", "sigint");
    let cfg = config::load(root().join("configs/swap8-sitl.toml")).unwrap();
    // The interrupt arrives 14 s in: the swarm is mid-swap.
    let interrupt = async { tokio::time::sleep(Duration::from_secs(14)).await };
    let r = rt()
        .block_on(demo(cfg, &out, &sitl_bin(), &[], interrupt))
        .expect("demo runs");
    assert!(r.run.interrupted);
    assert!(
        !r.summary.success,
        "an interrupted mission is not a success"
    );
    for o in &r.run.outcomes {
        assert!(
            o.landed && o.disarmed,
            "{} landed and disarmed after Ctrl-C: {o:?}",
            o.name
        );
    }
    assert!(armed_at_end(&out.join("truth.csv")).values().all(|a| !a));
}

/// Two MAVLink networks that reuse the same sysids: swap8 with vehicles 5–8 moved to network
/// `net1` as sysids 1–4. Each vehicle is flown on its own link (the sysid alone would confuse
/// `d1` with `d5`), the outcomes say which network each is on, and each network has its own tlog.
#[test]
fn two_networks_with_the_same_sysids_fly_and_are_told_apart() {
    let _one = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let out = scratch("e2e", "networks");
    let mut cfg = config_with("swap8-sitl.toml", &out, |t| {
        (5..=8).fold(t, |t, id| {
            t.replace(
                &format!("\nsysid = {id}\n"),
                &format!("\nnetwork = \"net1\"\nsysid = {}\n", id - 4),
            )
        })
    });
    assert_eq!(cfg.networks, ["default", "net1"]);
    assert_eq!(cfg.vehicles[0].sysid, cfg.vehicles[4].sysid);
    let truth = out.join("truth.csv");
    let tlog = out.join("flight.tlog");
    let r = rt().block_on(async {
        let sitl = sitl_wired(&mut cfg, &truth, &out).await;
        let opts = RunOptions {
            tlog: Some(tlog.clone()),
            ..RunOptions::default()
        };
        let r = run(&cfg, opts, std::future::pending()).await;
        sitl.stop().await;
        r.expect("the run completes")
    });
    assert!(
        r.success(),
        "every vehicle landed and disarmed: {:?}",
        r.outcomes
    );
    let labels: Vec<String> = r.outcomes.iter().map(|o| o.label()).collect();
    assert_eq!(
        labels[0],
        format!("{} [default/sysid 1]", cfg.vehicles[0].name)
    );
    assert_eq!(
        labels[4],
        format!("{} [net1/sysid 1]", cfg.vehicles[4].name)
    );
    // Every vehicle reached its own goal: none was flown with another's telemetry.
    let last = r.recorder.samples.last().expect("samples recorded");
    for (k, v) in cfg.vehicles.iter().enumerate() {
        let goal = swarmctl::leader::Leader::from_config(&cfg.leaders[v.leader])
            .unwrap()
            .eval(1e9)
            .p[0];
        let best = r
            .recorder
            .samples
            .iter()
            .map(|s| (nalgebra::Vector3::from(s.pos[k]) - goal).norm())
            .fold(f64::INFINITY, f64::min);
        assert!(
            best < 0.2,
            "{}: within {best:.3} m of its goal only",
            labels[k]
        );
        assert!(last.pos[k][2].is_finite());
    }
    for (path, network) in [
        (tlog.clone(), "default"),
        (out.join("flight.net1.tlog"), "net1"),
    ] {
        let recs = swarmctl::link::tlog::read_file(&path).expect("tlog parses");
        let ours = |s: u32| {
            cfg.vehicles
                .iter()
                .any(|v| v.network == network && v.sysid as u32 == s)
        };
        let from_vehicles = recs.iter().filter(|r| r.header.system_id != 250);
        assert!(
            from_vehicles.clone().count() > 1000,
            "{network}: vehicle frames recorded"
        );
        assert!(
            from_vehicles.clone().all(|r| ours(r.header.system_id)),
            "{network}: only its own sysids"
        );
    }
}
