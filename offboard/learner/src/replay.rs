//! The learner's replay: whole episodes of transitions, kept in arrival order up to a capacity,
//! sampled as segments of consecutive steps for the Retrace targets.
//!
//! Transitions of an episode are held back until the episode's last one arrives, so that actors
//! can interleave their episodes and every stored segment is one episode's consecutive steps.
//! The next observation is stored only for an episode's last transition; for every other step it
//! is the following transition's observation.

use std::collections::{HashMap, VecDeque};

use rand::Rng;
use serde::{Deserialize, Serialize};

use crate::Error;
use crate::config::Dims;
use crate::policy::check_observation;

/// One step as an actor saw it, scored with every task's reward.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Transition {
    /// Which episode (unique across actors).
    pub episode: u64,
    /// The observation stack the action was chosen for.
    pub observation: Vec<f32>,
    /// The action as sampled (the cell clips it to the action box).
    pub action: Vec<f32>,
    /// `log μ(action | observation)` under the policy that acted.
    pub log_behaviour: f32,
    /// Each task's reward for this step.
    pub rewards: Vec<f32>,
    /// The episode ended in a terminal state: no value beyond it.
    pub terminal: bool,
    /// The last step of its episode (terminal or cut off by the time limit).
    pub last: bool,
    /// The observation after the action.
    pub next_observation: Vec<f32>,
}

impl Transition {
    /// Refuses a transition that does not fit an agent of widths `dims` learning `tasks`
    /// tasks, or that holds a non-finite value: checked before it is logged or stored, so that
    /// nothing unusable reaches replay or its log.
    pub fn check(&self, dims: Dims, tasks: usize) -> Result<(), Error> {
        check_observation(dims, &self.observation)?;
        check_observation(dims, &self.next_observation)?;
        let finite = self.action.iter().chain(&self.rewards).chain([&self.log_behaviour]).all(|x| x.is_finite());
        if self.action.len() != dims.action || self.rewards.len() != tasks || !finite {
            return Err(Error::Input(format!(
                "episode {}: a transition needs {} finite action values, {tasks} finite rewards and a finite \
                 behaviour log-probability (got {} and {})",
                self.episode,
                dims.action,
                self.action.len(),
                self.rewards.len()
            )));
        }
        Ok(())
    }
}

/// A batch of `segments` segments of `length` steps, in flat row-major arrays.
#[derive(Debug, Clone, PartialEq)]
pub struct SegmentBatch {
    /// Number of segments.
    pub segments: usize,
    /// Steps per segment.
    pub length: usize,
    /// `[segments][length + 1][observation]`: the states of each step and the state after the last.
    pub states: Vec<f32>,
    /// `[segments][length][action]`.
    pub actions: Vec<f32>,
    /// `[segments][length]`.
    pub log_behaviour: Vec<f32>,
    /// `[segments][length][tasks]`.
    pub rewards: Vec<f32>,
    /// `[segments][length]`: 1 where the step ended the episode in a terminal state.
    pub terminal: Vec<bool>,
}

impl SegmentBatch {
    /// Refuses a batch whose arrays do not match its shape, `dims` and `tasks`.
    pub fn check(&self, dims: Dims, tasks: usize) -> Result<(), Error> {
        let steps = self.segments * self.length;
        let sizes = [
            ("states", self.states.len(), self.segments * (self.length + 1) * dims.observation),
            ("actions", self.actions.len(), steps * dims.action),
            ("log_behaviour", self.log_behaviour.len(), steps),
            ("rewards", self.rewards.len(), steps * tasks),
            ("terminal", self.terminal.len(), steps),
        ];
        if steps == 0 {
            return Err(Error::Input("a batch needs at least one segment of at least one step".into()));
        }
        match sizes.iter().find(|(_, got, want)| got != want) {
            Some((name, got, want)) => {
                Err(Error::Input(format!("batch {name} holds {got} values, its shape needs {want}")))
            }
            None => Ok(()),
        }
    }
}

/// Replay of whole episodes with a capacity in transitions.
#[derive(Debug, Clone)]
pub struct Replay {
    capacity: usize,
    /// Whole episodes; a step's next observation is kept only on its episode's last step.
    steps: VecDeque<Transition>,
    open: HashMap<u64, Vec<Transition>>,
    /// Transitions ever accepted (stored or still open).
    accepted: u64,
    /// Transitions ever dropped from the front of `steps`.
    dropped: u64,
    /// Where the stored terminal steps are, counted from the first transition ever stored
    /// (`dropped` of them are gone): for drawing segments that end on one.
    terminal_steps: VecDeque<u64>,
}

