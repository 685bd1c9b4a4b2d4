//! System test of issues 4 and 5: the real `drive-sim up` (plant + four CiA
//! 402 drive processes + the socketcand hub on a free loopback port) and the
//! real `gateway run --pace fast` over that hub, from a seeded random start
//! pose: homing, calibration, verification, then the nine-segment path with
//! the MPC, the projected PI and the raw PI. Checks the bounds from
//! `summary.json`; the children are always killed.
//!
//! Binaries: `target/<profile>/{drive-sim,gateway}` next to this test's
//! executable, built first with `cargo build --bins` of the same profile.

use std::process::{Command, Stdio};
use std::time::Duration;

mod common;
use common::{Guard, bin_dir, build_binaries, free_port, summary, wait_exit, wait_for_file};

fn num(v: &serde_json::Value, path: &[&str]) -> f64 {
    let mut x = v;
    for p in path {
        x = &x[*p];
    }
    x.as_f64()
        .unwrap_or_else(|| panic!("summary: {} is not a number: {x}", path.join(".")))
}

#[test]
fn run_homes_calibrates_and_returns_to_the_start_over_the_hub() {
    let bins = bin_dir();
    build_binaries(&bins);
    let seed: u64 = std::env::var("SYSTEM_TEST_SEED")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(7);
    let dir = std::env::temp_dir().join(format!(
        "moving-slide-systest-{}-{seed}",
        std::process::id()
    ));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).expect("temp dir");
    let port = free_port();
    let bus = format!("socketcand://127.0.0.1:{port}/can0");
    let truth = dir.join("truth.csv");
    let cal = dir.join("calibration.toml");
    let sim = Command::new(bins.join("drive-sim"))
        .args([
            "up",
            "--bus",
            &bus,
            "--seed",
            &seed.to_string(),
            "--initial-pose",
            "random",
        ])
        .arg("--truth")
        .arg(&truth)
        .arg("--calibration")
        .arg(&cal)
        .stdout(Stdio::null())
        .stderr(std::fs::File::create(dir.join("drive-sim.log")).expect("log file"))
        .spawn()
        .expect("drive-sim up starts");
    let _sim = Guard(sim);
    wait_for_file(&cal, Duration::from_secs(30), "drive-sim up");
    std::thread::sleep(Duration::from_millis(300));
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
        s["failure"],
        dir.display()
    );
    assert_eq!(s["homing"]["success"], true);
    assert_eq!(s["safety"]["limit_hit"], false);
    assert!(num(&s, &["homing", "time_s"]) > 0.0);
    assert!(num(&s, &["homing", "integrator_growth"]).is_finite());
    for i in 0..4 {
        let origin = s["calibration"]["origin_error_counts"][i]
            .as_f64()
            .expect("origin error");
        let reference = s["calibration"]["reference_error_counts"][i]
            .as_f64()
            .expect("reference error");
        assert!(
            origin.abs() <= reference.abs() + 1.0,
            "drive {}: origin error {origin} counts > reference error {reference} + 1",
            i + 1
        );
    }
    // Bounds about twice what seed 7 measures on the realistic world
    // (release, over the hub): return error 0.0018 mm, the start pose
    // reconstructed over the nominal geometry 0.85 mm off (anchors σ 1 mm,
    // marks σ 0.5 mm: the geometry, not the calibration, dominates it).
    let ret = num(&s, &["verification", "return_error_mm"]);
    println!("return error {ret:.4} mm");
    assert!(ret <= 0.005, "return error {ret} mm");
    let start = num(&s, &["verification", "start_pose_error_mm"]);
    println!("reconstructed start pose error {start:.3} mm");
    assert!(start <= 1.7, "reconstructed start pose error {start} mm");
    let inconsistency = num(&s, &["verification", "inconsistency_counts"]);
    println!("inconsistency at the start {inconsistency:.2} counts");
    assert!(inconsistency <= 12.0);
    assert!(
        report.join("fig6_homing_xy.svg").exists()
            && report.join("fig7_homing_calibration.svg").exists()
    );
    assert!(report.join("telemetry.csv").exists());
    // The self-contained page: the summary's tables and the figures inline.
    let html = std::fs::read_to_string(report.join("report.html")).expect("report.html written");
    assert!(html.contains("<h2>tracking</h2>") && html.matches("<svg").count() >= 5);
    assert!(!html.contains("<script"));
    // Tracking (issue 5): every field present; the paper's ordering.
    let t = &s["tracking"];
    for c in ["mpc", "pi_projected", "pi_raw"] {
        for f in [
            "rms_error_mm",
            "max_error_mm",
            "rms_phi_error_mrad",
            "energy_nm2s",
            "antagonism_share",
            "peak_torque_nm",
            "fallback_cycles",
            "solve_time_us_p50",
            "solve_time_us_p99",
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
            num(t, &[c, "peak_torque_nm"]) <= 1.0 + 1e-9,
            "{c}: above the torque limit"
        );
        assert!(num(t, &[c, "periods"]) > 100.0, "{c}: too few periods");
    }
    let (mpc, pi, raw) = (&t["mpc"], &t["pi_projected"], &t["pi_raw"]);
    let g = |v: &serde_json::Value, f: &str| num(v, &[f]);
    assert!(
        g(mpc, "rms_error_mm") < g(pi, "rms_error_mm"),
        "MPC rms {} mm not below projected PI's {} mm",
        g(mpc, "rms_error_mm"),
        g(pi, "rms_error_mm")
    );
    assert!(
        g(mpc, "energy_nm2s") < g(pi, "energy_nm2s"),
        "MPC energy {} not below projected PI's {}",
        g(mpc, "energy_nm2s"),
        g(pi, "energy_nm2s")
    );
    assert!(
        g(raw, "antagonism_share") > g(pi, "antagonism_share"),
        "raw PI antagonism {} not above projected PI's {}",
        g(raw, "antagonism_share"),
        g(pi, "antagonism_share")
    );
    // The MPC's share: the smallest, up to 0.002 (the projected PI's is zero
    // with the model's A by construction; both are ~5e-4 with the true A).
    assert!(
        g(mpc, "antagonism_share") < g(raw, "antagonism_share")
            && g(mpc, "antagonism_share") <= g(pi, "antagonism_share") + 0.002,
        "MPC antagonism {} (projected PI {}, raw PI {})",
        g(mpc, "antagonism_share"),
        g(pi, "antagonism_share"),
        g(raw, "antagonism_share")
    );
    // Sanity of the true tracking with the nominal model (~1 mm anchor errors).
    assert!(
        g(mpc, "rms_error_mm") < 3.0,
        "MPC true rms {}",
        g(mpc, "rms_error_mm")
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
    for c in ["mpc", "pi_projected", "pi_raw"] {
        let max = num(t, &[c, "solve_time_us_max"]);
        assert!(
            max >= num(t, &[c, "solve_time_us_p99"]),
            "{c}: solve time max {max} below p99"
        );
    }
    // Bus load (issues 6, 9): the measured mean lies near the configured
    // budget of SYNC + PDOs (heartbeats come at wall-clock rate in fast
    // pace; touch-probe SDO reads add a little), and the peak window is
    // not below the mean.
    let b = &s["bus_load"];
    let budget = num(b, &["configured", "worst_case_percent"]);
    let mean = num(b, &["measured", "mean_percent"]);
    let peak = num(b, &["measured", "peak_percent"]);
    assert!(
        budget > 60.0 && budget < 90.0,
        "configured budget {budget} %"
    );
    assert!(
        (mean - budget).abs() < 2.0,
        "measured mean {mean} % vs configured {budget} %"
    );
    assert!(peak >= mean && peak < 100.0, "peak {peak} %, mean {mean} %");
    let periods = num(b, &["measured", "sync_periods"]);
    let cycles = num(&s, &["run", "cycles"]);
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
