//! `peg train`, `peg eval`, `peg export` and `peg values` end to end on the real cell: both algorithms, and a run killed with
//! SIGKILL that `--resume` continues from its last checkpoint with all of its replay, and a replay
//! log that stays within twice the replay capacity.

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::{Duration, Instant};

use learner::replay_log::ReplayLog;
use offboard::checkpoint;

fn scratch(name: &str) -> PathBuf {
    let dir = Path::new(env!("CARGO_TARGET_TMPDIR")).join(format!("train-{name}"));
    let _ = std::fs::remove_dir_all(&dir);
    dir
}

fn peg(args: &[&str], out: &Path) -> Command {
    let mut command = Command::new(env!("CARGO_BIN_EXE_peg"));
    command.arg("train").args(args).arg("--out").arg(out);
    command
}

/// `peg eval` of one episode with the tip wrong, of `checkpoint` (or a policy file), into `out`.
fn eval_one(checkpoint: &Path, out: &Path) -> std::process::ExitStatus {
    Command::new(env!("CARGO_BIN_EXE_peg"))
        .args(["eval", "--episodes", "1", "--orientation", "wrong", "--checkpoint"])
        .arg(checkpoint)
        .arg("--out")
        .arg(out)
        .status()
        .unwrap()
}

fn metric_rows(out: &Path) -> Vec<String> {
    std::fs::read_to_string(out.join("metrics.csv")).unwrap().lines().skip(1).map(str::to_string).collect()
}

fn logged(out: &Path) -> usize {
    ReplayLog::open(&out.join("replay.log")).unwrap().1.transitions.len()
}