impl Replay {
    /// An empty replay holding up to `capacity` transitions (the oldest are dropped first).
    pub fn new(capacity: usize) -> Self {
        Self {
            capacity: capacity.max(1),
            steps: VecDeque::new(),
            open: HashMap::new(),
            accepted: 0,
            dropped: 0,
            terminal_steps: VecDeque::new(),
        }
    }

    /// The most transitions it stores.
    pub fn capacity(&self) -> usize {
        self.capacity
    }

    /// Transitions stored and available for sampling.
    pub fn len(&self) -> usize {
        self.steps.len()
    }

    /// Nothing stored yet.
    pub fn is_empty(&self) -> bool {
        self.steps.is_empty()
    }

    /// Transitions ever accepted, including those of episodes still open.
    pub fn accepted(&self) -> u64 {
        self.accepted
    }

    /// Adds a transition; its episode becomes sampleable when its last transition arrives.
    pub fn push(&mut self, transition: Transition) {
        self.accepted += 1;
        let (last, episode) = (transition.last, transition.episode);
        self.open.entry(episode).or_default().push(transition);
        if last && let Some(steps) = self.open.remove(&episode) {
            self.store(steps);
        }
    }

    /// Moves a whole episode into the sampleable store.
    fn store(&mut self, steps: Vec<Transition>) {
        for mut transition in steps {
            if !transition.last {
                // Recovered from the following step; not kept twice.
                transition.next_observation = Vec::new();
            }
            if transition.terminal {
                self.terminal_steps.push_back(self.dropped + self.steps.len() as u64);
            }
            self.steps.push_back(transition);
        }
        while self.steps.len() > self.capacity {
            self.steps.pop_front();
            self.dropped += 1;
        }
        while self.terminal_steps.front().is_some_and(|&at| at < self.dropped) {
            self.terminal_steps.pop_front();
        }
    }

    /// Ends every episode still open where its transitions stop, as cut short by the time limit
    /// (after a crash, its last transition never came): nothing received is left unsampled.
    pub fn close_open(&mut self) {
        let mut episodes: Vec<u64> = self.open.keys().copied().collect();
        episodes.sort_unstable();
        for episode in episodes {
            if let Some(mut steps) = self.open.remove(&episode) {
                if let Some(end) = steps.last_mut() {
                    end.last = true;
                    end.terminal = false;
                }
                self.store(steps);
            }
        }
    }

