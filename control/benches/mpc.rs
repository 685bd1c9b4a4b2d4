//! Benchmarks of the control step (issue 9): MPC step (model update,
//! discretisation, predictions, square-root solve) for N = 10, 4 inputs,
//! 6 states, unconstrained and with active torque limits; Clarabel on the same
//! constrained QP as the reference; projected PI step; state estimate.
//!
//! `cargo bench -p control --bench mpc` (criterion; add `-- --quick` for a
//! short run).

use std::hint::black_box;
use std::time::Duration;

use clarabel::algebra::CscMatrix;
use clarabel::solver::{
    DefaultSettingsBuilder, DefaultSolver, IPSolver, NonnegativeConeT, SolverStatus,
};
use control::mpc::{DenseProblem, Mpc, MpcConfig};
use control::{Path, PathSample, PiConfig, PiController, SolveStatus, estimate_state};
use criterion::{Criterion, criterion_group, criterion_main};
use nalgebra::{DMatrix, Vector3, Vector4, Vector6};
use robot::{Mechanism, RobotParams};

fn model() -> Mechanism {
    Mechanism::new(RobotParams::default()).expect("default parameters are valid")
}

/// A state on the nine-segment path (on the first arc), slightly off.
fn on_path() -> (Vector6<f64>, Vec<PathSample>) {
    let path = Path::nine_segment(Duration::from_millis(20)).expect("shipped path");
    let k = 100;
    let s = path.samples()[k];
    let x = Vector6::new(s.q.x + 1e-5, s.q.y - 1e-5, 0.0, s.qd.x, s.qd.y, s.qd.z);
    (x, path.samples()[k..].to_vec())
}

/// At rest, a 5 mm step in the reference, tight limits: several bounds active.
fn constrained() -> (Mpc, Vector6<f64>, Vec<PathSample>) {
    let cfg = MpcConfig {
        torque_limit_nm: [0.2, 0.25, 0.2, 0.3],
        ..MpcConfig::default()
    };
    let mpc = Mpc::new(model(), cfg).expect("valid configuration");
    let (_, mut reference) = on_path();
    for (i, s) in reference.iter_mut().enumerate() {
        s.q = if i == 0 {
            Vector3::zeros()
        } else {
            Vector3::new(0.005, -0.003, 0.01)
        };
        s.qd = Vector3::zeros();
    }
    (mpc, Vector6::zeros(), reference)
}

#[allow(non_snake_case)]
fn clarabel_inputs(p: &DenseProblem) -> (CscMatrix<f64>, Vec<f64>, CscMatrix<f64>, Vec<f64>) {
    let m = DMatrix::from_column_slice(p.rows, p.cols, &p.m);
    let h = m.transpose() * &m;
    let q: Vec<f64> = (-(m.transpose() * DMatrix::from_column_slice(p.rows, 1, &p.b)))
        .iter()
        .copied()
        .collect();
    let n = p.cols;
    let (mut colptr, mut rowval, mut nzval) = (vec![0], Vec::new(), Vec::new());
    for j in 0..n {
        for i in 0..=j {
            rowval.push(i);
            nzval.push(h[(i, j)]);
        }
        colptr.push(rowval.len());
    }
    let P = CscMatrix::new(n, n, colptr, rowval, nzval);
    let (mut colptr, mut rowval, mut nzval) = (vec![0], Vec::new(), Vec::new());
    for j in 0..n {
        rowval.extend([j, n + j]);
        nzval.extend([1.0, -1.0]);
        colptr.push(rowval.len());
    }
    let A = CscMatrix::new(2 * n, n, colptr, rowval, nzval);
    let b: Vec<f64> =
        p.hi.iter()
            .copied()
            .chain(p.lo.iter().map(|v| -v))
            .collect();
    (P, q, A, b)
}

#[allow(non_snake_case)]
fn benches(c: &mut Criterion) {
    let (x, reference) = on_path();
    let mut mpc = Mpc::new(model(), MpcConfig::default()).expect("valid configuration");
    let u_prev = Vector4::new(0.02, -0.01, 0.03, 0.0);
    mpc.set_previous_input(u_prev);
    assert_eq!(mpc.step(&x, &reference).status, SolveStatus::Solved);
    c.bench_function("mpc_step_unconstrained_n10", |b| {
        b.iter(|| {
            mpc.reset();
            mpc.set_previous_input(u_prev);
            black_box(mpc.step(black_box(&x), black_box(&reference)))
        })
    });

    let (mut tight, x0, step_ref) = constrained();
    let out = tight.step(&x0, &step_ref);
    assert_eq!(out.status, SolveStatus::Limited);
    eprintln!(
        "constrained case: {} active bounds, {} active-set iterations",
        out.active_bounds, out.iterations
    );
    c.bench_function("mpc_step_constrained_n10", |b| {
        b.iter(|| {
            tight.reset();
            black_box(tight.step(black_box(&x0), black_box(&step_ref)))
        })
    });

    tight.reset();
    let problem = tight.dense_problem(&x0, &step_ref).expect("finite");
    let (P, q, A, bc) = clarabel_inputs(&problem);
    let cones = [NonnegativeConeT(2 * problem.cols)];
    c.bench_function("clarabel_same_constrained_qp_n10", |b| {
        b.iter(|| {
            let settings = DefaultSettingsBuilder::default()
                .verbose(false)
                .build()
                .expect("valid settings");
            let mut solver =
                DefaultSolver::new(&P, &q, &A, &bc, &cones, settings).expect("valid problem");
            solver.solve();
            assert_eq!(solver.solution.status, SolverStatus::Solved);
            black_box(solver.solution.x[0])
        })
    });

    let m = model();
    let mut pi = PiController::new(m.clone(), PiConfig::default()).expect("valid");
    let s = reference[0];
    let q = s.q + Vector3::new(1e-5, -1e-5, 0.0);
    let l = m.leg_lengths(&q);
    let ld = m.leg_velocities(&q, &s.qd);
    c.bench_function("pi_projected_step", |b| {
        b.iter(|| black_box(pi.step(black_box(&q), black_box(&l), black_box(&ld), black_box(&s))))
    });
    let guess = s.q;
    c.bench_function("state_estimate_dk", |b| {
        b.iter(|| {
            black_box(estimate_state(
                &m,
                black_box(&l),
                black_box(&ld),
                black_box(&guess),
            ))
        })
    });
}

criterion_group!(control_benches, benches);
criterion_main!(control_benches);
