//! The step-by-step environment against the threaded rig, and its refusals.

use offboard::Error;
use offboard::env::{ACTION_WIDTH, Env, StepError, Transition};
use offboard::expert::{ExpertConfig, ExpertGeometry, ScriptedExpert};
use offboard::features::{FeatureFrame, ObservationStack, from_box, to_box};
use offboard::policy::{EpisodeRequest, Policy};
use offboard::rig::{RigConfig, run_episodes};
use protocol::link::{Action, EndReason, EpisodeStart, ObservationMsg, OrientationRequest};

/// Box actions that sweep every dimension, differing from tick to tick.
fn box_action(tick: u32) -> [f32; ACTION_WIDTH] {
    let t = tick as f32;
    [(0.3 * t).sin(), (0.2 * t).cos(), -0.5 + 0.1 * (0.5 * t).sin(), (0.1 * t).sin(), if tick < 20 { 0.0 } else { 0.8 }]
}

/// Plays `box_action` as the physical action the environment would send.
struct Replay {
    config: RigConfig,
}

impl Policy for Replay {
    fn begin_episode(&mut self, _: &EpisodeStart) {}

    fn act(&mut self, obs: &ObservationMsg) -> Option<Action> {
        Some(from_box(&box_action(obs.tag.tick), &self.config.controller.action))
    }
}

/// The first `ticks` steps of episode `seed` through the environment.
fn through_env(env: &mut Env, seed: u32, ticks: u32) -> Vec<Transition> {
    let mut out = vec![env.reset(seed, OrientationRequest::Random).unwrap()];
    while out.len() <= ticks as usize {
        let tick = out.last().unwrap().tick;
        let next = env.step(&box_action(tick)).unwrap();
        let over = next.end.is_some() || next.success;
        out.push(next);
        if over {
            break;
        }
    }
    out
}

#[test]
fn the_environment_sees_exactly_what_a_threaded_learner_sees() {
    let config = RigConfig::default();
    let policy = Replay { config: config.clone() };
    let request = EpisodeRequest {
        episode: 1,
        seed: 4242,
        orientation: OrientationRequest::Random,
        stop_on_success: false,
        record: true,
    };
    let mut recorded = None;
    run_episodes(&config, Box::new(move || Box::new(policy)), vec![request], |o| recorded = Some(o.clone()), |_, _| {})
        .unwrap();
    let recorded = recorded.expect("the episode ran");
    assert_eq!(recorded.end.reason, EndReason::Steps, "the replayed actions ran the full length");

    let mut env = Env::new(&config).unwrap();
    let seen = through_env(&mut env, 4242, u32::MAX);
    assert_eq!(seen.len(), recorded.steps.len(), "every observation");
    assert_eq!(seen.len() - 1, config.controller.episode_ticks as usize, "one action per tick");
    let frame = FeatureFrame::of_rig(&config);
    let mut stack = ObservationStack::default();
    for (step, transition) in recorded.steps.iter().zip(&seen) {
        assert_eq!(transition.tick, step.observation.tag.tick);
        assert_eq!(transition.observation, step.observation.observation, "tick {}", transition.tick);
        assert_eq!(transition.rewards, step.rewards);
        let features = frame.features(&step.observation.observation);
        assert_eq!(transition.features, features);
        assert_eq!(transition.stacked, stack.push(features));
        let last = transition.tick == config.controller.episode_ticks;
        assert_eq!(transition.end, last.then_some(EndReason::Steps), "tick {}", transition.tick);
    }
    assert!(seen.last().unwrap().truncated() && !seen.last().unwrap().terminated());
    assert!(matches!(env.step(&[0.0; ACTION_WIDTH]), Err(Error::Step(StepError::Ended))));
    // The controller's episode, still waiting on its last observation, is stopped by the reset.
    assert_eq!(env.reset(4243, OrientationRequest::Random).unwrap().tick, 0);
}

