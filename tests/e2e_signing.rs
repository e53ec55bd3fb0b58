//! MAVLink 2 signing end to end: `swarmctl`'s vehicle links (`[link] signing_key_file`) against a
//! swarm-sitl that requires signing (`[sitl] signing_key_file`), over real UDP on loopback.
//!
//! The SITL runs as a child process (`target/release/swarm-sitl`, or `$SWARM_SITL_BIN`) on ports it
//! picks. The flights are heavy (8 vehicles at 1 kHz physics), so they run one at a time.

use std::path::Path;
use std::sync::Mutex;
use std::time::Duration;

use swarmctl::config::{self, Config};
use swarmctl::link::LinkError;
use swarmctl::service::demo::{demo, SitlProcess};
use swarmctl::service::run::{run, RunOptions, ServiceError};

mod common;
use common::{root, rt, scratch, sitl_bin};

static ONE_AT_A_TIME: Mutex<()> = Mutex::new(());

/// A key file `name` of 64 hex characters in `dir`, readable by its owner only.
fn key_file(dir: &Path, name: &str, byte: u8) {
    let p = dir.join(name);
    std::fs::write(&p, format!("{}\n", format!("{byte:02x}").repeat(32))).unwrap();
    #[cfg(unix)]
    {
        use std::os::unix::fs::PermissionsExt;
        std::fs::set_permissions(&p, std::fs::Permissions::from_mode(0o600)).unwrap();
    }
}

/// swap8-sitl with the vehicle links keyed by `link_key` and the SITL by `sitl_key` (file names
/// relative to the config, which is written to `dir`).
fn signed_swap8(dir: &Path, link_key: &str, sitl_key: &str, extra_link: &str) -> Config {
    let text = std::fs::read_to_string(root().join("configs/swap8-sitl.toml")).unwrap();
    let text = text
        .replace(
            "[link]\n",
            &format!("[link]\nsigning_key_file = \"{link_key}\"\n{extra_link}"),
        )
        .replace(
            "[sitl]\n",
            &format!("[sitl]\nsigning_key_file = \"{sitl_key}\"\n"),
        );
    let path = dir.join("swap8-signed.toml");
    std::fs::write(&path, text).unwrap();
    config::load(&path).expect("edited config is valid")
}

#[test]
fn signed_links_fly_the_swap_and_every_frame_is_signed() {
    let _one = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let out = scratch("sign", "swap8");
    key_file(&out, "fleet.key", 0x42);
    let cfg = signed_swap8(&out, "fleet.key", "fleet.key", "");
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
    for (id, e) in &s.truth_goal_error_m {
        assert!(
            *e < 0.10,
            "vehicle {id} came within {e:.3} m of its goal only"
        );
    }
    // Both directions are on the tlog: every frame is MAVLink 2 with the signed flag, and the
    // vehicles' frames as well as ours are there.
    let recs = swarmctl::link::tlog::read_file(out.join("flight.tlog")).expect("tlog parses");
    assert!(recs.len() > 10_000, "{} packets recorded", recs.len());
    let unsigned = recs.iter().filter(|r| r.frame[2] & 0x01 == 0).count();
    assert_eq!(unsigned, 0, "unsigned frames on the tlog");
    let ours = recs.iter().filter(|r| r.header.system_id == 250).count();
    assert!(ours > 1000 && recs.len() - ours > 1000, "{ours} of ours");
}

/// 8 consecutive loopback UDP ports that are free now.
fn free_port_block() -> u16 {
    let seed = 20_000 + (std::process::id() % 2000) as u16 * 16;
    (0..2000u16)
        .map(|k| seed.wrapping_add(k * 16) % 40_000 + 20_000)
        .find(|base| (0..8).all(|i| std::net::UdpSocket::bind(("127.0.0.1", base + i)).is_ok()))
        .expect("a block of 8 free ports")
}

/// `run` against a SITL keyed `theirs.key` with links keyed `ours.key`; `listen` points every link
/// at `udpin:127.0.0.1:(base + k)` where the SITL sends from the start (`send_to_base_port`), else
/// the links are `udpout` to the SITL, which answers only a peer whose frames it accepted.
fn wrong_key_run(name: &str, listen: bool) -> (ServiceError, String) {
    let out = scratch("sign", name);
    key_file(&out, "ours.key", 0x11);
    key_file(&out, "theirs.key", 0x22);
    let base = free_port_block();
    let mut cfg = signed_swap8(
        &out,
        "ours.key",
        "theirs.key",
        "heartbeat_timeout_s = 2.0\n",
    );
    if listen {
        let text = std::fs::read_to_string(&cfg.file).unwrap();
        let text = text.replace("[sitl]\n", &format!("[sitl]\nsend_to_base_port = {base}\n"));
        std::fs::write(&cfg.file, text).unwrap();
        cfg = config::load(&cfg.file).unwrap();
    }
    let truth_csv = out.join("truth.csv");
    let log = out.join("sitl.log");
    let err = rt().block_on(async {
        let sitl = SitlProcess::start(&sitl_bin(), &cfg.file, Some(&truth_csv), &[], &log)
            .await
            .unwrap();
        sitl.wire(&mut cfg).unwrap();
        if listen {
            for v in cfg.vehicles.iter_mut() {
                let a = std::net::SocketAddr::from(([127, 0, 0, 1], base + v.index as u16));
                v.endpoint = Some(config::Endpoint::UdpIn(a));
            }
        }
        let r = run(&cfg, RunOptions::default(), std::future::pending()).await;
        tokio::time::sleep(Duration::from_millis(300)).await;
        sitl.stop().await;
        r.expect_err("the run must not start")
    });
    (err, std::fs::read_to_string(&log).unwrap_or_default())
}

