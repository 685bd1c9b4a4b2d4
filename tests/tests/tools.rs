//! System test of the inspection tools: the real `drive-sim up`
//! (the hub on a free loopback port, the plant, four CiA 402 drives) and the
//! real `gateway scan`, `sdo`, `monitor`, `nmt` and `config` against it.
//! Takes a few seconds; the children are always killed.
//!
//! Binaries: `target/<profile>/{drive-sim,gateway}` next to this test's
//! executable, built first with `cargo build --bins` of the same profile.

use std::path::Path;
use std::process::{Command, Output, Stdio};
use std::time::{Duration, Instant};

mod common;
use common::{Guard, bin_dir, build_binaries, free_port, start_sim, test_dir, wait_for_file};

/// Run `gateway ARGS` to completion (at most 20 s).
fn gateway(bins: &Path, args: &[&str]) -> Output {
    gateway_env(bins, args, None)
}

/// As [`gateway`], with `GATEWAY_BUS` set to `bus` (Some) or unset (None,
/// whatever the test's own environment has).
fn gateway_env(bins: &Path, args: &[&str], bus: Option<&str>) -> Output {
    let mut cmd = Command::new(bins.join("gateway"));
    match bus {
        Some(b) => cmd.env("GATEWAY_BUS", b),
        None => cmd.env_remove("GATEWAY_BUS"),
    };
    let mut child = cmd
        .args(args)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("gateway starts");
    let t0 = Instant::now();
    while child.try_wait().expect("wait").is_none() {
        if t0.elapsed() > Duration::from_secs(20) {
            let _ = child.kill();
            panic!("gateway {args:?} did not finish in 20 s");
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    child.wait_with_output().expect("output")
}

fn stdout(o: &Output) -> String {
    String::from_utf8_lossy(&o.stdout).into_owned()
}

#[test]
fn scan_sdo_monitor_and_nmt_against_the_simulation() {
    let bins = bin_dir();
    build_binaries(&bins);
    let dir = test_dir("tools");
    let dump = dir.join("bus.candump");
    let dump_arg = dump.to_str().expect("a UTF-8 temp path");
    let sim = start_sim(
        &bins,
        &dir,
        &[
            "--seed",
            "5",
            "--initial-pose",
            "random",
            "--candump",
            dump_arg,
        ],
    );
    let bus = sim.bus.clone();
    // The drives boot after the plant: wait until all four answer.
    let t0 = Instant::now();
    let scan = loop {
        let o = gateway(&bins, &["scan", "--bus", &bus, "--nodes", "1-8"]);
        assert!(o.status.success(), "scan failed: {o:?}");
        let text = stdout(&o);
        if text.contains("4 node(s) found of 8") || t0.elapsed() > Duration::from_secs(10) {
            break text;
        }
        std::thread::sleep(Duration::from_millis(200));
    };
    assert!(scan.contains("4 node(s) found of 8 asked"), "{scan}");
    for n in 1..=4 {
        let row = scan
            .lines()
            .find(|l| l.starts_with(&format!("{n} ")))
            .unwrap_or_else(|| panic!("no row for node {n}: {scan}"));
        assert!(row.contains("0x00020192 (CiA 402 drive)"), "{row}");
        assert!(
            row.contains(&format!("0x{n:08X}")),
            "serial of node {n}: {row}"
        );
        assert!(
            row.contains("Moving Slide simulated CiA 402 servo drive"),
            "{row}"
        );
        // Heartbeats are off until a master sets 0x1017: scan does not set it.
        assert!(row.contains("(no heartbeat)"), "{row}");
    }

    // --format jsonl: one object per node, then the scan's own
    let o = gateway(
        &bins,
        &["scan", "-i", &bus, "--nodes", "1-8", "--format", "jsonl"],
    );
    assert!(o.status.success(), "{o:?}");
    let lines: Vec<serde_json::Value> = stdout(&o)
        .lines()
        .map(|l| serde_json::from_str(l).unwrap_or_else(|e| panic!("{l:?}: {e}")))
        .collect();
    assert_eq!(lines.len(), 5, "{lines:?}");
    assert_eq!(lines[1]["node"], 2);
    assert_eq!(lines[1]["device_type"], 0x0002_0192);
    assert_eq!(lines[1]["serial"], 2);
    assert_eq!(lines[4]["scan"]["found"], 4);
    let o = gateway(
        &bins,
        &[
            "sdo", "-i", &bus, "--format", "jsonl", "read", "2", "0x1018:4", "--type", "u32",
        ],
    );
    let v: serde_json::Value = serde_json::from_str(stdout(&o).trim()).expect("one JSON object");
    assert_eq!(
        (v["node"].clone(), v["index"].clone(), v["sub"].clone()),
        (2.into(), 0x1018.into(), 4.into())
    );
    assert_eq!(v["value"], "2");
    let o = gateway(
        &bins,
        &[
            "sdo", "-i", &bus, "--format", "jsonl", "read", "1", "0x2999:0",
        ],
    );
    assert_eq!(o.status.code(), Some(4), "an SDO abort exits 4 in JSON too");
    let v: serde_json::Value = serde_json::from_str(stdout(&o).trim()).expect("one JSON object");
    assert_eq!(v["abort"], 0x0602_0000u32);

    // sdo read: typed, raw, and an abort (non-zero exit, with its text).
    let o = gateway(
        &bins,
        &[
            "sdo", "--bus", &bus, "read", "2", "0x1018:4", "--type", "u32",
        ],
    );
    assert!(o.status.success(), "{o:?}");
    assert_eq!(stdout(&o).trim(), "node 2 0x1018:0x04 = 2");
    let o = gateway(&bins, &["sdo", "--bus", &bus, "read", "1", "0x1000"]);
    assert!(stdout(&o).contains("= 0x00020192 (131474)"), "{o:?}");
    let o = gateway(&bins, &["sdo", "--bus", &bus, "read", "1", "0x2999:0"]);
    assert_eq!(o.status.code(), Some(4), "an SDO abort exits 4");
    assert!(
        stdout(&o).contains("abort 0x06020000 Object does not exist in the object dictionary"),
        "{o:?}"
    );
    // With the drive's EDS (drive-sim eds): named, typed from the file, and
    // a write to a read-only object refused before anything is sent.
    let eds = dir.join("drive.eds");
    let o = Command::new(bins.join("drive-sim"))
        .args(["eds", "--out"])
        .arg(&eds)
        .output()
        .expect("drive-sim eds runs");
    assert!(o.status.success(), "{o:?}");
    let eds_arg = format!("2={}", eds.display());
    let o = gateway(
        &bins,
        &[
            "sdo", "--bus", &bus, "--eds", &eds_arg, "read", "2", "0x1008",
        ],
    );
    assert!(o.status.success(), "{o:?}");
    let line = stdout(&o);
    assert!(
        line.starts_with("node 2 0x1008:0x00 (") && line.contains("= \""),
        "the name from the EDS, the value as a VISIBLE_STRING: {line}"
    );
    let o = gateway(
        &bins,
        &[
            "sdo", "--bus", &bus, "--eds", &eds_arg, "write", "2", "0x1000", "1",
        ],
    );
    assert_eq!(o.status.code(), Some(6), "refused by a check: exits 6");
    assert!(
        String::from_utf8_lossy(&o.stderr).contains("in the EDS: not written"),
        "{o:?}"
    );
    // The same from a configuration's `[[drives]] eds` (relative to it).
    let cfg = dir.join("with-eds.toml");
    let default = gateway(&bins, &["config", "--print-default"]);
    std::fs::write(
        &cfg,
        format!(
            "{}\n[[drives]]\nnode = 2\neds = \"drive.eds\"\n",
            stdout(&default)
        ),
    )
    .unwrap();
    let cfg_arg = cfg.display().to_string();
    let o = gateway(
        &bins,
        &[
            "sdo", "--bus", &bus, "--config", &cfg_arg, "read", "2", "0x6041",
        ],
    );
    assert!(o.status.success(), "{o:?}");
    let line = stdout(&o);
    assert!(
        line.starts_with("node 2 0x6041:0x00 (Statusword) = "),
        "{line}"
    );
    // A node that is not there: no answer, non-zero exit.
    let o = gateway(
        &bins,
        &[
            "sdo",
            "--bus",
            &bus,
            "--timeout",
            "100ms",
            "read",
            "9",
            "0x1000",
        ],
    );
    assert_eq!(o.status.code(), Some(5), "no answer in time exits 5");
    assert!(stdout(&o).contains("no answer"), "{o:?}");

    // Monitor (transmits nothing) while node 3 is told to send heartbeats.
    let mut mon = Command::new(bins.join("gateway"))
        .args(["monitor", "--bus", &bus, "--duration", "2s"])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("monitor starts");
    // Readiness, not a sleep: the monitor says so once it is on the bus.
    let stderr = mon.stderr.take().expect("monitor stderr");
    let (ready_tx, ready_rx) = std::sync::mpsc::channel();
    std::thread::spawn(move || {
        use std::io::BufRead;
        for line in std::io::BufReader::new(stderr)
            .lines()
            .map_while(Result::ok)
        {
            if line.starts_with("monitor: listening on ") {
                let _ = ready_tx.send(());
            }
        }
    });
    let mon = Guard(mon);
    ready_rx
        .recv_timeout(Duration::from_secs(30))
        .expect("the monitor did not say it is listening within 30 s");
    // sdo write without --type learns the length (2 bytes) from a read.
    let o = gateway(&bins, &["sdo", "--bus", &bus, "write", "3", "0x1017", "50"]);
    assert!(o.status.success(), "{o:?}");
    assert!(
        stdout(&o).contains("0x1017:0x00 := 50 (U16) confirmed"),
        "{o:?}"
    );
    let mut mon = mon;
    let t0 = Instant::now();
    while mon.0.try_wait().expect("wait").is_none() {
        assert!(
            t0.elapsed() < Duration::from_secs(10),
            "monitor did not stop"
        );
        std::thread::sleep(Duration::from_millis(50));
    }
    let out = {
        use std::io::Read;
        let mut s = String::new();
        mon.0
            .stdout
            .take()
            .expect("stdout")
            .read_to_string(&mut s)
            .expect("read");
        s
    };
    assert!(
        out.contains(
            "SDO client->server node 3: write producer heartbeat time 0x1017:0x00 expedited 2 bytes 32 00 (0x0032) = 50 ms"
        ),
        "{out}"
    );
    assert!(
        out.contains(
            "SDO server->client node 3: write producer heartbeat time 0x1017:0x00 confirmed"
        ),
        "{out}"
    );
    assert!(out.contains("heartbeat node 3: pre-operational"), "{out}");
    assert!(out.contains("summary: "), "{out}");
    assert!(out.contains("heartbeat                3"), "{out}");

    // --count stops the monitor; node 3's heartbeat keeps it fed.
    let o = gateway(&bins, &["monitor", "--bus", &bus, "--count", "3"]);
    assert!(o.status.success());
    assert!(stdout(&o).contains("summary: 3 frames"), "{o:?}");

    // Now scan sees node 3's NMT state.
    let o = gateway(&bins, &["scan", "--bus", &bus, "--nodes", "3"]);
    assert!(stdout(&o).contains("pre-operational"), "{o:?}");

    // NMT reset communication: every node boots again.
    let o = gateway(
        &bins,
        &["nmt", "--bus", &bus, "reset-comm", "all", "--wait", "1s"],
    );
    assert!(o.status.success(), "{o:?}");
    let text = stdout(&o);
    for n in 1..=4 {
        assert!(
            text.lines()
                .any(|l| l.starts_with("boot-ups") && l.contains(&n.to_string())),
            "boot-up of node {n}: {text}"
        );
    }

    // The hub's log of all this decodes without a bad line.
    std::thread::sleep(Duration::from_millis(300));
    let o = gateway(&bins, &["decode", dump.to_str().expect("UTF-8 path")]);
    assert!(o.status.success());
    let text = stdout(&o);
    assert!(text.contains(" 0 bad lines"), "{text}");
    assert!(text.contains("NMT reset communication all nodes"), "{text}");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn write_commands_refuse_a_real_bus_without_yes() {
    let bins = bin_dir();
    build_binaries(&bins);
    // Refused before the bus is opened: no CAN needed.
    for args in [
        &["nmt", "--bus", "can0", "start", "all"][..],
        &[
            "sdo", "--bus", "can0", "write", "1", "0x6040", "15", "--type", "u16",
        ][..],
        &[
            "sdo",
            "--bus",
            "socketcand://192.0.2.1:29536/can0",
            "write",
            "1",
            "0x1017",
            "0",
        ][..],
    ] {
        let o = gateway(&bins, args);
        assert_eq!(o.status.code(), Some(6), "{args:?}: refused, exits 6");
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(
            err.contains("not a virtual bus") && err.contains("--yes"),
            "{err}"
        );
    }
}

#[test]
fn exit_statuses_for_usage_and_an_unreachable_bus() {
    let bins = bin_dir();
    build_binaries(&bins);
    // bad arguments (clap), and a --bus that does not read
    let o = gateway(&bins, &["sdo", "--bus", "mem", "read", "300", "0x1000"]);
    assert_eq!(o.status.code(), Some(2), "{o:?}");
    let o = gateway(&bins, &["scan", "--bus", "nonsense://x"]);
    assert_eq!(o.status.code(), Some(2), "{o:?}");
    // nobody listens on a free port: the bus is unreachable
    let bus = format!("socketcand://127.0.0.1:{}/can0", free_port());
    let o = gateway(&bins, &["scan", "--bus", &bus]);
    assert_eq!(o.status.code(), Some(3), "{o:?}");
    let dir = common::test_dir("exit-statuses");
    let report = dir.join("report");
    let report = report.to_str().expect("a UTF-8 temp path");
    let o = gateway(
        &bins,
        &[
            "home",
            "--bus",
            &bus,
            "--pace",
            "fast",
            "--report-dir",
            report,
        ],
    );
    assert_eq!(o.status.code(), Some(3), "{o:?}");
    // a real bus without --enable-motion: refused before it is opened
    let o = gateway(&bins, &["home", "--bus", "can0"]);
    assert_eq!(o.status.code(), Some(6), "{o:?}");
    // the bus given as -i (candump's interface) or by GATEWAY_BUS: the same
    // unreachable bus, the same status; without any, usage
    let o = gateway(&bins, &["scan", "-i", &bus]);
    assert_eq!(o.status.code(), Some(3), "-i: {o:?}");
    let o = gateway_env(&bins, &["scan"], Some(&bus));
    assert_eq!(o.status.code(), Some(3), "GATEWAY_BUS: {o:?}");
    let o = gateway_env(&bins, &["sdo", "read", "1", "0x1000"], Some(&bus));
    assert_eq!(o.status.code(), Some(3), "GATEWAY_BUS for sdo: {o:?}");
    let o = gateway_env(&bins, &["home"], Some("can0"));
    assert_eq!(
        o.status.code(),
        Some(6),
        "GATEWAY_BUS=can0 is still gated: {o:?}"
    );
    let o = gateway_env(&bins, &["scan"], None);
    assert_eq!(o.status.code(), Some(2), "no bus at all: {o:?}");
    assert!(
        String::from_utf8_lossy(&o.stderr).contains("--bus"),
        "{o:?}"
    );
}

#[test]
fn config_print_default_and_check() {
    let bins = bin_dir();
    build_binaries(&bins);
    let o = gateway(&bins, &["config", "--print-default"]);
    assert!(o.status.success());
    let default = stdout(&o);
    assert!(default.contains("[bus]") && default.contains("node_ids = [1, 2, 3, 4]"));
    let dir = std::env::temp_dir().join(format!("moving-slide-config-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("temp dir");
    let good = dir.join("good.toml");
    std::fs::write(&good, &default).expect("write");
    let o = gateway(&bins, &["config", "--check", good.to_str().expect("UTF-8")]);
    assert!(o.status.success());
    assert_eq!(stdout(&o).trim(), "ok");
    let bad = dir.join("bad.toml");
    std::fs::write(
        &bad,
        default.replace("sync_period_us = 2000", "sync_period_us = \"fast\""),
    )
    .expect("write");
    let o = gateway(&bins, &["config", "--check", bad.to_str().expect("UTF-8")]);
    assert_eq!(
        o.status.code(),
        Some(2),
        "a file that does not read is usage: 2"
    );
    let text = stdout(&o);
    assert!(
        text.contains("bad.toml") && text.contains("sync_period_us"),
        "{text}"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn decode_fails_when_no_line_decodes_and_keeps_bad_lines_short() {
    let bins = bin_dir();
    build_binaries(&bins);
    let dir = std::env::temp_dir().join(format!("moving-slide-decode-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("temp dir");
    let junk = dir.join("junk.log");
    std::fs::write(&junk, format!("not a log\n{}\n", "z".repeat(100_000))).expect("write");
    let o = gateway(&bins, &["decode", junk.to_str().expect("UTF-8")]);
    assert!(!o.status.success(), "nothing decoded is a failure");
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains("no candump -L frame line decoded"), "{err}");
    let out = stdout(&o);
    assert!(
        out.len() < 2_000,
        "bad lines echoed short: {} bytes",
        out.len()
    );
    let good = dir.join("good.log");
    std::fs::write(&good, "(1700000000.000000) vcan0 080#\n").expect("write");
    let o = gateway(&bins, &["decode", good.to_str().expect("UTF-8")]);
    assert!(o.status.success(), "{}", stdout(&o));
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn monitor_prints_its_summary_when_the_hub_goes_away() {
    let bins = bin_dir();
    build_binaries(&bins);
    let dir = std::env::temp_dir().join(format!("moving-slide-monhub-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).expect("temp dir");
    let port = free_port();
    let bus = format!("socketcand://127.0.0.1:{port}/can0");
    let hub = Command::new(bins.join("drive-sim"))
        .args(["hub", "--listen", &format!("127.0.0.1:{port}")])
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .expect("hub starts");
    let mut hub = Guard(hub);
    let t0 = Instant::now();
    while std::net::TcpStream::connect(("127.0.0.1", port)).is_err() {
        assert!(t0.elapsed() < Duration::from_secs(20), "hub not listening");
        std::thread::sleep(Duration::from_millis(50));
    }
    let out_path = dir.join("monitor.out");
    let err_path = dir.join("monitor.err");
    let mon = Command::new(bins.join("gateway"))
        .args(["monitor", "--bus", &bus])
        .stdout(std::fs::File::create(&out_path).expect("out file"))
        .stderr(std::fs::File::create(&err_path).expect("err file"))
        .spawn()
        .expect("monitor starts");
    let mut mon = Guard(mon);
    wait_for_file(&err_path, Duration::from_secs(10), "monitor");
    // an NMT frame on the bus until the monitor has printed it
    let t0 = Instant::now();
    while !std::fs::read_to_string(&out_path)
        .unwrap_or_default()
        .contains("NMT")
    {
        let o = gateway(&bins, &["nmt", "--bus", &bus, "start", "5"]);
        assert!(o.status.success(), "{o:?}");
        assert!(
            t0.elapsed() < Duration::from_secs(10),
            "the monitor saw no frame"
        );
        std::thread::sleep(Duration::from_millis(100));
    }
    let _ = hub.0.kill();
    let _ = hub.0.wait();
    let t0 = Instant::now();
    let status = loop {
        if let Some(st) = mon.0.try_wait().expect("wait") {
            break st;
        }
        assert!(
            t0.elapsed() < Duration::from_secs(10),
            "the monitor did not notice the hub gone"
        );
        std::thread::sleep(Duration::from_millis(50));
    };
    let out = std::fs::read_to_string(&out_path).unwrap_or_default();
    let err = std::fs::read_to_string(&err_path).unwrap_or_default();
    assert_eq!(status.code(), Some(3), "the bus lost: exits 3: {err}");
    assert!(out.contains("summary: "), "the summary printed: {out}");
    assert!(err.contains("the bus failed"), "{err}");
    let _ = std::fs::remove_dir_all(&dir);
}

/// `gateway axis` to completion (at most `limit`, killed after), its log in
/// `log`.
fn axis(bins: &Path, args: &[&str], log: &Path, limit: Duration) -> Output {
    let mut child = Command::new(bins.join("gateway"))
        .env_remove("GATEWAY_BUS")
        .arg("axis")
        .args(args)
        .stdout(Stdio::piped())
        .stderr(std::fs::File::create(log).expect("log file"))
        .spawn()
        .expect("gateway starts");
    let t0 = Instant::now();
    while child.try_wait().expect("wait").is_none() {
        if t0.elapsed() > limit {
            let _ = child.kill();
            panic!(
                "gateway axis {args:?} did not finish in {limit:?} ({})",
                log.display()
            );
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    child.wait_with_output().expect("output")
}

/// One-axis commissioning against the simulated world: a jog and a drive's
/// own homing move one leg while the other drives stay disabled (their
/// RPDO1 controlword never Enable operation); refusals before anything
/// moves name what they check.
#[test]
fn axis_jog_and_home_move_one_drive_while_the_others_stay_disabled() {
    let bins = bin_dir();
    build_binaries(&bins);
    let dir = test_dir("axis");
    let dump = dir.join("bus.candump");
    let truth = dir.join("truth.csv");
    let sim = start_sim(
        &bins,
        &dir,
        &[
            "--seed".as_ref(),
            "5".as_ref(),
            "--candump".as_ref(),
            dump.as_os_str(),
            "--truth".as_ref(),
            truth.as_os_str(),
        ],
    );
    let bus = sim.bus.as_str();
    let quick = Duration::from_secs(20);
    let log = dir.join("refused.log");
    // Refused before the bus is opened: usage (2), the safety gate (6).
    for (args, status, needle) in [
        (
            &[
                "jog",
                "-i",
                bus,
                "--node",
                "2",
                "--velocity",
                "100",
                "--for",
                "1s",
            ][..],
            2,
            "limits.speed_limit_m_per_s",
        ),
        (
            &[
                "jog",
                "-i",
                bus,
                "--node",
                "2",
                "--velocity",
                "50",
                "--for",
                "20s",
            ],
            2,
            "stroke",
        ),
        (
            &[
                "jog",
                "-i",
                bus,
                "--node",
                "9",
                "--velocity",
                "5",
                "--for",
                "1s",
            ],
            2,
            "bus.node_ids",
        ),
        (
            &[
                "jog",
                "-i",
                "can0",
                "--node",
                "2",
                "--velocity",
                "5",
                "--for",
                "1s",
            ],
            6,
            "--enable-motion",
        ),
    ] {
        let o = axis(&bins, args, &log, quick);
        let err = std::fs::read_to_string(&log).unwrap_or_default();
        assert_eq!(o.status.code(), Some(status), "{args:?}: {err}");
        assert!(err.contains(needle), "{args:?}: {err}");
    }
    let slow = Duration::from_secs(180);
    let jog_log = dir.join("jog.log");
    let jog = |node: &'static str, v: &'static str, t: &'static str, extra: &[&'static str]| {
        let mut a = vec![
            "jog",
            "-i",
            bus,
            "--pace",
            "fast",
            "--node",
            node,
            "--velocity",
            v,
        ];
        a.extend(["--for", t]);
        a.extend(extra);
        a
    };
    // drive-sim offers profile velocity: the gateway's loop, forced, first
    let o = axis(
        &bins,
        &jog("2", "5", "1s", &["--mode", "cst"]),
        &jog_log,
        slow,
    );
    let line = stdout(&o);
    assert!(o.status.success(), "jog: {line} ({})", jog_log.display());
    let pv_log = dir.join("jog-pv.log");
    let o = axis(&bins, &jog("1", "-4", "500ms", &[]), &pv_log, slow);
    let pv_line = stdout(&o);
    let pv_text = std::fs::read_to_string(&pv_log).unwrap_or_default();
    assert!(
        o.status.success(),
        "pv jog: {pv_line} ({})",
        pv_log.display()
    );
    assert!(pv_text.contains("mode=\"profile velocity\""), "{pv_text}");
    let pv_mm: f64 = pv_line
        .split("jogged ")
        .nth(1)
        .and_then(|r| r.split(' ').next())
        .and_then(|v| v.parse().ok())
        .unwrap_or_else(|| panic!("no travel in {pv_line:?}"));
    // 4 mm/s for 0.5 s with 40 ms ramps at each end: about 2 mm
    assert!(
        (-2.3..-1.6).contains(&pv_mm),
        "profile velocity jog: {pv_line}"
    );
    // "drive 2: jogged +3.109 mm in …"
    let mm: f64 = line
        .split("jogged ")
        .nth(1)
        .and_then(|r| r.split(' ').next())
        .and_then(|v| v.parse().ok())
        .unwrap_or_else(|| panic!("no travel in {line:?}"));
    assert!(mm > 1.0 && mm < 6.0, "jogged {mm} mm for 5 mm commanded");
    let home_log = dir.join("home.log");
    let o = axis(
        &bins,
        &[
            "home", "-i", bus, "--pace", "fast", "--node", "3", "--method", "20",
        ],
        &home_log,
        slow,
    );
    assert!(
        o.status.success() && stdout(&o).contains("drive 3: homed by method 20"),
        "home: {} ({})",
        stdout(&o),
        home_log.display()
    );
    let o = axis(
        &bins,
        &[
            "home", "-i", bus, "--pace", "fast", "--node", "3", "--method", "7",
        ],
        &log,
        slow,
    );
    let err = std::fs::read_to_string(&log).unwrap_or_default();
    assert_eq!(o.status.code(), Some(6), "method 7: {err}");
    assert!(err.contains("0x60E3"), "{err}");
    drop(sim);
    // The bus: only the moving drive was ever told Enable operation.
    let frames = std::fs::read_to_string(&dump).expect("candump log");
    let enabled = |n: u8| {
        frames
            .lines()
            .filter(|l| l.contains(&format!(" 20{n}#0F00")) || l.contains(&format!(" 20{n}#1F00")))
            .count()
    };
    assert!(
        enabled(1) > 100 && enabled(2) > 100 && enabled(3) > 100,
        "the moving drives' RPDO1s"
    );
    assert_eq!(enabled(4), 0, "drive 4 never enabled");
    // profile velocity: 0x60FF written to node 1 (-4 mm/s), then zero
    let pv_writes: Vec<&str> = frames
        .lines()
        .filter(|l| l.contains(" 601#23FF6000"))
        .collect();
    assert_eq!(
        pv_writes.len(),
        3,
        "0x60FF: zero before mode 3, -4 mm/s, zero: {pv_writes:?}"
    );
    // The truth: leg 2 moved by what the gateway measured (its counts).
    let rows: Vec<Vec<f64>> = std::fs::read_to_string(&truth)
        .expect("truth log")
        .lines()
        .skip(1)
        .map(|l| l.split(',').filter_map(|x| x.parse().ok()).collect())
        .collect();
    // "… (676 cycles), at rest": the jog's last row
    let cycles: usize = line
        .split(" cycles)")
        .next()
        .and_then(|r| r.rsplit('(').next())
        .and_then(|v| v.parse().ok())
        .unwrap_or_else(|| panic!("no cycle count in {line:?}"));
    let (first, last) = (&rows[0], &rows[cycles.min(rows.len()) - 1]);
    let true_mm = (last[6] - first[6]) * 1e3;
    assert!(
        (true_mm - mm).abs() < 0.05,
        "leg 2 moved {true_mm:.3} mm in the truth log, {mm:.3} mm by its counts"
    );
    eprintln!(
        "MEASURED axis jog: drive 2 (CST) {mm:+.3} mm by its counts, {true_mm:+.3} mm true; \
         drive 1 (profile velocity) {pv_mm:+.3} mm"
    );
}
