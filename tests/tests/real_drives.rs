//! System test of the real-drive profiles (docs/REAL-DRIVES.md): the real
//! `drive-sim up --quirky 2,4` (nodes 2 and 4 play another drive family:
//! bit 30 fixed in the PDO COB-IDs, no 0x607C, no 0x1006, homing methods
//! 7/11/23/27/37 only, rated torque 0.8 N·m, product code 0x403, 0x6007 = 0:
//! no action on a lost master) over the hub, and the real `gateway`:
//! - `--dry-run` prints the planned SDO writes (bit 30 preserved on the
//!   quirky nodes) and, in the hub's candump log, sends no SDO download, no
//!   NMT, no SYNC and no PDO;
//! - a wrong product code, a homing method the drive does not offer, and a
//!   torque limit above the drive's 0x6072 are refused naming both values;
//! - `gateway run` (the main job: homing, calibration, verification, the
//!   tracking comparison) succeeds on the mixed set within the torque limit,
//!   and summary.json names each node's work-arounds and rated torque;
//! - on a bus that is not virtual nothing starts without `--enable-motion`.
//!
//! Binaries: `target/<profile>/{drive-sim,gateway}` next to this test's
//! executable, built first with `cargo build --bins` of the same profile.

use std::path::Path;
use std::process::{Command, Output, Stdio};
use std::time::{Duration, Instant};

mod common;
use common::{
    Guard, assert_origin_within_calibration_data_error, bin_dir, build_binaries, free_port, homed,
    summary, wait_exit, wait_for_file,
};

fn gateway(bins: &Path, args: &[&str]) -> Output {
    Command::new(bins.join("gateway"))
        .args(args)
        .output()
        .expect("gateway runs")
}

fn text(o: &Output) -> String {
    format!(
        "{}{}",
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    )
}

/// The profiles of the mixed set: nodes 2 and 4 are the quirky family.
const QUIRKY_PROFILES: &str = "
[[drives]]
node = 2
vendor_id = 0
product_code = 0x403
rated_torque_nm = 0.8

[[drives]]
node = 4
vendor_id = 0
product_code = 0x403
";

/// (CAN-ID, data) of every frame of a candump `-L` log.
fn frames(log: &str) -> Vec<(u32, Vec<u8>)> {
    log.lines()
        .filter_map(|l| {
            let f = l.split_whitespace().nth(2)?;
            let (id, data) = f.split_once('#')?;
            let id = u32::from_str_radix(id, 16).ok()?;
            let bytes = (0..data.len() / 2)
                .filter_map(|i| u8::from_str_radix(data.get(2 * i..2 * i + 2)?, 16).ok())
                .collect();
            Some((id, bytes))
        })
        .collect()
}

/// Start `up` (the `drive-sim up …` command given) on `bus`, with the
/// calibration data and the hub's candump log in `dir` (`calibration.toml`,
/// `bus.candump`) and its log in `dir/drive-sim.log`; returns once the four
/// drives answer SDO (they boot after the plant).
fn sim_up(bins: &Path, dir: &Path, bus: &str, up: &mut Command) -> Guard {
    let cal = dir.join("calibration.toml");
    let sim = up
        .args(["--bus", bus])
        .arg("--calibration")
        .arg(&cal)
        .arg("--candump")
        .arg(dir.join("bus.candump"))
        .stdout(Stdio::null())
        .stderr(std::fs::File::create(dir.join("drive-sim.log")).expect("log file"))
        .spawn()
        .expect("drive-sim up starts");
    let sim = Guard(sim);
    wait_for_file(&cal, Duration::from_secs(30), "drive-sim up");
    let t0 = Instant::now();
    loop {
        let o = gateway(bins, &["scan", "--bus", bus, "--nodes", "1-4"]);
        if text(&o).contains("4 node(s) found") {
            return sim;
        }
        assert!(t0.elapsed() < Duration::from_secs(15), "{}", text(&o));
        std::thread::sleep(Duration::from_millis(200));
    }
}

