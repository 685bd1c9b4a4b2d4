//! MPC on the nine-segment path with the nominal, the identified (robot::identify,
//! from redundant leg measurements at the excitation poses) and the true
//! anchors, for several seeds of the plant's perturbation; prints the true
//! tracking error of each and the identification's numbers.
//!
//! `cargo run -p control --release --example identified -- [first_seed] [seeds]`

use std::time::Duration;

use control::Path;
use control::sim::{ControllerKind, SimConfig, simulate};
use robot::{
    DkOptions, ExcitationOptions, IdentifyOptions, LegSample, Mechanism, RobotParams,
    excitation_poses, identify,
};

/// Calibration errors per leg (measured minus true) of drive-sim's size, m.
const OFFSETS_M: [f64; 4] = [1.8e-6, -2.6e-6, 0.7e-6, -1.3e-6];

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<u64> = std::env::args()
        .skip(1)
        .filter_map(|s| s.parse().ok())
        .collect();
    let first = args.first().copied().unwrap_or(1);
    let seeds = args.get(1).copied().unwrap_or(6);
    let nominal = RobotParams::default();
    let poses = excitation_poses(&nominal.geometry, &ExcitationOptions::default());
    let path = Path::nine_segment(Duration::from_millis(20))?;
    let nom = Mechanism::new(nominal.clone())?;
    println!(
        "{:>4} {:>12} {:>12} {:>12} {:>12} {:>12} {:>10} {:>8}",
        "seed",
        "nominal rms",
        "ident. rms",
        "true rms",
        "ident. max",
        "nominal max",
        "resid µm",
        "cond"
    );
    let mut sums = [0.0; 3];
    for seed in first..first + seeds {
        let cfg = SimConfig::perturbed(seed);
        let tru = Mechanism::new(cfg.true_params.clone())?;
        let m_per_count = cfg.true_params.geometry.screw_lead_m
            / f64::from(cfg.true_params.dynamics.encoder_counts_per_rev);
        let data: Vec<LegSample> = poses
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
        let id = identify(&nominal.geometry, &data, &IdentifyOptions::default())?;
        let mut with_id = cfg.clone();
        with_id.model_params.geometry = id.geometry.clone();
        let mut with_truth = cfg.clone();
        with_truth.model_params.geometry = cfg.true_params.geometry.clone();
        let r = [&cfg, &with_id, &with_truth].map(|c| simulate(ControllerKind::Mpc, &path, c));
        let [a, b, c] = r;
        let (a, b, c) = (a?, b?, c?);
        println!(
            "{seed:>4} {:>12.4} {:>12.4} {:>12.4} {:>12.4} {:>12.4} {:>10.3} {:>8.0}",
            a.truth_metrics.rms_error_mm,
            b.truth_metrics.rms_error_mm,
            c.truth_metrics.rms_error_mm,
            b.truth_metrics.max_error_mm,
            a.truth_metrics.max_error_mm,
            id.residual_rms_m * 1e6,
            id.identifiability.condition_number
        );
        for (s, r) in sums.iter_mut().zip([&a, &b, &c]) {
            *s += r.truth_metrics.rms_error_mm.powi(2);
        }
    }
    let n = seeds.max(1) as f64;
    println!(
        "rms over seeds (mm): nominal {:.4}, identified {:.4}, true anchors {:.4}",
        (sums[0] / n).sqrt(),
        (sums[1] / n).sqrt(),
        (sums[2] / n).sqrt()
    );
    Ok(())
}
