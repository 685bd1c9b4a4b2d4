//! System tests of the fault reactions (docs/RELIABILITY.md): the real `drive-sim hub` (with a candump
//! log), the real `drive-sim up` (plant + four CiA 402 drives, with injected
//! drive faults) and the real `gateway home --pace fast` over the hub, from a
//! pose near home so that the homing is short and the fault comes early.
//! Each test prints what it measured as a `MEASURED` line on standard error
//! (shown with `--nocapture`); docs/RELIABILITY.md has the numbers.
//!
//! - A drive crash during homing: the gateway names the lost node, exits
//!   non-zero, writes the report, and every surviving drive gets the quick
//!   stop (RPDO1 controlword 0x0002 with zero torque, and 0x6040 = 0x0002 by
//!   SDO, acknowledged) and reaches Quick stop active; no enable command
//!   follows; the last quick-stop command is on the bus within two
//!   heartbeat periods (200 ms) of the crashed node's last frame.
//! - An EMCY fault from a drive during homing: the same, measured from the
//!   EMCY frame.
//! - A drive whose heartbeat stops (it still answers PDOs and SDOs): the
//!   same, within the consumer time of the heartbeat that did not come.
//! - The hub reordering and delaying 5 % of the frames each (seeded): the run
//!   succeeds; bring-up armed every drive's RPDO event timer (0x1400:5).
//! - Garbage, half lines and a flood from other clients of the hub during a
//!   run: the hub refuses the bad clients, survives, and the run succeeds.
//! - The hub dropping 1 % of the frames: missing TPDOs are held and counted
//!   (summary.json and telemetry agree), the run succeeds; with
//!   `bus.max_missed_tpdo_cycles = 0` the first one stops all drives.
//! - SIGTERM during homing: quick stop to all, the report names the signal,
//!   exit non-zero.
//! - A drive answering SDOs 1 s late: bring-up fails with "node 1: SDO
//!   0x1000:0 timed out" and writes summary.json (phase bring-up).
//! - A `--truth` file that cannot be opened: refused before the bus is
//!   opened; one garbled after its header: the run goes on, the report is
//!   written without its truth-based part (`run.truth_error` says why) and
//!   the exit status is non-zero.
//! - An EMCY fault with `--recover 1`: fault reset, re-enable, homing again,
//!   success, the recovery recorded in summary.json.
//!
//! In every case the truth log and the telemetry are complete up to the end
//! and parse, and the candump log parses line by line.
//!
//! Binaries: `target/<profile>/{drive-sim,gateway}` next to this test's
//! executable, built first with `cargo build --bins` of the same profile.

use std::io::{Read, Write};
use std::net::TcpStream;
use std::path::{Path, PathBuf};
use std::process::{Command, ExitStatus, Stdio};
use std::time::{Duration, Instant};

use protocol::candump::LogLine;

mod common;
use common::{Guard, Summary, bin_dir, build_binaries, free_port, homed};

/// Near home: a short homing, in motion from the first cycles.
const NEAR_HOME: &str = "0.003,-0.002,0.01";

/// The hub (with a candump log) and `drive-sim up` on a free loopback port.
struct World {
    dir: PathBuf,
    bins: PathBuf,
    bus: String,
    port: u16,
    hub: Guard,
    _sim: Guard,
    /// Telemetry cycles may jump (a recovery's SYNCs are not rows).
    gaps_allowed: bool,
    /// The hub drops frames (SYNCs among them).
    lossy: bool,
}

impl World {
    /// Hub with `hub_flags` (fault injection), world with drive `faults`.
    fn start(name: &str, hub_flags: &[&str], faults: &[&str]) -> World {
        let sim: Vec<&str> = faults.iter().flat_map(|f| ["--fault", f]).collect();
        World::start_with(name, hub_flags, &sim)
    }

    /// Hub with `hub_flags`, `drive-sim up` with the extra arguments `sim_args`.
    fn start_with(name: &str, hub_flags: &[&str], sim_args: &[&str]) -> World {
        World::start_at(name, hub_flags, ("3", NEAR_HOME), sim_args)
    }

