//! `fleet/ray_cells.py` on a local Ray cluster with token authentication, inside a network
//! namespace of its own that has only loopback (so nothing here reaches past 127.0.0.1): two
//! cells as Ray actors, a short training run, and one worker killed with SIGKILL mid-run. Ray
//! restarts it, the run finishes, and every completed episode is in replay, whole.

use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use learner::replay_log::ReplayLog;

const TICKS: usize = 300;
const EPISODES: usize = 8;

fn scratch(name: &str) -> PathBuf {
    let dir = Path::new(env!("CARGO_TARGET_TMPDIR")).join(format!("ray-{name}"));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

/// Each episode's end tick, from a cell's log (`episode N ended at tick T: …`).
fn end_ticks(log: &Path) -> Vec<(u64, usize)> {
    let text = std::fs::read_to_string(log).unwrap_or_default();
    text.lines()
        .filter_map(|l| {
            let (_, rest) = l.split_once(": episode ")?;
            let (episode, rest) = rest.split_once(" ended at tick ")?;
            Some((episode.parse().ok()?, rest.split_once(':')?.0.parse().ok()?))
        })
        .collect()
}

fn metric_rows(run: &Path) -> usize {
    std::fs::read_to_string(run.join("metrics.csv")).map_or(0, |t| t.lines().count().saturating_sub(1))
}

#[test]
fn ray_restarts_a_killed_cell_and_the_run_loses_no_completed_episode() {
    let ray = Command::new("python3").args(["-c", "import ray"]).status().unwrap();
    assert!(ray.success(), "Ray is not installed for python3: run scripts/install-test-deps");
    let dir = scratch("fleet");
    let (run, logs, token) = (dir.join("run"), dir.join("logs"), dir.join("ray-token"));
    // Ray's token, written here so that the test does not touch ~/.ray.
    std::fs::write(&token, format!("{:032x}{:032x}\n", rand_u128(), rand_u128())).unwrap();
    let launcher = Path::new(env!("CARGO_MANIFEST_DIR")).join("../fleet/ray_cells.py");
    let script = format!(
        "ip link set lo up && exec python3 {launcher} --cells 2 --peg {peg} --log-dir {logs} --episode-ticks {TICKS} \
         -- --episodes {EPISODES} --min-replay 100000 --checkpoint-every 1 --reconnect-for 120 --out {run}",
        launcher = launcher.display(),
        peg = env!("CARGO_BIN_EXE_peg"),
        logs = logs.display(),
        run = run.display(),
    );
    let mut fleet = Command::new("unshare")
        .args(["--net", "sh", "-c", &script])
        .env("RAY_AUTH_MODE", "token")
        .env("RAY_AUTH_TOKEN_PATH", &token)
        .stdout(Stdio::piped())
        .spawn()
        .unwrap();
    // The launcher names each cell's Ray worker.
    let mut workers = Vec::new();
    let mut lines = BufReader::new(fleet.stdout.take().unwrap()).lines();
    while workers.len() < 2 {
        let line = lines.next().expect("the launcher stopped before naming its cells").unwrap();
        if let Some(pid) = line.split("ray worker pid ").nth(1).and_then(|r| r.split(',').next()) {
            workers.push(pid.parse::<i32>().unwrap());
        }
    }
    std::thread::spawn(move || lines.for_each(drop));
    // Two episodes in, kill cell 1's worker mid-episode.
    let started = Instant::now();
    while metric_rows(&run) < 2 {
        assert!(started.elapsed() < Duration::from_secs(300), "no training progress");
        std::thread::sleep(Duration::from_millis(100));
    }
    std::thread::sleep(Duration::from_millis(400));
    assert_eq!(kill_9(workers[1]), 0, "could not kill Ray worker {}", workers[1]);
    let status = fleet.wait().unwrap();
    assert!(status.success(), "the fleet's run failed: {status}");

    assert_eq!(metric_rows(&run), EPISODES);
    let restarted = std::fs::read_to_string(logs.join("cell-1.log")).unwrap();
    assert!(restarted.matches("connected").count() >= 2, "the learner never came back to cell 1:\n{restarted}");
    let transitions = ReplayLog::open(&run.join("replay.log")).unwrap().1.transitions;
    let of = |episode: u64| transitions.iter().filter(|t| t.episode == episode).count();
    let ended: Vec<(u64, usize)> = (0..2).flat_map(|i| end_ticks(&logs.join(format!("cell-{i}.log")))).collect();
    for &(episode, tick) in &ended {
        assert_eq!(of(episode), tick, "episode {episode} ended at tick {tick} on its cell");
    }
    // At most one episode, the one the kill cut, ended nowhere: it is kept as far as it went.
    // That is anything from nothing (killed between its start and its second observation) to
    // all of it (killed after the cell sent its last observation and before it sent, and
    // logged, the episode's end); what was kept does not end in a terminal state.
    let cut: Vec<u64> = (1..=EPISODES as u64).filter(|e| !ended.iter().any(|(d, _)| d == e)).collect();
    assert!(cut.len() <= 1, "episodes {cut:?} have no end");
    for episode in cut {
        assert!(of(episode) <= TICKS, "the cut episode {episode} has {} transitions", of(episode));
        if let Some(last) = transitions.iter().rfind(|t| t.episode == episode) {
            assert!(last.last && !last.terminal, "the cut episode {episode} ends, but not in a terminal state");
        }
    }
    std::fs::remove_dir_all(&dir).unwrap();
}

/// SIGKILL to `pid`, through the shell's kill.
fn kill_9(pid: i32) -> i32 {
    Command::new("sh").args(["-c", &format!("kill -KILL {pid}")]).status().unwrap().code().unwrap_or(-1)
}

/// 128 random bits from the kernel.
fn rand_u128() -> u128 {
    use std::io::Read;
    let mut bytes = [0u8; 16];
    std::fs::File::open("/dev/urandom").unwrap().read_exact(&mut bytes).unwrap();
    u128::from_le_bytes(bytes)
}
