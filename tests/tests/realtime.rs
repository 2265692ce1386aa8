//! A silent policy in real time: the controller holds, then its watchdog ends the episode. Alone
//! in its test binary, so no other test competes for the two cores while deadlines are live.

use std::sync::{Arc, Mutex};

use offboard::policy::{EpisodeRequest, Policy};
use offboard::rig::{Clock, RigConfig, run_episodes};
use protocol::link::{Action, EndReason, EpisodeStart, ObservationMsg, OrientationRequest};

/// Never answers.
struct Silent;

impl Policy for Silent {
    fn begin_episode(&mut self, _start: &EpisodeStart) {}
    fn act(&mut self, _obs: &ObservationMsg) -> Option<Action> {
        None
    }
}

#[test]
fn a_silent_policy_is_held_then_stopped_by_the_watchdog_in_real_time() {
    let config = RigConfig { clock: Clock::Realtime, ..RigConfig::default() };
    let k = config.controller.safety.watchdog_ticks;
    let request = EpisodeRequest {
        episode: 1,
        seed: 14,
        orientation: OrientationRequest::Random,
        stop_on_success: true,
        record: false,
    };
    let outcome = Arc::new(Mutex::new(None));
    let sink = outcome.clone();
    let silent = Box::new(|| Box::new(Silent) as Box<dyn Policy + Send>);
    run_episodes(&config, silent, vec![request], move |o| *sink.lock().unwrap() = Some(o.clone()), |_, _| {}).unwrap();
    let outcome = outcome.lock().unwrap().take().expect("the episode finished");
    assert_eq!(outcome.end.reason, EndReason::Watchdog);
    assert_eq!(outcome.end.counters.actions_missed, k, "every tick until the watchdog held");
    assert_eq!(outcome.end.tag.tick, k - 1);
}
