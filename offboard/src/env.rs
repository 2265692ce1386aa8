//! The cell as a reinforcement-learning environment: one control tick per [`Env::step`], the
//! real controller and the simulated cell in lockstep, driven from the caller's thread. This is
//! Gymnasium's shape (reset, then step until the episode ends); the Python package `peg_cell`
//! wraps it.
//!
//! The environment holds the learner's end of an in-process link and plays the learner itself:
//! it starts episodes, receives each observation, and answers it with the caller's action, as
//! [`LearnerSession`](crate::policy::LearnerSession) does from its own thread. So the controller's
//! safety chain, watchdog and episode length apply exactly as in `peg run`.
//!
//! An episode ends for the caller in one of four ways:
//! - **success**: the insert reward has held for [`SUCCESS_TICKS`](crate::rewards::SUCCESS_TICKS)
//!   ticks;
//! - **its full length**: the observation of tick `episode_ticks` (600) is the last, since the
//!   controller ends the episode there whatever the answer; that step says
//!   [`EndReason::Steps`] (a truncation), after exactly `episode_ticks` actions;
//! - **a stop of the controller's own** (the wrench limit, the watchdog, a fault): it ends the
//!   episode right after the action it could not apply, without a further observation, so that
//!   step repeats the last observation;
//! - a new [`Env::reset`], which stops the controller's episode if it still runs.

use protocol::link::{
    ActionMsg, ControllerMsg, EndReason, EpisodeStart, Hello, LearnerMsg, Observation, ObservationMsg,
    OrientationRequest, PROTOCOL_VERSION, Tag,
};
use rt_controller::link::{InProcess, LinkEnd, in_process};

use crate::Error;
use crate::features::{FEATURES, FeatureFrame, ObservationStack, from_box};
use crate::rewards::{SuccessTracker, TASKS, Task, TaskGeometry, rewards};
use crate::rig::{LockstepRig, RigConfig};

/// The action's width: linear velocity (3), yaw rate, finger velocity, each in [−1, 1].
pub const ACTION_WIDTH: usize = protocol::link::ACTION_DIM;

/// Ticks a reset, a stop or a step may take before the environment gives up: the controller's
/// own reset timeout is far shorter, so reaching this means the rig is stuck.
const STUCK_TICKS: u32 = 1_000;

/// What one reset or step returns.
#[derive(Debug, Clone, PartialEq)]
pub struct Transition {
    /// The observation's tick within the episode.
    pub tick: u32,
    /// The observation as the controller sent it (SI units, see [`protocol::link::Observation`]).
    pub observation: Observation,
    /// This tick's features ([`FEATURES`], see [`crate::features`]).
    pub features: [f32; FEATURES],
    /// The last three ticks' features, oldest first: what the project's networks see.
    pub stacked: Vec<f32>,
    /// Every task's reward for this observation, in [`Task::ALL`] order.
    pub rewards: [f64; TASKS],
    /// The insert reward has held long enough: the episode has succeeded.
    pub success: bool,
    /// The episode is over without success, and why: [`EndReason::Steps`] at the last tick, or
    /// the stop the controller made after this step's action.
    pub end: Option<EndReason>,
}

impl Transition {
    /// Gymnasium's `terminated`: the episode reached a terminal state, success or a stop of the
    /// controller's own (wrench limit, watchdog, fault).
    pub fn terminated(&self) -> bool {
        self.success || matches!(self.end, Some(reason) if reason != EndReason::Steps)
    }

    /// Gymnasium's `truncated`: the episode ran its full length without succeeding.
    pub fn truncated(&self) -> bool {
        !self.success && self.end == Some(EndReason::Steps)
    }
}

/// Why a step cannot be taken.
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
pub enum StepError {
    /// No episode has been started.
    #[error("no episode is running: call reset() first")]
    NotReset,
    /// The episode has ended (success, or the controller ended it).
    #[error("the episode has ended: call reset() to start another")]
    Ended,
    /// The action does not have [`ACTION_WIDTH`] values.
    #[error("the action has {0} values, it must have {ACTION_WIDTH}")]
    Width(usize),
    /// A value of the action is NaN or infinite.
    #[error("action value {index} is {value}: every value must be finite")]
    NotFinite {
        /// Which value.
        index: usize,
        /// The value.
        value: f32,
    },
}

