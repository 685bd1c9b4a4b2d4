use std::time::Duration;
use control::sim::{ControllerKind, SimConfig, simulate};
use control::Path;
use robot::RobotParams;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let path = Path::nine_segment(Duration::from_millis(20))?;
    let mut cfg = SimConfig::perturbed(1);
    cfg.true_params = RobotParams::default();
    cfg.quantise_encoders = false;
    let qy: f64 = std::env::args().nth(1).and_then(|s| s.parse().ok()).unwrap_or(1e8);
    cfg.mpc.qy = [qy, qy, qy * 0.02];
    cfg.mpc.disturbance_gain = std::env::args().nth(2).and_then(|s| s.parse().ok()).unwrap_or(0.3);
    cfg.mpc.friction_preview = std::env::args().nth(3).is_none();
    for kind in [ControllerKind::Mpc, ControllerKind::PiProjected] {
        let r = simulate(kind, &path, &cfg)?;
        println!("{kind:?} {:?} diverged {} faults {}", r.truth_metrics, r.diverged, r.stroke_faults);
        for s in r.truth.iter().skip(30).take(8) {
            println!("t {:.2} ref ({:+.5},{:+.5}) act ({:+.5},{:+.5},{:+.5}) u {:+.3} {:+.3} {:+.3} {:+.3}", s.t_s, s.reference.x, s.reference.y, s.actual.x, s.actual.y, s.actual.z, s.torque_nm[0], s.torque_nm[1], s.torque_nm[2], s.torque_nm[3]);
        }
    }
    Ok(())
}
