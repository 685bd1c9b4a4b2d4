//! Closed loop on the robot crate's plant with perturbed (true) parameters
//! against the nominal model, the bus's one-period delay and quantised
//! encoders, tracking the nine-segment path at the default feed 0.1 m/s with
//! Ts = 20 ms: MPC against projected PI against raw PI (paper §5.3).
//!
//! `cargo test -p control --release --test closed_loop -- --nocapture` prints
//! the table.

use std::time::Duration;

use control::Path;
use control::sim::{ControllerKind, SimConfig, SimResult, simulate};

fn run(kind: ControllerKind, cfg: &SimConfig, ts_ms: u64) -> SimResult {
    let path = Path::nine_segment(Duration::from_millis(ts_ms)).expect("shipped path");
    let mut cfg = cfg.clone();
    cfg.substeps = (ts_ms / 2).max(1) as u32;
    simulate(kind, &path, &cfg).expect("valid set-up")
}

fn print(label: &str, r: &SimResult) {
    let (t, b) = (&r.truth_metrics, &r.believed_metrics);
    println!(
        "{label:<26} true rms {:.4} max {:.4} mm | est rms {:.4} max {:.4} mm | phi {:.3} mrad | energy {:.4} N²m²s | antagonism true {:.5} est {:.5} | peak {:.3} N·m | integrator growth {:.4} peak {:.4} N·m | {:?}",
        t.rms_error_mm,
        t.max_error_mm,
        b.rms_error_mm,
        b.max_error_mm,
        t.rms_phi_error_mrad,
        t.energy_nm2s,
        t.antagonism_share,
        b.antagonism_share,
        t.peak_torque_nm,
        t.integrator_growth_nm,
        t.integrator_peak_nm,
        r.statuses
    );
}

#[test]
fn mpc_tracks_better_with_less_energy_than_projected_pi() {
    let cfg = SimConfig::perturbed(1);
    let mpc = run(ControllerKind::Mpc, &cfg, 20);
    let pi = run(ControllerKind::PiProjected, &cfg, 20);
    let raw = run(ControllerKind::PiRaw, &cfg, 20);
    print("MPC", &mpc);
    print("PI projected", &pi);
    print("PI raw", &raw);
    for r in [&mpc, &pi, &raw] {
        assert_eq!(r.stroke_faults, 0);
        assert_eq!(r.diverged, 0);
    }
    assert_eq!(mpc.statuses.failed + mpc.statuses.iteration_limit, 0);
    let (m, p, w) = (&mpc.truth_metrics, &pi.truth_metrics, &raw.truth_metrics);
    // The paper's claim: better tracking, less energy.
    assert!(
        m.rms_error_mm < p.rms_error_mm,
        "{} vs {}",
        m.rms_error_mm,
        p.rms_error_mm
    );
    assert!(m.max_error_mm < p.max_error_mm);
    assert!(
        m.energy_nm2s < p.energy_nm2s,
        "{} vs {}",
        m.energy_nm2s,
        p.energy_nm2s
    );
    // Raw PI: integrators grow in the null space; more antagonism.
    assert!(w.integrator_growth_nm > 1.5 * p.integrator_growth_nm);
    assert!(w.antagonism_share > 10.0 * p.antagonism_share);
    // MPC: the least antagonism of the three in the controller's model (the
    // share against the true A has a floor from the anchor errors, the same
    // for MPC and projected PI, see the printed table).
    let (mb, pb, wb) = (
        &mpc.believed_metrics,
        &pi.believed_metrics,
        &raw.believed_metrics,
    );
    assert!(mb.antagonism_share < pb.antagonism_share);
    assert!(mb.antagonism_share < wb.antagonism_share);
    assert!(m.antagonism_share < w.antagonism_share);
    assert!(m.antagonism_share < p.antagonism_share);
    // Issue 5's accuracy in what the controller can see (its estimate; the
    // true pose differs by the kinematic error of the nominal anchors).
    assert!(mb.rms_error_mm <= 0.1, "{}", mb.rms_error_mm);
    assert!(mb.max_error_mm <= 0.5, "{}", mb.max_error_mm);
}

#[test]
fn with_calibrated_geometry_mpc_meets_the_accuracy_goal_on_the_true_pose() {
    // The model knows the true anchors (kinematic calibration); masses and
    // friction stay nominal against the perturbed plant.
    let mut cfg = SimConfig::perturbed(1);
    cfg.model_params.geometry = cfg.true_params.geometry.clone();
    let mpc = run(ControllerKind::Mpc, &cfg, 20);
    print("MPC, calibrated anchors", &mpc);
    assert!(mpc.truth_metrics.rms_error_mm <= 0.1);
    assert!(mpc.truth_metrics.max_error_mm <= 0.5);
}

#[test]
fn the_disturbance_estimate_removes_most_of_the_offset() {
    let cfg = SimConfig::perturbed(1);
    let mut off = cfg.clone();
    off.mpc.disturbance_gain = 0.0;
    let with = run(ControllerKind::Mpc, &cfg, 20);
    let without = run(ControllerKind::Mpc, &off, 20);
    print("MPC, disturbance estimate", &with);
    print("MPC, no disturbance est.", &without);
    assert!(with.believed_metrics.rms_error_mm < 0.7 * without.believed_metrics.rms_error_mm);
}

#[test]
fn shorter_sample_time_reduces_the_error() {
    let cfg = SimConfig::perturbed(1);
    let slow = run(ControllerKind::Mpc, &cfg, 20);
    let mut fast_cfg = cfg.clone();
    fast_cfg.mpc.horizon = 20; // same 0.2 s preview
    let fast = run(ControllerKind::Mpc, &fast_cfg, 10);
    print("MPC Ts 20 ms N 10", &slow);
    print("MPC Ts 10 ms N 20", &fast);
    assert!(fast.believed_metrics.rms_error_mm < slow.believed_metrics.rms_error_mm);
    assert!(fast.believed_metrics.max_error_mm < slow.believed_metrics.max_error_mm);
}