#[test]
fn both_algorithms_train_end_to_end_on_the_cell() {
    for algo in ["sacx-rhpo", "mpo"] {
        let out = scratch(algo);
        let status = peg(
            &[
                "--algo",
                algo,
                "--episodes",
                "2",
                "--actors",
                "1",
                "--min-replay",
                "300",
                "--updates-per-step",
                "0.002",
                "--update-metrics-every",
                "1",
            ],
            &out,
        )
        .status()
        .unwrap();
        assert!(status.success(), "{algo}: {status}");
        let rows = metric_rows(&out);
        assert_eq!(rows.len(), 2, "{algo}: {rows:?}");
        assert!(rows[0].starts_with("1,0,") && rows[1].starts_with("2,0,"));
        // Every transition replay held is in the log, each episode's at most one per tick (an
        // untrained policy may end one early at the wrench limit).
        let transitions = ReplayLog::open(&out.join("replay.log")).unwrap().1.transitions;
        let held: usize = rows[1].rsplit(',').next().unwrap().parse().unwrap();
        assert_eq!(transitions.len(), held, "{algo}: the log and replay disagree");
        for episode in [1, 2] {
            let n = transitions.iter().filter(|t| t.episode == episode).count();
            assert!((1..=600).contains(&n), "{algo}: episode {episode} has {n} transitions");
        }
        let agent = checkpoint::load(&out.join("agent.ckpt")).unwrap();
        assert!(agent.updates() >= 1, "{algo}: no learner update ran");
        assert_eq!(agent.config().tasks, if algo == "mpo" { 1 } else { 7 });
        // Every update's metrics are in updates.csv, one row each, as wide as its header.
        let updates = std::fs::read_to_string(out.join("updates.csv")).unwrap();
        let lines: Vec<&str> = updates.lines().collect();
        assert_eq!(lines.len() as u64, 1 + agent.updates(), "{algo}: {updates}");
        let width = lines[0].split(',').count();
        assert!(lines.iter().all(|l| l.split(',').count() == width), "{algo}: ragged updates.csv");
        assert!(lines[0].contains(if algo == "mpo" { "temperature_shaped" } else { "kl_categorical_insert" }));
        assert!(out.join("updates.png").exists(), "{algo}: peg train drew no updates.png");

        // `peg eval` runs the trained policy's mean and reports as `peg run` does, with flips.
        let eval_out = out.join("eval");
        let status = eval_one(&out.join("agent.ckpt"), &eval_out);
        assert!(status.success(), "{algo} eval: {status}");
        let summary: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(eval_out.join("summary.json")).unwrap()).unwrap();
        assert_eq!(summary["episodes"], 1, "{summary}");
        let flips: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(eval_out.join("flips.json")).unwrap()).unwrap();
        assert_eq!(flips["episodes"].as_array().unwrap().len(), 1);
        assert!(flips["drops"].is_u64() && flips["pokes"].is_u64());

        // The policy exported alone is smaller and evaluates exactly as the checkpoint does.
        let policy = out.join("policy.pol");
        let status = Command::new(env!("CARGO_BIN_EXE_peg"))
            .args(["export", "--checkpoint"])
            .arg(out.join("agent.ckpt"))
            .arg("--out")
            .arg(&policy)
            .status()
            .unwrap();
        assert!(status.success(), "{algo} export: {status}");
        let size = |p: &Path| std::fs::metadata(p).unwrap().len();
        assert!(size(&policy) * 4 < size(&out.join("agent.ckpt")), "{algo}: the policy file is not smaller");
        let from_policy = out.join("eval-policy");
        let status = eval_one(&policy, &from_policy);
        assert!(status.success(), "{algo} eval of the policy file: {status}");
        let episodes = |dir: &Path| std::fs::read_to_string(dir.join("episodes.jsonl")).unwrap();
        assert_eq!(episodes(&from_policy), episodes(&eval_out), "{algo}: the policy file acts differently");

        // `peg values` gives every logged transition the critic's values, beside its rewards.
        let values = out.join("values.csv");
        let peg_values = |skip: usize| {
            Command::new(env!("CARGO_BIN_EXE_peg"))
                .args(["values", "--skip", &skip.to_string(), "--checkpoint"])
                .arg(out.join("agent.ckpt"))
                .arg("--replay")
                .arg(out.join("replay.log"))
                .arg("--out")
                .arg(&values)
                .output()
                .unwrap()
        };
        let output = peg_values(0);
        assert!(output.status.success(), "{algo} values: {}", String::from_utf8_lossy(&output.stderr));
        let printed = String::from_utf8_lossy(&output.stdout);
        assert!(printed.starts_with(&format!("{} transitions;", transitions.len())), "{algo}: {printed}");
        let csv = std::fs::read_to_string(&values).unwrap();
        let rows: Vec<Vec<&str>> = csv.lines().skip(1).map(|l| l.split(',').collect()).collect();
        assert_eq!(rows.len(), transitions.len(), "{algo}: one row per transition");
        let tasks = agent.config().tasks;
        for (row, t) in rows.iter().zip(&transitions) {
            assert_eq!(row.len(), 5 + 2 * tasks, "{algo}: {row:?}");
            assert_eq!(row[1], t.episode.to_string());
            assert_eq!(t.last, row[3] == "1", "{algo}: an episode's last step has 1 step left: {row:?}");
            let rewards: Vec<f32> = row[5 + tasks..].iter().map(|v| v.parse().unwrap()).collect();
            assert!(rewards.iter().zip(&t.rewards).all(|(a, b)| (a - b).abs() < 1e-4), "{algo}: {row:?}");
        }
        let first = &transitions[0];
        let q = agent.q_values(&first.observation, &first.action).unwrap();
        let written: Vec<f32> = rows[0][5..5 + tasks].iter().map(|v| v.parse().unwrap()).collect();
        assert!(q.iter().zip(&written).all(|(a, b)| (a - b).abs() < 1e-3), "{algo}: {q:?} written as {written:?}");
        let skip_all = peg_values(transitions.len());
        let stderr = String::from_utf8_lossy(&skip_all.stderr);
        assert!(!skip_all.status.success() && stderr.contains("leaves none of its"), "{algo}: {stderr}");
        std::fs::remove_dir_all(&out).unwrap();
    }
}

