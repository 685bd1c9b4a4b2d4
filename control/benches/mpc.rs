//! Benchmarks of the control step: MPC step (model update, discretisation,
//! predictions, square-root solve), 4 inputs, 6 states, N = 10 at Ts = 20 ms
//! and N = 50 at Ts = 2 ms (0.1 s preview), unconstrained and with active
//! torque limits, each iteration at a new state; Clarabel on the same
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
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use robot::{Mechanism, RobotParams};

fn model() -> Mechanism {
    Mechanism::new(RobotParams::default()).expect("default parameters are valid")
}

/// States the benchmarks cycle through, one per iteration: every iteration
/// is a step at a new state, as in the control loop (nothing can be reused
/// from the previous iteration's inputs).
const STATES: usize = 64;

/// `STATES` consecutive states on the nine-segment path sampled at `ts`
/// (from t = 2 s, on the first arc), each slightly off, with the reference
/// from that sample on.
fn on_path(ts: Duration) -> Vec<(Vector6<f64>, Vec<PathSample>)> {
    let path = Path::nine_segment(ts).expect("shipped path");
    let k0 = (2.0 / ts.as_secs_f64()).round() as usize;
    (k0..k0 + STATES)
        .map(|k| {
            let s = path.samples()[k];
            let x = Vector6::new(s.q.x + 1e-5, s.q.y - 1e-5, 0.0, s.qd.x, s.qd.y, s.qd.z);
            (x, path.samples()[k..].to_vec())
        })
        .collect()
}

/// A 5 mm step in the reference (samples `ts` apart) with tight limits:
/// several bounds active.
fn step_reference(ts: Duration) -> Vec<PathSample> {
    let path = Path::nine_segment(ts).expect("shipped path");
    let k0 = (2.0 / ts.as_secs_f64()).round() as usize;
    let mut reference = path.samples()[k0..].to_vec();
    for (i, s) in reference.iter_mut().enumerate() {
        s.q = if i == 0 {
            Vector3::zeros()
        } else {
            Vector3::new(0.005, -0.003, 0.01)
        };
        s.qd = Vector3::zeros();
    }
    reference
}

fn tight(ts: Duration, horizon: usize) -> Mpc {
    let cfg = MpcConfig {
        torque_limit_nm: [0.2, 0.25, 0.2, 0.3],
        ts,
        horizon,
        ..MpcConfig::default()
    };
    Mpc::new(model(), cfg).expect("valid configuration")
}

/// Near rest (within 0.2 mm, 0.2 mrad, 2 mm/s, 2 mrad/s; the first exactly
/// at rest), `STATES` of them, seeded.
fn near_rest() -> Vec<Vector6<f64>> {
    let mut rng = ChaCha8Rng::seed_from_u64(9);
    (0..STATES)
        .map(|i| {
            if i == 0 {
                return Vector6::zeros();
            }
            Vector6::from_fn(|r, _| {
                let scale = if r < 3 { 2e-4 } else { 2e-3 };
                rng.random_range(-scale..scale)
            })
        })
        .collect()
}

/// The unconstrained step at a new state on the path every iteration; the
/// previous input set as the gateway does, the history reset so that every
/// iteration starts alike.
fn bench_unconstrained(c: &mut Criterion, name: &str, ts: Duration, horizon: usize) {
    let cases = on_path(ts);
    let cfg = MpcConfig {
        ts,
        horizon,
        ..MpcConfig::default()
    };
    let mut mpc = Mpc::new(model(), cfg).expect("valid configuration");
    let u_prev = Vector4::new(0.02, -0.01, 0.03, 0.0);
    for (x, reference) in &cases {
        mpc.reset();
        mpc.set_previous_input(u_prev);
        assert_eq!(mpc.step(x, reference).status, SolveStatus::Solved);
    }
    let mut i = 0;
    c.bench_function(name, |b| {
        b.iter(|| {
            let (x, reference) = &cases[i % STATES];
            i += 1;
            mpc.reset();
            mpc.set_previous_input(u_prev);
            black_box(mpc.step(black_box(x), black_box(reference)))
        })
    });
}