    /// Every stored transition in order, with its next observation filled in.
    pub fn transitions(&self) -> impl Iterator<Item = Transition> + '_ {
        (0..self.steps.len()).map(|i| {
            let mut t = self.steps[i].clone();
            if !t.last {
                t.next_observation = self.steps[i + 1].observation.clone();
            }
            t
        })
    }

    /// Everything replay holds, each transition with its next observation: the stored ones in
    /// order, then the episodes still open, oldest id first (what a compacted log keeps).
    pub fn held(&self) -> impl Iterator<Item = Transition> + '_ {
        let mut open: Vec<(&u64, &Vec<Transition>)> = self.open.iter().collect();
        open.sort_unstable_by_key(|(episode, _)| **episode);
        self.transitions().chain(open.into_iter().flat_map(|(_, steps)| steps.iter().cloned()))
    }

    /// Where the segment of `length` steps drawn at `start` begins: at `start` if the steps
    /// from there lie in one episode; moved back to end on its episode's last step if they would
    /// run past it; `None` if that episode holds fewer than `length` steps. Moving it back, not
    /// refusing it, is what lets an episode's last step, the only one that can be terminal, be
    /// trained on as often as its others: refused, it would be in one segment where a middle
    /// step is in `length`. (The three steps before it are in up to `2 length − 1`.)
    fn segment_at(&self, start: usize, length: usize) -> Option<usize> {
        let reach = (start + length).min(self.steps.len());
        // Within one episode only the last step is marked `last`; the store ends on one.
        let end = (start..reach).find(|&i| self.steps[i].last).unwrap_or(start + length - 1);
        let begin = (end + 1).checked_sub(length)?;
        let episode = self.steps.get(end)?.episode;
        let one_episode = self.steps[begin].episode == episode && !self.steps.range(begin..end).any(|s| s.last);
        one_episode.then_some(begin)
    }

    /// Terminal steps stored.
    pub fn terminal_steps(&self) -> usize {
        self.terminal_steps.len()
    }

    /// `segments` segments of `length` consecutive steps, each from a step drawn uniformly
    /// (`segment_at` places it), or `None` while no segment of that length fits.
    pub fn sample(&self, segments: usize, length: usize, rng: &mut impl Rng) -> Option<SegmentBatch> {
        self.sample_with_terminals(segments, 0, length, rng)
    }

    /// As [`Self::sample`], but the first `terminal_segments` of the `segments` end on a
    /// terminal step drawn uniformly from those stored, while any is: a prioritised draw, for
    /// a critic that would otherwise see a rare terminal step too seldom to learn that there is
    /// nothing beyond it. Episodes shorter than `length` give none.
    pub fn sample_with_terminals(
        &self,
        segments: usize,
        terminal_segments: usize,
        length: usize,
        rng: &mut impl Rng,
    ) -> Option<SegmentBatch> {
        let length = length.max(1);
        if self.steps.len() < length {
            return None;
        }
        let mut starts = Vec::with_capacity(segments);
        if !self.terminal_steps.is_empty() {
            for _ in 0..terminal_segments.min(segments) {
                let at = self.terminal_steps[rng.random_range(0..self.terminal_steps.len())] - self.dropped;
                if let Some(start) = self.segment_at(at as usize, length) {
                    starts.push(start);
                }
            }
        }
        // Every step is drawn alike; almost every draw gives a segment when episodes are longer
        // than segments.
        let mut tries = 0;
        while starts.len() < segments {
            if let Some(start) = self.segment_at(rng.random_range(0..self.steps.len()), length) {
                starts.push(start);
            }
            tries += 1;
            if tries > 100 * segments && starts.is_empty() {
                return None;
            }
        }
        let mut batch = SegmentBatch {
            segments,
            length,
            states: Vec::new(),
            actions: Vec::new(),
            log_behaviour: Vec::new(),
            rewards: Vec::new(),
            terminal: Vec::new(),
        };
        for start in starts {
            for i in start..start + length {
                let t = &self.steps[i];
                batch.states.extend_from_slice(&t.observation);
                batch.actions.extend_from_slice(&t.action);
                batch.log_behaviour.push(t.log_behaviour);
                batch.rewards.extend_from_slice(&t.rewards);
                batch.terminal.push(t.terminal);
            }
            let end = &self.steps[start + length - 1];
            let next = if end.last { &end.next_observation } else { &self.steps[start + length].observation };
            batch.states.extend_from_slice(next);
        }
        Some(batch)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand::rngs::SmallRng;

    fn step(episode: u64, t: usize, len: usize) -> Transition {
        Transition {
            episode,
            observation: vec![episode as f32, t as f32],
            action: vec![t as f32],
            log_behaviour: -(t as f32),
            rewards: vec![t as f32, 1.0],
            terminal: t + 1 == len && episode.is_multiple_of(2),
            last: t + 1 == len,
            next_observation: vec![episode as f32, (t + 1) as f32],
        }
    }

    #[test]
    fn segments_stay_inside_one_episode_and_chain_their_states() {
        let mut replay = Replay::new(1000);
        // Two actors' episodes interleaved, of lengths 5 and 7.
        for t in 0..7 {
            if t < 5 {
                replay.push(step(10, t, 5));
            }
            replay.push(step(11, t, 7));
        }
        assert_eq!(replay.len(), 12);
        let mut rng = SmallRng::seed_from_u64(1);
        for _ in 0..200 {
            let batch = replay.sample(4, 3, &mut rng).unwrap();
            for s in 0..4 {
                let states = &batch.states[s * 4 * 2..(s + 1) * 4 * 2];
                let episode = states[0];
                let first = states[1];
                for k in 0..4 {
                    assert_eq!(states[2 * k], episode, "a segment crossed episodes");
                    assert_eq!(states[2 * k + 1], first + k as f32, "states are not consecutive");
                }
                assert_eq!(batch.actions[s * 3], first);
            }
        }
        let round_trip: Vec<Transition> = replay.transitions().collect();
        let mut expected: Vec<Transition> = (0..5).map(|t| step(10, t, 5)).collect();
        expected.extend((0..7).map(|t| step(11, t, 7)));
        assert_eq!(round_trip, expected);
    }

    #[test]
    fn an_episodes_last_step_is_trained_on_as_often_as_a_middle_one() {
        let mut replay = Replay::new(1000);
        for episode in 0..4 {
            for t in 0..12 {
                replay.push(step(episode, t, 12));
            }
        }
        // How often each step of an episode is in a sampled segment of 4.
        let mut drawn = [0usize; 12];
        let (mut terminal, mut steps) = (0, 0);
        let mut rng = SmallRng::seed_from_u64(3);
        for _ in 0..20_000 {
            let batch = replay.sample(8, 4, &mut rng).unwrap();
            terminal += batch.terminal.iter().filter(|&&t| t).count();
            steps += batch.terminal.len();
            for s in 0..8 {
                let first = batch.actions[s * 4] as usize;
                assert!(first + 4 <= 12, "a segment from step {first} runs past its episode");
                drawn[first..first + 4].iter_mut().for_each(|n| *n += 1);
            }
        }
        let middle = drawn[3..8].iter().sum::<usize>() as f64 / 5.0;
        let share = |t: usize| drawn[t] as f64 / middle;
        // In 4 segments of the 12 drawn per episode for a middle step, 4 for the last (refused
        // at the end, it would be 1), 5, 6 and 7 for the three before it, 1, 2 and 3 for the
        // first three.
        for (t, expected) in [(11, 1.0), (10, 1.25), (9, 1.5), (8, 1.75), (0, 0.25), (1, 0.5), (2, 0.75)] {
            assert!(
                (share(t) - expected).abs() < 0.05,
                "step {t} drawn {:.3} times as often as a middle one",
                share(t)
            );
        }
        // Half the episodes end terminal: their last step is 4 of each 48 drawn from them.
        assert!(
            (terminal as f64 / steps as f64 - 1.0 / 24.0).abs() < 0.003,
            "{terminal} of {steps} drawn are terminal"
        );
    }

    #[test]
    fn a_share_of_the_segments_end_on_terminal_steps_while_replay_holds_any() {
        // Room for 40 transitions: of the 49 pushed, the first 9 go, episode 2's first 8 among
        // them.
        let mut replay = Replay::new(40);
        let mut rng = SmallRng::seed_from_u64(4);
        replay.push(step(1, 0, 1));
        let batch = replay.sample_with_terminals(4, 2, 1, &mut rng).unwrap();
        assert_eq!(batch.terminal, [false; 4], "no terminal step stored: all drawn alike");
        for episode in 2..6 {
            for t in 0..12 {
                replay.push(step(episode, t, 12));
            }
        }
        // Episodes 2 and 4 end terminal; episode 2 lost its first steps to the capacity but still
        // holds one segment of 4 ending on its terminal step.
        assert_eq!(replay.terminal_steps(), 2);
        let mut ends = [0usize; 6];
        for _ in 0..500 {
            let batch = replay.sample_with_terminals(8, 3, 4, &mut rng).unwrap();
            for s in 0..3 {
                assert!(batch.terminal[s * 4 + 3], "segment {s} does not end on a terminal step");
                ends[batch.states[s * 5 * 2] as usize] += 1;
            }
        }
        assert!(ends[2] > 600 && ends[4] > 600, "both terminal steps are drawn: {ends:?}");
        for _ in 0..8 {
            replay.push(step(7, 0, 1));
        }
        assert_eq!(replay.terminal_steps(), 1, "the dropped episode's terminal step is forgotten");
    }

    #[test]
    fn open_episodes_are_not_sampled_and_capacity_drops_the_oldest() {
        let mut replay = Replay::new(8);
        let mut rng = SmallRng::seed_from_u64(2);
        for t in 0..4 {
            replay.push(step(1, t, 5));
        }
        assert!(replay.sample(1, 1, &mut rng).is_none(), "an open episode was sampled");
        // Closed where it stops, an open episode becomes sampleable and keeps its last state.
        let mut closed = replay.clone();
        closed.close_open();
        let batch = closed.sample(1, 4, &mut rng).unwrap();
        assert_eq!(batch.states[8..], [1.0, 4.0]);
        replay.push(step(1, 4, 5));
        for t in 0..5 {
            replay.push(step(2, t, 5));
        }
        assert_eq!(replay.len(), 8);
        assert_eq!(replay.accepted(), 10);
        let first = replay.transitions().next().unwrap();
        assert_eq!((first.episode, first.observation[1]), (1, 2.0));
        // A segment longer than any episode never fits.
        assert!(replay.sample(1, 6, &mut rng).is_none());
    }
}
