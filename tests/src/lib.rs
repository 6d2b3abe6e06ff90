//! Harness for the integration tests: the workspace's binaries as real processes, each
//! test on its own loopback ports in Zenoh peer mode without multicast scouting.

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::atomic::{AtomicU16, Ordering};
use std::sync::Once;
use std::time::Duration;

use wrenchflow_bus::ZenohArgs;

pub mod faults;
pub mod monitoring;
pub mod up;
pub mod ur;

/// The workspace root (this crate lives in `tests/`).
pub fn workspace_root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).parent().unwrap().to_path_buf()
}

pub fn fixture(name: &str) -> PathBuf {
    workspace_root().join("tests/fixtures").join(name)
}

/// Path of a workspace binary built with the same profile as this test, building the
/// workspace's binaries once if they are missing (a test crate cannot depend on other
/// packages' binaries through Cargo).
pub fn bin(name: &str) -> PathBuf {
    static BUILD: Once = Once::new();
    let exe = std::env::current_exe().expect("test executable path");
    // target/<profile>/deps/<test> → target/<profile>/<bin>
    let dir = exe.parent().and_then(|d| d.parent()).expect("target profile dir").to_path_buf();
    let path = dir.join(name);
    BUILD.call_once(|| {
        let profile = dir.file_name().and_then(|s| s.to_str()).unwrap_or("debug").to_string();
        let mut cmd = Command::new(env!("CARGO"));
        cmd.current_dir(workspace_root()).args(["build", "--bins", "--workspace"]);
        // Cargo runs this test with the test crate's own CARGO_MANIFEST_DIR, CARGO_PKG_*,
        // ... in its environment. ring's build script declares rerun-if-env-changed on
        // exactly those, so an inner build that inherits them reruns it and recompiles
        // ring → rustls → quinn → zenoh and every stage (≈7 min), and the next
        // `cargo test` from a shell (where they are unset) does it all again.
        clean_cargo_env(&mut cmd);
        if profile == "release" {
            cmd.arg("--release");
        }
        let status = cmd.status().expect("running cargo build --bins");
        assert!(status.success(), "cargo build --bins failed");
    });
    assert!(path.exists(), "binary {} not found", path.display());
    path
}

/// Removes from `cmd`'s environment what Cargo set for this test crate, so a cargo
/// command it runs (directly or through a script) builds as it would from a shell.
pub fn clean_cargo_env(cmd: &mut Command) {
    for (k, _) in std::env::vars_os() {
        if k.to_str().is_some_and(cargo_set_for_this_crate) {
            cmd.env_remove(&k);
        }
    }
}

/// The variables Cargo sets for compiling or running one crate (not its configuration
/// such as CARGO_HOME, CARGO_TARGET_DIR or CARGO_BUILD_*, which the inner build needs).
fn cargo_set_for_this_crate(name: &str) -> bool {
    const PREFIXES: [&str; 6] = ["CARGO_PKG_", "CARGO_MANIFEST_", "CARGO_CFG_", "CARGO_FEATURE_", "CARGO_BIN_EXE_", "DEP_"];
    const NAMES: [&str; 6] =
        ["CARGO_CRATE_NAME", "CARGO_BIN_NAME", "CARGO_PRIMARY_PACKAGE", "CARGO_TARGET_TMPDIR", "CARGO_RUSTC_CURRENT_DIR", "OUT_DIR"];
    PREFIXES.iter().any(|p| name.starts_with(p)) || NAMES.contains(&name)
}

/// A block of loopback TCP ports unique to this process and test, so tests can run in
/// parallel without scouting each other.
pub fn ports(count: u16) -> Vec<u16> {
    static NEXT: AtomicU16 = AtomicU16::new(0);
    // Spread processes apart by pid; spread tests within a process by a counter. Stay
    // below Linux's ephemeral range (32768–60999), where outgoing connections of the
    // very sessions under test take their local ports.
    let base = 20000 + (std::process::id() % 120) as u16 * 100;
    let off = NEXT.fetch_add(count, Ordering::SeqCst);
    (0..count).map(|i| base + off + i).collect()
}

pub fn endpoint(port: u16) -> String {
    format!("tcp/127.0.0.1:{port}")
}

/// Zenoh flags for one node of a star around `hub`: it listens on its own port and
/// connects to the hub (the hub connects to nobody). Peers gossip, so every pair meets.
pub fn node_args(own: u16, hub: Option<u16>) -> ZenohArgs {
    let connect: Vec<String> = hub.into_iter().map(endpoint).collect();
    ZenohArgs::loopback(&[endpoint(own)], &connect)
}

/// A child process killed when dropped (a failing test leaves nothing behind).
pub struct Proc {
    pub name: String,
    pub child: Child,
}

impl Proc {
    pub fn spawn(name: &str, args: &[String]) -> Proc {
        let child = Command::new(bin(name))
            .args(args)
            .stdin(Stdio::null())
            .env("RUST_LOG", std::env::var("RUST_LOG").unwrap_or_else(|_| "warn".into()))
            .spawn()
            .unwrap_or_else(|e| panic!("spawning {name}: {e}"));
        Proc { name: name.to_string(), child }
    }

    /// Waits for the process to exit by itself.
    pub fn wait_timeout(&mut self, timeout: Duration) -> Option<std::process::ExitStatus> {
        let deadline = std::time::Instant::now() + timeout;
        loop {
            if let Ok(Some(s)) = self.child.try_wait() {
                return Some(s);
            }
            if std::time::Instant::now() > deadline {
                return None;
            }
            std::thread::sleep(Duration::from_millis(20));
        }
    }

    pub fn signal(&self, sig: &str) {
        let _ = Command::new("kill").args([&format!("-{sig}"), &self.child.id().to_string()]).status();
    }
}

impl Drop for Proc {
    fn drop(&mut self) {
        if let Ok(None) = self.child.try_wait() {
            let _ = self.child.kill();
            let _ = self.child.wait();
        }
    }
}

/// Opens a test's own Zenoh session.
pub async fn session(args: &ZenohArgs) -> zenoh::Session {
    wrenchflow_bus::open_session(args).await.expect("open zenoh session")
}

/// Strings helper for argument lists.
pub fn args(v: &[&str]) -> Vec<String> {
    v.iter().map(|s| s.to_string()).collect()
}
