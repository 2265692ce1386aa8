//! Peg flips seen in a recorded episode, classified as the paper reports them: by drop (the peg
//! was released and landed on another face) or by poke (it turned while pushed by the fingers,
//! never released from a grasp).
//!
//! The peg's face is read only while it rests: not grasped and still for [`SETTLE_TICKS`] ticks.
//! A flip is a resting face different from the previous resting face.

use serde::{Deserialize, Serialize};
use sim_target::truth::roll_face;

use crate::policy::Step;
use crate::pose::isometry;

/// Ticks the peg must stay still (not grasped) to count as resting.
pub const SETTLE_TICKS: usize = 5;
/// Movement per tick below which the peg is still, m.
const STILL: f64 = 5e-4;

/// How a flip came about.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum FlipKind {
    /// Released from a grasp, the peg landed on another face.
    Drop,
    /// The peg turned without being released: pushed by the fingers.
    Poke,
}

/// One flip.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct Flip {
    /// The tick at which the peg came to rest on its new face.
    pub tick: u32,
    /// Face up before (0–3, in quarter turns of roll).
    pub from: u8,
    /// Face up after.
    pub to: u8,
    /// Drop or poke.
    pub kind: FlipKind,
}

/// The flips of an episode's recorded steps.
pub fn flips(steps: &[Step]) -> Vec<Flip> {
    let mut out = Vec::new();
    let mut resting_face: Option<u8> = None;
    let mut still = 0usize;
    // Since the last resting face: was the peg grasped, and then let go?
    let (mut grasped, mut released) = (false, false);
    let mut previous: Option<&Step> = None;
    for step in steps {
        let obs = &step.observation.observation;
        if obs.grasp {
            grasped = true;
        } else if grasped {
            released = true;
        }
        let moved = previous.map_or(f64::INFINITY, |p| {
            let (a, b) = (p.observation.observation.peg_pose.position, obs.peg_pose.position);
            ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)).sqrt() as f64
        });
        still = if !obs.grasp && moved < STILL { still + 1 } else { 0 };
        previous = Some(step);
        if still < SETTLE_TICKS {
            continue;
        }
        let face = roll_face(&isometry(&obs.peg_pose));
        match resting_face {
            Some(from) if from != face => {
                let kind = if released { FlipKind::Drop } else { FlipKind::Poke };
                out.push(Flip { tick: step.observation.tag.tick, from, to: face, kind });
                resting_face = Some(face);
                (grasped, released) = (false, false);
            }
            Some(_) => (grasped, released) = (false, false),
            None => {
                resting_face = Some(face);
                (grasped, released) = (false, false);
            }
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use protocol::link::{Observation, ObservationMsg, Tag};

    /// A step with the peg at `x` along the floor, rolled by `quarter_turns`, grasped or not.
    fn step(tick: u32, x: f32, quarter_turns: f32, grasp: bool) -> Step {
        let half = quarter_turns * std::f32::consts::FRAC_PI_4;
        let mut observation = Observation::default();
        observation.peg_pose.position = [x, 0.0, 0.01];
        // Roll about the peg's long axis (x): [w, x, y, z].
        observation.peg_pose.orientation = [half.cos(), half.sin(), 0.0, 0.0];
        observation.grasp = grasp;
        Step {
            observation: ObservationMsg { tag: Tag { episode: 1, tick }, observation },
            action: None,
            rewards: [0.0; 7],
        }
    }

    fn rest(steps: &mut Vec<Step>, x: f32, turns: f32) {
        for _ in 0..SETTLE_TICKS + 2 {
            steps.push(step(steps.len() as u32, x, turns, false));
        }
    }

    #[test]
    fn a_release_that_lands_on_another_face_is_a_drop() {
        let mut steps = Vec::new();
        rest(&mut steps, 0.0, 0.0);
        // Grasped, carried, released: lands a quarter turn further.
        for i in 0..10 {
            steps.push(step(steps.len() as u32, 0.01 * i as f32, 0.0, true));
        }
        steps.push(step(steps.len() as u32, 0.2, 0.5, false));
        rest(&mut steps, 0.2, 1.0);
        let found = flips(&steps);
        assert_eq!(found.len(), 1, "{found:?}");
        assert_eq!((found[0].from, found[0].to, found[0].kind), (0, 1, FlipKind::Drop));
    }

    #[test]
    fn turning_without_a_release_is_a_poke_and_resting_in_place_is_no_flip() {
        let mut steps = Vec::new();
        rest(&mut steps, 0.0, 0.0);
        // Pushed: moves and turns without ever being grasped.
        for i in 0..6 {
            steps.push(step(steps.len() as u32, 0.01 * i as f32, i as f32 / 6.0, false));
        }
        rest(&mut steps, 0.06, 1.0);
        // Grasped and put back down on the same face: no flip.
        for _ in 0..5 {
            steps.push(step(steps.len() as u32, 0.1, 1.0, true));
        }
        rest(&mut steps, 0.1, 1.0);
        let found = flips(&steps);
        assert_eq!(found.len(), 1, "{found:?}");
        assert_eq!(found[0].kind, FlipKind::Poke);
    }
}
