//! Cells as services (`peg cell`): a remote cell gives the same observations, bit for bit, as an
//! in-process one; a training run on a cell that is killed mid-episode keeps that episode as
//! far as it went, loses no completed one, and goes on once the cell is back.

use std::io::{BufRead, BufReader};
use std::net::TcpListener;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::mpsc::{Receiver, channel};
use std::time::Duration;

use learner::replay_log::ReplayLog;
use offboard::expert::{ExpertConfig, ExpertGeometry, ScriptedExpert};
use offboard::policy::{EpisodeOutcome, EpisodeRequest, Policy};
use offboard::remote::{CellAddress, RemoteCell, serve_link};
use offboard::rig::{PolicyFactory, RigConfig, run_episodes};
use protocol::link::OrientationRequest;
use rt_controller::link::TcpControllerEnd;

fn request(episode: u32, seed: u32) -> EpisodeRequest {
    EpisodeRequest { episode, seed, orientation: OrientationRequest::Random, stop_on_success: false, record: true }
}

/// Every observation of an episode as its wire bytes, and its end.
fn observed(outcome: &EpisodeOutcome) -> (Vec<Vec<u8>>, String) {
    let bytes = outcome.steps.iter().map(|s| postcard::to_allocvec(&s.observation).unwrap()).collect();
    (bytes, format!("{:?}", outcome.end))
}

#[test]
fn a_remote_cell_gives_the_same_observations_bit_for_bit_as_an_in_process_one() {
    let mut config = RigConfig::default();
    config.controller.episode_ticks = 150;
    let requests = [request(1, 31), request(2, 32)];
    let geometry = ExpertGeometry::of_cell(&config.cell);
    let expert = move || ScriptedExpert::new(geometry, ExpertConfig::default());

    let mut local = Vec::new();
    let factory: PolicyFactory = Box::new(move || Box::new(expert()) as Box<dyn Policy + Send>);
    run_episodes(&config, factory, requests.to_vec(), |o| local.push(observed(o)), |_, _| {}).unwrap();

    // Both episodes on one connection: the second also shows a reset leaves nothing behind.
    let listener = TcpListener::bind("127.0.0.1:0").unwrap();
    let address = CellAddress::parse(&listener.local_addr().unwrap().to_string()).unwrap();
    let served = config.clone();
    let server = std::thread::spawn(move || {
        serve_link(&served, TcpControllerEnd::new(listener.accept().unwrap().0).unwrap(), |_| {})
    });
    let mut cell = RemoteCell::new(address, &config, None, Duration::from_secs(10));
    let mut policy = expert();
    let remote: Vec<_> = requests.iter().map(|r| observed(&cell.run_episode(&mut policy, r).unwrap())).collect();
    drop(cell);
    server.join().unwrap().unwrap();

    assert_eq!(local.len(), 2);
    for (episode, (l, r)) in local.iter().zip(&remote).enumerate() {
        assert!(l.0.len() > 150, "episode {episode}: {} observations", l.0.len());
        assert_eq!(l, r, "episode {episode}: the remote cell's observations differ");
    }
}

fn peg() -> Command {
    Command::new(env!("CARGO_BIN_EXE_peg"))
}

/// `peg cell` on `listen`: the process, the address it took, and its log lines as they come.
fn start_cell(listen: &str, ticks: &str) -> (Child, String, Receiver<String>) {
    let mut child = peg()
        .args(["cell", "--listen", listen, "--episode-ticks", ticks])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let mut first = String::new();
    BufReader::new(child.stdout.take().unwrap()).read_line(&mut first).unwrap();
    let address = first.trim().strip_prefix("listening on ").unwrap_or_else(|| panic!("{first:?}")).to_string();
    let (tx, rx) = channel();
    let stderr = BufReader::new(child.stderr.take().unwrap());
    std::thread::spawn(move || {
        for line in stderr.lines().map_while(Result::ok) {
            let _ = tx.send(line);
        }
    });
    (child, address, rx)
}

fn scratch(name: &str) -> PathBuf {
    let dir = Path::new(env!("CARGO_TARGET_TMPDIR")).join(format!("remote-{name}"));
    let _ = std::fs::remove_dir_all(&dir);
    dir
}

fn train(out: &Path, cells: &str, episodes: &str, ticks: &str, reconnect_for: &str) -> Command {
    let mut command = peg();
    command
        .args(["train", "--cells", cells, "--episodes", episodes, "--episode-ticks", ticks])
        .args(["--min-replay", "100000", "--checkpoint-every", "1", "--reconnect-for", reconnect_for, "--out"])
        .arg(out);
    command
}

