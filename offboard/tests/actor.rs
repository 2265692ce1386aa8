//! The learned policy driving the real cell through the learner link, and the transitions its
//! episode gives the learner.

use std::sync::{Arc, Mutex};

use learner::backend::CpuTrain;
use learner::nets::{CriticNetConfig, PolicyNetConfig};
use learner::replay::Replay;
use learner::{ActMode, Agent, Dims, LearnerConfig};
use offboard::actor::{ActorShared, LearnedPolicy, transitions};
use offboard::features::STACKED;
use offboard::policy::{EpisodeOutcome, EpisodeRequest, Policy};
use offboard::rewards::TASKS;
use offboard::rig::{RigConfig, run_episodes};
use protocol::link::{ACTION_DIM, EndReason, OrientationRequest};
use rand::SeedableRng;
use rand::rngs::SmallRng;

const TICKS: u32 = 60;

fn small() -> LearnerConfig {
    LearnerConfig {
        policy: PolicyNetConfig {
            torso: vec![32],
            component_hidden: vec![16],
            categorical_hidden: vec![16],
            ..Default::default()
        },
        critic: CriticNetConfig { torso: vec![32], head_hidden: vec![16] },
        batch_segments: 4,
        min_replay: 1,
        ..LearnerConfig::sacx(TASKS)
    }
}

#[test]
fn an_untrained_agent_drives_the_cell_and_its_episode_becomes_chained_transitions() {
    let mut agent = Agent::<CpuTrain>::new(small(), Dims { observation: STACKED, action: ACTION_DIM }, 5).unwrap();
    let mut config = RigConfig::default();
    config.controller.episode_ticks = TICKS;
    let shared = Arc::new(Mutex::new(ActorShared {
        snapshot: agent.snapshot().unwrap(),
        plans: [vec![0, 3, 6]].into(),
        steps: Default::default(),
    }));
    let policy_shared = shared.clone();
    let frame = offboard::features::FeatureFrame::of_rig(&config);
    let factory: offboard::rig::PolicyFactory = Box::new(move || {
        Box::new(LearnedPolicy::new(policy_shared, TICKS, ActMode::Sample, frame, 1)) as Box<dyn Policy + Send>
    });
    let outcome: Arc<Mutex<Option<EpisodeOutcome>>> = Arc::new(Mutex::new(None));
    let sink = outcome.clone();
    let request = EpisodeRequest {
        episode: 1,
        seed: 3,
        orientation: OrientationRequest::Right,
        stop_on_success: false,
        record: true,
    };
    run_episodes(&config, factory, vec![request], move |o| *sink.lock().unwrap() = Some(o.clone()), |_, _| {}).unwrap();
    let outcome = outcome.lock().unwrap().take().expect("the episode ran");
    assert_eq!(outcome.end.reason, EndReason::Steps);
    let acted = shared.lock().unwrap().steps.remove(&1).expect("episode 1's steps");
    assert!(acted.len() >= TICKS as usize, "the policy acted on {} observations", acted.len());
    // The intentions split the episode in three.
    assert_eq!((acted[0].task, acted[25].task, acted[59].task), (0, 3, 6));

    let episode = transitions(&outcome.steps, Some(outcome.end.reason), &acted, 1, false);
    assert_eq!(episode.len(), acted.len() - 1);
    for (i, t) in episode.iter().enumerate() {
        assert_eq!((t.observation.len(), t.action.len(), t.rewards.len()), (STACKED, ACTION_DIM, TASKS));
        let next = &outcome.steps.iter().find(|s| s.observation.tag.tick == acted[i + 1].tick).unwrap().rewards;
        assert_eq!(t.rewards, next.iter().map(|&r| r as f32).collect::<Vec<_>>(), "rewards are the next observation's");
        if let Some(following) = episode.get(i + 1) {
            assert_eq!(t.next_observation, following.observation, "transitions chain");
        }
        assert_eq!(t.last, i + 1 == episode.len());
        assert!(!t.terminal, "a time limit is not a terminal state");
    }
    let shaped = transitions(&outcome.steps, Some(outcome.end.reason), &acted, 1, true);
    assert!(shaped.iter().all(|t| t.rewards.len() == 1));

    let dims = agent.dims();
    let mut replay = Replay::new(1000);
    for t in episode {
        t.check(dims, TASKS).unwrap();
        replay.push(t);
    }
    let batch = replay.sample(4, 4, &mut SmallRng::seed_from_u64(1)).expect("segments of the episode");
    let metrics = agent.update(&batch).expect("an update on the episode");
    assert!(metrics.critic_loss.is_finite() && metrics.temperature.len() == TASKS);
}
