//! An actor: the learned policy driving the cell through the learner link, like the scripted
//! expert, and the transitions its episodes give the learner.
//!
//! [`LearnedPolicy`] is a [`Policy`]: per observation it stacks the last three ticks' features,
//! asks the policy snapshot for the action of the intention scheduled for the current segment,
//! and sends it as a physical action. It keeps what it chose ([`ActedStep`]) for
//! [`transitions`], which pairs each step with the rewards and the observation stack of the
//! next one once the episode is over.

use std::collections::{BTreeMap, VecDeque};
use std::sync::{Arc, Mutex};

use learner::replay::Transition;
use learner::{ActMode, PolicySnapshot};
use protocol::link::{Action, EndReason, EpisodeStart, ObservationMsg};
use rand::SeedableRng;
use rand::rngs::SmallRng;

use crate::features::{FeatureFrame, ObservationStack, from_box};
use crate::policy::{Policy, Step};
use crate::rewards::{TASKS, shaped};

/// One step as the actor chose it.
#[derive(Debug, Clone, PartialEq)]
pub struct ActedStep {
    /// The observation's tick.
    pub tick: u32,
    /// The stacked network input.
    pub observation: Vec<f32>,
    /// The action in the network's box, as sampled.
    pub action: Vec<f32>,
    /// Its log-density under the snapshot that chose it.
    pub log_prob: f32,
    /// The intention that acted.
    pub task: usize,
}

/// What the actor and its owner share: the parameters to act with, the intentions of the coming
/// episodes, and the steps of the current one.
#[derive(Debug)]
pub struct ActorShared {
    /// The newest parameters; taken at the start of every episode.
    pub snapshot: PolicySnapshot,
    /// Intentions of the coming episodes, one per segment (the scheduler's choice), taken one
    /// per episode; the owner plans ahead so that the next episode never waits for it. When
    /// none is left, the last one is used again.
    pub plans: VecDeque<Vec<usize>>,
    /// Steps of each episode not yet collected, by episode number: the next episode may start
    /// before its owner has taken the last one's.
    pub steps: BTreeMap<u32, Vec<ActedStep>>,
}

/// The learned policy as a [`Policy`] for the learner link.
pub struct LearnedPolicy {
    shared: Arc<Mutex<ActorShared>>,
    snapshot: Option<PolicySnapshot>,
    episode: u32,
    intentions: Vec<usize>,
    episode_ticks: u32,
    mode: ActMode,
    frame: FeatureFrame,
    stack: ObservationStack,
    rng: SmallRng,
}

impl LearnedPolicy {
    /// An actor over `shared`, for episodes of `episode_ticks` ticks, acting in `mode`.
    pub fn new(
        shared: Arc<Mutex<ActorShared>>,
        episode_ticks: u32,
        mode: ActMode,
        frame: FeatureFrame,
        seed: u64,
    ) -> Self {
        Self {
            shared,
            snapshot: None,
            episode: 0,
            intentions: Vec::new(),
            episode_ticks: episode_ticks.max(1),
            mode,
            frame,
            stack: ObservationStack::default(),
            rng: SmallRng::seed_from_u64(seed),
        }
    }

    /// The intention scheduled at `tick`: the episode is split evenly among the intentions.
    fn task_at(&self, tick: u32) -> usize {
        let segments = self.intentions.len().max(1) as u64;
        let segment = (u64::from(tick) * segments / u64::from(self.episode_ticks)).min(segments - 1) as usize;
        self.intentions.get(segment).copied().unwrap_or(0)
    }
}

impl Policy for LearnedPolicy {
    fn begin_episode(&mut self, start: &EpisodeStart) {
        self.episode = start.tag.episode;
        self.stack.reset();
        let Ok(mut shared) = self.shared.lock() else { return };
        self.snapshot = Some(shared.snapshot.clone());
        if let Some(plan) = shared.plans.pop_front() {
            self.intentions = plan;
        }
        shared.steps.insert(self.episode, Vec::new());
    }

    fn act(&mut self, obs: &ObservationMsg) -> Option<Action> {
        let observation = self.stack.push(self.frame.features(&obs.observation));
        let task = self.task_at(obs.tag.tick);
        // An unusable observation or snapshot stays silent: the controller holds, and says so.
        let acted = self.snapshot.as_ref()?.act(&observation, task, self.mode, &mut self.rng).ok()?;
        let action = from_box(&acted.action, self.frame.limits());
        if let Ok(mut shared) = self.shared.lock() {
            shared.steps.entry(self.episode).or_default().push(ActedStep {
                tick: obs.tag.tick,
                observation,
                action: acted.action,
                log_prob: acted.log_prob,
                task,
            });
        }
        Some(action)
    }
}

/// Whether an episode's end is a terminal state of the task (no value beyond it): a wrench stop
/// is; running out of ticks, a stop request, the watchdog and bus faults only cut it short.
pub fn is_terminal(reason: EndReason) -> bool {
    matches!(reason, EndReason::WrenchLimit)
}

/// A transition scored with every task's reward, as `peg collect` and SAC-X runs log them,
/// scored instead with the shaped reward they make, for MPO. One scored otherwise is returned
/// as it is, for replay to refuse with the widths it expected.
pub fn shaped_transition(mut transition: Transition) -> Transition {
    if let Ok(rewards) = <[f32; TASKS]>::try_from(transition.rewards.as_slice()) {
        transition.rewards = vec![shaped(&rewards.map(f64::from)) as f32];
    }
    transition
}

/// The transitions of a recorded episode (its `steps`, and how it `end`ed: `None` for one whose
/// link was lost part way): each acted step with the rewards of the observation after it (all
/// seven, or the shaped reward alone when `shaped_only`) and that observation's stack.
/// `episode` numbers them for replay. They stop at the first tick the policy stayed silent, so
/// that they chain: each one's next observation is the following one's observation.
pub fn transitions(
    steps: &[Step],
    end: Option<EndReason>,
    acted: &[ActedStep],
    episode: u64,
    shaped_only: bool,
) -> Vec<Transition> {
    let rewards_at = |tick: u32| {
        steps.iter().find(|s| s.observation.tag.tick == tick).map(|s| {
            if shaped_only { vec![shaped(&s.rewards) as f32] } else { s.rewards.iter().map(|&r| r as f32).collect() }
        })
    };
    let mut out: Vec<Transition> = Vec::with_capacity(acted.len());
    for pair in acted.windows(2) {
        let (step, next) = (&pair[0], &pair[1]);
        let Some(rewards) = rewards_at(next.tick).filter(|_| next.tick == step.tick + 1) else { break };
        out.push(Transition {
            episode,
            observation: step.observation.clone(),
            action: step.action.clone(),
            log_behaviour: step.log_prob,
            rewards,
            terminal: false,
            last: false,
            next_observation: next.observation.clone(),
        });
    }
    let complete = out.len() + 1 == acted.len();
    if let Some(last) = out.last_mut() {
        last.last = true;
        last.terminal = complete && end.is_some_and(is_terminal);
    }
    out
}
