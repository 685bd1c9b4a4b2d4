//! System test of homing, calibration and tracking: the real `drive-sim up` (plant + four CiA
//! 402 drive processes + the socketcand hub on a free loopback port) and the
//! real `gateway run --pace fast` over that hub, from a seeded random start
//! pose: homing, calibration, verification, then the nine-segment path with
//! the five controller rows (mpc, mpc_fast, pi_projected, pi_raw,
//! pi_projected_ts20). Checks the bounds from `summary.json`; the children
//! are always killed.
//!
//! Binaries: `target/<profile>/{drive-sim,gateway}` next to this test's
//! executable, built first with `cargo build --bins` of the same profile.

use std::process::{Command, Stdio};
use std::time::Duration;

mod common;
use common::{
    Guard, assert_origin_within_calibration_data_error, bin_dir, build_binaries, homed, homing,
    num, start_sim, summary, test_dir, verification, wait_exit,
};

/// Per row: bounds on the true rms and max error (mm, every SYNC of the
/// truth log) of `gateway run` without --identify (the nominal model: its
/// ~1 mm anchor errors dominate every row) on the realistic world, about 2x
/// of the values measured with this test's command on seed 77 with the
/// tuned PI gains (release, hub; rms / max): mpc 0.988 / 1.351, mpc_fast
/// 0.979 / 1.115, pi_projected 0.982 / 1.135, pi_raw 0.985 / 1.225 (its
/// integrators wind up against the nominal geometry: antagonism share 0.998,
/// peak at the 1 N·m limit), pi_projected_ts20 3.646 / 9.751.
const SYSTEM_BOUNDS: [(&str, f64, f64); 5] = [
    ("mpc", 2.0, 2.7),
    ("mpc_fast", 2.0, 2.3),
    ("pi_projected", 2.0, 2.3),
    ("pi_raw", 2.0, 2.5),
    ("pi_projected_ts20", 7.3, 19.5),
];