#[test]
fn a_killed_run_resumes_from_its_last_checkpoint_with_all_of_its_replay() {
    let out = scratch("killed");
    #[rustfmt::skip]
    let args = [
        "--episodes", "8", "--episode-ticks", "100", "--checkpoint-every", "2", "--min-replay", "150",
        "--updates-per-step", "0.05", "--batch-segments", "4",
    ];
    // Started with the replayed actions in the E-step; resumed without the flag, it keeps them.
    let mut child = peg(&[&args[..], &["--e-step-taken-action"]].concat(), &out).spawn().unwrap();
    // Kill it once a checkpoint exists and the next episode is under way.
    let started = Instant::now();
    loop {
        let rows = if out.join("metrics.csv").exists() { metric_rows(&out).len() } else { 0 };
        if rows >= 3 {
            break;
        }
        assert!(started.elapsed() < Duration::from_secs(240), "the run made no progress");
        assert!(child.try_wait().unwrap().is_none(), "the run ended before it could be killed");
        std::thread::sleep(Duration::from_millis(20));
    }
    child.kill().unwrap(); // SIGKILL
    child.wait().unwrap();
    let before_kill = logged(&out);
    let state: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("state.json")).unwrap()).unwrap();
    let checkpointed = state["episodes_done"].as_u64().unwrap();
    assert!(checkpointed >= 2 && checkpointed.is_multiple_of(2), "checkpoint at {checkpointed} episodes");
    assert!(before_kill >= 2 * 100, "{before_kill} transitions logged before the kill");

    let status = peg(&[&args[..], &["--resume"]].concat(), &out).status().unwrap();
    assert!(status.success(), "{status}");
    let rows = metric_rows(&out);
    let episodes: Vec<&str> = rows.iter().map(|r| r.split(',').next().unwrap()).collect();
    assert_eq!(episodes, ["1", "2", "3", "4", "5", "6", "7", "8"], "one row per episode");
    // Everything logged before the kill is still in replay (a torn record aside), and the rerun
    // episodes were added.
    let rerun = 8 - checkpointed as usize;
    assert_eq!(logged(&out), before_kill + rerun * 100);
    // The ratio held: actors waited for the learner, which kept within one episode (the last
    // one's updates are not waited for) of 0.05 updates per step.
    let agent = checkpoint::load(&out.join("agent.ckpt")).unwrap();
    let state: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("state.json")).unwrap()).unwrap();
    let steps = state["env_steps"].as_u64().unwrap() as f64;
    let (updates, owed) = (agent.updates() as f64, 0.05 * (steps - 150.0));
    assert!(updates >= owed - 5.0 && updates <= 0.05 * steps + 1.0, "{updates} updates for {steps} steps");
    assert!(agent.config().e_step_taken_action, "the resumed run dropped --e-step-taken-action");
    std::fs::remove_dir_all(&out).unwrap();
}

#[test]
fn expert_episodes_seed_the_replay_and_a_fresh_run_reloads_other_runs_replays() {
    let first = scratch("seeded");
    let short = ["--episodes", "1", "--episode-ticks", "80", "--min-replay", "100000"];
    let status = peg(&[&short[..], &["--seed-expert-episodes", "2"]].concat(), &first).status().unwrap();
    assert!(status.success(), "{status}");
    let seeded = ReplayLog::open(&first.join("replay.log")).unwrap().1.transitions;
    // Two noisy expert episodes (numbered from the top), each action with its Gaussian
    // log-density (at most the peak of a 5-D Gaussian of the default 0.02), then the agent's own.
    let expert: Vec<_> = seeded.iter().filter(|t| t.episode >= u64::from(u32::MAX - 1)).collect();
    let own = seeded.len() - expert.len();
    assert_eq!(expert.iter().filter(|t| t.last).count(), 2);
    let peak = 5.0 * (-(0.02f32.ln()) - 0.918_938_5);
    assert!(expert.iter().all(|t| t.log_behaviour.is_finite() && t.log_behaviour <= peak + 1e-3));
    assert_eq!(own, 80, "the agent's episode");

    let second = scratch("reloaded");
    let status = peg(&[&short[..], &["--reload-replay", first.to_str().unwrap()]].concat(), &second).status().unwrap();
    assert!(status.success(), "{status}");
    let reloaded = ReplayLog::open(&second.join("replay.log")).unwrap().1.transitions;
    assert_eq!(reloaded.len(), seeded.len() + own);
    assert_eq!(reloaded[..seeded.len()], seeded[..], "the reloaded transitions are the first run's");

    // Two data sets, read in the order given, then the third run's own episode.
    let third = scratch("reloaded-twice");
    let both = ["--reload-replay", first.to_str().unwrap(), "--reload-replay", second.to_str().unwrap()];
    let status = peg(&[&short[..], &both].concat(), &third).status().unwrap();
    assert!(status.success(), "{status}");
    let twice = ReplayLog::open(&third.join("replay.log")).unwrap().1.transitions;
    assert_eq!(twice.len(), seeded.len() + reloaded.len() + own);
    assert_eq!(twice[..seeded.len()], seeded[..], "the first data set comes first");
    assert_eq!(twice[seeded.len()..][..reloaded.len()], reloaded[..], "then the second");

    // MPO reloads the same data scored with the shaped reward: the mean of the seven.
    let shaped = scratch("reloaded-mpo");
    let status = peg(&[&short[..], &["--algo", "mpo", "--reload-replay", first.to_str().unwrap()]].concat(), &shaped)
        .status()
        .unwrap();
    assert!(status.success(), "{status}");
    let scored = ReplayLog::open(&shaped.join("replay.log")).unwrap().1.transitions;
    assert_eq!(scored.len(), seeded.len() + own);
    for (mpo, sacx) in scored.iter().zip(&seeded) {
        let mean = sacx.rewards.iter().sum::<f32>() / 7.0;
        assert!(
            mpo.rewards.len() == 1 && (mpo.rewards[0] - mean).abs() < 1e-6,
            "{:?} from {:?}",
            mpo.rewards,
            sacx.rewards
        );
        assert_eq!((&mpo.observation, &mpo.action, mpo.terminal), (&sacx.observation, &sacx.action, sacx.terminal));
    }

    // A data set that cannot be read stops the run before any of the others goes in.
    let fourth = scratch("reloaded-bad");
    let missing = first.join("no-such-run");
    let with_bad = ["--reload-replay", first.to_str().unwrap(), "--reload-replay", missing.to_str().unwrap()];
    let output = peg(&[&short[..], &with_bad].concat(), &fourth).output().unwrap();
    assert!(!output.status.success());
    assert!(String::from_utf8_lossy(&output.stderr).contains("no-such-run"), "{output:?}");
    let log = fourth.join("replay.log");
    assert!(!log.exists() || ReplayLog::read(&log).unwrap().transitions.is_empty(), "the first data set went in");
    for dir in [first, second, third, fourth, shaped] {
        let _ = std::fs::remove_dir_all(dir);
    }
}

