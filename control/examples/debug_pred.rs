use std::num::NonZeroU32;
use std::time::Duration;
use control::discretise;
use nalgebra::{Vector3, Vector4, Vector6};
use robot::{CoulombForm, Mechanism, Plant, RobotParams, State};

fn main() {
    let m = Mechanism::new(RobotParams::default()).unwrap();
    let q = Vector3::new(0.03, -0.02, 0.0);
    let qd = Vector3::new(0.1, 0.0, 0.0);
    let u = Vector4::new(0.3, -0.2, 0.1, 0.05);
    let x = Vector6::new(q.x, q.y, q.z, qd.x, qd.y, qd.z);
    let ss = m.state_space(&x, CoulombForm::Affine).unwrap();
    let d = discretise(&ss, 0.02).unwrap();
    let xp = d.A * x + d.B * u + d.e;
    let mut plant = Plant::new(m.clone(), State { q, qd }, NonZeroU32::new(20).unwrap());
    plant.step(&u, Duration::from_millis(20));
    let s = plant.state();
    println!("pred {:?}\nplant {:?} {:?}", xp.as_slice(), s.q.as_slice(), s.qd.as_slice());
    println!("Gv {}", ss.G.fixed_view::<3,4>(3,0));
    println!("Fvv {}", ss.F.fixed_view::<3,3>(3,3));
}