#[test]
fn run_homes_calibrates_and_returns_to_the_start_over_the_hub() {
    let bins = bin_dir();
    build_binaries(&bins);
    let seed: u64 = std::env::var("SYSTEM_TEST_SEED")
        .ok()
        .and_then(|s| s.parse().ok())
        // 77, the demo's seed (the bounds below are measured on it)
        .unwrap_or(77);
    let dir = test_dir(&format!("systest-{seed}"));
    let truth = dir.join("truth.csv");
    let seed_text = seed.to_string();
    let truth_arg = truth.to_str().expect("a UTF-8 temp path");
    let sim = start_sim(
        &bins,
        &dir,
        &[
            "--seed",
            &seed_text,
            "--initial-pose",
            "random",
            "--truth",
            truth_arg,
        ],
    );
    let (bus, cal) = (sim.bus.clone(), sim.calibration.clone());
    let report = dir.join("report");
    let gw = Command::new(bins.join("gateway"))
        .args(["run", "--bus", &bus, "--pace", "fast"])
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
    let status = wait_exit(&mut gw, Duration::from_secs(900), &dir);
    let s = summary(&report);
    assert!(
        status.success(),
        "gateway failed: {} ({})",
        s.failure.as_deref().unwrap_or("null"),
        dir.display()
    );
    assert!(homed(&s));
    assert_eq!(s.safety.limit_hit, Some(false));
    assert!(homing(&s).time_s > 0.0);
    assert!(homing(&s).integrator_growth.is_finite());
    assert_origin_within_calibration_data_error(&s);
    // Bounds about twice what the realistic world measures over the hub:
    // return error 0.0024 mm on seed 77 in this test's debug build, up to
    // 0.0052 mm in CI and 0.0055 mm over seeds 1-10 (docs/results/evidence/
    // homing-real-campaign.json; the legs' backlash, 4 um +- 25 %, sets it, and
    // where the hold stops within it depends on the host's timing), the start
    // pose reconstructed over the nominal geometry 0.37 mm off (anchors σ 1 mm,
    // marks σ 0.5 mm: the geometry, not the calibration, dominates it), the
    // inconsistency at the start 6.4 counts (backlash and deflections).
    let ret = verification(&s)
        .return_error_mm
        .expect("verification.return_error_mm");
    println!("return error {ret:.4} mm");
    assert!(ret <= 0.011, "return error {ret} mm");
    let start = verification(&s)
        .start_pose_error_mm
        .expect("verification.start_pose_error_mm");
    println!("reconstructed start pose error {start:.3} mm");
    assert!(start <= 0.75, "reconstructed start pose error {start} mm");
    let inconsistency = verification(&s).inconsistency_counts;
    println!("inconsistency at the start {inconsistency:.2} counts");
    assert!(inconsistency <= 12.0);
    assert!(
        report.join("fig6_homing_xy.svg").exists()
            && report.join("fig7_homing_calibration.svg").exists()
    );
    assert!(report.join("telemetry.csv").exists());
    // The self-contained page, read top to bottom: the verdict, the phase
    // timeline, the paper's results with their figures inline in order,
    // then the bus, the drives, the run and the raw summary.
    let html = std::fs::read_to_string(report.join("report.html")).expect("report.html written");
    assert!(html.contains("every phase succeeded"));
    let at = |needle: &str| {
        html.find(needle)
            .unwrap_or_else(|| panic!("report.html has no {needle:?}"))
    };
    let order = [
        "class=\"timeline\"",
        "<h2 id=\"homing\"",
        "fig6_homing_xy.svg",
        "fig7_homing_calibration.svg",
        "<h2 id=\"calibration\"",
        "<h2 id=\"verification\"",
        "<h2 id=\"tracking\"",
        "fig8a_path_xy.svg",
        "fig9_solve_time.svg",
        "<h2 id=\"bus\"",
        "fig10_bus_load.svg",
        "<h2 id=\"drives\"",
        "<h2 id=\"run\"",
        "<details><summary>The whole summary.json",
    ];
    for w in order.windows(2) {
        assert!(at(w[0]) < at(w[1]), "{:?} before {:?}", w[0], w[1]);
    }
    assert_eq!(html.matches("<svg").count(), 7, "the seven figures inline");
    assert!(!html.contains("<script"));
    // the phases of summary.json, in the order they ran
    let phases: Vec<&str> = s.phases.iter().map(|p| p.phase.as_str()).collect();
    assert_eq!(phases.first(), Some(&"homing"), "{phases:?}");
    let first = |prefix: &str| phases.iter().position(|p| p.starts_with(prefix));
    assert!(
        first("calibration") < first("verification") && first("verification") < first("tracking")
    );
    // Tracking: the five rows in order, every field present, the errors on
    // every SYNC of the truth log.
    let t = &s.tracking;
    const ROWS: [&str; 5] = [
        "mpc",
        "mpc_fast",
        "pi_projected",
        "pi_raw",
        "pi_projected_ts20",
    ];
    assert_eq!(t["rows"], serde_json::json!(ROWS), "the rows run, in order");
    let world = s.run.world.as_deref().expect("run.world");
    assert!(
        world == "realistic" || world == "ideal",
        "run.world {world}"
    );
    for c in ROWS {
        for f in [
            "rms_error_mm",
            "max_error_mm",
            "contour_rms_error_mm",
            "contour_max_error_mm",
            "phi_rms_error_mrad",
            "energy_nm2s",
            "antagonism_share",
            "peak_torque_nm",
            "fallback_cycles",
            "solve_time_us_p50",
            "solve_time_us_p99",
            "rest_ripple_um",
        ] {
            let v = num(t, &[c, f]);
            assert!(v.is_finite() && v >= 0.0, "tracking.{c}.{f} = {v}");
        }
        for f in ["rms_error_mm", "max_error_mm", "antagonism_share"] {
            assert!(
                num(t, &[c, "estimate", f]).is_finite(),
                "tracking.{c}.estimate.{f}"
            );
        }
        assert!(
            t[c]["error_basis"]
                .as_str()
                .is_some_and(|b| b.contains("every SYNC") && b.contains("truth log")),
            "{c}: error basis {}",
            t[c]["error_basis"]
        );
        assert!(
            num(t, &[c, "peak_torque_nm"]) <= 1.0 + 1e-9,
            "{c}: above the torque limit"
        );
        assert!(
            t[c]["aborted"].is_null(),
            "{c}: aborted {}",
            t[c]["aborted"]
        );
        // One record per SYNC, one period per Ts.
        let (periods, syncs) = (num(t, &[c, "periods"]), num(t, &[c, "syncs"]));
        let ratio = (num(t, &[c, "ts_s"]) / 0.002).round();
        assert!(periods > 100.0, "{c}: too few periods");
        assert!(
            (syncs - periods * ratio).abs() <= ratio,
            "{c}: {syncs} SYNCs for {periods} periods of {ratio} SYNCs"
        );
        // The contour error never exceeds the distance to the time-matched
        // reference (the reference lies on the curve).
        assert!(
            num(t, &[c, "contour_max_error_mm"]) <= num(t, &[c, "max_error_mm"]) + 1e-9,
            "{c}: contour max above position max"
        );
    }
    let g = |c: &str, f: &str| num(t, &[c, f]);
    // Measured bounds (about 2x of the values measured with this command,
    // see SYSTEM_BOUNDS below), the nominal model (no --identify).
    for (c, rms_bound, max_bound) in SYSTEM_BOUNDS {
        assert!(
            g(c, "rms_error_mm") < rms_bound,
            "{c}: true rms {} mm, bound {rms_bound}",
            g(c, "rms_error_mm")
        );
        assert!(
            g(c, "max_error_mm") < max_bound,
            "{c}: true max {} mm, bound {max_bound}",
            g(c, "max_error_mm")
        );
    }
    // Relative checks that held in every run measured: the paper-literal PI
    // (Ts 20 ms, no feed-forward) is the worst tracker; the MPC at both
    // rates and the fair PI beat it; the raw PI is the most antagonistic.
    for c in ["mpc", "mpc_fast", "pi_projected"] {
        assert!(
            g(c, "rms_error_mm") < g("pi_projected_ts20", "rms_error_mm"),
            "{c} rms {} mm not below the paper-literal PI's {} mm",
            g(c, "rms_error_mm"),
            g("pi_projected_ts20", "rms_error_mm")
        );
    }
    assert!(
        g("pi_raw", "antagonism_share") > g("pi_projected", "antagonism_share"),
        "raw PI antagonism {} not above projected PI's {}",
        g("pi_raw", "antagonism_share"),
        g("pi_projected", "antagonism_share")
    );
    for f in [
        "tracking.csv",
        "fig8a_path_xy.svg",
        "fig8b_torques.svg",
        "fig8c_tracking_error.svg",
        "fig9_solve_time.svg",
        "fig10_bus_load.svg",
    ] {
        assert!(report.join(f).exists(), "{f} missing");
    }
    for c in ROWS {
        let max = num(t, &[c, "solve_time_us_max"]);
        assert!(
            max >= num(t, &[c, "solve_time_us_p99"]),
            "{c}: solve time max {max} below p99"
        );
    }
    // Bus load (BENCHMARKS.md): the configured budget (TPDO2 event-driven,
    // counted at its fastest: once per inhibit time) is under the 60 %
    // warning; the measured mean lies between the synchronous part alone
    // (SYNC, TPDO1 and RPDO1 every SYNC) and the budget (heartbeats come
    // at wall-clock rate in fast pace; touch-probe SDO reads add a little),
    // and the peak window is not below the mean.
    let b = &s.bus_load;
    let budget = num(b, &["configured", "worst_case_percent"]);
    let mean = num(b, &["measured", "mean_percent"]);
    let peak = num(b, &["measured", "peak_percent"]);
    let period_bits = num(b, &["configured", "sync_cycle_bits_worst_case"]);
    let period_s = num(b, &["configured", "sync_period_us"]) * 1e-6;
    let synchronous = period_bits / period_s / num(b, &["bitrate_bps"]) * 100.0;
    assert!(budget < 60.0, "configured budget {budget} %");
    assert!(
        mean > synchronous - 1.0 && mean < budget + 2.0,
        "measured mean {mean} % vs synchronous part {synchronous} % and budget {budget} %"
    );
    assert!(
        peak >= mean && peak < budget + 3.0,
        "peak {peak} %, mean {mean} %"
    );
    let periods = num(b, &["measured", "sync_periods"]);
    let cycles = s.run.cycles as f64;
    assert!(
        periods >= cycles && periods <= cycles + 4.0,
        "{periods} metered SYNC periods for {cycles} cycles (plus the stop's SYNCs)"
    );
    let svg = std::fs::read_to_string(report.join("fig9_solve_time.svg")).expect("fig9");
    assert!(
        svg.contains("mpc: ") && svg.contains("p99 ="),
        "fig9 panels"
    );
    assert!(html.contains("Fig. 10") && html.contains("Fig. 9"));
    let _ = std::fs::remove_dir_all(&dir);
}
