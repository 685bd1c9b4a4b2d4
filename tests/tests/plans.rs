//! The plans from the command line, one after the other on one simulated
//! world (the realistic one, seed 31, started near home so that each plan's
//! homing is short), as a user runs them (without a truth log: the report's
//! errors are the estimate's):
//! - `gateway calibrate`: homed and calibrated;
//! - `gateway identify`: the excitation run and the geometric
//!   identification write `identified_geometry.toml`;
//! - `gateway track --geometry identified_geometry.toml`: the controller's
//!   model is that file's (the report says so), the path is tracked;
//! - `gateway compare --rows pi_projected,mpc_fast`: exactly those rows, in
//!   that order, on the same path;
//!
//! Each plan does its own bring-up, homing and calibration from wherever the
//! last left the robot.
//!
//! And on a world of its own, `gateway home --pace realtime`: a short run at
//! the SYNC period of the wall clock. Nothing about its timing is asserted
//! (the host's load sets it); it finishes and writes its report, and if it
//! fails, it is for the only reason the host's timing can cause: TPDOs that
//! missed their cycle's deadline too many cycles in a row.

mod common;

use std::path::{Path, PathBuf};
use std::process::{Command, ExitStatus, Stdio};
use std::time::Duration;

use common::{
    Guard, Summary, bin_dir, build_binaries, homed, start_sim, summary, test_dir, wait_exit,
};

/// Near home: short homings.
const NEAR_HOME: &str = "0.003,-0.002,0.01";

/// A two-segment path (15 mm out and back).
const SHORT_PATH: &str = "G21 G90 G17\nF6000\nG1 X15 Y5\nG1 X0 Y0\nM2\n";

struct World {
    bins: PathBuf,
    dir: PathBuf,
    bus: String,
    calibration: PathBuf,
    path: PathBuf,
    _sim: common::Sim,
}

impl World {
    fn start(name: &str) -> World {
        World::start_at(name, NEAR_HOME)
    }

    /// The realistic world of seed 31 started at `pose` (x,y,φ).
    fn start_at(name: &str, pose: &str) -> World {
        let bins = bin_dir();
        build_binaries(&bins);
        let dir = test_dir(&format!("plans-{name}"));
        let sim = start_sim(&bins, &dir, &["--seed", "31", "--initial-pose", pose]);
        let (bus, calibration) = (sim.bus.clone(), sim.calibration.clone());
        let path = dir.join("short.ngc");
        std::fs::write(&path, SHORT_PATH).expect("path written");
        World {
            bins,
            dir,
            bus,
            calibration,
            path,
            _sim: sim,
        }
    }

    /// `gateway PLAN` with `args` (fast pace unless they say otherwise);
    /// its exit status, report directory and summary.
    fn gateway(&self, plan: &str, args: &[&str]) -> (ExitStatus, PathBuf, Summary) {
        let report = self.dir.join(format!("report-{plan}"));
        let log = self.dir.join(format!("gateway-{plan}.log"));
        let mut cmd = Command::new(self.bins.join("gateway"));
        cmd.args([plan, "--bus", &self.bus]);
        if !args.contains(&"--pace") {
            cmd.args(["--pace", "fast"]);
        }
        let gw = cmd
            .arg("--calibration-data")
            .arg(&self.calibration)
            .arg("--report-dir")
            .arg(&report)
            .args(args)
            .stdout(Stdio::null())
            .stderr(std::fs::File::create(&log).expect("log file"))
            .spawn()
            .expect("gateway starts");
        let mut gw = Guard(gw);
        let status = wait_exit(&mut gw, Duration::from_secs(900), &self.dir);
        let s = summary(&report);
        (status, report, s)
    }

    fn path(&self) -> &str {
        self.path.to_str().expect("a UTF-8 temp path")
    }
}

fn ok(what: &str, status: ExitStatus, s: &Summary, dir: &Path) {
    assert!(
        status.success() && s.success,
        "{what} failed: {} (logs in {})",
        s.failure.as_deref().unwrap_or("no failure named"),
        dir.display()
    );
    assert!(homed(s), "{what}: homed");
    assert!(
        s.calibration.done().is_some_and(|c| c.success),
        "{what}: calibrated"
    );
}

