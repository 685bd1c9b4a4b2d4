//! `drive-sim up` as processes: SIGTERM stops every child and exits 0; a child
//! that dies makes `up` stop the others and exit non-zero; no orphan remains.

#![allow(clippy::unwrap_used)] // a test file: a failed unwrap is a failed test

use std::process::{Child, Command};
use std::time::{Duration, Instant};

fn children(pid: u32) -> Vec<u32> {
    let mut out = Vec::new();
    if let Ok(tasks) = std::fs::read_dir(format!("/proc/{pid}/task")) {
        for t in tasks.flatten() {
            if let Ok(s) = std::fs::read_to_string(t.path().join("children")) {
                out.extend(s.split_whitespace().filter_map(|p| p.parse::<u32>().ok()));
            }
        }
    }
    out
}

fn alive(pid: u32) -> bool {
    std::fs::read_to_string(format!("/proc/{pid}/stat")).is_ok_and(|s| !s.contains(") Z "))
}

#[allow(clippy::zombie_processes)] // the callers wait for it (wait_exit)
fn start_up(port: u16, dir: &std::path::Path) -> (Child, Vec<u32>) {
    let up = Command::new(env!("CARGO_BIN_EXE_drive-sim"))
        .args([
            "up",
            "--bus",
            &format!("socketcand://127.0.0.1:{port}/can0"),
            "--seed",
            "5",
        ])
        .arg("--link")
        .arg(dir.join("p.sock"))
        .env("RUST_LOG", "warn")
        .spawn()
        .unwrap();
    let deadline = Instant::now() + Duration::from_secs(20);
    loop {
        let kids = children(up.id());
        if kids.len() == 6 {
            return (up, kids);
        }
        assert!(
            Instant::now() < deadline,
            "up started {} children",
            kids.len()
        );
        std::thread::sleep(Duration::from_millis(50));
    }
}

fn wait_exit(up: &mut Child) -> std::process::ExitStatus {
    let deadline = Instant::now() + Duration::from_secs(15);
    loop {
        if let Some(s) = up.try_wait().unwrap() {
            return s;
        }
        assert!(Instant::now() < deadline, "up did not exit");
        std::thread::sleep(Duration::from_millis(50));
    }
}

fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

#[test]
fn sigterm_stops_everything_and_exits_zero() {
    let dir = tempfile::tempdir().unwrap();
    let (mut up, kids) = start_up(free_port(), dir.path());
    std::thread::sleep(Duration::from_millis(500));
    nix::sys::signal::kill(
        nix::unistd::Pid::from_raw(up.id() as i32),
        nix::sys::signal::Signal::SIGTERM,
    )
    .unwrap();
    assert!(wait_exit(&mut up).success());
    std::thread::sleep(Duration::from_millis(300));
    assert!(kids.iter().all(|k| !alive(*k)), "orphans left");
}

#[test]
fn a_dying_child_stops_the_rest_and_fails() {
    let dir = tempfile::tempdir().unwrap();
    let (mut up, kids) = start_up(free_port(), dir.path());
    std::thread::sleep(Duration::from_millis(500));
    let victim = *kids.last().unwrap();
    nix::sys::signal::kill(
        nix::unistd::Pid::from_raw(victim as i32),
        nix::sys::signal::Signal::SIGKILL,
    )
    .unwrap();
    assert!(
        !wait_exit(&mut up).success(),
        "up exits non-zero when a child dies"
    );
    std::thread::sleep(Duration::from_millis(300));
    assert!(kids.iter().all(|k| !alive(*k)), "orphans left");
}

#[test]
fn a_child_refusing_its_arguments_is_reported_at_once_with_its_message() {
    let dir = tempfile::tempdir().unwrap();
    let out = Command::new(env!("CARGO_BIN_EXE_drive-sim"))
        .args([
            "up",
            "--bus",
            &format!("socketcand://127.0.0.1:{}/can0", free_port()),
            "--initial-pose",
            "nan,0,0",
        ])
        .arg("--link")
        .arg(dir.path().join("p.sock"))
        .env("RUST_LOG", "warn")
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success());
    // The plant's own error, then up naming the plant; not a timeout.
    assert!(stderr.contains("initial"), "{stderr}");
    assert!(stderr.contains("plant exited"), "{stderr}");
    assert!(!stderr.contains("timed out"), "{stderr}");
}

/// `--eds` with a value that does not read: `drive` and `up` exit non-zero
/// at once, naming the file, the line, the section and the key, before a
/// drive reaches the plant or the bus (no plant listens here: a drive that
/// tried would wait its 10 s connect timeout) and before `up` starts a child.
#[test]
fn an_eds_that_does_not_read_stops_drive_and_up_before_the_bus() {
    let dir = tempfile::tempdir().unwrap();
    let own =
        std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/eds/drive-sim.eds")).unwrap();
    // 0x6060 (INTEGER8) := 0x1FF, which does not fit
    let mut lines: Vec<String> = own.lines().map(str::to_owned).collect();
    let line = lines.iter().position(|l| l == "[6060]").unwrap() + 1;
    let default = line
        + lines[line..]
            .iter()
            .position(|l| l.starts_with("DefaultValue="))
            .unwrap();
    lines[default] = "DefaultValue=0x1FF".to_owned();
    let bad = lines.join("\n") + "\n";
    assert_ne!(bad, own, "the fixture changed the file");
    let path = dir.path().join("bad.eds");
    std::fs::write(&path, bad).unwrap();
    let want = format!("{}: line {line}: [6060] DefaultValue: ", path.display());
    for args in [
        vec!["drive", "--node", "1", "--bus", "mem", "--link"],
        vec!["up", "--bus", "mem", "--link"],
    ] {
        let started = Instant::now();
        let out = Command::new(env!("CARGO_BIN_EXE_drive-sim"))
            .args(&args)
            .arg(dir.path().join("p.sock"))
            .arg("--eds")
            .arg(&path)
            .env("RUST_LOG", "warn")
            .output()
            .unwrap();
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert!(!out.status.success(), "{args:?}: {stderr}");
        assert!(stderr.contains(&want), "{args:?}: {stderr}");
        assert!(
            started.elapsed() < Duration::from_secs(5),
            "{args:?}: before the plant's connect timeout"
        );
        assert!(!stderr.contains("plant exited"), "{args:?}: {stderr}");
    }
}
