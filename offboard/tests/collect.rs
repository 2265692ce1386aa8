//! `peg collect`'s episodes: the noisy expert's transitions in the replay-log format, each with
//! the Gaussian log-density of its action, so that a learned policy's traces through them are
//! not cut.

use learner::replay_log::ReplayLog;
use learner::retrace::trace_coefficient;
use learner::{ActMode, Agent, LearnerConfig};
use offboard::checkpoint::CELL_DIMS;
use offboard::collect::{CollectConfig, collect};
use offboard::rig::RigConfig;
use protocol::link::OrientationRequest;

fn config(out: std::path::PathBuf, noise: f32) -> CollectConfig {
    let mut rig = RigConfig::default();
    rig.controller.episode_ticks = 200;
    CollectConfig { rig, episodes: 2, seed: 3, orientation: OrientationRequest::Right, noise, out }
}

#[test]
fn collected_episodes_carry_their_behaviours_density_and_nothing_is_overwritten() {
    let out = std::path::Path::new(env!("CARGO_TARGET_TMPDIR")).join("collect");
    let _ = std::fs::remove_dir_all(&out);
    let noise = 0.05f32;
    let mut seen = 0;
    let summary = collect(&config(out.clone(), noise), |_| seen += 1).unwrap();
    assert_eq!((summary.episodes, seen), (2, 2));
    assert!(out.join("summary.json").exists() && out.join("episodes.jsonl").exists());

    let (_, recovered) = ReplayLog::open(&out.join("replay.log")).unwrap();
    let transitions = recovered.transitions;
    // Every tick but the last of each episode is a transition (a noisy expert may end one early
    // at the wrench limit).
    let episodes = std::fs::read_to_string(out.join("episodes.jsonl")).unwrap();
    let ends: Vec<usize> = episodes
        .lines()
        .map(|l| serde_json::from_str::<serde_json::Value>(l).unwrap()["end_tick"].as_u64().unwrap() as usize)
        .collect();
    for (i, end) in ends.iter().enumerate() {
        let own: Vec<_> = transitions.iter().filter(|t| t.episode == i as u64 + 1).collect();
        assert!(
            own.len() + 1 >= *end && own.len() <= end + 1,
            "episode {}: {} transitions: {episodes}",
            i + 1,
            own.len()
        );
        assert!(own.windows(2).all(|w| w[0].next_observation == w[1].observation), "episode {} does not chain", i + 1);
        assert!(own.last().is_some_and(|t| t.last) && own.iter().filter(|t| t.last).count() == 1);
    }
    // Each log-density is a 5-D Gaussian's of standard deviation 0.05: at most its peak, and
    // at its peak only where the noise drew nothing.
    let peak = 5.0 * (-(noise.ln()) - 0.918_938_5);
    assert!(transitions.iter().all(|t| t.log_behaviour.is_finite() && t.log_behaviour <= peak + 1e-3));
    let mean = transitions.iter().map(|t| t.log_behaviour).sum::<f32>() / transitions.len() as f32;
    // E[log N(a; m, S)] = peak − 5/2.
    assert!((mean - (peak - 2.5)).abs() < 0.3, "mean log-density {mean}, expected about {}", peak - 2.5);

    // A fresh agent's traces through the expert's steps are not cut.
    let mut agent = Agent::<learner::backend::Train>::new(LearnerConfig::sacx(7), CELL_DIMS, 1).unwrap();
    let t = &transitions[10];
    let log_pi = agent.snapshot().unwrap().log_prob(&t.observation, 6, &t.action).unwrap();
    let c = trace_coefficient(f64::from(log_pi), f64::from(t.log_behaviour), 1.0);
    assert!(c > 0.0, "log π {log_pi}, log μ {}", t.log_behaviour);
    let _ = agent.act(&t.observation, 0, ActMode::Mean).unwrap();

    // A second collection into the same directory is refused, and the first one is intact.
    let again = collect(&config(out.clone(), noise), |_| {}).unwrap_err().to_string();
    assert!(again.contains("replay.log"), "{again}");
    assert_eq!(ReplayLog::open(&out.join("replay.log")).unwrap().1.transitions.len(), transitions.len());
    std::fs::remove_dir_all(&out).unwrap();
}

#[test]
fn an_episode_the_wrench_limit_stopped_ends_in_a_terminal_state_and_others_do_not() {
    let out = std::path::Path::new(env!("CARGO_TARGET_TMPDIR")).join("collect-terminal");
    let _ = std::fs::remove_dir_all(&out);
    // At this much noise the expert's fingers soon strike the peg or the floor hard enough.
    let mut config = config(out.clone(), 0.3);
    config.rig.controller.episode_ticks = 600;
    config.episodes = 3;
    collect(&config, |_| {}).unwrap();
    let transitions = ReplayLog::open(&out.join("replay.log")).unwrap().1.transitions;
    let episodes = std::fs::read_to_string(out.join("episodes.jsonl")).unwrap();
    let mut stopped = 0;
    for (i, line) in episodes.lines().enumerate() {
        let record: serde_json::Value = serde_json::from_str(line).unwrap();
        let wrench_stop = record["end_reason"] == "wrench_limit";
        stopped += usize::from(wrench_stop);
        let last = transitions.iter().rfind(|t| t.episode == i as u64 + 1).expect("the episode's transitions");
        assert!(last.last);
        assert_eq!(last.terminal, wrench_stop, "episode {}: {line}", i + 1);
        assert!(transitions.iter().filter(|t| t.episode == i as u64 + 1 && !t.last).all(|t| !t.terminal));
    }
    assert!(stopped > 0, "no episode met the wrench limit: {episodes}");
    std::fs::remove_dir_all(&out).unwrap();
}

#[test]
fn a_noise_that_is_not_positive_is_refused() {
    for noise in [0.0, -0.1, f32::NAN] {
        let out = std::path::Path::new(env!("CARGO_TARGET_TMPDIR")).join(format!("collect-bad-{noise}"));
        let message = collect(&config(out.clone(), noise), |_| {}).unwrap_err().to_string();
        assert!(message.contains("noise"), "{message}");
        let _ = std::fs::remove_dir_all(&out);
    }
}