fn link_failures(err: &ServiceError) -> &[LinkError] {
    let ServiceError::NoHeartbeat(failures) = err else {
        panic!("not a heartbeat failure: {err}");
    };
    assert_eq!(failures.len(), 8, "{err}");
    failures
}

#[test]
fn a_vehicle_link_with_the_wrong_key_stops_the_start_with_a_clear_error() {
    let _one = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    // The vehicles send from the start: their frames arrive with a signature of another key.
    let (err, _) = wrong_key_run("wrong-key-heard", true);
    println!("{err}");
    for f in link_failures(&err) {
        let LinkError::SigningRefused { stats, .. } = f else {
            panic!("not a signing refusal: {f}");
        };
        assert!(stats.bad_signature > 0 && stats.unsigned == 0, "{f}");
        let s = f.to_string();
        assert!(
            s.contains("wrongly signed") && s.contains("[link] signing_key_file"),
            "{s}"
        );
    }

    // The vehicles answer only a peer they accepted: they stay silent, and the error says that
    // signing may be why. The SITL refused our frames (so nothing was armed).
    let (err, sitl_log) = wrong_key_run("wrong-key-silent", false);
    println!("{err}");
    for f in link_failures(&err) {
        assert!(
            matches!(f, LinkError::NoHeartbeat { signing: true, .. }),
            "{f}"
        );
        assert!(f.to_string().contains("[link] signing_key_file"), "{f}");
    }
    let refused = sitl_log
        .split("refused by signing ")
        .nth(1)
        .and_then(|t| t.trim().parse::<u64>().ok());
    assert!(refused.is_some_and(|n| n > 0), "{sitl_log}");
}

/// swap8 keyed `fleet.key` on both sides, but drone3 (`[[vehicle]] signing_key_file`) keyed
/// `own.key`, another key; `listen` as in [`wrong_key_run`] (the SITL sends from the start).
fn own_key_swap8(out: &Path, listen: Option<u16>) -> Config {
    key_file(out, "fleet.key", 0x42);
    key_file(out, "own.key", 0x77);
    let extra = if listen.is_some() {
        "heartbeat_timeout_s = 2.0\n"
    } else {
        ""
    };
    let cfg = signed_swap8(out, "fleet.key", "fleet.key", extra);
    let mut text = std::fs::read_to_string(&cfg.file).unwrap();
    let drone3 = "name = \"drone3\"\n";
    assert!(text.contains(drone3));
    text = text.replace(drone3, &format!("{drone3}signing_key_file = \"own.key\"\n"));
    if let Some(base) = listen {
        text = text.replace("[sitl]\n", &format!("[sitl]\nsend_to_base_port = {base}\n"));
    }
    std::fs::write(&cfg.file, text).unwrap();
    config::load(&cfg.file).expect("edited config is valid")
}

#[test]
fn a_vehicle_with_its_own_key_flies_beside_the_fleet_key() {
    let _one = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let out = scratch("sign", "own-key");
    let cfg = own_key_swap8(&out, None);
    assert!(cfg.vehicles[2].signing_key.is_some());
    assert!(
        cfg.vehicles
            .iter()
            .filter(|v| v.signing_key.is_some())
            .count()
            == 1
    );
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
    let recs = swarmctl::link::tlog::read_file(out.join("flight.tlog")).expect("tlog parses");
    let unsigned = recs.iter().filter(|r| r.frame[2] & 0x01 == 0).count();
    assert_eq!(unsigned, 0, "unsigned frames on the tlog");
    let drone3 = recs.iter().filter(|r| r.header.system_id == 3).count();
    assert!(drone3 > 1000, "{drone3} frames of drone3");
}

#[test]
fn a_link_without_the_vehicle_s_own_key_refuses_that_vehicle_only() {
    let _one = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let out = scratch("sign", "own-key-missing");
    let base = free_port_block();
    let mut cfg = own_key_swap8(&out, Some(base));
    let truth_csv = out.join("truth.csv");
    let log = out.join("sitl.log");
    let err = rt().block_on(async {
        let sitl = SitlProcess::start(&sitl_bin(), &cfg.file, Some(&truth_csv), &[], &log)
            .await
            .unwrap();
        sitl.wire(&mut cfg).unwrap();
        for v in cfg.vehicles.iter_mut() {
            let a = std::net::SocketAddr::from(([127, 0, 0, 1], base + v.index as u16));
            v.endpoint = Some(config::Endpoint::UdpIn(a));
        }
        // swarmctl keys drone3's link with the fleet key: the SITL's drone3 signs with its own.
        cfg.vehicles[2].signing_key = None;
        let r = run(&cfg, RunOptions::default(), std::future::pending()).await;
        tokio::time::sleep(Duration::from_millis(300)).await;
        sitl.stop().await;
        r.expect_err("the run must not start")
    });
    println!("{err}");
    let ServiceError::NoHeartbeat(failures) = &err else {
        panic!("not a heartbeat failure: {err}");
    };
    assert_eq!(failures.len(), 1, "{err}");
    let LinkError::SigningRefused { stats, .. } = &failures[0] else {
        panic!("not a signing refusal: {}", failures[0]);
    };
    assert!(stats.bad_signature > 0, "{}", failures[0]);
    assert!(
        failures[0].to_string().contains("drone3"),
        "{}",
        failures[0]
    );
}