#[test]
fn the_replay_log_stays_within_twice_the_replay_capacity_and_holds_what_replay_held() {
    // No updates, so the two runs act alike: the first with a replay of 100 transitions, the
    // second with the default, the same episodes.
    let short = ["--episodes", "10", "--episode-ticks", "50", "--min-replay", "100000"];
    let (bounded, unbounded) = (scratch("bounded"), scratch("unbounded"));
    let status = peg(&[&short[..], &["--replay-capacity", "100"]].concat(), &bounded).status().unwrap();
    assert!(status.success(), "{status}");
    let status = peg(&short, &unbounded).status().unwrap();
    assert!(status.success(), "{status}");
    let everything = ReplayLog::read(&unbounded.join("replay.log")).unwrap().transitions;
    assert!(everything.len() > 200, "only {} transitions: nothing to compact", everything.len());
    let kept = ReplayLog::read(&bounded.join("replay.log")).unwrap().transitions;
    assert!(kept.len() <= 200, "the log holds {} transitions for a replay of 100", kept.len());
    // What the bounded run's replay held is the newest 100, and its log gives them back.
    let (replay, _) =
        learner::replay_log::LoggedReplay::open(&bounded.join("replay.log"), 100, checkpoint::CELL_DIMS, 7).unwrap();
    let held: Vec<_> = replay.replay().held().collect();
    assert_eq!(held[..], everything[everything.len() - 100..]);
    let last_row = metric_rows(&bounded).pop().unwrap();
    assert_eq!(last_row.rsplit(',').next(), Some("100"), "replay's size in metrics.csv: {last_row}");
    let status = peg(&["--replay-capacity", "0"], &scratch("zero")).status().unwrap();
    assert!(!status.success(), "a replay of 0 transitions was accepted");
    for dir in [bounded, unbounded] {
        std::fs::remove_dir_all(dir).unwrap();
    }
}

#[test]
fn a_terminal_share_outside_zero_to_one_is_refused_before_anything_runs() {
    for share in ["1.5", "-0.1", "NaN"] {
        let out = scratch(&format!("share-{share}"));
        let output = peg(&["--episodes", "1", &format!("--terminal-share={share}")], &out).output().unwrap();
        let stderr = String::from_utf8_lossy(&output.stderr);
        assert!(
            !output.status.success() && stderr.contains("the terminal share must lie in [0, 1]"),
            "{share}: {stderr}"
        );
        assert!(!out.exists(), "{share}: the run directory was made");
    }
}

#[test]
fn a_segment_length_of_zero_or_longer_than_an_episode_is_refused_before_anything_runs() {
    for length in ["0", "601"] {
        let out = scratch(&format!("segment-{length}"));
        let output = peg(&["--episodes", "1", "--segment-length", length], &out).output().unwrap();
        let stderr = String::from_utf8_lossy(&output.stderr);
        assert!(
            !output.status.success()
                && stderr
                    .contains(&format!("a replay segment must be 1 to 600 steps (an episode's ticks), not {length}")),
            "{length}: {stderr}"
        );
        assert!(!out.exists(), "{length}: the run directory was made");
    }
}
