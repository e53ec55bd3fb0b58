//! Helpers shared by the end-to-end tests that fly swarm-sitl (`e2e_sitl`, `e2e_signing`).

#![allow(dead_code)] // each test binary uses its own subset

use std::path::PathBuf;

/// The workspace root.
pub fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

/// `$SWARM_SITL_BIN`, else `target/release/swarm-sitl`; it must exist.
pub fn sitl_bin() -> PathBuf {
    let p = std::env::var_os("SWARM_SITL_BIN")
        .map(PathBuf::from)
        .unwrap_or_else(|| root().join("target/release/swarm-sitl"));
    assert!(
        p.exists(),
        "{} not found: build it first with `cargo build --release --workspace`",
        p.display()
    );
    p
}

/// An empty folder of this test process under the temp dir: `swarmctl-{suite}-{pid}-{name}`.
pub fn scratch(suite: &str, name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("swarmctl-{suite}-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// A multi-threaded tokio runtime, as `swarmctl` runs.
pub fn rt() -> tokio::runtime::Runtime {
    tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()
        .unwrap()
}
