//! The steady-state control loop allocates nothing: MPC step (unconstrained,
//! with active torque limits, the 500 Hz configuration N = 100 with Δu rows,
//! and a step response at N = 50, Ts = 2 ms with many limits active, cold
//! and warm-started), projected PI step (eq. 9) and its hand-over, state
//! estimate, counted by a global allocator that tallies allocations of the
//! current thread. The count starts after construction, before the first
//! step.

// A `GlobalAlloc` impl is necessarily `unsafe`; it only forwards to `System`.
#![allow(unsafe_code)]

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::time::Duration;

use control::{MpcConfig, Path, PiConfig, PiController, SolveStatus, estimate_state, mpc::Mpc};
use nalgebra::{Vector3, Vector4, Vector6};
use robot::{Mechanism, RobotParams};

struct Counting;

thread_local! {
    static ALLOCATIONS: Cell<usize> = const { Cell::new(0) };
}

// SAFETY: forwards every call unchanged to the system allocator; the counter is
// a const-initialised thread-local `Cell`, which itself never allocates.
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        ALLOCATIONS.with(|c| c.set(c.get() + 1));
        // SAFETY: same contract as the caller's.
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        // SAFETY: same contract as the caller's.
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        ALLOCATIONS.with(|c| c.set(c.get() + 1));
        // SAFETY: same contract as the caller's.
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

fn allocations() -> usize {
    ALLOCATIONS.with(Cell::get)
}

#[test]
fn control_loop_does_not_allocate() {
    let model = Mechanism::new(RobotParams::default()).expect("default parameters are valid");
    let path = Path::nine_segment(Duration::from_millis(20)).expect("shipped path");
    let samples = path.samples();
    let mut mpc = Mpc::new(model.clone(), MpcConfig::default()).expect("valid");
    let mut tight = Mpc::new(
        model.clone(),
        MpcConfig {
            torque_limit_nm: [0.02; 4],
            qdu: [1.0; 4],
            ..MpcConfig::default()
        },
    )
    .expect("valid");
    // The 500 Hz configuration: Ts = 2 ms, N = 100 (the paper's 0.2 s preview),
    // with Δu rows (the augmented Riccati state).
    let mut fast = Mpc::new(
        model.clone(),
        MpcConfig {
            horizon: 100,
            ts: Duration::from_millis(2),
            qdu: [0.5; 4],
            ..MpcConfig::default()
        },
    )
    .expect("valid");
    // A 5 mm step at Ts = 2 ms, N = 50, tight limits: dozens of bounds active.
    let mut step_response = Mpc::new(
        model.clone(),
        MpcConfig {
            horizon: 50,
            ts: Duration::from_millis(2),
            torque_limit_nm: [0.2, 0.25, 0.2, 0.3],
            ..MpcConfig::default()
        },
    )
    .expect("valid");
    let mut step_reference = samples[..60].to_vec();
    for (i, s) in step_reference.iter_mut().enumerate() {
        s.q = if i == 0 {
            Vector3::zeros()
        } else {
            Vector3::new(0.005, -0.003, 0.01)
        };
        s.qd = Vector3::zeros();
    }
    let mut pi = PiController::new(model.clone(), PiConfig::default()).expect("valid");
    let mut guess = model.home();
    let before = allocations();
    let mut limited = 0;
    for k in 0..samples.len() {
        let r = &samples[k];
        // A plausible measurement: the reference, slightly off.
        let q = r.q + Vector3::new(1e-5, -2e-5, 1e-5);
        let l = model.leg_lengths(&q);
        let ld = model.leg_velocities(&q, &r.qd);
        let est = estimate_state(&model, &l, &ld, &guess);
        guess = est.x.fixed_rows::<3>(0).into_owned();
        let out = mpc.step(&est.x, &samples[k..]);
        assert!(out.status.is_usable());
        let out = tight.step(&est.x, &samples[k..]);
        if out.status == SolveStatus::Limited {
            limited += 1;
        }
        if k % 10 == 0 {
            let out = fast.step(&est.x, &samples[k..]);
            assert!(out.status.is_usable());
        }
        let pi_out = pi.step(&guess, &l, &ld, r);
        assert!(!pi_out.projection_failed);
        pi.align_to(&out.torque_nm, &guess, &l, &ld, r);
        mpc.set_previous_input(out.torque_nm);
    }
    let mut x = Vector6::zeros();
    let mut step_limited = 0;
    for k in 0..20 {
        let out = step_response.step(&x, &step_reference[k.min(1)..]);
        assert!(out.status.is_usable());
        if out.status == SolveStatus::Limited {
            step_limited += 1;
        }
        x = out.predicted_next;
    }
    let after = allocations();
    assert_eq!(after - before, 0, "allocations in the control loop");
    assert!(step_limited >= 10, "{step_limited} limited steps at N = 50");
    assert!(
        limited > 10,
        "the tight MPC ran with active limits ({limited} steps)"
    );
    // Keep the types used.
    let _ = (Vector4::<f64>::zeros(), Vector6::<f64>::zeros());
}
