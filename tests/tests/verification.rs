//! System tests of what the backward verification proves (paper §3.2, §5.2;
//! `gateway/src/sequence/verification.rs`): the real `drive-sim up` on the
//! realistic world (seed 7, a random start pose) and the real `gateway run
//! --pace fast` over the hub, with one injected error each:
//!
//! - a wrong mechanical calibration datum for drive 1 (+50 µm): the
//!   verification replays raw counts, so the datum cancels out of it and it
//!   passes; only the evaluation against the truth shows the error (drive 1's
//!   origin error in the report is its datum error plus about 41 counts),
//!   and the on-line identification after it (`--identify`) fits it with a
//!   residual that correct runs also reach;
//! - 40 encoder counts lost on drive 1 while drive 3 calibrates (after drive
//!   1's origin was set): the recorded start counts no longer fit the four
//!   encoders in the one redundant direction, and the verification fails as
//!   inconsistent instead of four PIDs fighting until its timeout.
//!
//! Binaries: `target/<profile>/{drive-sim,gateway}` of this test's profile.

use std::path::{Path, PathBuf};
use std::process::{Command, ExitStatus, Stdio};
use std::time::Duration;

mod common;
use common::{
    Guard, Summary, bin_dir, build_binaries, calibration, num, start_sim, summary, test_dir,
    verification, wait_exit,
};

const SEED: &str = "7";

/// A two-segment path (20 mm out and back): the tracking stage after the
/// verification stays short.
const SHORT_PATH: &str = "G21 G90 G17\nF6000\nG1 X20 Y0\nG1 X0 Y0\nM2\n";

struct Run {
    dir: PathBuf,
    status: ExitStatus,
    summary: Summary,
}

/// `drive-sim up` with `sim_args`, the calibration data edited by `edit`,
/// then `gateway run` on the short path.
fn run(name: &str, sim_args: &[&str], gw_args: &[&str], edit: impl Fn(&str) -> String) -> Run {
    let bins = bin_dir();
    build_binaries(&bins);
    let dir = test_dir(&format!("verification-{name}"));
    let truth = dir.join("truth.csv");
    let truth_arg = truth.to_str().expect("a UTF-8 temp path");
    let mut args = vec![
        "--seed",
        SEED,
        "--initial-pose",
        "random",
        "--truth",
        truth_arg,
    ];
    args.extend_from_slice(sim_args);
    let sim = start_sim(&bins, &dir, &args);
    let (bus, cal) = (sim.bus.clone(), sim.calibration.clone());
    let used = dir.join("calibration.used.toml");
    let text = std::fs::read_to_string(&cal).expect("calibration data");
    std::fs::write(&used, edit(&text)).expect("calibration data written");
    let path = dir.join("short.ngc");
    std::fs::write(&path, SHORT_PATH).expect("path written");
    let report = dir.join("report");
    let gw = Command::new(bins.join("gateway"))
        .args(["run", "--bus", &bus, "--pace", "fast"])
        .arg("--calibration-data")
        .arg(&used)
        .arg("--path")
        .arg(&path)
        .arg("--truth")
        .arg(&truth)
        .arg("--report-dir")
        .arg(&report)
        .args(gw_args)
        .stdout(Stdio::null())
        .stderr(std::fs::File::create(dir.join("gateway.log")).expect("log file"))
        .spawn()
        .expect("gateway starts");
    let mut gw = Guard(gw);
    let status = wait_exit(&mut gw, Duration::from_secs(900), &dir);
    Run {
        summary: summary(&report),
        dir,
        status,
    }
}

/// The calibration data with drive 1's reference length moved by `delta_m`.
fn shift_drive_1(text: &str, delta_m: f64) -> String {
    let (head, rest) = text.split_once("[[drives]]").expect("a [[drives]] table");
    let key = "reference_index_length_m = ";
    let at = rest.find(key).expect("drive 1's reference length") + key.len();
    let end = rest[at..].find('\n').map_or(rest.len(), |e| at + e);
    let value: f64 = rest[at..end].trim().parse().expect("a number");
    format!(
        "{head}[[drives]]{}{:?}{}",
        &rest[..at],
        value + delta_m,
        &rest[end..]
    )
}