#[test]
fn calibrate_identify_track_with_the_identified_geometry_and_compare() {
    let w = World::start("plans");

    let (status, _, s) = w.gateway("calibrate", &[]);
    ok("calibrate", status, &s, &w.dir);
    assert_eq!(s.plan, "calibrate");

    let (status, report, s) = w.gateway("identify", &[]);
    ok("identify", status, &s, &w.dir);
    assert_eq!(s.identification["success"], true, "{}", s.identification);
    let geometry = report.join("identified_geometry.toml");
    let text = std::fs::read_to_string(&geometry).expect("identified_geometry.toml written");
    assert!(text.contains("base_anchors"), "{text}");

    let g = geometry.to_str().expect("a UTF-8 temp path");
    let (status, _, s) = w.gateway("track", &["--geometry", g, "--path", w.path()]);
    ok("track --geometry", status, &s, &w.dir);
    assert_eq!(s.tracking_success, Some(true));
    let model = s.tracking["model"].as_str().unwrap_or_default();
    assert!(
        model.contains("geometry file") && model.contains("identified_geometry.toml"),
        "the controller's model is the identified one: {model:?}"
    );

    let (status, _, s) = w.gateway(
        "compare",
        &["--rows", "pi_projected,mpc_fast", "--path", w.path()],
    );
    ok("compare", status, &s, &w.dir);
    assert_eq!(
        s.tracking["rows"],
        serde_json::json!(["pi_projected", "mpc_fast"]),
        "the rows asked for, in order"
    );
    // no truth log here: the errors are the estimate's
    for row in ["pi_projected", "mpc_fast"] {
        let rms = s.tracking[row]["estimate"]["rms_error_mm"].as_f64();
        assert!(
            rms.is_some_and(|e| e.is_finite() && e < 2.0),
            "{row}: {rms:?}"
        );
    }
}

#[test]
fn a_short_realtime_run_finishes_and_writes_its_report() {
    let w = World::start("realtime");
    let (status, _, s) = w.gateway("home", &["--pace", "realtime"]);
    let missing = &s.reliability["tpdo"];
    eprintln!(
        "MEASURED realtime home: success {}, {} cycles, wall {:.2} s for {:.2} s simulated, TPDOs missing in {} cycles",
        s.success,
        s.run.cycles,
        s.run.wall_time_s,
        s.run.simulated_time_s,
        missing["cycles_with_missing"]
    );
    assert!(s.finished, "the realtime run wrote its report");
    assert_eq!(s.plan, "home");
    if !status.success() {
        let why = s.failure.as_deref().unwrap_or_default();
        assert!(
            why.contains("TPDO"),
            "a realtime run fails only on its TPDO deadlines here: {why} (logs in {})",
            w.dir.display()
        );
    } else {
        assert!(homed(&s));
    }
}

/// Homing from the home pose itself, where every mark switches: on this
/// world the marks say legs 1 and 3 shorten, 2 and 4 lengthen, the
/// redundant robot's internal-force direction, in which nothing can move
/// (a plans run under load once started here after a diverged track and
/// timed out in homing after 120 s of creep). The seekers' mutual block is
/// broken by releasing one of them (`sequence/homing.rs`, `Deadlock`).
#[test]
fn homing_from_the_home_pose_breaks_the_seekers_mutual_block() {
    let w = World::start_at("deadlock", "0.00047,0.00011,-0.00155");
    let (status, _, s) = w.gateway("home", &[]);
    let log = std::fs::read_to_string(w.dir.join("gateway-home.log")).unwrap_or_default();
    let releases = log.matches("the seekers block each other").count();
    eprintln!(
        "MEASURED homing from the home pose: success {}, {:.2} s simulated, {releases} release(s)",
        s.success, s.run.simulated_time_s
    );
    assert!(
        status.success() && homed(&s),
        "homing: {:?} (logs in {})",
        s.failure,
        w.dir.display()
    );
    assert!(releases >= 1, "the block was there and was broken: {log}");
    assert!(
        s.run.simulated_time_s < 20.0,
        "not by creep: {} s",
        s.run.simulated_time_s
    );
}