/// The tick each episode ended at, from a cell's log.
fn end_ticks(log: &[String]) -> Vec<(u64, usize)> {
    log.iter()
        .filter_map(|l| {
            let (_, rest) = l.split_once(": episode ")?;
            let (episode, rest) = rest.split_once(" ended at tick ")?;
            let (tick, _) = rest.split_once(':')?;
            Some((episode.parse().ok()?, tick.parse().ok()?))
        })
        .collect()
}

#[test]
fn a_cell_killed_mid_episode_cuts_that_episode_loses_no_other_and_training_goes_on_when_it_is_back() {
    let (mut cell, address, log) = start_cell("127.0.0.1:0", "600");
    let out = scratch("killed");
    let training = train(&out, &address, "5", "600", "60").stderr(Stdio::piped()).spawn().unwrap();
    // Kill the cell part way through episode 3, and start it again at the same address.
    let mut first_log: Vec<String> = Vec::new();
    for line in log.iter() {
        let started = line.ends_with("episode 3 started");
        first_log.push(line);
        if started {
            break;
        }
    }
    assert!(first_log.last().is_some_and(|l| l.ends_with("episode 3 started")), "{first_log:?}");
    std::thread::sleep(Duration::from_millis(300));
    cell.kill().unwrap();
    cell.wait().unwrap();
    first_log.extend(log.iter());
    let (mut cell, again, second_log) = start_cell(&address, "600");
    assert_eq!(again, address);
    let finished = training.wait_with_output().unwrap();
    cell.kill().unwrap();
    cell.wait().unwrap();
    let stderr = String::from_utf8_lossy(&finished.stderr);
    assert!(finished.status.success(), "{stderr}");
    assert!(stderr.contains("episode 3 cut short"), "{stderr}");

    let rows = std::fs::read_to_string(out.join("metrics.csv")).unwrap();
    assert_eq!(rows.lines().count(), 1 + 5, "{rows}");
    let transitions = ReplayLog::open(&out.join("replay.log")).unwrap().1.transitions;
    let of = |episode: u64| transitions.iter().filter(|t| t.episode == episode).collect::<Vec<_>>();
    // Every completed episode, on either cell, is whole in replay: one transition per tick.
    let ended: Vec<(u64, usize)> =
        end_ticks(&first_log).into_iter().chain(end_ticks(&second_log.iter().collect::<Vec<_>>())).collect();
    assert_eq!(ended.iter().map(|e| e.0).collect::<Vec<_>>(), [1, 2, 4, 5], "{first_log:?}");
    for (episode, tick) in ended {
        assert_eq!(of(episode).len(), tick, "episode {episode} ended at tick {tick}");
    }
    let cut = of(3);
    assert!(!cut.is_empty() && cut.len() < 600, "episode 3 has {} transitions", cut.len());
    let last = cut.last().unwrap();
    assert!(last.last && !last.terminal, "a cut episode ends, but not in a terminal state");
    std::fs::remove_dir_all(&out).unwrap();
}

#[test]
fn a_cell_that_never_answers_stops_the_run_naming_it_once_its_wait_is_over() {
    // A port nobody listens on: bound, then let go.
    let address = TcpListener::bind("127.0.0.1:0").unwrap().local_addr().unwrap().to_string();
    let out = scratch("unreachable");
    let finished = train(&out, &address, "2", "50", "0.5").output().unwrap();
    let stderr = String::from_utf8_lossy(&finished.stderr);
    assert!(!finished.status.success());
    assert!(stderr.contains(&format!("cell {address} unreachable")), "{stderr}");
    assert!(!stderr.contains("panicked"), "{stderr}");
    let _ = std::fs::remove_dir_all(&out);
}

#[test]
fn a_learner_built_for_another_controller_configuration_is_refused_at_the_handshake() {
    let served = RigConfig::default();
    let listener = TcpListener::bind("127.0.0.1:0").unwrap();
    let address = CellAddress::parse(&listener.local_addr().unwrap().to_string()).unwrap();
    let server = std::thread::spawn(move || {
        serve_link(&served, TcpControllerEnd::new(listener.accept().unwrap().0).unwrap(), |_| {})
    });
    let mut other = RigConfig::default();
    other.controller.episode_ticks = 300;
    let mut cell = RemoteCell::new(address, &other, None, Duration::from_secs(10));
    let geometry = ExpertGeometry::of_cell(&other.cell);
    let mut expert = ScriptedExpert::new(geometry, ExpertConfig::default());
    let refused = cell.run_episode(&mut expert, &request(1, 1)).unwrap_err();
    assert!(
        matches!(refused, offboard::Error::Rejected(protocol::link::RejectReason::DigestMismatch { .. })),
        "{refused}"
    );
    assert!(refused.to_string().contains("configured for another learner"), "{refused}");
    drop(cell);
    server.join().unwrap().unwrap();
}
