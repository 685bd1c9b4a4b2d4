//! What every system test needs: the binaries of this build, built first,
//! a free loopback port for a hub, and child processes that cannot outlive
//! a failing test.
//!
//! Binaries: the directory `MOVING_SLIDE_BINS` names, built beforehand
//! (`scripts/test.sh` builds them once and sets it: no cargo runs inside a
//! test then); without it, `target/<profile>/{drive-sim,gateway}` next to
//! the test's executable (`target/<profile>/deps/<test>`), built with
//! `cargo build --bins` of the same profile.

// Each test crate includes this module and uses a part of it.
#![allow(dead_code)]

use std::net::TcpListener;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus};

pub use gateway::report::summary::{Calibration, Homing, Summary, Verification};

/// A child process killed (and reaped) when dropped.
pub struct Guard(pub Child);

impl Drop for Guard {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

/// The environment variable naming a directory of prebuilt binaries.
pub const BINS_VAR: &str = "MOVING_SLIDE_BINS";

/// Where the binaries are: `MOVING_SLIDE_BINS`, or `target/<profile>` of
/// this build.
pub fn bin_dir() -> PathBuf {
    if let Some(dir) = std::env::var_os(BINS_VAR) {
        return PathBuf::from(dir);
    }
    let exe = std::env::current_exe().expect("test executable path");
    exe.parent()
        .and_then(Path::parent)
        .expect("target/<profile>")
        .to_path_buf()
}

/// Build `drive-sim` and `gateway` in the profile of `dir`; with
/// `MOVING_SLIDE_BINS` set, only check that they are there.
pub fn build_binaries(dir: &Path) {
    if std::env::var_os(BINS_VAR).is_some() {
        for b in ["drive-sim", "gateway"] {
            assert!(
                dir.join(b).is_file(),
                "{BINS_VAR}={}: no {b} there (build it first: cargo build --workspace --bins)",
                dir.display()
            );
        }
        return;
    }
    let release = dir.file_name().is_some_and(|n| n == "release");
    let cargo = std::env::var("CARGO").unwrap_or_else(|_| "cargo".into());
    let mut cmd = Command::new(cargo);
    cmd.args(["build", "-p", "drive-sim", "-p", "gateway", "--bins"]);
    if release {
        cmd.arg("--release");
    }
    let st = cmd.status().expect("cargo build runs");
    assert!(st.success(), "building drive-sim and gateway failed");
}

/// A loopback port free a moment ago.
pub fn free_port() -> u16 {
    let l = TcpListener::bind("127.0.0.1:0").expect("bind an ephemeral port");
    l.local_addr().expect("local address").port()
}

/// Wait until `path` exists (a file the simulator writes once it is up).
pub fn wait_for_file(path: &Path, limit: std::time::Duration, what: &str) {
    let t0 = std::time::Instant::now();
    while !path.exists() {
        assert!(
            t0.elapsed() < limit,
            "{what}: {} not written",
            path.display()
        );
        std::thread::sleep(std::time::Duration::from_millis(100));
    }
}

/// Wait until `drive-sim up`'s log (its stderr, which its children share)
/// has the readiness line of `drives` drives ("on the bus: boot-up sent",
/// drive-sim's `drive::run::READY_LINE`): their boot-ups are on the bus, so
/// a master started now does not see them during its own bring-up.
pub fn wait_for_drives(log: &Path, drives: usize, limit: std::time::Duration) {
    let t0 = std::time::Instant::now();
    loop {
        let text = std::fs::read_to_string(log).unwrap_or_default();
        let ready = text
            .lines()
            .filter(|l| l.contains("on the bus: boot-up sent"))
            .count();
        if ready >= drives {
            return;
        }
        assert!(
            t0.elapsed() < limit,
            "{} of {drives} drives reported their boot-up within {limit:?}; see {}",
            ready,
            log.display()
        );
        std::thread::sleep(std::time::Duration::from_millis(20));
    }
}

/// Wait for a child to exit, at most `limit`; `logs` is named on a timeout.
pub fn wait_exit(child: &mut Guard, limit: std::time::Duration, logs: &Path) -> ExitStatus {
    let deadline = std::time::Instant::now() + limit;
    loop {
        if let Some(st) = child.0.try_wait().expect("wait for the child") {
            return st;
        }
        assert!(
            std::time::Instant::now() < deadline,
            "did not finish in {limit:?} (logs in {})",
            logs.display()
        );
        std::thread::sleep(std::time::Duration::from_millis(200));
    }
}

/// The report's `summary.json`, read as the gateway's typed [`Summary`]
/// (so every system test also checks its schema).
pub fn summary(report: &Path) -> Summary {
    let text = std::fs::read_to_string(report.join("summary.json")).expect("summary.json written");
    serde_json::from_str(&text)
        .unwrap_or_else(|e| panic!("summary.json does not match the typed summary: {e}\n{text}"))
}

/// Homing finished and succeeded.
pub fn homed(s: &Summary) -> bool {
    s.homing.done().is_some_and(|h| h.success)
}

/// The homing section of a run whose homing finished.
pub fn homing(s: &Summary) -> &Homing {
    s.homing
        .done()
        .unwrap_or_else(|| panic!("homing did not finish: {:?}", s.homing))
}

/// The calibration section of a run whose calibration finished.
pub fn calibration(s: &Summary) -> &Calibration {
    s.calibration
        .done()
        .unwrap_or_else(|| panic!("calibration did not finish: {:?}", s.calibration))
}

/// The verification section of a run whose verification finished.
pub fn verification(s: &Summary) -> &Verification {
    s.verification
        .done()
        .unwrap_or_else(|| panic!("verification did not finish: {:?}", s.verification))
}

/// The number at `path` in a summary; panics naming the path otherwise.
pub fn num(v: &serde_json::Value, path: &[&str]) -> f64 {
    let mut x = v;
    for p in path {
        x = &x[*p];
    }
    x.as_f64()
        .unwrap_or_else(|| panic!("summary: {} is not a number: {x}", path.join(".")))
}

/// Each drive's calibrated origin is off (against the truth) by no more
/// than the error of its calibration datum plus one count.
pub fn assert_origin_within_calibration_data_error(s: &Summary) {
    let c = calibration(s);
    let origin = c
        .origin_error_counts
        .as_ref()
        .expect("calibration.origin_error_counts");
    let reference = c
        .reference_error_counts
        .expect("calibration.reference_error_counts");
    for (i, (o, r)) in origin.iter().zip(reference).enumerate() {
        assert!(
            o.abs() <= r.abs() + 1.0,
            "drive {}: origin error {o} counts > reference error {r} + 1",
            i + 1
        );
    }
    assert_eq!(origin.len(), 4, "an origin error per drive");
}

/// A fresh directory for a test's files: `moving-slide-NAME-PID` in the
/// temp directory, emptied first.
pub fn test_dir(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("moving-slide-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).expect("temp dir");
    dir
}

/// A simulated world (`drive-sim up`: hub, plant, four drives) on a free
/// loopback port; stopped when dropped.
pub struct Sim {
    /// The bus for the gateway, `socketcand://127.0.0.1:PORT/can0`.
    pub bus: String,
    /// The mechanical calibration data it wrote.
    pub calibration: PathBuf,
    _process: Guard,
}

/// Start `drive-sim up --bus BUS --calibration DIR/calibration.toml ARGS…`
/// (its log DIR/drive-sim.log) and wait until it has written the
/// calibration data and all four drives are on the bus.
pub fn start_sim<S: AsRef<std::ffi::OsStr>>(bins: &Path, dir: &Path, args: &[S]) -> Sim {
    let bus = format!("socketcand://127.0.0.1:{}/can0", free_port());
    let calibration = dir.join("calibration.toml");
    let log = dir.join("drive-sim.log");
    let child = Command::new(bins.join("drive-sim"))
        .args(["up", "--bus", &bus])
        .arg("--calibration")
        .arg(&calibration)
        .args(args)
        .stdout(std::process::Stdio::null())
        .stderr(std::fs::File::create(&log).expect("log file"))
        .spawn()
        .expect("drive-sim up starts");
    let process = Guard(child);
    wait_for_file(
        &calibration,
        std::time::Duration::from_secs(30),
        "drive-sim up",
    );
    wait_for_drives(&log, 4, std::time::Duration::from_secs(30));
    Sim {
        bus,
        calibration,
        _process: process,
    }
}