/// The calibration's origin errors and the calibration data's errors,
/// counts per drive (from the truth log).
fn truth_counts(s: &Summary) -> (Vec<f64>, [f64; 4]) {
    let c = calibration(s);
    (
        c.origin_error_counts
            .clone()
            .expect("calibration.origin_error_counts"),
        c.reference_error_counts
            .expect("calibration.reference_error_counts"),
    )
}

#[test]
fn a_wrong_calibration_datum_passes_the_verification_and_shows_only_against_the_truth() {
    // 50 µm = 40.96 counts of 1.22 µm
    let r = run("datum", &[], &["--identify"], |t| shift_drive_1(t, 50e-6));
    let s = &r.summary;
    assert!(
        r.status.success(),
        "gateway failed: {} ({})",
        s.failure.as_deref().unwrap_or("null"),
        r.dir.display()
    );
    assert!(verification(s).success);
    let ret = verification(s)
        .return_error_mm
        .expect("verification.return_error_mm");
    let inconsistency = verification(s).inconsistency_counts;
    let (origin, reference) = truth_counts(s);
    println!(
        "datum +50 µm: return error {ret:.4} mm, inconsistency {inconsistency:.1} counts, \
         drive 1 origin error {:.2} counts against its datum error {:.2}",
        origin[0], reference[0]
    );
    // The on-line identification (after the verification) fits it: a
    // leg-length offset is mostly absorbed by the anchors. Its residual
    // grows (1.86 µm here against 0.055 µm for seed 7 without the error),
    // but correct runs of the realistic world reach 1.35 µm (seeds 1–10,
    // docs/results/evidence), so no threshold on it is a check.
    let residual = num(&s.identification, &["residual_rms_um"]);
    println!("datum +50 µm: identification residual {residual:.2} µm");
    assert_eq!(s.identification["success"], true);
    assert!(residual < 4.0, "identification residual {residual} µm");
    // raw counts replayed: back at the start to a few µm, nothing inconsistent
    assert!(ret < 0.01, "return error {ret} mm");
    assert!(inconsistency < 12.0, "{inconsistency}");
    // the truth shows it: drive 1's origin is off by its datum error + 41
    // counts, give or take the calibration's own error on the realistic
    // world (1.2 counts on drive 1 of seed 7 without the injected error)
    let excess = origin[0] - reference[0];
    assert!((excess - 40.96).abs() < 3.0, "excess {excess} counts");
    // the others calibrate while drive 1 holds a target off by 50 µm: a
    // count or two more than without it (drive 3 of seed 7: +0.75 without)
    for i in 1..4 {
        assert!(
            origin[i].abs() <= reference[i].abs() + 3.0,
            "drive {}: origin error {} against {}",
            i + 1,
            origin[i],
            reference[i]
        );
    }
}

#[test]
fn encoder_counts_lost_after_calibrating_fail_the_verification_as_inconsistent() {
    // drive 1's origin is set by about 10 s of simulated time on seed 7;
    // drive 3 calibrates from about 16 s to 22 s
    let r = run(
        "countloss",
        &["--fault", "1:count-loss=40@17s"],
        &[],
        str::to_owned,
    );
    let s = &r.summary;
    assert!(
        !r.status.success(),
        "the verification passed ({})",
        r.dir.display()
    );
    let failure = s.failure.as_deref().unwrap_or_default();
    println!("40 counts lost on drive 1: {failure}");
    assert!(
        failure.contains("cannot be reached in counts"),
        "{failure} ({})",
        r.dir.display()
    );
    // reported as the count error of one drive: 40 counts, within the
    // backlash and deflections of the realistic world
    let n: f64 = failure
        .split("recorded start by ")
        .nth(1)
        .and_then(|t| t.split(' ').next())
        .and_then(|t| t.parse().ok())
        .unwrap_or_else(|| panic!("no count in {failure}"));
    assert!((30.0..=50.0).contains(&n), "{n} counts");
    assert!(calibration(s).success);
    assert!(Path::new(&r.dir).join("report/summary.json").exists());
}
