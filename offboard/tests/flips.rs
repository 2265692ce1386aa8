//! Flip classification on recorded scripted episodes whose flips are known: the expert reorients
//! a wrong peg only by dropping it on the basket's slope, and never touches a right one before
//! grasping it.

use std::sync::{Arc, Mutex};

use offboard::expert::{ExpertConfig, ExpertGeometry, ScriptedExpert};
use offboard::flips::{FlipKind, flips};
use offboard::policy::{EpisodeOutcome, EpisodeRequest, Policy};
use offboard::rig::{RigConfig, run_episodes};
use protocol::link::OrientationRequest;

fn scripted(seeds: &[u32], orientation: OrientationRequest) -> Vec<EpisodeOutcome> {
    let config = RigConfig::default();
    let geometry = ExpertGeometry::of_cell(&config.cell);
    let factory: offboard::rig::PolicyFactory =
        Box::new(move || Box::new(ScriptedExpert::new(geometry, ExpertConfig::default())) as Box<dyn Policy + Send>);
    let requests = seeds
        .iter()
        .enumerate()
        .map(|(i, &seed)| EpisodeRequest {
            episode: i as u32 + 1,
            seed,
            orientation,
            stop_on_success: true,
            record: true,
        })
        .collect();
    let outcomes = Arc::new(Mutex::new(Vec::new()));
    let sink = outcomes.clone();
    run_episodes(&config, factory, requests, move |o| sink.lock().unwrap().push(o.clone()), |_, _| {}).unwrap();
    Arc::try_unwrap(outcomes).unwrap().into_inner().unwrap()
}

#[test]
fn the_experts_reorientations_are_drops_and_a_right_peg_is_never_flipped() {
    for outcome in scripted(&[1, 2, 3], OrientationRequest::Wrong) {
        assert!(outcome.success.succeeded(), "seed {}: {:?}", outcome.request.seed, outcome.end);
        let found = flips(&outcome.steps);
        let drops = found.iter().filter(|f| f.kind == FlipKind::Drop).count();
        assert!(drops >= 1, "seed {}: a wrong peg was inserted without a flip: {found:?}", outcome.request.seed);
        assert!(found.iter().all(|f| f.kind == FlipKind::Drop), "seed {}: {found:?}", outcome.request.seed);
        assert!(
            drops as u32 <= outcome.reorientations,
            "more drops than the expert's {} release(s)",
            outcome.reorientations
        );
    }
    for outcome in scripted(&[1, 2], OrientationRequest::Right) {
        assert!(outcome.success.succeeded());
        assert_eq!(flips(&outcome.steps), [], "seed {}", outcome.request.seed);
    }
}