/// The constrained step, cold (reset: no previous active set), at a new
/// state near rest every iteration.
fn bench_constrained(c: &mut Criterion, name: &str, ts: Duration, horizon: usize) {
    let states = near_rest();
    let reference = step_reference(ts);
    let mut mpc = tight(ts, horizon);
    let (mut lo, mut hi, mut it_lo, mut it_hi) = (usize::MAX, 0, u32::MAX, 0);
    for x in &states {
        mpc.reset();
        let out = mpc.step(x, &reference);
        assert_eq!(out.status, SolveStatus::Limited);
        (lo, hi) = (lo.min(out.active_bounds), hi.max(out.active_bounds));
        (it_lo, it_hi) = (it_lo.min(out.iterations), it_hi.max(out.iterations));
    }
    eprintln!("{name}: {lo}..={hi} active bounds, {it_lo}..={it_hi} active-set iterations");
    let mut i = 0;
    c.bench_function(name, |b| {
        b.iter(|| {
            let x = &states[i % STATES];
            i += 1;
            mpc.reset();
            black_box(mpc.step(black_box(x), black_box(&reference)))
        })
    });
}

/// The constrained step in the loop: the step response from rest, the
/// state of each step the prediction of the previous one, for as long as a
/// limit is active; each iteration the next step of that response (the
/// active set warm-started from the previous step, as in the control loop),
/// from rest again (reset, cold) after the last.
fn bench_constrained_loop(c: &mut Criterion, name: &str, ts: Duration, horizon: usize) {
    let reference = step_reference(ts);
    let mut mpc = tight(ts, horizon);
    let mut states = vec![Vector6::zeros()];
    let mut iterations = Vec::new();
    loop {
        let k = states.len() - 1;
        let out = mpc.step(&states[k], &reference[k.min(1)..]);
        if out.status != SolveStatus::Limited {
            states.pop();
            break;
        }
        iterations.push(out.iterations);
        states.push(out.predicted_next);
    }
    let steps = states.len();
    assert!(steps >= 5, "{steps} limited steps");
    eprintln!("{name}: {steps} limited steps, active-set iterations {iterations:?}");
    let mut i = 0;
    c.bench_function(name, |b| {
        b.iter(|| {
            let k = i % steps;
            i += 1;
            if k == 0 {
                mpc.reset();
            }
            black_box(mpc.step(black_box(&states[k]), black_box(&reference[k.min(1)..])))
        })
    });
}

#[allow(non_snake_case)]
fn bench_clarabel(c: &mut Criterion, name: &str, ts: Duration, horizon: usize) {
    let mpc = tight(ts, horizon);
    let problem = mpc
        .dense_problem(&Vector6::zeros(), &step_reference(ts))
        .expect("finite");
    let (P, q, A, bc) = clarabel_inputs(&problem);
    let cones = [NonnegativeConeT(2 * problem.cols)];
    c.bench_function(name, |b| {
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

fn benches(c: &mut Criterion) {
    let slow = Duration::from_millis(20);
    let fast = Duration::from_millis(2);
    bench_unconstrained(c, "mpc_step_unconstrained_n10", slow, 10);
    bench_constrained(c, "mpc_step_constrained_n10", slow, 10);
    bench_clarabel(c, "clarabel_same_constrained_qp_n10", slow, 10);
    bench_unconstrained(c, "mpc_step_unconstrained_n50_ts2ms", fast, 50);
    bench_constrained(c, "mpc_step_constrained_n50_ts2ms", fast, 50);
    bench_constrained_loop(c, "mpc_step_constrained_n50_ts2ms_loop", fast, 50);
    bench_clarabel(c, "clarabel_same_constrained_qp_n50_ts2ms", fast, 50);

    let m = model();
    let mut pi = PiController::new(m.clone(), PiConfig::default()).expect("valid");
    let (_, reference) = &on_path(slow)[0];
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