#[test]
fn the_same_seed_gives_the_same_trajectory_and_a_reset_mid_episode_leaves_nothing_behind() {
    let config = RigConfig::default();
    let mut env = Env::new(&config).unwrap();
    let first = through_env(&mut env, 77, 60);
    let other = through_env(&mut env, 78, 30);
    assert_ne!(first[0].observation, other[0].observation, "another seed, another cell");
    let again = through_env(&mut env, 77, 60);
    assert_eq!(first, again);
    let mut fresh = Env::new(&config).unwrap();
    assert_eq!(first, through_env(&mut fresh, 77, 60));
}

#[test]
fn bad_actions_are_refused_and_change_nothing() {
    let config = RigConfig::default();
    let mut env = Env::new(&config).unwrap();
    assert!(matches!(env.step(&[0.0; ACTION_WIDTH]), Err(Error::Step(StepError::NotReset))));
    let start = env.reset(5, OrientationRequest::Right).unwrap();
    assert!(matches!(env.step(&[0.0; 4]), Err(Error::Step(StepError::Width(4)))));
    assert!(matches!(env.step(&[0.0; 6]), Err(Error::Step(StepError::Width(6)))));
    let nan = env.step(&[0.0, 0.0, f32::NAN, 0.0, 0.0]);
    assert!(matches!(nan, Err(Error::Step(StepError::NotFinite { index: 2, .. }))), "{nan:?}");
    assert!(matches!(env.step(&[f32::INFINITY, 0.0, 0.0, 0.0, 0.0]), Err(Error::Step(StepError::NotFinite { .. }))));
    // The episode is where it was: the next good action is tick 0's.
    let next = env.step(&[0.0; ACTION_WIDTH]).unwrap();
    assert_eq!(next.tick, start.tick + 1);
    // Outside the box is clipped to it, not refused.
    let clipped = env.step(&[5.0, -5.0, 0.0, 0.0, 0.0]).unwrap();
    assert_eq!(clipped.tick, start.tick + 2);
}

#[test]
fn the_scripted_expert_through_the_environment_succeeds_and_the_episode_terminates() {
    let config = RigConfig::default();
    let mut env = Env::new(&config).unwrap();
    let mut expert = ScriptedExpert::new(ExpertGeometry::of_cell(&config.cell), ExpertConfig::default());
    let mut transition = env.reset(11, OrientationRequest::Right).unwrap();
    expert.begin_episode(&EpisodeStart {
        tag: protocol::link::Tag { episode: 1, tick: 0 },
        seed: 11,
        orientation: OrientationRequest::Right,
    });
    while !(transition.terminated() || transition.truncated()) {
        let obs = ObservationMsg {
            tag: protocol::link::Tag { episode: 1, tick: transition.tick },
            observation: transition.observation,
        };
        let action = expert.act(&obs).map_or([0.0; ACTION_WIDTH], |a| to_box(&a, &config.controller.action));
        transition = env.step(&action).unwrap();
    }
    assert!(transition.success, "ended at tick {} with {:?}", transition.tick, transition.end);
    assert!(transition.terminated() && !transition.truncated());
    assert_eq!(transition.rewards[offboard::rewards::Task::Insert.index()], 1.0);
    assert!(matches!(env.step(&[0.0; ACTION_WIDTH]), Err(Error::Step(StepError::Ended))));
    // The controller's episode is stopped at the next reset, which starts cleanly.
    assert_eq!(env.reset(12, OrientationRequest::Wrong).unwrap().tick, 0);
}

#[test]
fn a_stop_of_the_controllers_own_terminates_and_repeats_the_last_observation() {
    let config = RigConfig::default();
    let mut env = Env::new(&config).unwrap();
    let mut previous = env.reset(21, OrientationRequest::Random).unwrap();
    // Straight down at full speed, into the basket floor.
    let down = [0.0, 0.0, -1.0, 0.0, 0.0];
    let last = loop {
        let next = env.step(&down).unwrap();
        if next.end.is_some() {
            break next;
        }
        previous = next;
    };
    assert_eq!(last.end, Some(EndReason::WrenchLimit), "at tick {}", last.tick);
    assert!(last.terminated() && !last.truncated());
    assert_eq!((last.tick, last.observation), (previous.tick, previous.observation));
    assert!(last.tick < config.controller.episode_ticks);
}
