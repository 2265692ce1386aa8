//! The runner end to end against a kinematic stand-in for the cell: handshake, reset, episode,
//! and the real-time loop with a silent learner (hold, then watchdog).

mod common;

use std::collections::VecDeque;
use std::time::Duration;

use protocol::bus::CanBus;
use protocol::can::{CommandMode, Frame, RawFrame};
use protocol::link::{
    ActionMsg, ControllerMsg, EndReason, EpisodeStart, Hello, LearnerMsg, OrientationRequest, PROTOCOL_VERSION,
    RejectReason, Tag,
};
use rt_controller::config::START_POSTURE;
use rt_controller::link::{InProcess, LinkEnd, in_process};
use rt_controller::robot::Joints;
use rt_controller::runner::{Runner, RunnerConfig, request_realtime};
use rt_controller::{Controller, ControllerConfig, RobotModel};

/// A cell whose arm follows its velocity commands exactly; it answers on the same bus call.
struct KinematicCell {
    q: Joints,
    qdot: Joints,
    outbox: VecDeque<RawFrame>,
    commands: u32,
}

impl KinematicCell {
    fn new() -> Self {
        Self { q: Joints::from(START_POSTURE), qdot: Joints::zeros(), outbox: VecDeque::new(), commands: 0 }
    }

    fn push(&mut self, f: Frame) {
        self.outbox.push_back(f.encode().unwrap());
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
        Ok(self.outbox.pop_front())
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

#[test]
fn silent_learner_in_real_time_holds_then_watchdog() {
    println!("{}", request_realtime(10));
    let config = ControllerConfig::default();
    let k = config.safety.watchdog_ticks;
    let digest = config.digest();
    let (mut r, mut learner) = runner(config);
    let mut cell = KinematicCell::new();
    learner.send(&LearnerMsg::Hello(Hello { protocol_version: PROTOCOL_VERSION, config_digest: digest })).unwrap();
    let start = EpisodeStart { tag: Tag { episode: 1, tick: 0 }, seed: 1, orientation: OrientationRequest::Random };
    learner.send(&LearnerMsg::StartEpisode(start)).unwrap();
    let mut holds = 0;
    let timing = r
        .run_realtime(&mut cell, Duration::from_millis(50), |report| {
            if report.output.hold.is_some() && report.output.end.is_none() {
                holds += 1;
                assert_eq!(report.output.joint_velocity, [0.0; 7]);
            }
            report.output.end.is_none() && report.bus_tick < 100
        })
        .unwrap();
    let mut end = None;
    while let Some(m) = learner.try_recv().unwrap() {
        if let ControllerMsg::EpisodeEnd(e) = m {
            end = Some(e);
        }
    }
    let end = end.expect("the watchdog ended the episode");
    assert_eq!(end.reason, EndReason::Watchdog);
    assert_eq!(end.counters.actions_missed, k);
    assert_eq!(holds, k - 1);
    assert_eq!(end.tag.tick, k - 1);
    println!("{timing:?}");
    // The reset happens within the first tick, so the episode is all K ticks of the run.
    assert_eq!(timing.ticks, u64::from(k));
}
