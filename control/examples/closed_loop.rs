//! Closed-loop comparison on the nine-segment path: MPC, projected PI, raw PI,
//! plant with perturbed (true) parameters, controllers with the nominal model.
//!
//! `cargo run -p control --release --example closed_loop -- [seed] [ts_ms] [horizon] [qy] [qu] [qdu] [gain] [qv]`

use std::time::Duration;

use control::sim::{ControllerKind, SimConfig, simulate};
use control::{Path, TrackingMetrics};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let arg = |i: usize, d: f64| args.get(i).and_then(|s| s.parse().ok()).unwrap_or(d);
    let seed = arg(0, 1.0) as u64;
    let ts = Duration::from_secs_f64(arg(1, 20.0) / 1000.0);
    let path = Path::nine_segment(ts)?;
    let mut cfg = SimConfig::perturbed(seed);
    cfg.mpc.horizon = arg(2, cfg.mpc.horizon as f64) as usize;
    let qy = arg(3, cfg.mpc.qy[0]);
    cfg.mpc.qy = [qy, qy, qy * 0.02];
    cfg.mpc.qu = [arg(4, cfg.mpc.qu[0]); 4];
    cfg.mpc.qdu = [arg(5, cfg.mpc.qdu[0]); 4];
    cfg.mpc.disturbance_gain = arg(6, cfg.mpc.disturbance_gain);
    let qv = arg(7, cfg.mpc.qv[0]);
    cfg.mpc.qv = [qv, qv, qv * 0.02];
    cfg.substeps = ((ts.as_secs_f64() / 0.002).round() as u32).max(1);
    let env = |k: &str, d: f64| {
        std::env::var(k)
            .ok()
            .and_then(|s| s.parse().ok())
            .unwrap_or(d)
    };
    cfg.pi.kp_nm_per_m = env("KP", cfg.pi.kp_nm_per_m);
    cfg.pi.ki_nm_per_m_s = env("KI", cfg.pi.ki_nm_per_m_s);
    cfg.pi.kd_nm_s_per_m = env("KD", cfg.pi.kd_nm_s_per_m);
    cfg.quantise_encoders = env("QUANT", 1.0) > 0.0;
    if env("NOMINAL_PLANT", 0.0) > 0.0 {
        cfg.true_params = cfg.model_params.clone();
    }
    if env("NO_COULOMB", 0.0) > 0.0 {
        cfg.true_params.dynamics.coulomb_friction_n = [0.0; 4];
        cfg.model_params.dynamics.coulomb_friction_n = [0.0; 4];
    }
    let exact = std::env::var("EXACT_GEOMETRY").is_ok();
    if exact {
        cfg.model_params.geometry = cfg.true_params.geometry.clone();
    }
    println!(
        "seed {seed}, Ts {:?}, N {}, qy {qy:e}, qu {}, qdu {}, gain {}, qv {qv:e}, exact geometry {exact}, {} samples",
        ts,
        cfg.mpc.horizon,
        cfg.mpc.qu[0],
        cfg.mpc.qdu[0],
        cfg.mpc.disturbance_gain,
        path.samples().len()
    );
    println!(
        "{:<13} {:>9} {:>9} {:>9} {:>9} {:>9} {:>8} {:>8} {:>9} {:>9} {:>9}  statuses",
        "controller",
        "rms mm",
        "max mm",
        "est rms",
        "est max",
        "phi mrad",
        "energy",
        "antag",
        "est antag",
        "peak Nm",
        "integ"
    );
    for kind in [
        ControllerKind::Mpc,
        ControllerKind::PiProjected,
        ControllerKind::PiRaw,
    ] {
        let t0 = std::time::Instant::now();
        let r = simulate(kind, &path, &cfg)?;
        let m: &TrackingMetrics = &r.truth_metrics;
        let b = &r.believed_metrics;
        println!(
            "{:<13} {:>9.4} {:>9.4} {:>9.4} {:>9.4} {:>9.4} {:>8.4} {:>8.4} {:>9.5} {:>9.4} {:>9.4}  {:?} faults {} ({:.0} ms)",
            format!("{kind:?}"),
            m.rms_error_mm,
            m.max_error_mm,
            b.rms_error_mm,
            b.max_error_mm,
            m.rms_phi_error_mrad,
            m.energy_nm2s,
            m.antagonism_share,
            b.antagonism_share,
            m.peak_torque_nm,
            m.integrator_growth_nm,
            r.statuses,
            r.stroke_faults,
            t0.elapsed().as_secs_f64() * 1e3
        );
        if std::env::var("TRACE").is_ok() {
            let mut e: Vec<(f64, f64, usize)> = r
                .believed
                .iter()
                .zip(path.samples())
                .map(|(b, p)| {
                    (
                        (b.actual.xy() - b.reference.xy()).norm() * 1e3,
                        b.t_s,
                        p.segment,
                    )
                })
                .collect();
            e.sort_by(|a, b| b.0.total_cmp(&a.0));
            let mut by_seg = [0.0; 10];
            for (t, p) in r.truth.iter().zip(path.samples()) {
                by_seg[p.segment] += t.torque_nm.norm_squared() * ts.as_secs_f64();
            }
            println!("  energy by segment (0 = rest): {by_seg:.4?}");
            for t in r.truth.iter().skip(100).take(12) {
                println!("  t {:.2} u {:+.4?}", t.t_s, t.torque_nm.as_slice());
            }
            println!("  worst believed errors (mm, t, segment): {:?}", &e[..8]);
        }
    }
    Ok(())
}
