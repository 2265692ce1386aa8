//! What drives the robot through the learner link: the policy interface, and the loop that
//! speaks the link on a policy's behalf (handshake, episode start, one action per observation).

use protocol::link::{
    Action, ActionMsg, ControllerMsg, EpisodeEnd, EpisodeStart, Hello, LearnerMsg, ObservationMsg, OrientationRequest,
    PROTOCOL_VERSION, RejectReason, Tag,
};
use rt_controller::link::LearnerEnd;
use std::time::Duration;

use crate::Error;
use crate::rewards::{SuccessTracker, TASKS, TaskGeometry, rewards};

/// A policy: one action per observation.
pub trait Policy {
    /// A new episode starts.
    fn begin_episode(&mut self, start: &EpisodeStart);
    /// The action for this observation, or `None` to stay silent (the controller then holds).
    fn act(&mut self, obs: &ObservationMsg) -> Option<Action>;
    /// Reorientation attempts made this episode (policies that count them).
    fn reorientations(&self) -> u32 {
        0
    }
}

/// One step of an episode as the learner saw it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Step {
    /// The observation.
    pub observation: ObservationMsg,
    /// The action sent for it (none if the policy stayed silent).
    pub action: Option<Action>,
    /// The seven rewards of the observation.
    pub rewards: [f64; TASKS],
}

/// How an episode went, from the learner's side of the link.
#[derive(Debug, Clone, PartialEq)]
pub struct EpisodeOutcome {
    /// What was asked for.
    pub request: EpisodeRequest,
    /// The start the controller confirmed.
    pub start: EpisodeStart,
    /// The controller's end report.
    pub end: EpisodeEnd,
    /// Success: insert held for 20 ticks.
    pub success: SuccessTracker,
    /// Reorientation attempts the policy reports.
    pub reorientations: u32,
    /// The episode's first observation (tick 0).
    pub first: Option<ObservationMsg>,
    /// Every step, when recording.
    pub steps: Vec<Step>,
}

/// An episode whose link was lost after it had started: what the learner saw of it, and why it
/// stopped. (Carried by [`Error::Interrupted`].)
#[derive(Debug)]
pub struct Interrupted {
    /// What was asked for.
    pub request: EpisodeRequest,
    /// Every step seen, when recording.
    pub steps: Vec<Step>,
    /// Success so far.
    pub success: SuccessTracker,
    /// What ended it.
    pub cause: Error,
}

/// Options of one episode.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EpisodeRequest {
    /// Episode id.
    pub episode: u32,
    /// Seed of the cell's reset.
    pub seed: u32,
    /// Requested tip orientation.
    pub orientation: OrientationRequest,
    /// Stop the episode once it has succeeded (instead of running its full length).
    pub stop_on_success: bool,
    /// Keep every step in the outcome.
    pub record: bool,
}

/// The learner's side of the link for one policy.
pub struct LearnerSession<L: LearnerEnd> {
    link: L,
    geometry: TaskGeometry,
    /// How long to wait for any controller message before giving up.
    pub timeout: Duration,
}

impl<L: LearnerEnd> LearnerSession<L> {
    /// Shakes hands with the controller, for the controller configuration whose
    /// [`digest`](rt_controller::ControllerConfig::digest) is `digest`: a controller configured
    /// otherwise refuses.
    pub fn connect(mut link: L, geometry: TaskGeometry, digest: u64, timeout: Duration) -> Result<Self, Error> {
        link.send(&LearnerMsg::Hello(Hello { protocol_version: PROTOCOL_VERSION, config_digest: digest }))?;
        match link.recv_timeout(timeout)? {
            Some(ControllerMsg::Hello(h)) if h.protocol_version == PROTOCOL_VERSION => {
                Ok(Self { link, geometry, timeout })
            }
            Some(ControllerMsg::Rejected(r)) => Err(Error::Rejected(r)),
            Some(other) => Err(Error::Link(format!("unexpected answer to the handshake: {other:?}"))),
            None => Err(Error::Link("the controller did not answer the handshake".into())),
        }
    }

    fn recv(&mut self) -> Result<ControllerMsg, Error> {
        self.link
            .recv_timeout(self.timeout)?
            .ok_or_else(|| Error::Link(format!("no message from the controller in {:?}", self.timeout)))
    }

    /// Runs one episode with `policy` to its end.
    pub fn run_episode(&mut self, policy: &mut dyn Policy, request: &EpisodeRequest) -> Result<EpisodeOutcome, Error> {
        let start = EpisodeStart {
            tag: Tag { episode: request.episode, tick: 0 },
            seed: request.seed,
            orientation: request.orientation,
        };
        self.link.send(&LearnerMsg::StartEpisode(start))?;
        let confirmed = loop {
            match self.recv()? {
                ControllerMsg::EpisodeStarted(s) if s.tag.episode == request.episode => break s,
                ControllerMsg::Rejected(r) => return Err(Error::Rejected(r)),
                _ => {}
            }
        };
        policy.begin_episode(&confirmed);
        let mut success = SuccessTracker::default();
        let mut steps = Vec::new();
        let mut stopping = false;
        let mut first = None;
        // Once the episode has started, a lost link ends it where it stopped, with what was seen.
        let cut = |cause: Error, steps: Vec<Step>, success: SuccessTracker| {
            Error::Interrupted(Box::new(Interrupted { request: *request, steps, success, cause }))
        };
        loop {
            let message = match self.recv() {
                Ok(m) => m,
                Err(e) => return Err(cut(e, steps, success)),
            };
            match message {
                ControllerMsg::Observation(obs) if obs.tag.episode == request.episode => {
                    first.get_or_insert(obs);
                    let r = rewards(&obs.observation, &self.geometry);
                    success.record(obs.tag.tick, r[crate::rewards::Task::Insert.index()]);
                    let action = policy.act(&obs);
                    if request.record {
                        steps.push(Step { observation: obs, action, rewards: r });
                    }
                    // The stop goes before the action: a lockstep controller that has the action
                    // has then had the stop too, so the episode ends in this tick whatever the
                    // link's timing (sent after, it could slip to the next tick).
                    let mut sent = Ok(());
                    if request.stop_on_success && success.succeeded() && !stopping {
                        sent = self.link.send(&LearnerMsg::Stop(obs.tag));
                        stopping = true;
                    }
                    if let (Ok(()), Some(action)) = (&sent, action) {
                        sent = self.link.send(&LearnerMsg::Action(ActionMsg { tag: obs.tag, action }));
                    }
                    if let Err(e) = sent {
                        return Err(cut(e.into(), steps, success));
                    }
                }
                ControllerMsg::EpisodeEnd(end) if end.tag.episode == request.episode => {
                    let reorientations = policy.reorientations();
                    return Ok(EpisodeOutcome {
                        request: *request,
                        start: confirmed,
                        end,
                        success,
                        reorientations,
                        first,
                        steps,
                    });
                }
                ControllerMsg::Rejected(RejectReason::ResetFailed) => {
                    return Err(Error::Rejected(RejectReason::ResetFailed));
                }
                _ => {}
            }
        }
    }
}