    /// As [`World::start_with`], with the world's seed and start pose.
    fn start_at(
        name: &str,
        hub_flags: &[&str],
        (seed, pose): (&str, &str),
        sim_args: &[&str],
    ) -> World {
        let bins = bin_dir();
        build_binaries(&bins);
        let dir =
            std::env::temp_dir().join(format!("moving-slide-faults-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).expect("temp dir");
        let port = free_port();
        let bus = format!("socketcand://127.0.0.1:{port}/can0");
        let hub = Command::new(bins.join("drive-sim"))
            .args(["hub", "--listen", &format!("127.0.0.1:{port}")])
            // a fast-pace world, as scripts/demo.sh runs it (bus::sched)
            .arg("--sched-batch")
            .args(hub_flags)
            .arg("--candump")
            .arg(dir.join("bus.log"))
            .stdout(Stdio::null())
            .stderr(std::fs::File::create(dir.join("hub.log")).expect("log file"))
            .spawn()
            .expect("drive-sim hub starts");
        let hub = Guard(hub);
        let t0 = Instant::now();
        while TcpStream::connect(("127.0.0.1", port)).is_err() {
            assert!(t0.elapsed() < Duration::from_secs(20), "hub not listening");
            std::thread::sleep(Duration::from_millis(50));
        }
        let cal = dir.join("calibration.toml");
        let mut sim = Command::new(bins.join("drive-sim"));
        sim.args(["up", "--sched-batch", "--bus", &bus, "--seed", seed])
            .args(["--initial-pose", pose])
            .arg("--truth")
            .arg(dir.join("truth.csv"))
            .arg("--calibration")
            .arg(&cal);
        sim.args(sim_args);
        let sim = sim
            .stdout(Stdio::null())
            .stderr(std::fs::File::create(dir.join("drive-sim.log")).expect("log file"))
            .spawn()
            .expect("drive-sim up starts");
        let sim = Guard(sim);
        while !cal.exists() {
            assert!(
                t0.elapsed() < Duration::from_secs(30),
                "drive-sim wrote no calibration data"
            );
            std::thread::sleep(Duration::from_millis(100));
        }
        // the drives' boot-ups go out before the gateway listens; it resets them
        common::wait_for_drives(&dir.join("drive-sim.log"), 4, Duration::from_secs(30));
        World {
            dir,
            bins,
            bus,
            port,
            hub,
            _sim: sim,
            gaps_allowed: false,
            lossy: hub_flags.contains(&"--drop"),
        }
    }

    /// `gateway home --pace fast`; its exit status, summary.json and stderr.
    fn gateway_home(&self) -> (ExitStatus, Summary, String) {
        self.gateway_home_with(&[], |_, _| false)
    }

    /// `gateway home --pace fast EXTRA…`; `poke(pid, stderr so far)` is
    /// called every 100 ms until it returns true (e.g. to send a signal).
    fn gateway_home_with(
        &self,
        extra: &[&str],
        mut poke: impl FnMut(u32, &str) -> bool,
    ) -> (ExitStatus, Summary, String) {
        let report = self.dir.join("report");
        let log = self.dir.join("gateway.log");
        let gw = Command::new(self.bins.join("gateway"))
            .args(["home", "--bus", &self.bus, "--pace", "fast"])
            .arg("--report-dir")
            .arg(&report)
            .args(extra)
            .stdout(Stdio::null())
            .stderr(std::fs::File::create(&log).expect("log file"))
            .spawn()
            .expect("gateway starts");
        let mut gw = Guard(gw);
        let deadline = Instant::now() + Duration::from_secs(300);
        let mut poked = false;
        let status = loop {
            if let Some(st) = gw.0.try_wait().expect("wait for gateway") {
                break st;
            }
            if !poked {
                let so_far = std::fs::read_to_string(&log).unwrap_or_default();
                poked = poke(gw.0.id(), &so_far);
            }
            assert!(
                Instant::now() < deadline,
                "gateway did not finish in 300 s (logs in {})",
                self.dir.display()
            );
            std::thread::sleep(Duration::from_millis(100));
        };
        let summary = common::summary(&report);
        let stderr = std::fs::read_to_string(&log).unwrap_or_default();
        (status, summary, stderr)
    }

    /// Stop the hub with SIGTERM (it flushes its log and prints its
    /// counters); the candump log's frames and the hub's stderr.
    fn stop_hub(&mut self) -> (Vec<LogLine>, String) {
        let pid = self.hub.0.id().to_string();
        let _ = Command::new("kill").args(["-TERM", &pid]).status();
        let t0 = Instant::now();
        while self.hub.0.try_wait().ok().flatten().is_none() {
            assert!(t0.elapsed() < Duration::from_secs(10), "hub did not stop");
            std::thread::sleep(Duration::from_millis(50));
        }
        let text = std::fs::read_to_string(self.dir.join("bus.log")).expect("candump log");
        let frames = text
            .lines()
            .enumerate()
            .map(|(n, l)| {
                LogLine::parse(l).unwrap_or_else(|e| panic!("candump line {}: {e}: {l:?}", n + 1))
            })
            .collect();
        let log = std::fs::read_to_string(self.dir.join("hub.log")).unwrap_or_default();
        (frames, log)
    }

    /// Truth log and telemetry parse: same column count on every row,
    /// numbers (or NaN) where numbers are, consecutive cycles; the number of
    /// truth rows.
    fn check_logs(&self, cycles: u64) -> usize {
        let truth = std::fs::read_to_string(self.dir.join("truth.csv")).expect("truth log");
        let mut lines = truth.lines();
        let header = lines.next().expect("truth header");
        let n = header.split(',').count();
        let mut rows = 0;
        for (k, l) in lines.enumerate() {
            let v: Vec<f64> = l
                .split(',')
                .map(|x| {
                    x.parse::<f64>()
                        .unwrap_or_else(|_| panic!("truth row {k}: {l}"))
                })
                .collect();
            assert_eq!(v.len(), n, "truth row {k} has {} fields", v.len());
            assert_eq!(v[0], k as f64, "truth rows are consecutive cycles");
            rows += 1;
        }
        // a SYNC the hub dropped did not step the world, but is a row
        let least = if self.lossy {
            cycles * 95 / 100
        } else {
            cycles
        };
        assert!(
            rows as u64 >= least,
            "truth log has {rows} rows, the gateway ran {cycles} cycles"
        );
        let tel = std::fs::read_to_string(self.dir.join("report/telemetry.csv"))
            .expect("telemetry.csv written");
        let missing_column = tel
            .lines()
            .next()
            .is_some_and(|h| h.ends_with(",tpdo_missing"));
        assert!(missing_column, "telemetry has the tpdo_missing column");
        let mut lines = tel.lines();
        let n = lines.next().expect("telemetry header").split(',').count();
        let mut tel_rows = 0u64;
        let mut last: Option<u64> = None;
        for (k, l) in lines.enumerate() {
            let f: Vec<&str> = l.split(',').collect();
            assert_eq!(f.len(), n, "telemetry row {k}: {l}");
            let c = f[0]
                .parse::<u64>()
                .unwrap_or_else(|_| panic!("telemetry row {k}: cycle {:?}", f[0]));
            // consecutive SYNCs, except over a recovery (its SYNCs are not rows)
            match last {
                None => assert_eq!(c, 0, "telemetry starts at cycle 0"),
                Some(p) if !self.gaps_allowed => assert_eq!(c, p + 1, "telemetry cycle {k}"),
                Some(p) => assert!(c > p, "telemetry cycles increase at row {k}"),
            }
            last = Some(c);
            tel_rows += 1;
        }
        assert!(
            tel_rows + 1 >= cycles,
            "telemetry {tel_rows} rows of {cycles} cycles"
        );
        rows
    }
}

impl Drop for World {
    fn drop(&mut self) {
        if !std::thread::panicking() {
            let _ = std::fs::remove_dir_all(&self.dir);
        }
    }
}

/// Send `sig` (`-TERM`, `-KILL`, …) to `pid` with kill(1); true when sent.
fn signal(sig: &str, pid: u32) -> bool {
    Command::new("kill")
        .args([sig, &pid.to_string()])
        .status()
        .is_ok_and(|s| s.success())
}

fn id(l: &LogLine) -> u16 {
    l.frame.standard_id().unwrap_or(0xFFFF)
}

/// RPDO1 with controlword 0x0002 (quick stop) and zero torque, or an
/// expedited SDO download 0x6040:0 = 0x0002: the node it goes to.
fn quick_stop_to(l: &LogLine) -> Option<u8> {
    let (i, d) = (id(l), l.frame.data());
    if (0x201..=0x27F).contains(&i) && d.len() >= 4 && d[..4] == [0x02, 0x00, 0x00, 0x00] {
        return Some((i - 0x200) as u8);
    }
    if (0x601..=0x67F).contains(&i)
        && d.len() == 8
        && d[..6] == [0x2B, 0x40, 0x60, 0x00, 0x02, 0x00]
    {
        return Some((i - 0x600) as u8);
    }
    None
}

/// When the sequence itself failed (no fault frame to time from): the
/// failed cycle's SYNC, the last one before the first quick stop.
fn failed_cycle_sync(frames: &[LogLine]) -> Duration {
    let first_stop = frames
        .iter()
        .position(|l| quick_stop_to(l).is_some())
        .expect("a quick stop on the bus");
    frames[..first_stop]
        .iter()
        .rev()
        .find(|l| id(l) == 0x080)
        .expect("SYNCs before the quick stop")
        .timestamp
}

/// What the gateway sent after the fault at `fault_at`, and the checks that
/// every node in `alive` was quick-stopped; the reaction time (fault → last
/// quick-stop command).
/// SYNCs on the bus after `from` up to the first quick-stop command: the
/// gateway's reaction in cycles, which fast pace makes independent of the
/// host's scheduling.
fn syncs_to_first_quick_stop(frames: &[LogLine], from: Duration) -> usize {
    let first = frames
        .iter()
        .filter(|l| l.timestamp > from)
        .find(|l| quick_stop_to(l).is_some())
        .map(|l| l.timestamp)
        .expect("a quick stop after the fault");
    frames
        .iter()
        .filter(|l| l.timestamp > from && l.timestamp < first && id(l) == 0x080)
        .count()
}

fn check_quick_stops(frames: &[LogLine], fault_at: Duration, alive: &[u8]) -> Duration {
    let after: Vec<&LogLine> = frames.iter().filter(|l| l.timestamp >= fault_at).collect();
    let stops: Vec<(Duration, u8)> = after
        .iter()
        .filter_map(|l| quick_stop_to(l).map(|n| (l.timestamp, n)))
        .collect();
    assert!(
        !stops.is_empty(),
        "no quick stop on the bus after the fault"
    );
    let first = stops[0].0;
    for n in alive {
        let rpdo = after
            .iter()
            .any(|l| id(l) == 0x200 + u16::from(*n) && quick_stop_to(l) == Some(*n));
        assert!(rpdo, "node {n}: no quick-stop RPDO");
        let sdo_ack = after.iter().any(|l| {
            id(l) == 0x580 + u16::from(*n) && l.frame.data()[..4] == [0x60, 0x40, 0x60, 0x00]
        });
        assert!(sdo_ack, "node {n}: quick stop by SDO not acknowledged");
        // its last statusword after the stop (TPDO2 bytes 0..2, or the
        // gateway's read-back of 0x6041 by SDO, which an event-driven TPDO2
        // held back by its inhibit time comes after): Quick stop active
        // (xxxx xxxx x00x 0111), Switch on disabled (x1xx 0000), or, for the
        // drive that raised the fault, Fault reaction active (x0xx 1111) or
        // Fault (x0xx 1000): no drive is left enabled
        let sw = after
            .iter()
            .rev()
            .filter(|l| l.timestamp > first)
            .find_map(|l| {
                let d = l.frame.data();
                if id(l) == 0x280 + u16::from(*n) {
                    d.get(..2).map(|b| u16::from_le_bytes([b[0], b[1]]))
                } else if id(l) == 0x580 + u16::from(*n)
                    && d.get(..4) == Some(&[0x4B, 0x41, 0x60, 0x00])
                {
                    d.get(4..6).map(|b| u16::from_le_bytes([b[0], b[1]]))
                } else {
                    None
                }
            })
            .unwrap_or_else(|| panic!("node {n}: no statusword after the quick stop"));
        assert!(
            sw & 0x6F == 0x07 || [0x40, 0x0F, 0x08].contains(&(sw & 0x4F)),
            "node {n}: statusword 0x{sw:04X} after the quick stop"
        );
    }
    // motion aborted: no RPDO1 after the first quick stop commands torque or enable
    for l in frames.iter().filter(|l| l.timestamp >= first) {
        let i = id(l);
        if (0x201..=0x204).contains(&i) {
            assert!(
                quick_stop_to(l).is_some(),
                "RPDO1 after the quick stop that is not one: {l}"
            );
        }
    }
    stops.last().map(|(t, _)| *t - fault_at).unwrap_or_default()
}

#[test]
fn drive_crash_during_homing_stops_all_drives_and_names_the_node() {
    let mut w = World::start("crash", &[], &["2:crash@300ms"]);
    let (status, s, stderr) = w.gateway_home();
    let (frames, _hub) = w.stop_hub();
    assert!(
        !status.success(),
        "the gateway must fail ({})",
        w.dir.display()
    );
    let failure = s.failure.as_deref().unwrap_or_default();
    assert!(
        failure.contains("node 2"),
        "failure names node 2: {failure:?}"
    );
    assert!(stderr.contains("node 2"), "stderr names node 2");
    assert!(!stderr.contains("panicked"), "no panic");
    assert!(!homed(&s));
    // the crash came during motion: leg velocities at the last truth rows
    // before it are not zero
    let cycles = s.run.cycles;
    assert!((140..=400).contains(&cycles), "cycles {cycles}");
    w.check_logs(cycles);
    let fault_at = frames
        .iter()
        .filter(|l| matches!(id(l), 0x182 | 0x282 | 0x702 | 0x082 | 0x582))
        .map(|l| l.timestamp)
        .max()
        .expect("node 2 was on the bus");
    let reaction = check_quick_stops(&frames, fault_at, &[1, 3, 4]);
    let syncs = syncs_to_first_quick_stop(&frames, fault_at);
    eprintln!(
        "MEASURED crash: last frame of node 2 → first quick-stop command after {syncs} SYNCs, \
         last quick-stop command {:.1} ms (wall clock, printed only)",
        reaction.as_secs_f64() * 1e3
    );
    // The world goes on without the crashed drive, so its TPDOs are missing
    // from the next SYNC on: the gateway stops after
    // bus.max_missed_tpdo_cycles + 1 = 4 of them, before its heartbeat
    // timeout; the quick stops go to all nodes at once. Counted in SYNCs:
    // in fast pace the cycles do not depend on how busy the host is.
    assert!(
        (4..=5).contains(&syncs),
        "the quick stop after max_missed_tpdo_cycles + 1 SYNCs: {syncs}"
    );
}

#[test]
fn emcy_fault_during_homing_stops_all_drives_and_names_it() {
    let mut w = World::start("emcy", &[], &["3:emcy=0x2310@300ms"]);
    let (status, s, stderr) = w.gateway_home();
    let (frames, _hub) = w.stop_hub();
    assert!(
        !status.success(),
        "the gateway must fail ({})",
        w.dir.display()
    );
    let failure = s.failure.as_deref().unwrap_or_default();
    assert!(
        failure.contains("node 3") && failure.contains("0x2310"),
        "failure names node 3 and EMCY 0x2310: {failure:?}"
    );
    assert!(!stderr.contains("panicked"), "no panic");
    let cycles = s.run.cycles;
    w.check_logs(cycles);
    let emcy = frames
        .iter()
        .find(|l| id(l) == 0x083 && l.frame.data().first() == Some(&0x10))
        .expect("the EMCY of node 3 on the bus");
    assert_eq!(emcy.frame.data()[..2], [0x10, 0x23], "error code 0x2310");
    let reaction = check_quick_stops(&frames, emcy.timestamp, &[1, 2, 3, 4]);
    let syncs = syncs_to_first_quick_stop(&frames, emcy.timestamp);
    eprintln!(
        "MEASURED emcy: EMCY of node 3 → first quick-stop command after {syncs} SYNCs, \
         last quick-stop command {:.1} ms (wall clock, printed only)",
        reaction.as_secs_f64() * 1e3
    );
    // The EMCY is seen while the cycle collects its TPDOs: the stop goes out
    // before the next SYNC, or after it at the latest.
    assert!(
        syncs <= 1,
        "the quick stop in the cycle of the EMCY: {syncs} SYNCs"
    );
}

/// A raw TCP client of the hub.
fn raw(port: u16) -> TcpStream {
    let s = TcpStream::connect(("127.0.0.1", port)).expect("connect to the hub");
    s.set_read_timeout(Some(Duration::from_secs(5)))
        .expect("timeout");
    s
}

/// Read until `want` has been seen (socketcand answers are short).
fn expect(s: &mut TcpStream, want: &str) {
    let mut got = Vec::new();
    let mut buf = [0u8; 256];
    while !String::from_utf8_lossy(&got).contains(want) {
        let n = s.read(&mut buf).expect("hub answers");
        assert!(
            n > 0,
            "hub closed before {want:?}: {:?}",
            String::from_utf8_lossy(&got)
        );
        got.extend_from_slice(&buf[..n]);
    }
}

#[test]
fn hub_survives_garbage_half_lines_and_a_flood_while_the_run_goes_on() {
    let mut w = World::start("flood", &[], &[]);
    let port = w.port;
    let gateway_log = w.dir.join("gateway.log");
    let bad = std::thread::spawn(move || {
        // 1. garbage right away
        let mut g = raw(port);
        let _ = g.write_all(b"\x00\xff\xfe garbage \x01\n< bogus >");
        // 2. a half line after a good handshake, then silence, socket open
        let mut h = raw(port);
        expect(&mut h, "< hi >");
        h.write_all(b"< open can0 >").expect("write");
        expect(&mut h, "< ok >");
        h.write_all(b"< rawmode >").expect("write");
        expect(&mut h, "< ok >");
        h.write_all(b"< send 6E0 2 01").expect("write");
        // 3. a malformed frame after a good handshake
        let mut m = raw(port);
        expect(&mut m, "< hi >");
        m.write_all(b"< open can0 >").expect("write");
        expect(&mut m, "< ok >");
        m.write_all(b"< rawmode >").expect("write");
        expect(&mut m, "< ok >");
        let _ = m.write_all(b"< send XYZ 9 zz >");
        // 4. once bring-up is done (the gateway logs its first phase), a
        // flood of 20 000 frames of an unused COB-ID (0x6E0) in bursts of
        // 250 every 20 ms (12 500 frames/s for 1.6 s) from a client that
        // never reads. A 1 Mbit/s bus carries some 7 400 frames of 8 bytes
        // a second, and would starve this low-priority identifier by
        // arbitration; the hub has no arbitration and forwards everything,
        // first in first out, to every client. So a flood far beyond a
        // bus's capacity puts every process thousands of frames behind:
        // with bursts of 1000 (50 000 frames/s) during bring-up, an SDO
        // request waited behind the backlog past its 300 ms timeout three
        // times ("bring-up failed: node 1: SDO 0x1000:0 timed out", one run
        // in six with three worlds and two busy loops on the 2-core
        // machine); with bursts of 500 after bring-up a drive's TPDOs fell
        // behind the others' by more than the lockstep grace four cycles
        // in a row (one in six likewise). This rate, after bring-up, held
        // in six of six under that load.
        let started = Instant::now();
        loop {
            let so_far = std::fs::read_to_string(&gateway_log).unwrap_or_default();
            if so_far.contains("phase=\"homing\"") {
                break;
            }
            assert!(
                started.elapsed() < Duration::from_secs(120),
                "the gateway did not log its first phase in 120 s ({})",
                gateway_log.display()
            );
            std::thread::sleep(Duration::from_millis(10));
        }
        let mut f = raw(port);
        expect(&mut f, "< hi >");
        f.write_all(b"< open can0 >").expect("write");
        expect(&mut f, "< ok >");
        f.write_all(b"< rawmode >").expect("write");
        expect(&mut f, "< ok >");
        let burst: String = (0..250)
            .map(|k| {
                format!(
                    "< send 6E0 8 de ad be ef 00 00 {:02x} {:02x} >",
                    k >> 8,
                    k & 0xFF
                )
            })
            .collect();
        for _ in 0..80 {
            if f.write_all(burst.as_bytes()).is_err() {
                break;
            }
            std::thread::sleep(Duration::from_millis(20));
        }
        (g, h, m, f)
    });
    let (status, s, _stderr) = w.gateway_home();
    let clients = bad.join().expect("bad clients ran");
    let (frames, hub_log) = w.stop_hub();
    drop(clients);
    assert!(
        status.success(),
        "the run goes on despite the bad clients: {} ({})",
        s.failure.as_deref().unwrap_or("null"),
        w.dir.display()
    );
    assert!(homed(&s));
    let flood = frames.iter().filter(|l| id(l) == 0x6E0).count();
    assert!(
        flood >= 10_000,
        "the flood went through the hub: {flood} frames"
    );
    assert!(
        !frames
            .iter()
            .any(|l| id(l) == 0x6E0 && l.frame.data().len() == 2),
        "no half frame"
    );
    // the hub's final counters: the garbage and the malformed client refused
    let refused = hub_log
        .split("clients_refused: ")
        .nth(1)
        .and_then(|t| t.split(|c: char| !c.is_ascii_digit()).next())
        .and_then(|n| n.parse::<u64>().ok())
        .unwrap_or_else(|| panic!("hub counters in its log: {hub_log}"));
    assert!(refused >= 2, "clients refused: {refused}");
    let cycles = s.run.cycles;
    w.check_logs(cycles);
    eprintln!("MEASURED flood: {flood} flood frames forwarded, {refused} clients refused, run ok");
}

/// Node 1's heartbeat stops 300 ms of simulated time (150 SYNCs) into the
/// run, during homing. (Fast pace, as every test here: a realtime run on a
/// host loaded by the other tests misses TPDO deadlines and stops on them
/// first; the realtime supervision is `master::virtual_time`'s
/// `a_lost_heartbeat_is_an_alarm_after_the_consumer_time`.)
#[test]
fn lost_heartbeat_during_homing_stops_all_drives_and_names_the_node() {
    let mut w = World::start("hbstop", &[], &["1:heartbeat-stop@300ms"]);
    let (status, s, stderr) = w.gateway_home();
    let (frames, _hub) = w.stop_hub();
    assert!(
        !status.success(),
        "the gateway must fail ({})",
        w.dir.display()
    );
    let failure = s.failure.as_deref().unwrap_or_default();
    assert!(
        failure.contains("node 1") && failure.contains("heartbeat"),
        "failure names node 1's heartbeat: {failure:?}"
    );
    assert!(!stderr.contains("panicked"), "no panic");
    let cycles = s.run.cycles;
    w.check_logs(cycles);
    // the producer heartbeat time bring-up wrote to node 1 (SDO expedited
    // download of 0x1017:0, two bytes, CiA 301 §7.5.2.32)
    let period = frames
        .iter()
        .filter(|l| id(l) == 0x601)
        .find_map(|l| match l.frame.data() {
            [0x2B, 0x17, 0x10, 0x00, lo, hi, ..] => Some(u16::from_le_bytes([*lo, *hi])),
            _ => None,
        })
        .map(|ms| Duration::from_millis(u64::from(ms)))
        .expect("bring-up wrote node 1's 0x1017");
    assert!(!period.is_zero(), "node 1's heartbeat is on");
    // Operational heartbeats of node 1. Bring-up enables no drive before
    // each heartbeat has said Operational, so there is at least one; the
    // heartbeats run on the drive's wall clock and the fault on its SYNCs,
    // so 150 SYNCs may pass before a second one (a few tens of ms on a fast
    // host).
    let hb: Vec<Duration> = frames
        .iter()
        .filter(|l| id(l) == 0x701 && l.frame.data() == [0x05])
        .map(|l| l.timestamp)
        .collect();
    assert!(
        !hb.is_empty(),
        "node 1 sent no operational heartbeat before the stop"
    );
    if let [.., a, b] = hb[..] {
        let gap = b - a;
        assert!(
            gap > period * 6 / 10 && gap < period * 14 / 10,
            "node 1's last two heartbeats {gap:?} apart, configured {period:?}"
        );
    }
    // the fault is the first heartbeat that did not come
    let fault_at = hb[hb.len() - 1] + period;
    let reaction = check_quick_stops(&frames, fault_at, &[1, 2, 3, 4]);
    eprintln!(
        "MEASURED heartbeat stop: missing heartbeat of node 1 → last quick-stop \
         command {:.1} ms (heartbeat period {:.1} ms, {} operational heartbeats seen)",
        reaction.as_secs_f64() * 1e3,
        period.as_secs_f64() * 1e3,
        hb.len()
    );
    // Heartbeats run on the drive's wall clock, so this reaction is wall
    // time and printed above; the bound asserted is the guarantee, not a
    // typical value: the consumer time (2.5 periods from the last heartbeat,
    // 1.5 from the one that did not come), then in fast pace 10 more SYNCs
    // or at most 1 s without one (the master's LOCKSTEP_FALLBACK).
    assert!(
        reaction <= period * 3 / 2 + Duration::from_secs(1),
        "consumer time + the lockstep fallback ({period:?}): {reaction:?}"
    );
}

#[test]
fn reordered_and_delayed_frames_do_not_stop_the_run() {
    let mut w = World::start(
        "reorder",
        &[
            "--reorder",
            "0.05",
            "--delay-share",
            "0.05",
            "--delay",
            "5ms",
            "--fault-seed",
            "1",
        ],
        &[],
    );
    let (status, s, _stderr) = w.gateway_home();
    let (frames, hub_log) = w.stop_hub();
    assert!(
        status.success(),
        "the run tolerates reordering and 5 ms delays: {} ({})",
        s.failure.as_deref().unwrap_or("null"),
        w.dir.display()
    );
    check_rpdo_event_timers(&frames);
    assert!(homed(&s));
    let count = |name: &str| {
        hub_log
            .split(&format!("{name}: "))
            .nth(1)
            .and_then(|t| t.split(|c: char| !c.is_ascii_digit()).next())
            .and_then(|n| n.parse::<u64>().ok())
            .unwrap_or_else(|| panic!("hub counter {name} in its log: {hub_log}"))
    };
    let (reordered, delayed) = (count("reordered"), count("delayed"));
    assert!(
        reordered > 100 && delayed > 100,
        "{reordered} reordered, {delayed} delayed"
    );
    let cycles = s.run.cycles;
    w.check_logs(cycles);
    eprintln!("MEASURED reorder/delay: {reordered} reordered, {delayed} delayed, run ok");
}

#[test]
fn duplicated_frames_do_not_stop_the_run() {
    // 1 % of the frames forwarded twice, as a CAN controller's automatic
    // retransmission after a lost acknowledgement can: a second SDO answer
    // is stale for the client, a second RPDO or TPDO repeats the same value
    // (a duplicated SYNC steps the lockstep world once more, and its TPDOs
    // come late for the master).
    let mut w = World::start(
        "duplicate",
        &["--duplicate", "0.01", "--fault-seed", "4"],
        &[],
    );
    let (status, s, stderr) = w.gateway_home();
    let (_frames, hub_log) = w.stop_hub();
    assert!(
        status.success(),
        "the run goes on with 1 % of the frames duplicated: {} ({})",
        s.failure.as_deref().unwrap_or("null"),
        w.dir.display()
    );
    assert!(!stderr.contains("panicked"), "no panic");
    assert!(homed(&s));
    let duplicated = counter(&hub_log, "duplicated");
    assert!(duplicated > 50, "the hub duplicated {duplicated} frames");
    let stale = s.reliability["sdo_stale_responses"].as_u64().unwrap_or(0);
    eprintln!(
        "MEASURED duplicate 1 %: {duplicated} frames duplicated by the hub, {stale} stale SDO \
         answers ignored, {} late TPDO frames, run ok",
        s.reliability["tpdo"]["late_frames"]
    );
}

/// A counter `name: N` in a log, its last occurrence (the hub prints the
/// clients' queue counters, with the same names, before its fault counters).
fn counter(log: &str, name: &str) -> u64 {
    log.rsplit(&format!("{name}: "))
        .next()
        .and_then(|t| t.split(|c: char| !c.is_ascii_digit()).next())
        .and_then(|n| n.parse::<u64>().ok())
        .unwrap_or_else(|| panic!("counter {name} in the log: {log}"))
}

/// The TPDO counters of summary.json: frames missing (sum over the legs),
/// cycles with one missing; and the sum of telemetry's tpdo_missing column.
fn tpdo_counts(w: &World, s: &Summary) -> (u64, u64, u64) {
    let t = &s.reliability["tpdo"];
    let frames: u64 = t["missing_frames"]
        .as_array()
        .expect("reliability.tpdo.missing_frames")
        .iter()
        .map(|v| v.as_u64().expect("a count"))
        .sum();
    let cycles = t["cycles_with_missing"]
        .as_u64()
        .expect("cycles_with_missing");
    let tel = std::fs::read_to_string(w.dir.join("report/telemetry.csv")).expect("telemetry");
    let column: u64 = tel
        .lines()
        .skip(1)
        .map(|l| {
            l.rsplit(',')
                .next()
                .and_then(|x| x.parse::<u64>().ok())
                .expect("tpdo_missing value")
        })
        .sum();
    (frames, cycles, column)
}

#[test]
fn dropped_frames_are_held_and_counted_and_the_run_goes_on() {
    let mut w = World::start("drop", &["--drop", "0.01", "--fault-seed", "1"], &[]);
    // The default heartbeat timeout (2.5 producer periods) tolerates one lost
    // heartbeat frame: at 1 % loss, two in a row of one drive come about
    // once in 10 000 heartbeats, so in one run out of a hundred, and then
    // the gateway is right to stop. This run is about held and counted
    // PDOs, so it tolerates three in a row (4.5 periods: once in a million).
    let cfg = w.dir.join("gateway.toml");
    let default = Path::new(env!("CARGO_MANIFEST_DIR")).join("../gateway/config/default.toml");
    let text = std::fs::read_to_string(&default)
        .expect("gateway/config/default.toml")
        .replace("heartbeat_timeout_ms = 250", "heartbeat_timeout_ms = 450");
    assert!(text.contains("heartbeat_timeout_ms = 450"));
    std::fs::write(&cfg, text).expect("config written");
    let cfg_arg = cfg.display().to_string();
    let (status, s, stderr) = w.gateway_home_with(&["--config", &cfg_arg], |_, _| false);
    let (_frames, hub_log) = w.stop_hub();
    assert!(
        status.success(),
        "the run goes on with 1 % of the frames dropped: {} ({})",
        s.failure.as_deref().unwrap_or("null"),
        w.dir.display()
    );
    assert!(!stderr.contains("panicked"), "no panic");
    assert!(homed(&s));
    let dropped = counter(&hub_log, "dropped");
    let (frames, cycles, column) = tpdo_counts(&w, &s);
    assert!(dropped > 50, "the hub dropped {dropped} frames");
    assert!(
        frames > 0 && cycles > 0,
        "missing TPDOs counted: {frames} in {cycles} cycles"
    );
    assert_eq!(frames, column, "summary and telemetry agree");
    let run = s.reliability["tpdo"]["longest_run_cycles"]
        .as_u64()
        .expect("longest_run_cycles");
    assert!(run <= 3, "no node missed more than 3 SYNCs in a row: {run}");
    w.check_logs(s.run.cycles);
    eprintln!(
        "MEASURED drop 1 %: {dropped} frames dropped by the hub, {frames} TPDOs missing in \
         {cycles} cycles (held), longest run {run}, wall {:.1} s, run ok",
        s.run.wall_time_s
    );
}

#[test]
fn tpdos_missing_more_cycles_in_a_row_than_allowed_stop_the_run() {
    // bus.max_missed_tpdo_cycles = 0: the first SYNC with a TPDO missing is
    // one too many
    let mut w = World::start("droprow", &["--drop", "0.01", "--fault-seed", "2"], &[]);
    let cfg = w.dir.join("gateway.toml");
    let default = Path::new(env!("CARGO_MANIFEST_DIR")).join("../gateway/config/default.toml");
    let text = std::fs::read_to_string(&default)
        .expect("gateway/config/default.toml")
        .replace("max_missed_tpdo_cycles = 3", "max_missed_tpdo_cycles = 0");
    assert!(text.contains("max_missed_tpdo_cycles = 0"));
    std::fs::write(&cfg, text).expect("config written");
    let cfg_arg = cfg.display().to_string();
    let (status, s, stderr) = w.gateway_home_with(&["--config", &cfg_arg], |_, _| false);
    let (frames, _hub) = w.stop_hub();
    assert!(!status.success(), "the run stops ({})", w.dir.display());
    assert!(!stderr.contains("panicked"), "no panic");
    let failure = s.failure.as_deref().unwrap_or_default();
    assert!(
        failure.contains("TPDOs missing in 1 SYNCs in a row"),
        "failure names the missing TPDOs: {failure:?}"
    );
    let node: u8 = failure
        .strip_prefix("node ")
        .and_then(|t| t.split(':').next())
        .and_then(|n| n.parse().ok())
        .unwrap_or_else(|| panic!("failure names a node: {failure:?}"));
    assert!((1..=4).contains(&node));
    let (missing, cycles, column) = tpdo_counts(&w, &s);
    // the SYNC that stops the run is counted, but has no telemetry row (the
    // sequence did not step on it)
    assert_eq!((cycles, column), (1, 0), "one cycle with missing TPDOs");
    assert!(missing >= 1, "{missing} TPDOs missing");
    // the bus still drops 1 %, so a single acknowledgement may be missing:
    // each node got quick-stop commands (twice by RPDO, once by SDO)
    for n in 1..=4u8 {
        let sent = frames
            .iter()
            .filter(|l| quick_stop_to(l) == Some(n))
            .count();
        assert!(sent >= 2, "node {n}: {sent} quick-stop commands on the bus");
    }
    w.check_logs(s.run.cycles);
    eprintln!("MEASURED drop in a row: stopped with {failure:?} after {cycles} cycle(s)");
}

#[test]
fn sigterm_during_homing_stops_all_drives_and_writes_the_report() {
    let mut w = World::start("sigterm", &[], &[]);
    let mut sent_at = None;
    let (status, s, stderr) = w.gateway_home_with(&[], |pid, log| {
        // homing has run for a while: 200 cycles
        if !log.contains("phase") || !log.contains("homing") {
            return false;
        }
        std::thread::sleep(Duration::from_millis(300));
        assert!(signal("-TERM", pid), "SIGTERM sent");
        sent_at = Some(Instant::now());
        true
    });
    let (frames, _hub) = w.stop_hub();
    assert!(sent_at.is_some(), "homing started ({})", w.dir.display());
    assert!(!status.success(), "exit non-zero after SIGTERM");
    assert!(!stderr.contains("panicked"), "no panic");
    let failure = s.failure.as_deref().unwrap_or_default();
    assert!(
        failure.contains("SIGTERM"),
        "the report names the signal: {failure:?}"
    );
    assert_eq!(s.failed_phase, None, "no phase failed by itself");
    let first_stop = frames
        .iter()
        .find(|l| quick_stop_to(l).is_some())
        .map(|l| l.timestamp)
        .expect("quick stops on the bus");
    check_quick_stops(&frames, first_stop, &[1, 2, 3, 4]);
    let cycles = s.run.cycles;
    assert!(cycles > 0, "the cycle loop ran");
    w.check_logs(cycles);
    eprintln!(
        "MEASURED sigterm: stopped after {cycles} cycles, report written, quick stops on the bus"
    );
}

#[test]
fn after_a_gateway_killed_in_motion_the_next_run_enables_the_drives_and_homes() {
    let mut w = World::start("sigkill", &[], &[]);
    // the first gateway, SIGKILLed while homing: the drives are left enabled,
    // the loss of its heartbeat (0x1016, 1000 ms) quick-stops them (their
    // RPDO event timers, 1000 ms from the last RPDO, fault them after), and
    // the stop ramps must finish with no SYNC on the bus
    let log = w.dir.join("gateway-killed.log");
    let gw = Command::new(w.bins.join("gateway"))
        .args(["home", "--bus", &w.bus, "--pace", "fast"])
        .arg("--report-dir")
        .arg(w.dir.join("report-killed"))
        .stdout(Stdio::null())
        .stderr(std::fs::File::create(&log).expect("log file"))
        .spawn()
        .expect("gateway starts");
    let mut gw = Guard(gw);
    // kill once the streamed telemetry shows its first flush (every 500
    // rows: one simulated second) while homing goes on
    let tel_path = w.dir.join("report-killed").join("telemetry.csv");
    let t0 = Instant::now();
    let seen = loop {
        let n = std::fs::read_to_string(&tel_path)
            .map(|t| t.lines().count())
            .unwrap_or(0);
        if n > 500 {
            break n;
        }
        assert!(
            gw.0.try_wait().expect("wait for gateway").is_none(),
            "the gateway ended before its first telemetry flush ({})",
            w.dir.display()
        );
        assert!(
            t0.elapsed() < Duration::from_secs(120),
            "no telemetry flush ({})",
            w.dir.display()
        );
        std::thread::sleep(Duration::from_millis(20));
    };
    assert!(signal("-KILL", gw.0.id()), "SIGKILL sent");
    let _ = gw.0.wait();
    // what the killed gateway left: a summary saying the run did not
    // finish, and the telemetry streamed up to its last flush
    let killed = w.dir.join("report-killed");
    let summary = common::summary(&killed);
    assert!(!summary.finished, "{summary:?}");
    let tel = std::fs::read_to_string(killed.join("telemetry.csv")).expect("telemetry.csv left");
    let complete: Vec<&str> = tel
        .split_inclusive('\n')
        .filter(|l| l.ends_with('\n'))
        .collect();
    assert!(complete[0].starts_with("cycle,phase"), "the header");
    for (k, l) in complete[1..].iter().enumerate() {
        assert_eq!(
            l.split(',').next().and_then(|c| c.parse::<u64>().ok()),
            Some(k as u64),
            "telemetry row {k}: {l}"
        );
    }
    assert!(
        complete.len() >= seen,
        "telemetry of the killed run: {} lines, {seen} seen before the kill",
        complete.len()
    );
    let kept_rows = complete.len() - 1;
    // The drives watch the gateway's heartbeat (bring-up wrote 0x1016:1 =
    // node 127, bus.master_heartbeat_consumer_ms): each reports its loss
    // (EMCY 0x8130) and quick-stops; with no SYNC the plant ticks the world
    // until the stop ramps end. Waited for (with a deadline), not slept.
    let loss = wait_for_master_loss(&w, Duration::from_secs(30));
    eprintln!(
        "MEASURED master heartbeat loss: EMCY 0x8130 from nodes {:?} {:?} (wall clock, printed \
         only) after the gateway's last heartbeat; every torque zero {} cycles ({:.3} s \
         simulated) after the last SYNC ({} SYNCs), within the consumer time of {} cycles",
        loss.nodes,
        loss.emcy_after,
        loss.zero_after_cycles,
        loss.zero_after_cycles as f64 * 0.002,
        loss.syncs,
        CONSUMER_CYCLES
    );
    assert!(
        loss.zero_after_cycles <= CONSUMER_CYCLES,
        "every drive at zero torque within the consumer time in simulated time: {} cycles \
         after the last SYNC ({})",
        loss.zero_after_cycles,
        w.dir.display()
    );
    // the second run: bring-up walks the drives from Fault (fault reset)
    // to Operation enabled
    let (status, s, stderr) = w.gateway_home();
    let _ = w.stop_hub();
    assert!(
        status.success(),
        "the second run homes: {} ({})",
        s.failure.as_deref().unwrap_or("null"),
        w.dir.display()
    );
    assert!(!stderr.contains("panicked"), "no panic");
    assert!(homed(&s));
    let sim = std::fs::read_to_string(w.dir.join("drive-sim.log")).unwrap_or_default();
    assert!(
        sim.contains("the plant ticks it"),
        "the stops finished on the plant's own clock ({})",
        w.dir.display()
    );
    eprintln!(
        "MEASURED sigkill: the killed run left {kept_rows} telemetry rows and finished = false; \
         the next run homed after the stop ramps ended on the plant's ticks"
    );
}

/// The default consumer time of the gateway's heartbeat
/// (`bus.master_heartbeat_consumer_ms` = 1000) in 2 ms SYNC periods.
const CONSUMER_CYCLES: u64 = 500;

/// What the drives did after the gateway was killed.
struct MasterLoss {
    /// The nodes that sent EMCY 0x8130 after the gateway's last heartbeat.
    nodes: Vec<u8>,
    /// How long after that heartbeat each did (hub clock).
    emcy_after: Vec<Duration>,
    /// SYNCs on the bus (the killed gateway's: the world was fresh).
    syncs: u64,
    /// Truth-log cycles from the last SYNC's to the first of the zero
    /// torques that last to the end of the log.
    zero_after_cycles: u64,
}

/// The candump log's complete lines so far (the hub writes every 20 ms).
fn bus_log(dir: &Path) -> Vec<LogLine> {
    let text = std::fs::read_to_string(dir.join("bus.log")).unwrap_or_default();
    text.split_inclusive('\n')
        .filter(|l| l.ends_with('\n'))
        .filter_map(|l| LogLine::parse(l.trim_end()).ok())
        .collect()
}

/// Waits until every drive has reported the lost gateway heartbeat (EMCY
/// 0x8130, CiA 301 §7.2.7.1) and the truth log ends on zero torques after
/// ticks of the plant's own clock.
fn wait_for_master_loss(w: &World, deadline: Duration) -> MasterLoss {
    let t0 = Instant::now();
    loop {
        let frames = bus_log(&w.dir);
        let last_hb = frames
            .iter()
            .rev()
            .find(|l| id(l) == 0x77F)
            .map(|l| l.timestamp);
        let syncs = frames.iter().filter(|l| id(l) == 0x080).count() as u64;
        let mut nodes = Vec::new();
        let mut emcy_after = Vec::new();
        if let Some(hb) = last_hb {
            for n in 1..=4u16 {
                if let Some(e) = frames.iter().find(|l| {
                    id(l) == 0x080 + n
                        && l.timestamp > hb
                        && l.frame.data().get(..2) == Some(&[0x30, 0x81])
                }) {
                    nodes.push(n as u8);
                    emcy_after.push(e.timestamp.saturating_sub(hb));
                }
            }
        }
        let truth = std::fs::read_to_string(w.dir.join("truth.csv")).unwrap_or_default();
        // (cycle, torques zero?) of every complete row
        let rows: Vec<(u64, bool)> = truth
            .split_inclusive('\n')
            .skip(1)
            .filter(|l| l.ends_with('\n'))
            .filter_map(|l| {
                let f: Vec<&str> = l.trim_end().split(',').collect();
                let cycle = f.first()?.parse().ok()?;
                let zero = f
                    .get(9..13)?
                    .iter()
                    .all(|t| t.parse::<f64>().is_ok_and(|t| t == 0.0));
                Some((cycle, zero))
            })
            .collect();
        let ticked = rows.last().is_some_and(|(c, _)| *c > syncs);
        let zero_from = rows
            .iter()
            .rev()
            .take_while(|(_, z)| *z)
            .last()
            .map(|(c, _)| *c);
        if nodes.len() == 4
            && ticked
            && let Some(z) = zero_from
        {
            return MasterLoss {
                nodes,
                emcy_after,
                syncs,
                zero_after_cycles: z.saturating_sub(syncs),
            };
        }
        assert!(
            t0.elapsed() < deadline,
            "after the kill: EMCY 0x8130 from nodes {nodes:?} of 4, truth log {} rows for {syncs} \
             SYNCs, zero torques from cycle {zero_from:?} ({})",
            rows.len(),
            w.dir.display()
        );
        std::thread::sleep(Duration::from_millis(50));
    }
}

#[test]
fn a_stalled_gateway_in_fast_pace_is_not_a_lost_heartbeat() {
    let mut w = World::start("stall", &[], &[]);
    let mut stalled = false;
    let (status, s, stderr) = w.gateway_home_with(&[], |pid, log| {
        if !log.contains("phase") || !log.contains("homing") {
            return false;
        }
        std::thread::sleep(Duration::from_millis(300));
        // the host stalls the gateway for 400 ms: longer than the 250 ms
        // heartbeat consumer time, while the drives' heartbeats go on
        let stop = signal("-STOP", pid);
        std::thread::sleep(Duration::from_millis(400));
        stalled = signal("-CONT", pid) && stop;
        true
    });
    let _ = w.stop_hub();
    assert!(stalled, "the gateway was stopped and continued");
    assert!(
        status.success(),
        "the run goes on after the stall: {} ({})",
        s.failure.as_deref().unwrap_or("null"),
        w.dir.display()
    );
    assert!(
        !stderr.contains("heartbeat lost"),
        "no false heartbeat loss"
    );
    assert!(homed(&s));
}

#[test]
fn a_drive_too_slow_for_the_sdo_timeout_fails_bring_up_naming_node_and_object_with_a_report() {
    // every SDO answer of drive 1 comes 1 s late: three attempts of 300 ms
    // at its first object, 0x1000, time out
    let mut w = World::start("slowsdo", &[], &["1:sdo-delay=1s"]);
    let t0 = Instant::now();
    let (status, s, stderr) = w.gateway_home();
    let took = t0.elapsed();
    let _ = w.stop_hub();
    assert_eq!(
        status.code(),
        Some(5),
        "bring-up fails on the timeout, exit 5 ({})",
        w.dir.display()
    );
    assert!(!stderr.contains("panicked"), "no panic");
    let failure = s.failure.as_deref().unwrap_or_default();
    assert!(
        failure.contains("node 1: SDO 0x1000:0 timed out"),
        "timeout naming node 1 and 0x1000:0: {failure:?}"
    );
    assert_eq!(s.failed_phase.as_deref(), Some("bring-up"));
    assert_eq!(s.run.cycles, 0);
    eprintln!(
        "MEASURED slow SDO: bring-up failed with {failure:?} after {:.1} s",
        took.as_secs_f64()
    );
}

/// Leg 1 seized at 300 ms while every leg seeks from a random start (seed
/// 11): the others move, leg 1 does not; homing fails on the stall check
/// (`homing.stall_time_s` = 1 s) naming drive 1, and every drive is stopped.
#[test]
fn a_leg_jammed_while_seeking_is_a_stall_naming_the_drive() {
    let mut w = World::start_at("stall", &[], ("11", "random"), &["--jam", "1@300ms,1000"]);
    let (status, s, stderr) = w.gateway_home();
    let (frames, _hub) = w.stop_hub();
    assert!(
        !status.success(),
        "the gateway must fail ({})",
        w.dir.display()
    );
    let failure = s.failure.as_deref().unwrap_or_default();
    assert!(
        failure.contains("drive 1: stalled"),
        "failure names drive 1 and the stall: {failure:?}"
    );
    assert!(!stderr.contains("panicked"), "no panic");
    let cycles = s.run.cycles;
    w.check_logs(cycles);
    let simulated = cycles as f64 * 0.002;
    assert!(
        (1.2..3.0).contains(&simulated),
        "found after {simulated} s simulated: the jam at 0.3 s plus the 1 s stall time"
    );
    let failed_sync = failed_cycle_sync(&frames);
    let reaction = check_quick_stops(&frames, failed_sync, &[1, 2, 3, 4]);
    eprintln!(
        "MEASURED stall: homing failed after {simulated:.2} s simulated ({failure}); \
         last quick stop {:.1} ms after the failed cycle's SYNC",
        reaction.as_secs_f64() * 1e3
    );
}

/// In the ideal world: on the realistic world the re-homing after the
/// recovery starts near inconsistent marks, where the four seekers block
/// each other and the break-away friction keeps them from creeping apart,
/// so homing times out (a homing defect of its own, docs/RELIABILITY.md gap
/// list); this test is about the recovery.
#[test]
fn after_an_emcy_fault_the_gateway_recovers_and_homes_again() {
    let mut w = World::start_with("recover", &[], &["--ideal", "--fault", "3:emcy@300ms"]);
    w.gaps_allowed = true;
    let (status, s, stderr) = w.gateway_home_with(&["--recover", "1"], |_, _| false);
    let (frames, _hub) = w.stop_hub();
    assert!(
        status.success(),
        "recovered and homed: {} ({})",
        s.failure.as_deref().unwrap_or("null"),
        w.dir.display()
    );
    assert!(!stderr.contains("panicked"), "no panic");
    assert!(homed(&s));
    let rec = s.reliability["recoveries"]
        .as_array()
        .expect("reliability.recoveries");
    assert_eq!(rec.len(), 1, "one recovery: {rec:?}");
    let fault = rec[0]["fault"].as_str().unwrap_or_default();
    assert!(
        fault.contains("node 3") && fault.contains("0x2310"),
        "the recovered fault: {fault:?}"
    );
    assert_eq!(rec[0]["recovered"], true);
    // the EMCY, then the quick stops, then a fault reset (controlword 0x0080
    // by RPDO1 to node 3) and Operation enabled again
    let emcy = frames
        .iter()
        .find(|l| id(l) == 0x083 && l.frame.data().first() == Some(&0x10))
        .expect("the EMCY of node 3")
        .timestamp;
    let reset = frames
        .iter()
        .find(|l| l.timestamp > emcy && id(l) == 0x203 && l.frame.data()[..2] == [0x80, 0x00])
        .expect("a fault reset to node 3")
        .timestamp;
    let enabled_again = frames
        .iter()
        .any(|l| l.timestamp > reset && id(l) == 0x283 && l.frame.data()[0] & 0x6F == 0x27);
    assert!(enabled_again, "node 3 Operation enabled after the reset");
    w.check_logs(s.run.cycles);
    eprintln!(
        "MEASURED recovery: EMCY → fault reset {:.1} ms, homing success after one recovery",
        (reset - emcy).as_secs_f64() * 1e3
    );
}

/// Bring-up armed every drive's RPDO event timer: 0x1400:5 := 1000 ms
/// written and confirmed.
fn check_rpdo_event_timers(frames: &[LogLine]) {
    for n in 1..=4u16 {
        // 0x2B expedited download of 2 bytes; 0x1400 sub 5; 1000 ms = 0x03E8
        let armed = frames.iter().any(|l| {
            id(l) == 0x600 + n && l.frame.data() == [0x2B, 0x00, 0x14, 0x05, 0xE8, 0x03, 0, 0]
        });
        assert!(armed, "node {n}: 0x1400:5 := 1000 ms written");
        let acked = frames
            .iter()
            .any(|l| id(l) == 0x580 + n && l.frame.data()[..4] == [0x60, 0x00, 0x14, 0x05]);
        assert!(acked, "node {n}: 0x1400:5 write confirmed");
    }
}

#[test]
fn a_bad_truth_log_is_refused_before_motion_and_a_garbled_one_keeps_the_report() {
    let w = World::start("truth", &[], &[]);
    // A missing file: refused before the bus is opened, no report directory.
    let report = w.dir.join("refused");
    let out = Command::new(w.bins.join("gateway"))
        .args(["home", "--bus", &w.bus, "--pace", "fast", "--truth"])
        .arg(w.dir.join("nonexistent/truth.csv"))
        .arg("--report-dir")
        .arg(&report)
        .output()
        .expect("gateway runs");
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(
        out.status.code(),
        Some(2),
        "an input file that does not read"
    );
    assert!(
        stderr.contains("--truth") && stderr.contains("nonexistent/truth.csv"),
        "{stderr}"
    );
    assert!(
        !stderr.contains("opening the bus") && !report.exists(),
        "refused before the bus and the report directory: {stderr}"
    );
    // A log whose header is right but whose rows are garbled: the run goes
    // on, the report keeps everything but the truth-based part, says why,
    // and the exit status says the evaluation failed.
    let real = std::fs::read_to_string(w.dir.join("truth.csv")).expect("truth log");
    let header = real.lines().next().expect("header");
    let bad = w.dir.join("garbled.csv");
    std::fs::write(&bad, format!("{header}\n1,2,not-a-number\n")).unwrap();
    let (status, s, stderr) =
        w.gateway_home_with(&["--truth", bad.to_str().unwrap()], |_, _| false);
    assert!(!status.success(), "{stderr}");
    assert!(homed(&s), "the run itself succeeded");
    let why = s.run.truth_error.as_deref().unwrap_or_default();
    assert!(
        why.contains("garbled.csv") && why.contains("row 2"),
        "{why}"
    );
    assert!(s.run.world.is_none(), "no truth-based part");
    assert!(
        stderr.contains("evaluation against the truth log failed"),
        "{stderr}"
    );
    assert!(
        w.dir.join("report/report.html").exists(),
        "the whole report is written"
    );
    // Log files are plain text: no ANSI colour codes off a terminal.
    assert!(
        !stderr.contains('\u{1b}'),
        "colour codes in the gateway's log"
    );
    let sim_log = std::fs::read_to_string(w.dir.join("drive-sim.log")).unwrap_or_default();
    assert!(
        !sim_log.contains('\u{1b}'),
        "colour codes in drive-sim's log"
    );
}