#[test]
fn a_mixed_set_of_default_and_quirky_drives() {
    let bins = bin_dir();
    build_binaries(&bins);
    let dir = std::env::temp_dir().join(format!("moving-slide-realdrives-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).expect("temp dir");
    let port = free_port();
    let bus = format!("socketcand://127.0.0.1:{port}/can0");
    let cal = dir.join("calibration.toml");
    let truth = dir.join("truth.csv");
    let dump = dir.join("bus.candump");
    let _sim = sim_up(
        &bins,
        &dir,
        &bus,
        Command::new(bins.join("drive-sim"))
            .args(["up", "--seed", "11", "--quirky", "2,4"])
            .args(["--initial-pose", "random"])
            .arg("--truth")
            .arg(&truth),
    );
    let default_cfg = gateway(&bins, &["config", "--print-default"]);
    assert!(default_cfg.status.success());
    let default_cfg = String::from_utf8_lossy(&default_cfg.stdout).into_owned();
    let write_cfg = |name: &str, extra: &str| {
        let p = dir.join(name);
        std::fs::write(&p, format!("{default_cfg}\n{extra}")).expect("config written");
        p.display().to_string()
    };
    let mixed = write_cfg("mixed.toml", QUIRKY_PROFILES);
    let frames_before = frames(&std::fs::read_to_string(&dump).unwrap_or_default()).len();

    // 1. The dry run: the plan on stdout, only SDO uploads on the bus.
    let dry = gateway(
        &bins,
        &["home", "--bus", &bus, "--config", &mixed, "--dry-run"],
    );
    let out = text(&dry);
    assert!(dry.status.success(), "dry run failed: {out}");
    assert!(out.contains("none sent; no drive enabled"), "{out}");
    // bit 30 (no RTR) as the quirky drive has it; the default drive's too
    assert!(
        out.contains("would write node 2 0x1800:1 = 0xc0000182 (TPDO1 COB-ID: disabled"),
        "{out}"
    );
    assert!(
        out.contains("would write node 2 0x1800:1 = 0x40000182"),
        "{out}"
    );
    assert!(out.contains("would write node 1 0x1006:0"), "{out}");
    assert!(!out.contains("would write node 2 0x1006"), "{out}");
    // the quirky drive's 0x6007 = 0 (no action) becomes a quick stop
    assert!(
        out.contains("would write node 2 0x6007:0 = 0x0003"),
        "{out}"
    );
    assert!(!out.contains("would write node 1 0x6007"), "{out}");
    // 1 N·m limit in ‰ of 0.8 N·m on the quirky node, of 1 N·m on the others
    assert!(
        out.contains("would write node 2 0x6072:0 = 0x04e2"),
        "{out}"
    );
    assert!(
        out.contains("would write node 1 0x6072:0 = 0x03e8"),
        "{out}"
    );
    assert!(out.contains("work-around 0x607C"), "{out}");
    std::thread::sleep(Duration::from_millis(500));
    let all = frames(&std::fs::read_to_string(&dump).expect("candump log"));
    let during = &all[frames_before.min(all.len())..];
    let mut uploads = 0;
    for (id, data) in during {
        match id {
            0x000 => panic!("dry run sent NMT {data:02x?}"),
            0x080 => panic!("dry run sent SYNC"),
            0x200..=0x57F => panic!("dry run sent a PDO {id:#x} {data:02x?}"),
            0x601..=0x67F => {
                let ccs = data.first().map_or(0xFF, |b| b >> 5);
                assert!(
                    (2..=4).contains(&ccs),
                    "dry run sent an SDO request that is not an upload: {id:#x} {data:02x?}"
                );
                uploads += usize::from(ccs == 2);
            }
            _ => {}
        }
    }
    assert!(
        uploads >= 4 * 20,
        "only {uploads} SDO uploads in the dry run"
    );

    // 2. Refusals, each naming both values (dry runs: nothing written).
    let o = gateway(
        &bins,
        &[
            "home",
            "--bus",
            &bus,
            "--config",
            &write_cfg("wrong.toml", &QUIRKY_PROFILES.replacen("0x403", "0x999", 1)),
            "--dry-run",
        ],
    );
    let out = text(&o);
    assert!(!o.status.success(), "{out}");
    assert!(
        out.contains("node 2: 0x1018:2 product code is 0x403") && out.contains("expects 0x999"),
        "{out}"
    );
    let o = gateway(
        &bins,
        &[
            "home",
            "--bus",
            &bus,
            "--config",
            &write_cfg(
                "method.toml",
                &QUIRKY_PROFILES
                    .replace("node = 4\n", "node = 4\nhoming = { drive_method = 35 }\n"),
            ),
            "--dry-run",
        ],
    );
    let out = text(&o);
    assert!(!o.status.success(), "{out}");
    assert!(
        out.contains("node 4: homing method 35") && out.contains("[7, 11, 23, 27, 37]"),
        "{out}"
    );
    let o = gateway(
        &bins,
        &[
            "sdo", "--bus", &bus, "write", "4", "0x6072", "500", "--type", "u16",
        ],
    );
    assert!(o.status.success(), "{}", text(&o));
    let o = gateway(
        &bins,
        &["home", "--bus", &bus, "--config", &mixed, "--dry-run"],
    );
    let out = text(&o);
    assert!(!o.status.success(), "{out}");
    assert!(
        out.contains("node 4: torque limit")
            && out.contains("asks for 1 N·m")
            && out.contains("allows 0.4 N·m"),
        "{out}"
    );
    let o = gateway(
        &bins,
        &[
            "sdo", "--bus", &bus, "write", "4", "0x6072", "3750", "--type", "u16",
        ],
    );
    assert!(o.status.success(), "{}", text(&o));

    // 3. The main job on the mixed set: homing, calibration, verification
    //    and the tracking comparison.
    let report = dir.join("report");
    let gw = Command::new(bins.join("gateway"))
        .args(["run", "--bus", &bus, "--pace", "fast", "--config", &mixed])
        .arg("--calibration-data")
        .arg(&cal)
        .arg("--truth")
        .arg(&truth)
        .arg("--report-dir")
        .arg(&report)
        .stdout(Stdio::null())
        .stderr(std::fs::File::create(dir.join("gateway.log")).expect("log file"))
        .spawn()
        .expect("gateway starts");
    let mut gw = Guard(gw);
    let status = wait_exit(&mut gw, Duration::from_secs(600), &dir);
    let s = summary(&report);
    assert!(
        status.success(),
        "gateway failed: {} ({})",
        s.failure.as_deref().unwrap_or("null"),
        dir.display()
    );
    assert!(homed(&s), "{:?}", s.homing);
    assert_eq!(s.safety.limit_hit, Some(false));
    for i in 0..4 {
        let b = &s.drives[i]["bringup"];
        let quirky = i == 1 || i == 3;
        let rated = b["rated_torque_nm"].as_f64().expect("rated torque");
        let expected = if quirky { 0.8 } else { 1.0 };
        assert!((rated - expected).abs() < 1e-9, "node {}: {b}", i + 1);
        assert_eq!(b["mode"], "CST");
        let w: Vec<String> = b["workarounds"]
            .as_array()
            .expect("workarounds")
            .iter()
            .filter_map(|x| x.as_str().map(str::to_owned))
            .collect();
        for obj in ["0x607C", "0x1006"] {
            assert_eq!(
                w.iter().any(|x| x.starts_with(obj)),
                quirky,
                "node {}: {obj} in {w:?}",
                i + 1
            );
        }
        assert!(
            w.iter().any(|x| x.starts_with("0x1017")),
            "heartbeat off at boot: {w:?}"
        );
        let objects = b["objects"].as_array().expect("objects");
        let tpdo1 = objects
            .iter()
            .find(|o| o["object"] == "0x1800:1")
            .expect("0x1800:1 checked");
        assert_eq!(tpdo1["found"], format!("0x{:08x}", 0x4000_0180 + i + 1));
        // the quirky drive boots with 0x6007 = 0 (no action on a lost
        // gateway): bring-up sets a quick stop; the default drive's 3 is kept
        let abort = objects
            .iter()
            .find(|o| o["object"] == "0x6007")
            .expect("0x6007 checked");
        let (found, handling) = if quirky {
            ("0", "no action: set to 3")
        } else {
            ("3", "quick stop")
        };
        assert_eq!(abort["found"], found, "node {}: {abort}", i + 1);
        assert!(
            abort["handling"]
                .as_str()
                .is_some_and(|h| h.starts_with(handling)),
            "node {}: {abort}",
            i + 1
        );
    }
    assert_eq!(s.tracking_success, Some(true), "{}", s.tracking);
    for c in [
        "mpc",
        "mpc_fast",
        "pi_projected",
        "pi_raw",
        "pi_projected_ts20",
    ] {
        let t = &s.tracking[c];
        let peak = t["peak_torque_nm"].as_f64().expect("peak torque");
        // 1 N·m configured: 1250 ‰ of 0.8 N·m on the quirky nodes, 1000 ‰ of
        // 1 N·m on the others; a wrong scaling shows here or in the errors.
        assert!(peak <= 1.0 + 1e-9, "{c}: peak torque {peak} N·m");
        let rms = t["rms_error_mm"].as_f64().expect("rms error");
        assert!(rms.is_finite() && rms < 20.0, "{c}: rms error {rms} mm");
    }
    let mpc = s.tracking["mpc"]["rms_error_mm"]
        .as_f64()
        .unwrap_or(f64::NAN);
    // Against the paper-literal PI (Ts 20 ms, no feed-forward): the fair PI
    // at the SYNC rate with feed-forward can match the MPC, this one has not
    // in any run measured.
    let pi = s.tracking["pi_projected_ts20"]["rms_error_mm"]
        .as_f64()
        .unwrap_or(f64::NAN);
    assert!(
        mpc < pi,
        "MPC {mpc} mm not better than the paper-literal projected PI {pi} mm"
    );
    assert_origin_within_calibration_data_error(&s);
}

#[test]
fn nothing_is_enabled_on_a_real_bus_without_enable_motion() {
    let bins = bin_dir();
    build_binaries(&bins);
    for bus in [
        "can0",
        "socketcan:can1",
        "socketcand://192.0.2.1:29536/can0",
    ] {
        let t0 = Instant::now();
        let o = gateway(
            &bins,
            &["home", "--bus", bus, "--report-dir", "/nonexistent/x"],
        );
        let out = text(&o);
        assert!(!o.status.success(), "{bus}: {out}");
        assert!(
            out.contains("not a virtual bus") && out.contains("--enable-motion"),
            "{bus}: {out}"
        );
        // refused before any connection attempt (192.0.2.1 is unroutable)
        assert!(
            t0.elapsed() < Duration::from_secs(5),
            "{bus}: took {:?}",
            t0.elapsed()
        );
    }
}

#[test]
fn a_real_drive_behind_a_bus_that_looks_virtual_is_not_enabled_without_enable_motion() {
    // Drives with a registered vendor-ID (0x9A) on the loopback hub: what a
    // socketcand port forwarded from a machine with real drives looks like.
    let bins = bin_dir();
    build_binaries(&bins);
    let dir = std::env::temp_dir().join(format!("moving-slide-notsim-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).expect("temp dir");
    let sim_cfg = std::fs::read_to_string(
        Path::new(env!("CARGO_MANIFEST_DIR")).join("../drive-sim/config/default.toml"),
    )
    .expect("drive-sim's default configuration");
    assert!(sim_cfg.contains("\nvendor_id = 0\n"), "the key to change");
    let cfg = dir.join("vendor.toml");
    std::fs::write(
        &cfg,
        sim_cfg.replace("\nvendor_id = 0\n", "\nvendor_id = 0x9A\n"),
    )
    .expect("config written");
    let port = free_port();
    let bus = format!("socketcand://127.0.0.1:{port}/can0");
    let dump = dir.join("bus.candump");
    let _sim = sim_up(
        &bins,
        &dir,
        &bus,
        Command::new(bins.join("drive-sim"))
            .args(["up", "--seed", "4", "--config"])
            .arg(&cfg),
    );
    let before = frames(&std::fs::read_to_string(&dump).unwrap_or_default()).len();
    let report = dir.join("report");
    let o = gateway(
        &bins,
        &[
            "home",
            "--bus",
            &bus,
            "--pace",
            "fast",
            "--report-dir",
            &report.display().to_string(),
        ],
    );
    let out = text(&o);
    assert!(!o.status.success(), "refused: {out}");
    assert!(
        out.contains("0x1018 vendor-ID 0x9a, product code 0x402 is not the simulator's")
            && out.contains("--enable-motion"),
        "{out}"
    );
    // nothing configured, nothing enabled: after the NMT reset only SDO
    // uploads, and the stop every failed bring-up sends (RPDO1 with
    // controlword 0x0002 and zero torque, SYNC, 0x6040 := 0x0002 by SDO)
    std::thread::sleep(Duration::from_millis(300));
    let after = frames(&std::fs::read_to_string(&dump).unwrap_or_default());
    let quick_stop = [0x02u8, 0x00];
    for (id, data) in &after[before..] {
        match id & 0x780 {
            // RPDO1 of a node: the quick stop only
            0x200 => assert!(
                data.get(..2) == Some(&quick_stop[..]) && data[2..].iter().all(|b| *b == 0),
                "RPDO1 other than the quick stop: {id:#x} {data:02x?}"
            ),
            0x300 | 0x400 | 0x500 => panic!("a PDO was sent: {id:#x} {data:02x?}"),
            // SDO requests: uploads (client command specifier 2, 3; CiA 301
            // §7.2.4.3), or the quick stop's download of 0x6040
            0x600 => assert!(
                data.first()
                    .is_some_and(|c| matches!(c & 0xE0, 0x40 | 0x60))
                    || data.get(1..6) == Some(&[0x40, 0x60, 0x00, 0x02, 0x00][..]),
                "an SDO write other than the quick stop: {id:#x} {data:02x?}"
            ),
            _ => {}
        }
    }
    let _ = std::fs::remove_dir_all(&dir);
}

/// `[[drives]]` entries naming `eds` for the four nodes, with `identity`
/// (the vendor-ID and product code lines) each.
fn eds_profiles(eds: &Path, identity: &str) -> String {
    (1..=4)
        .map(|n| {
            format!(
                "[[drives]]\nnode = {n}\n{identity}\neds = \"{}\"\n",
                eds.display()
            )
        })
        .collect::<Vec<_>>()
        .join("\n")
}

/// `drive-sim up --eds FILE` on a free port of the hub: its bus and guard.
fn eds_world(bins: &Path, dir: &Path, eds: &Path) -> (String, Guard) {
    let bus = format!("socketcand://127.0.0.1:{}/can0", free_port());
    let sim = sim_up(
        bins,
        dir,
        &bus,
        Command::new(bins.join("drive-sim"))
            .args(["up", "--seed", "5", "--eds"])
            .arg(eds),
    );
    (bus, sim)
}

/// Drives that present a dictionary read from an EDS (`drive-sim up --eds`,
/// docs/REAL-DRIVES.md): drive-sim's own EDS is accepted by bring-up, which
/// checks its writes against the same file, and the robot homes; the
/// ros2_canopen CiA 402 slave's dictionary (a third-party file in
/// ../shared/fixtures/eds) is scanned, named from the file and refused by
/// bring-up for what the file says: vendor 0x555 is not the simulator's, and
/// its 0x6502 = 0xA5 offers no cyclic synchronous torque.
#[test]
fn drives_that_present_an_eds_are_named_checked_and_accepted_or_refused_for_it() {
    let bins = bin_dir();
    build_binaries(&bins);
    let dir = std::env::temp_dir().join(format!("moving-slide-eds-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).expect("temp dir");
    let default_cfg =
        String::from_utf8_lossy(&gateway(&bins, &["config", "--print-default"]).stdout)
            .into_owned();
    let write_cfg = |name: &str, extra: &str| {
        let p = dir.join(name);
        std::fs::write(&p, format!("{default_cfg}\n{extra}")).expect("config written");
        p.display().to_string()
    };

    // 1. drive-sim's own EDS: bring-up checks every write against it, homes.
    let own = dir.join("drive-sim.eds");
    let o = Command::new(bins.join("drive-sim"))
        .args(["eds", "--out"])
        .arg(&own)
        .output()
        .expect("drive-sim eds");
    assert!(o.status.success(), "{o:?}");
    let (bus, sim) = eds_world(&bins, &dir, &own);
    let cfg = write_cfg(
        "own.toml",
        &eds_profiles(&own, "vendor_id = 0\nproduct_code = 0x402"),
    );
    let report = dir.join("report");
    let o = gateway(
        &bins,
        &[
            "home",
            "--bus",
            &bus,
            "--pace",
            "fast",
            "--config",
            &cfg,
            "--report-dir",
            &report.display().to_string(),
        ],
    );
    assert!(o.status.success(), "home with the EDS drives: {}", text(&o));
    let s = summary(&report);
    assert!(homed(&s), "homed");
    let raw: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(report.join("summary.json")).unwrap())
            .unwrap();
    for d in raw["drives"].as_array().expect("drives") {
        let objects = d["bringup"]["objects"].as_array().expect("objects");
        let eds = objects
            .iter()
            .find(|c| c["object"] == "EDS")
            .unwrap_or_else(|| panic!("no EDS check: {d}"));
        let planned = d["bringup"]["planned_writes"]
            .as_array()
            .map_or(0, Vec::len);
        assert!(planned > 20, "{planned} planned writes: {d}");
        assert!(
            eds["handling"]
                .as_str()
                .unwrap_or("")
                .starts_with(&format!("{planned} of {planned} planned writes")),
            "{eds}"
        );
    }
    drop(sim);

    // 2. The ros2_canopen CiA 402 slave's dictionary.
    let ros2 = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../../shared/fixtures/eds/ros2-canopen-cia402-slave.eds");
    if !ros2.exists() {
        assert_ne!(
            std::env::var("CI").as_deref(),
            Ok("true"),
            "{} is missing (CI=true: a failure)",
            ros2.display()
        );
        eprintln!(
            "skipped the ros2_canopen part: {} is absent (a clone without ../shared)",
            ros2.display()
        );
        return;
    }
    let (bus, _sim) = eds_world(&bins, &dir, &ros2);
    // scanned: its 0x1000 and 0x1018 as the file gives them
    let o = gateway(&bins, &["scan", "--bus", &bus, "--nodes", "1-4"]);
    let out = text(&o);
    assert!(out.contains("4 node(s) found"), "{out}");
    assert!(
        out.contains("0xFFFF0192") && out.contains("0x00000555"),
        "{out}"
    );
    // named and typed from the file
    let eds_arg = format!("3={}", ros2.display());
    let o = gateway(
        &bins,
        &[
            "sdo", "--bus", &bus, "--eds", &eds_arg, "read", "3", "0x6502",
        ],
    );
    let out = text(&o);
    assert!(o.status.success(), "{out}");
    assert!(
        out.starts_with("node 3 0x6502:0x00 (Supported Drive Modes 1) = 165"),
        "{out}"
    );
    // refused without a profile: not the simulator's identity
    let o = gateway(&bins, &["home", "--bus", &bus, "--dry-run"]);
    let out = text(&o);
    assert!(!o.status.success(), "{out}");
    assert!(
        out.contains("vendor-ID 0x555") && out.contains("not the simulator's"),
        "{out}"
    );
    // with its own profile and EDS: refused for its modes, nothing written
    let cfg = write_cfg(
        "ros2.toml",
        &eds_profiles(&ros2, "vendor_id = 0x555\nproduct_code = 0"),
    );
    let o = gateway(
        &bins,
        &[
            "home",
            "--bus",
            &bus,
            "--config",
            &cfg,
            "--dry-run",
            "--enable-motion",
        ],
    );
    let out = text(&o);
    assert!(!o.status.success(), "{out}");
    assert!(
        out.contains(r#"0x6502 = 0xa5 offers ["CSP"], none of the profile's modes ["CST"]"#),
        "{out}"
    );
    let _ = std::fs::remove_dir_all(&dir);
}
