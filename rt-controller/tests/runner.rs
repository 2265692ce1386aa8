//! The runner end to end against a kinematic stand-in for the cell: handshake, reset, episode,
//! and the real-time loop with a silent learner (hold, then watchdog), on time and after a stall.

mod common;

use std::collections::VecDeque;
use std::time::{Duration, Instant};

use protocol::bus::CanBus;
use protocol::can::{CommandMode, Frame, RawFrame};
use protocol::link::{
    ActionMsg, ControllerMsg, EndReason, EpisodeEnd, EpisodeStart, Hello, LearnerMsg, OrientationRequest,
    PROTOCOL_VERSION, RejectReason, Tag,
};
use rt_controller::config::START_POSTURE;
use rt_controller::link::{InProcess, LinkEnd, in_process};
use rt_controller::robot::Joints;
use rt_controller::runner::{Runner, RunnerConfig, TimingReport, request_realtime};
use rt_controller::{Controller, ControllerConfig, RobotModel};

/// A cell whose arm follows its velocity commands exactly; its answers can be read `latency`
/// after the frame that asked for them (none: on the same bus call).
struct KinematicCell {
    q: Joints,
    qdot: Joints,
    latency: Duration,
    /// Answers, with when they become readable.
    outbox: VecDeque<(Instant, RawFrame)>,
    commands: u32,
}

impl KinematicCell {
    fn new() -> Self {
        Self::answering_after(Duration::ZERO)
    }

    fn answering_after(latency: Duration) -> Self {
        Self { q: Joints::from(START_POSTURE), qdot: Joints::zeros(), latency, outbox: VecDeque::new(), commands: 0 }
    }

    fn push(&mut self, f: Frame) {
        self.outbox.push_back((Instant::now() + self.latency, f.encode().unwrap()));
    }
}

impl CanBus for KinematicCell {
    type Error = ();

    fn send(&mut self, raw: &RawFrame) -> Result<(), ()> {
        match Frame::decode(raw).map_err(|_| ())? {
            Frame::Sync { tick } => {
                self.q += self.qdot * 0.05;
                for f in common::tick_frames(tick, &self.q, &self.qdot, [0.0; 3], [0.0; 3]) {
                    self.push(f);
                }
            }
            Frame::CellReset { seed, sequence, .. } => {
                self.q = Joints::from(START_POSTURE);
                self.push(Frame::CellResetDone { seed, sequence, ok: true });
            }
            Frame::JointCommand { joint, velocity, mode, .. } => {
                self.qdot[joint.get()] = if mode == CommandMode::Velocity { velocity } else { 0.0 };
                self.commands += 1;
            }
            _ => {}
        }
        Ok(())
    }

    fn try_recv(&mut self) -> Result<Option<RawFrame>, ()> {
        match self.outbox.front() {
            Some(&(readable, raw)) if readable <= Instant::now() => {
                self.outbox.pop_front();
                Ok(Some(raw))
            }
            _ => Ok(None),
        }
    }
}

fn runner(
    config: ControllerConfig,
) -> (Runner<InProcess<ControllerMsg, LearnerMsg>>, InProcess<LearnerMsg, ControllerMsg>) {
    let controller = Controller::new(config, RobotModel::sawyer_2f85().unwrap()).unwrap();
    let (controller_end, learner_end) = in_process(64);
    (Runner::new(controller, controller_end, RunnerConfig::default()), learner_end)
}

fn expect(learner: &mut InProcess<LearnerMsg, ControllerMsg>) -> ControllerMsg {
    learner.try_recv().unwrap().expect("a message from the controller")
}

fn tick(r: &mut Runner<InProcess<ControllerMsg, LearnerMsg>>, cell: &mut KinematicCell) {
    r.begin_tick(cell).unwrap();
    r.sense(cell).unwrap();
}

