//! Tick time and QP solve time against the damped-least-squares baseline, in one run.
//!
//! `cargo bench -p rt-controller --bench tick`: criterion's medians, then p50/p99/max from
//! 20,000 individually timed calls of each.

use std::hint::black_box;
use std::time::Instant;

use criterion::Criterion;
use nalgebra::Vector6;
use protocol::can::{Frame, GripperState, JointIndex, Status};
use protocol::link::{Action, ActionMsg};
use rt_controller::bus_state::BusSnapshot;
use rt_controller::config::START_POSTURE;
use rt_controller::ik::IkRequest;
use rt_controller::robot::Joints;
use rt_controller::rt_heap::RtAllocator;
use rt_controller::{Controller, ControllerConfig, RobotModel, TickInput};

#[global_allocator]
static ALLOCATOR: RtAllocator = RtAllocator;

fn snapshot(tick: u32, q: &Joints) -> BusSnapshot {
    let t = tick as u8;
    let ok = Status { enabled: true, ..Status::default() };
    let mut snap = BusSnapshot::default();
    snap.begin_tick(tick);
    for j in JointIndex::all() {
        snap.absorb(&Frame::JointState { joint: j, position: q[j.get()], velocity: 0.0, tick: t, status: ok });
        snap.absorb(&Frame::JointTorque { joint: j, torque: 0.0, tick: t, status: ok });
    }
    snap.absorb(&Frame::Gripper { state: GripperState::default(), tick: t });
    snap.absorb(&Frame::WristForce { force: [0.0; 3], tick: t, status: ok });
    snap.absorb(&Frame::WristTorque { torque: [0.0; 3], tick: t, status: ok });
    snap.absorb(&Frame::PegPosition { position: [0.62, 0.0, 0.08], tick: t, tracked: true });
    snap.absorb(&Frame::PegOrientation { orientation: [1.0, 0.0, 0.0, 0.0], tick: t, tracked: true });
    snap
}

/// A controller mid-episode, moving in a slow circle, with its own kinematic arm.
struct Loop {
    controller: Controller,
    q: Joints,
    k: u32,
}

impl Loop {
    fn new() -> Self {
        let config = ControllerConfig { episode_ticks: u32::MAX, ..ControllerConfig::default() };
        let mut controller = Controller::new(config, RobotModel::sawyer_2f85().unwrap()).unwrap();
        controller.start_episode(1);
        Self { controller, q: Joints::from(START_POSTURE), k: 0 }
    }

    fn input(&mut self) -> TickInput {
        let bus = snapshot(self.k, &self.q);
        let tag = self.controller.observe(&bus).unwrap().tag;
        let phase = self.k as f32 * 0.02;
        let action = Action {
            linear_velocity: [0.03 * phase.cos(), 0.03 * phase.sin(), 0.0],
            yaw_rate: 0.2,
            finger_velocity: 0.0,
        };
        TickInput { bus, action: Some(ActionMsg { tag, action }), stale_actions: 0, stop: false }
    }

    fn tick(&mut self, input: &TickInput) {
        let out = self.controller.tick(input);
        for j in 0..7 {
            self.q[j] += out.joint_velocity[j] * 0.05;
        }
        self.k += 1;
        // Turn around before the last joint reaches its limit.
        if self.k.is_multiple_of(400) {
            self.q = Joints::from(START_POSTURE);
        }
    }
}

fn percentiles(name: &str, mut samples: Vec<f64>) {
    samples.sort_by(f64::total_cmp);
    let at = |q: f64| samples[((samples.len() - 1) as f64 * q) as usize];
    println!(
        "{name:>10}: p50 {:7.1} µs  p99 {:7.1} µs  max {:7.1} µs  ({} samples)",
        at(0.5),
        at(0.99),
        samples[samples.len() - 1],
        samples.len()
    );
}

fn main() {
    let mut c = Criterion::default().configure_from_args();
    let mut l = Loop::new();
    c.bench_function("tick", |b| {
        b.iter_custom(|iters| {
            let mut total = std::time::Duration::ZERO;
            for _ in 0..iters {
                let input = l.input();
                let t = Instant::now();
                l.tick(black_box(&input));
                total += t.elapsed();
            }
            total
        })
    });

    let model = RobotModel::sawyer_2f85().unwrap();
    let q = Joints::from(START_POSTURE);
    let kin = model.kinematics(&q);
    let twist = Vector6::new(0.03, -0.02, 0.01, 0.0, 0.0, 0.2);
    let mut ik_loop = Loop::new();
    let req = IkRequest { kinematics: &kin, q: &q, twist };
    c.bench_function("qp_solve", |b| b.iter(|| black_box(ik_loop.controller.ik_mut().solve(black_box(&req)))));
    c.bench_function("dls", |b| b.iter(|| black_box(ik_loop.controller.ik().damped_least_squares(black_box(&req)))));
    c.final_summary();

    // Percentiles from individually timed calls, side by side, with the real-time setup the
    // runner asks for (SCHED_FIFO and locked memory, where granted).
    println!("real-time setup: {}", rt_controller::runner::request_realtime(50));
    let n = 20_000;
    let mut l = Loop::new();
    let mut ticks = Vec::with_capacity(n);
    // Each call is followed by a short sleep, as in the 20 Hz loop (and so SCHED_FIFO's runtime
    // throttling never kicks in).
    let pause = std::time::Duration::from_micros(200);
    for _ in 0..n {
        std::thread::sleep(pause);
        let input = l.input();
        let t = Instant::now();
        l.tick(&input);
        ticks.push(t.elapsed().as_secs_f64() * 1e6);
    }
    let mut solves = Vec::with_capacity(n);
    let mut dls = Vec::with_capacity(n);
    for _ in 0..n {
        std::thread::sleep(pause);
        let t = Instant::now();
        black_box(ik_loop.controller.ik_mut().solve(&req));
        solves.push(t.elapsed().as_secs_f64() * 1e6);
        let t = Instant::now();
        black_box(ik_loop.controller.ik().damped_least_squares(&req));
        dls.push(t.elapsed().as_secs_f64() * 1e6);
    }
    percentiles("tick", ticks);
    percentiles("qp_solve", solves);
    percentiles("dls", dls);
    println!("rt heap: {:?}", rt_controller::rt_heap::stats());
}
