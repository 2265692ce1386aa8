//! After `Controller::new()` the control path never calls the system allocator: clarabel's
//! per-solve allocation is served by the real-time TLSF pool, whose high-water mark stays bounded.

mod common;

use rt_controller::config::START_POSTURE;
use rt_controller::robot::Joints;
use rt_controller::rt_heap::{self, RtAllocator};
use rt_controller::{ControllerConfig, TickInput};

#[global_allocator]
static ALLOCATOR: RtAllocator = RtAllocator;

#[test]
fn ten_thousand_ticks_without_the_system_allocator() {
    let config = ControllerConfig { episode_ticks: 20_000, ..ControllerConfig::default() };
    let mut c = common::controller(config);
    c.start_episode(1);
    let mut q = Joints::from(START_POSTURE);
    // Inputs are prepared outside the measured window (building them allocates in the test).
    let actions: Vec<[f32; 5]> = (0..10_000)
        .map(|k| {
            let s = (k as f32 * 0.01).sin();
            [0.03 * s, 0.03 * (k as f32 * 0.013).cos(), 0.01 * s, 0.3 * s, 0.5 * s]
        })
        .collect();
    let buses: Vec<_> = (0..10_000).map(|k| common::snapshot(k, &q, [0.0; 3], [0.0; 3])).collect();
    let mut input = TickInput { bus: buses[0].clone(), action: None, stale_actions: 0, stop: false };

    let before_calls = rt_heap::system_calls_on_this_thread();
    let before_pool = rt_heap::stats();
    let mut solved = 0;
    let mut in_use_early = 0;
    for (k, a) in actions.iter().enumerate() {
        input.bus.clone_from(&buses[k]);
        // Keep the arm's joint readings moving as if it followed its commands.
        for (j, reading) in input.bus.joints.iter_mut().enumerate() {
            reading.position = q[j];
        }
        let tag = c.observe(&input.bus).unwrap().tag;
        input.action = Some(protocol::link::ActionMsg { tag, action: protocol::link::Action::from_array(*a) });
        let out = c.tick(&input);
        assert!(out.end.is_none());
        if k == 100 {
            in_use_early = rt_heap::stats().in_use;
        }
        if out.ik.is_some() {
            solved += 1;
        }
        for j in 0..7 {
            q[j] += out.joint_velocity[j] * 0.05;
        }
    }
    let system_calls = rt_heap::system_calls_on_this_thread() - before_calls;
    let pool = rt_heap::stats();
    assert!(pool.installed);
    assert_eq!(system_calls, 0, "the tick called the system allocator {system_calls} times");
    assert_eq!(solved, 10_000);
    // The solver did allocate, every time from the pool; what it keeps between solves (its timer
    // map) stays the same size, so the pool does not leak or grow.
    assert!(pool.allocations - before_pool.allocations >= 10_000, "{pool:?}");
    assert_eq!(pool.in_use, in_use_early);
    assert_eq!(pool.failures, 0);
    assert!(pool.high_water <= 4096, "pool high-water mark {} B", pool.high_water);
    println!(
        "rt heap: {} allocations in 10000 ticks, {} B held between solves, high-water mark {} B of {} B",
        pool.allocations - before_pool.allocations,
        pool.in_use,
        pool.high_water,
        pool.pool_bytes
    );
}