#[test]
fn handshake_reset_and_a_lockstep_episode() {
    let config = ControllerConfig { episode_ticks: 40, ..ControllerConfig::default() };
    let digest = config.digest();
    let (mut r, mut learner) = runner(config);
    let mut cell = KinematicCell::new();

    // Episode before handshake: refused. Wrong version: refused. Then a good handshake.
    let start = EpisodeStart { tag: Tag { episode: 7, tick: 0 }, seed: 42, orientation: OrientationRequest::Wrong };
    learner.send(&LearnerMsg::StartEpisode(start)).unwrap();
    learner.send(&LearnerMsg::Hello(Hello { protocol_version: PROTOCOL_VERSION + 1, config_digest: digest })).unwrap();
    // A learner built for another configuration, or one that does not say (0), is refused.
    for other in [0, digest ^ 1] {
        learner.send(&LearnerMsg::Hello(Hello { protocol_version: PROTOCOL_VERSION, config_digest: other })).unwrap();
    }
    learner.send(&LearnerMsg::StartEpisode(start)).unwrap();
    learner.send(&LearnerMsg::Hello(Hello { protocol_version: PROTOCOL_VERSION, config_digest: digest })).unwrap();
    tick(&mut r, &mut cell);
    r.finish_tick(&mut cell).unwrap();
    assert_eq!(expect(&mut learner), ControllerMsg::Rejected(RejectReason::NotNow));
    assert!(matches!(expect(&mut learner), ControllerMsg::Rejected(RejectReason::VersionMismatch { .. })));
    for _ in 0..2 {
        assert_eq!(
            expect(&mut learner),
            ControllerMsg::Rejected(RejectReason::DigestMismatch { controller_digest: digest })
        );
    }
    assert_eq!(expect(&mut learner), ControllerMsg::Rejected(RejectReason::NotNow), "no episode before a handshake");
    assert_eq!(
        expect(&mut learner),
        ControllerMsg::Hello(Hello { protocol_version: PROTOCOL_VERSION, config_digest: digest })
    );

    learner.send(&LearnerMsg::StartEpisode(start)).unwrap();
    tick(&mut r, &mut cell);
    assert_eq!(expect(&mut learner), ControllerMsg::EpisodeStarted(start));
    let mut observations = 0;
    let mut end = None;
    for _ in 0..60 {
        while let Some(msg) = learner.try_recv().unwrap() {
            match msg {
                ControllerMsg::Observation(obs) => {
                    observations += 1;
                    let action = protocol::link::Action {
                        linear_velocity: [0.0, 0.0, 0.02],
                        yaw_rate: 0.0,
                        finger_velocity: 0.0,
                    };
                    learner.send(&LearnerMsg::Action(ActionMsg { tag: obs.tag, action })).unwrap();
                }
                ControllerMsg::EpisodeEnd(e) => end = Some(e),
                other => panic!("unexpected {other:?}"),
            }
        }
        if end.is_some() {
            break;
        }
        let report = r.finish_tick(&mut cell).unwrap();
        if report.output.end.is_none() {
            assert_eq!(report.output.mode, CommandMode::Velocity);
        }
        tick(&mut r, &mut cell);
    }
    let end = end.expect("episode ended");
    assert_eq!(end.reason, EndReason::Steps);
    assert_eq!(end.tag, Tag { episode: 7, tick: 40 });
    assert_eq!(observations, 41);
    assert_eq!(end.counters.actions_missed, 0);
    // The arm rose 40 ticks × 1 mm from the start posture.
    let z = r.controller().model().kinematics(&cell.q).pinch.translation.vector.z;
    assert!((z - 0.22 - 0.040).abs() < 1e-3, "z = {z}");
    assert_eq!(r.stats().bus_decode_errors, 0);
}

/// One episode on the wall clock with a learner that never answers, against a cell that answers
/// after `latency`; with `stall`, the loop stalls for that long after the given bus tick. Returns
/// the episode's end, the running ticks that held, the loop's timing, and the bus ticks that
/// reported an overrun.
fn silent_learner_in_real_time(
    latency: Duration,
    stall: Option<(u32, Duration)>,
) -> (EpisodeEnd, u32, TimingReport, Vec<u32>) {
    println!("{}", request_realtime(10));
    let config = ControllerConfig::default();
    let digest = config.digest();
    let (mut r, mut learner) = runner(config);
    let mut cell = KinematicCell::answering_after(latency);
    learner.send(&LearnerMsg::Hello(Hello { protocol_version: PROTOCOL_VERSION, config_digest: digest })).unwrap();
    let start = EpisodeStart { tag: Tag { episode: 1, tick: 0 }, seed: 1, orientation: OrientationRequest::Random };
    learner.send(&LearnerMsg::StartEpisode(start)).unwrap();
    let mut holds = 0;
    let mut overran = Vec::new();
    let timing = r
        .run_realtime(&mut cell, Duration::from_millis(50), |report| {
            if report.done_late_us > 50_000 {
                overran.push(report.bus_tick);
            }
            if report.output.hold.is_some() && report.output.end.is_none() {
                holds += 1;
                assert_eq!(report.output.joint_velocity, [0.0; 7]);
            }
            if let Some((after, how_long)) = stall
                && report.bus_tick == after
            {
                std::thread::sleep(how_long);
            }
            report.output.end.is_none() && report.bus_tick < 100
        })
        .unwrap();
    println!("{timing:?}");
    let mut end = None;
    while let Some(m) = learner.try_recv().unwrap() {
        if let ControllerMsg::EpisodeEnd(e) = m {
            end = Some(e);
        }
    }
    (end.expect("the episode ended"), holds, timing, overran)
}

#[test]
fn silent_learner_in_real_time_holds_then_watchdog() {
    let k = ControllerConfig::default().safety.watchdog_ticks;
    let (end, holds, timing, _) = silent_learner_in_real_time(Duration::ZERO, None);
    assert_eq!(end.reason, EndReason::Watchdog);
    assert_eq!(end.counters.actions_missed, k);
    assert_eq!(holds, k - 1);
    assert_eq!(end.tag.tick, k - 1);
    // The reset happens within the first tick, so the episode is all K ticks of the run.
    assert_eq!(timing.ticks, u64::from(k));
}

/// After the loop stalls for four periods, the ticks that catch up still wait the state window
/// for the nodes' answers: the stall is the controller's overrun, not three stale ticks of a
/// node. (Counted from the deadline, the window had closed before those ticks began, and the
/// episode ended with a stale-node stop of node 1: the fault that a fault-free episode of the
/// HIL suite once ended with under software emulation.)
#[test]
fn a_stalled_loop_still_gives_the_nodes_their_state_window() {
    let k = ControllerConfig::default().safety.watchdog_ticks;
    let (end, _, timing, overran) =
        silent_learner_in_real_time(Duration::from_millis(2), Some((3, Duration::from_millis(200))));
    assert_eq!(end.reason, EndReason::Watchdog, "ended {end:?}");
    assert_eq!(end.counters.actions_missed, k);
    assert!(timing.overruns >= 1, "the stall was no overrun: {timing:?}");
    // The tick after the stall woke four periods late: its own report says it overran.
    assert!(overran.contains(&4), "bus tick 4 did not report its overrun; overran: {overran:?}");
}
