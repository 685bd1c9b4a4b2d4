//! Benchmarks of the mechanism code on the control path (BENCHMARKS.md): direct
//! kinematics (least squares over the four legs, from the last pose and from
//! home), inverse kinematics with the Jacobian, the state-space model the MPC
//! rebuilds every step, and one plant period (the simulator's RK4).
//!
//! `cargo bench -p robot --bench kinematics -- --quick`

use std::hint::black_box;
use std::num::NonZeroU32;
use std::time::Duration;

use criterion::{Criterion, criterion_group, criterion_main};
use nalgebra::{Vector3, Vector4, Vector6};
use robot::{CoulombForm, DkOptions, DkStatus, Mechanism, Plant, RobotParams, State};

fn benches(c: &mut Criterion) {
    let m = Mechanism::new(RobotParams::default()).expect("default parameters are valid");
    let q = Vector3::new(0.05, -0.03, 0.08);
    let lengths = m.leg_lengths(&q);
    let opts = DkOptions::default();
    // From a guess one control period away (what the estimate does each SYNC).
    let near = q + Vector3::new(2e-4, -1e-4, 5e-4);
    let sol = m.direct_kinematics(&lengths, &near, &opts);
    assert_eq!(sol.status, DkStatus::Converged);
    eprintln!(
        "direct kinematics from a near guess: {} iterations",
        sol.iterations
    );
    c.bench_function("direct_kinematics_near_guess", |b| {
        b.iter(|| black_box(m.direct_kinematics(black_box(&lengths), black_box(&near), &opts)))
    });
    let home = m.home();
    let sol = m.direct_kinematics(&lengths, &home, &opts);
    assert_eq!(sol.status, DkStatus::Converged);
    eprintln!("direct kinematics from home: {} iterations", sol.iterations);
    c.bench_function("direct_kinematics_from_home", |b| {
        b.iter(|| black_box(m.direct_kinematics(black_box(&lengths), black_box(&home), &opts)))
    });
    c.bench_function("leg_lengths_and_jacobian", |b| {
        b.iter(|| {
            let q = black_box(&q);
            black_box((m.leg_lengths(q), m.jacobian(q)))
        })
    });
    let x = Vector6::new(q.x, q.y, q.z, 0.1, -0.05, 0.2);
    c.bench_function("state_space_model", |b| {
        b.iter(|| black_box(m.state_space(black_box(&x), CoulombForm::Affine)))
    });
    let mut plant = Plant::new(
        m.clone(),
        State::at_rest(q),
        NonZeroU32::new(2).expect("2 > 0"),
    );
    let tau = Vector4::new(0.1, -0.05, 0.08, -0.02);
    c.bench_function("plant_step_2ms_2_substeps", |b| {
        b.iter(|| {
            plant.set_state(State::at_rest(q));
            black_box(plant.step(black_box(&tau), Duration::from_millis(2)))
        })
    });
}

criterion_group!(robot_benches, benches);
criterion_main!(robot_benches);
