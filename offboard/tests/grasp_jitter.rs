//! A steady arm is not required to grasp: the scripted expert with a sub-millimetre-per-second
//! sideways jitter on its commands still grasps, lifts and inserts, without tripping the 15 N
//! wrench limit. (With the floor's and socket's contacts at 600 Hz, a ±0.5 mm/s jitter, 25 µm
//! a tick, made the wrist read over 15 N as the fingers closed on the peg in 10 of 10 episodes.)

use offboard::expert::{ExpertConfig, ExpertGeometry, ScriptedExpert};
use offboard::policy::{EpisodeRequest, Policy};
use offboard::rig::{PolicyFactory, RigConfig, run_episodes};
use protocol::link::{Action, EndReason, EpisodeStart, ObservationMsg, OrientationRequest};

/// The expert, its x velocity moved by ±`size` m/s on alternate ticks.
struct Jittery {
    expert: ScriptedExpert,
    size: f32,
}

impl Policy for Jittery {
    fn begin_episode(&mut self, start: &EpisodeStart) {
        self.expert.begin_episode(start);
    }

    fn act(&mut self, obs: &ObservationMsg) -> Option<Action> {
        let mut action = self.expert.act(obs)?;
        action.linear_velocity[0] += if obs.tag.tick.is_multiple_of(2) { self.size } else { -self.size };
        Some(action)
    }
}

#[test]
fn a_sub_millimetre_jitter_does_not_trip_the_wrench_limit_while_grasping() {
    let rig = RigConfig::default();
    let geometry = ExpertGeometry::of_cell(&rig.cell);
    let factory: PolicyFactory = Box::new(move || {
        Box::new(Jittery { expert: ScriptedExpert::new(geometry, ExpertConfig::default()), size: 0.0005 })
            as Box<dyn Policy + Send>
    });
    let requests: Vec<EpisodeRequest> = (0..5)
        .map(|i| EpisodeRequest {
            episode: i + 1,
            seed: 5000 + i,
            orientation: OrientationRequest::Right,
            stop_on_success: true,
            record: false,
        })
        .collect();
    let mut ends = Vec::new();
    run_episodes(&rig, factory, requests, |o| ends.push((o.request.seed, o.end, o.success.succeeded())), |_, _| {})
        .unwrap();
    assert_eq!(ends.len(), 5);
    for (seed, end, inserted) in ends {
        assert_ne!(end.reason, EndReason::WrenchLimit, "seed {seed}: stopped at tick {}", end.tag.tick);
        assert!(inserted, "seed {seed}: {end:?}");
    }
}