/// Where the episode stands.
#[derive(Debug, Clone, PartialEq)]
enum Episode {
    /// None started yet, or the last one was stopped.
    None,
    /// The controller awaits the action for the last observation, `last`.
    Running { success: SuccessTracker, last: Box<Transition>, tag: Tag },
    /// Over for the caller. `still_running` while the controller's episode goes on (after a
    /// success), to be stopped before the next one starts.
    Ended { still_running: Option<Tag> },
}

/// What the controller said on the link.
enum Event {
    /// Nothing for this episode yet.
    Nothing,
    /// An observation of this episode.
    Observation(Box<ObservationMsg>),
    /// This episode's end.
    End(EndReason),
}

/// The cell as an environment.
pub struct Env {
    rig: LockstepRig<InProcess<ControllerMsg, LearnerMsg>>,
    learner: InProcess<LearnerMsg, ControllerMsg>,
    frame: FeatureFrame,
    geometry: TaskGeometry,
    stack: ObservationStack,
    episode: Episode,
    next_id: u32,
    /// The tick whose observation is an episode's last (the controller's episode length).
    last_tick: u32,
}

impl Env {
    /// A cell and controller built from `config` (its link and clock are not used: the
    /// environment is always lockstep and in process), with the handshake done.
    pub fn new(config: &RigConfig) -> Result<Self, Error> {
        let (controller_end, learner) = in_process(64);
        let mut env = Self {
            rig: LockstepRig::new(config, controller_end)?,
            learner,
            frame: FeatureFrame::of_rig(config),
            geometry: TaskGeometry::of_cell(&config.cell),
            stack: ObservationStack::default(),
            episode: Episode::None,
            next_id: 1,
            last_tick: config.controller.episode_ticks,
        };
        let hello = Hello { protocol_version: PROTOCOL_VERSION, config_digest: config.controller.digest() };
        env.learner.send(&LearnerMsg::Hello(hello))?;
        env.rig.observe()?;
        env.rig.advance()?;
        match env.learner.try_recv()? {
            Some(ControllerMsg::Hello(_)) => Ok(env),
            Some(ControllerMsg::Rejected(r)) => Err(Error::Rejected(r)),
            other => Err(Error::Link(format!("unexpected answer to the handshake: {other:?}"))),
        }
    }

    /// The simulated cell, for drawing (policies never see it).
    pub fn cell(&self) -> &sim_target::Cell {
        self.rig.cell()
    }

    /// Stops the episode running, if any, and starts a new one from `seed` with the tip
    /// `orientation`; returns its first observation.
    pub fn reset(&mut self, seed: u32, orientation: OrientationRequest) -> Result<Transition, Error> {
        self.stop_running()?;
        let tag = Tag { episode: self.next_id, tick: 0 };
        self.next_id = self.next_id.checked_add(1).unwrap_or(1);
        self.learner.send(&LearnerMsg::StartEpisode(EpisodeStart { tag, seed, orientation }))?;
        self.stack.reset();
        self.episode =
            Episode::Running { success: SuccessTracker::default(), last: Box::new(Transition::empty()), tag };
        let first = self.first_observation(tag);
        if first.is_err() {
            // Refused or stuck: no episode runs, and the next reset starts afresh.
            self.episode = Episode::None;
        }
        first
    }

    /// Ticks until the controller has reset the cell and sent the episode's first observation.
    fn first_observation(&mut self, tag: Tag) -> Result<Transition, Error> {
        for _ in 0..STUCK_TICKS {
            self.rig.observe()?;
            if let Event::Observation(obs) = self.next_event(tag.episode)? {
                return Ok(self.observed(&obs));
            }
            self.rig.advance()?;
        }
        Err(Error::Link(format!("the cell did not start episode {} in {STUCK_TICKS} ticks", tag.episode)))
    }

