//! MPC tracking on the nine-segment path with the controller's model built
//! from the nominal geometry against the geometry identified from redundant
//! leg measurements (robot::identify), the plant perturbed (true).
//!
//! The identification data are what a calibration phase measures at rest: the
//! nominal-controlled robot is sent to each excitation pose (it stands where
//! the true mechanism has the nominal leg lengths), and the calibrated counts
//! read the true lengths plus a per-leg calibration error of drive-sim's size
//! (σ 2 µm), quantised to counts.
//!
//! `cargo test -p control --release --test identified -- --nocapture` prints
//! the numbers.

use std::time::Duration;

use control::Path;
use control::sim::{ControllerKind, SimConfig, SimResult, simulate};
use robot::{
    DkOptions, ExcitationOptions, Identification, IdentifyOptions, LegSample, Mechanism,
    RobotParams, excitation_poses, identify,
};

/// Calibration errors per leg (measured minus true), m.
const OFFSETS_M: [f64; 4] = [1.8e-6, -2.6e-6, 0.7e-6, -1.3e-6];

fn identify_on(truth: &RobotParams) -> Identification {
    let nominal = RobotParams::default();
    let nom = Mechanism::new(nominal.clone()).expect("valid nominal");
    let tru = Mechanism::new(truth.clone()).expect("valid truth");
    let m_per_count =
        truth.geometry.screw_lead_m / f64::from(truth.dynamics.encoder_counts_per_rev);
    let data: Vec<LegSample> = excitation_poses(&nominal.geometry, &ExcitationOptions::default())
        .iter()
        .map(|p| {
            let qc = p.to_vector();
            let qt = tru
                .direct_kinematics(&nom.leg_lengths(&qc), &qc, &DkOptions::default())
                .q;
            let l = tru.leg_lengths(&qt);
            LegSample {
                lengths_m: std::array::from_fn(|i| {
                    ((l[i] + OFFSETS_M[i]) / m_per_count).floor() * m_per_count
                }),
            }
        })
        .collect();
    identify(&nominal.geometry, &data, &IdentifyOptions::default()).expect("identifiable")
}

fn run(cfg: &SimConfig) -> SimResult {
    let path = Path::nine_segment(Duration::from_millis(20)).expect("shipped path");
    let mut cfg = cfg.clone();
    cfg.substeps = 10;
    simulate(ControllerKind::Mpc, &path, &cfg).expect("valid set-up")
}

#[test]
fn mpc_tracks_the_true_pose_better_with_the_identified_geometry() {
    // Two seeds keep the debug run under 20 s; the example runs more.
    for seed in [1, 3] {
        let nominal_cfg = SimConfig::perturbed(seed);
        let id = identify_on(&nominal_cfg.true_params);
        let mut identified_cfg = nominal_cfg.clone();
        identified_cfg.model_params.geometry = id.geometry.clone();
        let nom = run(&nominal_cfg);
        let ident = run(&identified_cfg);
        for (label, r) in [("nominal", &nom), ("identified", &ident)] {
            println!(
                "seed {seed}: MPC, {label:<10} model: true rms {:.4} mm, max {:.4} mm | estimate rms {:.4} mm | {:?}",
                r.truth_metrics.rms_error_mm,
                r.truth_metrics.max_error_mm,
                r.believed_metrics.rms_error_mm,
                r.statuses
            );
            assert_eq!(r.stroke_faults, 0);
            assert_eq!(r.diverged, 0);
        }
        let (n, i) = (&nom.truth_metrics, &ident.truth_metrics);
        // Issue 10: measurably better with the identified geometry.
        assert!(
            i.rms_error_mm < 0.5 * n.rms_error_mm,
            "seed {seed}: {} vs {}",
            i.rms_error_mm,
            n.rms_error_mm
        );
        assert!(i.max_error_mm < n.max_error_mm, "seed {seed}");
        // Issue 5's accuracy goal on the true pose.
        assert!(i.rms_error_mm <= 0.1, "seed {seed}: {}", i.rms_error_mm);
    }
}
