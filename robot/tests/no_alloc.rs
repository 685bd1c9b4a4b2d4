//! The hot paths allocate nothing: IK, J, J̇, M, direct dynamics, state-space
//! form, projection, direct kinematics and the plant step, counted by a global
//! allocator that tallies allocations of the current thread.

// A `GlobalAlloc` impl is necessarily `unsafe`; it only forwards to `System`.
#![allow(unsafe_code)]

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::num::NonZeroU32;
use std::time::Duration;

use nalgebra::{Vector3, Vector4, Vector6};
use robot::{CoulombForm, DkOptions, Mechanism, Plant, RobotParams, State, project_torques};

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
#[allow(non_snake_case)]
fn hot_paths_do_not_allocate() {
    let m = Mechanism::new(RobotParams::default()).expect("default parameters are valid");
    let mut plant = Plant::new(
        m.clone(),
        State::at_rest(Vector3::new(0.01, 0.02, 0.03)),
        NonZeroU32::new(4).expect("nonzero literal"),
    );
    let q = Vector3::new(0.05, -0.02, 0.1);
    let qd = Vector3::new(0.1, 0.2, -0.3);
    let u = Vector4::new(0.5, -0.2, 0.1, 0.3);
    let x = Vector6::new(q.x, q.y, q.z, qd.x, qd.y, qd.z);
    let options = DkOptions::default();

    let before = allocations();
    let l = m.leg_lengths(&q);
    let J = m.jacobian(&q);
    let Jd = m.jacobian_dot(&q, &qd);
    let M = m.mass_matrix(&q);
    let qdd = m.acceleration(&q, &qd, &u);
    let ss = m.state_space(&x, CoulombForm::Affine);
    let A = m.redistribution_matrix(&q);
    let split = project_torques(&A, &u);
    let dk = m.direct_kinematics(&l, &m.home(), &options);
    let cond = m.condition_number(&q);
    let report = plant.step(&u, Duration::from_millis(2));
    let after = allocations();

    assert_eq!(after - before, 0, "allocations in the hot paths");
    // Keep the results alive (and check they are sane) so nothing is optimised out.
    assert!(J.norm() > 0.0 && Jd.norm() > 0.0 && M.norm() > 0.0 && cond > 1.0);
    assert!(qdd.is_some() && ss.is_some() && split.is_some() && !report.diverged);
    assert!((dk.q - q).norm() < 1e-9);
}