    /// Applies `action` (in [−1, 1]⁵; values outside are clipped to it) for one tick and returns
    /// what followed. A refused action changes nothing.
    pub fn step(&mut self, action: &[f32]) -> Result<Transition, Error> {
        let tag = match &self.episode {
            Episode::None => return Err(StepError::NotReset.into()),
            Episode::Ended { .. } => return Err(StepError::Ended.into()),
            Episode::Running { tag, .. } => *tag,
        };
        check_action(action)?;
        let action = from_box(action, self.frame.limits());
        self.learner.send(&LearnerMsg::Action(ActionMsg { tag, action }))?;
        // Normally one tick; more only if the controller skipped an observation (an incomplete
        // bus snapshot), holding still meanwhile.
        for _ in 0..STUCK_TICKS {
            self.rig.advance()?;
            if let Event::End(reason) = self.next_event(tag.episode)? {
                return Ok(self.ended(reason));
            }
            self.rig.observe()?;
            if let Event::Observation(obs) = self.next_event(tag.episode)? {
                return Ok(self.observed(&obs));
            }
        }
        Err(Error::Link(format!("no observation from the controller in {STUCK_TICKS} ticks")))
    }

    /// The next message about episode `episode`, the rest dropped; a refusal is an error.
    fn next_event(&mut self, episode: u32) -> Result<Event, Error> {
        while let Some(msg) = self.learner.try_recv()? {
            match msg {
                ControllerMsg::Observation(obs) if obs.tag.episode == episode => {
                    return Ok(Event::Observation(Box::new(obs)));
                }
                ControllerMsg::EpisodeEnd(end) if end.tag.episode == episode => return Ok(Event::End(end.reason)),
                ControllerMsg::Rejected(r) => return Err(Error::Rejected(r)),
                _ => {}
            }
        }
        Ok(Event::Nothing)
    }

    /// Takes in an observation of the running episode.
    fn observed(&mut self, obs: &ObservationMsg) -> Transition {
        let Episode::Running { success, .. } = &mut self.episode else {
            unreachable!("observations are taken only while an episode runs")
        };
        let rewards = rewards(&obs.observation, &self.geometry);
        success.record(obs.tag.tick, rewards[Task::Insert.index()]);
        let features = self.frame.features(&obs.observation);
        let transition = Transition {
            tick: obs.tag.tick,
            observation: obs.observation,
            features,
            stacked: self.stack.push(features),
            rewards,
            success: success.succeeded(),
            end: (obs.tag.tick >= self.last_tick && !success.succeeded()).then_some(EndReason::Steps),
        };
        self.episode = if transition.success || transition.end.is_some() {
            Episode::Ended { still_running: Some(obs.tag) }
        } else {
            Episode::Running { success: *success, last: Box::new(transition.clone()), tag: obs.tag }
        };
        transition
    }

    /// The controller ended the running episode: its last observation again, with the reason.
    fn ended(&mut self, reason: EndReason) -> Transition {
        match std::mem::replace(&mut self.episode, Episode::Ended { still_running: None }) {
            Episode::Running { last, .. } => Transition { end: Some(reason), ..*last },
            _ => unreachable!("an end is taken only while an episode runs"),
        }
    }

    /// Stops the controller's episode if one still runs, and waits for its end.
    fn stop_running(&mut self) -> Result<(), Error> {
        let tag = match std::mem::replace(&mut self.episode, Episode::None) {
            Episode::Running { tag, .. } | Episode::Ended { still_running: Some(tag) } => tag,
            Episode::None | Episode::Ended { still_running: None } => return Ok(()),
        };
        self.learner.send(&LearnerMsg::Stop(tag))?;
        for _ in 0..STUCK_TICKS {
            self.rig.advance()?;
            if let Event::End(_) = self.next_event(tag.episode)? {
                return Ok(());
            }
            self.rig.observe()?;
        }
        Err(Error::Link(format!("the controller did not stop episode {} in {STUCK_TICKS} ticks", tag.episode)))
    }
}

impl Transition {
    /// A placeholder until the first observation.
    fn empty() -> Self {
        Self {
            tick: 0,
            observation: Observation::default(),
            features: [0.0; FEATURES],
            stacked: Vec::new(),
            rewards: [0.0; TASKS],
            success: false,
            end: None,
        }
    }
}

/// Refuses an action of the wrong width or with a value that is not finite.
fn check_action(action: &[f32]) -> Result<(), StepError> {
    if action.len() != ACTION_WIDTH {
        return Err(StepError::Width(action.len()));
    }
    match action.iter().position(|v| !v.is_finite()) {
        Some(index) => Err(StepError::NotFinite { index, value: action[index] }),
        None => Ok(()),
    }
}
