//! The learner link off the machine (`peg cell --key`): a learner with the key is served as on
//! a plain link; a peer without the key, of another protocol version, or not encrypting is
//! refused and logged; a replayed or tampered message is refused and logged and the controller
//! holds; and neither side goes off the machine without a key.

use std::io::{Read, Write};
use std::net::{Shutdown, TcpListener, TcpStream};
use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::mpsc::{Receiver, channel};
use std::thread;
use std::time::Duration;

use offboard::expert::{ExpertConfig, ExpertGeometry, ScriptedExpert};
use offboard::policy::{EpisodeOutcome, EpisodeRequest, Policy};
use offboard::remote::{CellAddress, RemoteCell, serve};
use offboard::rig::{PolicyFactory, RigConfig, run_episodes};
use offboard::secure_link::LinkKey;
use protocol::link::OrientationRequest;

const TICKS: u32 = 80;

fn scratch(name: &str) -> PathBuf {
    let dir = Path::new(env!("CARGO_TARGET_TMPDIR")).join(format!("secure-link-{name}"));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

fn rig() -> RigConfig {
    let mut config = RigConfig::default();
    config.controller.episode_ticks = TICKS;
    config
}

/// A new key, and its bytes as its file holds them.
fn key(name: &str) -> (LinkKey, [u8; 32]) {
    let path = scratch(name).join("link.key");
    let key = LinkKey::generate(&path).unwrap();
    let text = std::fs::read_to_string(&path).unwrap();
    let mut bytes = [0u8; 32];
    for (i, b) in bytes.iter_mut().enumerate() {
        *b = u8::from_str_radix(&text.trim()[2 * i..2 * i + 2], 16).unwrap();
    }
    (key, bytes)
}

/// A keyed cell serving in a thread of its own (for the rest of the test process): its
/// address, and its log lines as they come.
fn keyed_cell(key: &LinkKey) -> (String, Receiver<String>) {
    let listener = TcpListener::bind("127.0.0.1:0").unwrap();
    let address = listener.local_addr().unwrap().to_string();
    let (tx, rx) = channel();
    let key = key.clone();
    thread::spawn(move || serve(&rig(), &listener, Some(&key), |line| drop(tx.send(line.to_string()))));
    (address, rx)
}

fn expert() -> ScriptedExpert {
    ScriptedExpert::new(ExpertGeometry::of_cell(&rig().cell), ExpertConfig::default())
}

fn request(seed: u32) -> EpisodeRequest {
    EpisodeRequest { episode: 1, seed, orientation: OrientationRequest::Random, stop_on_success: false, record: true }
}

fn remote(address: &str, key: Option<LinkKey>, reconnect_for: Duration) -> RemoteCell {
    RemoteCell::new(CellAddress::parse(address).unwrap(), &rig(), key, reconnect_for)
}

/// Log lines until one contains `what` (or the log goes quiet for 10 s).
fn wait_for(log: &Receiver<String>, what: &str) -> Vec<String> {
    let mut seen = Vec::new();
    while let Ok(line) = log.recv_timeout(Duration::from_secs(10)) {
        let found = line.contains(what);
        seen.push(line);
        if found {
            return seen;
        }
    }
    panic!("the cell never logged {what:?}: {seen:?}");
}

fn observations(outcome: &EpisodeOutcome) -> Vec<Vec<u8>> {
    outcome.steps.iter().map(|s| postcard::to_allocvec(&s.observation).unwrap()).collect()
}

#[test]
fn a_learner_with_the_key_sees_what_an_in_process_one_sees_and_others_are_refused_and_logged() {
    let (served, key_bytes) = key("served");
    let (address, log) = keyed_cell(&served);

    // A peer with another key: its handshake fails at once (no waiting for reconnection).
    let (other_key, _) = key("other");
    let mut wrong = remote(&address, Some(other_key), Duration::from_secs(60));
    let refused = wrong.run_episode(&mut expert(), &request(5)).unwrap_err();
    assert!(refused.to_string().contains("Noise handshake failed"), "{refused}");
    wait_for(&log, "refused: ");

    // A learner that does not encrypt at all.
    let mut plain = remote(&address, None, Duration::from_millis(300));
    assert!(plain.run_episode(&mut expert(), &request(5)).is_err());
    wait_for(&log, "refused: ");

    // A learner of another protocol version: another prologue, the right key.
    let mut stream = TcpStream::connect(&address).unwrap();
    let params = offboard::secure_link::NOISE_PARAMS.parse().unwrap();
    let mut other_version = snow::Builder::new(params)
        .psk(0, &key_bytes)
        .unwrap()
        .prologue(b"peg-cell learner link, protocol version 2")
        .unwrap()
        .build_initiator()
        .unwrap();
    let mut message = [0u8; 64];
    let n = other_version.write_message(&[], &mut message).unwrap();
    stream.write_all(&(n as u16).to_be_bytes()).unwrap();
    stream.write_all(&message[..n]).unwrap();
    wait_for(&log, "refused: ");
    assert_eq!(stream.read(&mut [0u8; 64]).unwrap_or(0), 0, "the cell answered a handshake of another version");

    // The learner with the key, served after all of them, bit for bit as in process.
    let mut keyed = remote(&address, Some(served), Duration::from_secs(10));
    let over_noise = keyed.run_episode(&mut expert(), &request(7)).unwrap();
    let mut local = Vec::new();
    let factory: PolicyFactory = Box::new(|| Box::new(expert()) as Box<dyn Policy + Send>);
    run_episodes(&rig(), factory, vec![request(7)], |o| local.push(observations(o)), |_, _| {}).unwrap();
    assert!(over_noise.steps.len() > TICKS as usize);
    assert_eq!(local, [observations(&over_noise)]);
    assert_eq!(over_noise.end.counters.actions_missed, 0);
}

/// Copies learner-to-cell messages (two-byte length, then the message), sending the
/// `replay`-th twice and flipping a bit in the `tamper`-th; the other way, bytes as they are.
fn meddling_proxy(cell: String, replay: usize, tamper: usize) -> String {
    let listener = TcpListener::bind("127.0.0.1:0").unwrap();
    let address = listener.local_addr().unwrap().to_string();
    thread::spawn(move || {
        let (mut learner, _) = listener.accept().unwrap();
        let mut to_cell = TcpStream::connect(cell).unwrap();
        let (mut from_cell, mut to_learner) = (to_cell.try_clone().unwrap(), learner.try_clone().unwrap());
        thread::spawn(move || {
            let _ = std::io::copy(&mut from_cell, &mut to_learner);
            let _ = to_learner.shutdown(Shutdown::Both);
        });
        for n in 0.. {
            let mut len = [0u8; 2];
            if learner.read_exact(&mut len).is_err() {
                break;
            }
            let mut message = vec![0u8; usize::from(u16::from_be_bytes(len))];
            learner.read_exact(&mut message).unwrap();
            if n == tamper {
                let middle = message.len() / 2;
                message[middle] ^= 0x10;
            }
            let copies = if n == replay { 2 } else { 1 };
            for _ in 0..copies {
                to_cell.write_all(&len).and_then(|()| to_cell.write_all(&message)).unwrap();
            }
        }
        let _ = to_cell.shutdown(Shutdown::Both);
    });
    address
}

#[test]
fn a_replayed_or_tampered_message_is_refused_and_logged_and_the_controller_holds_for_it() {
    let (key, _) = key("meddled");
    let (cell, log) = keyed_cell(&key);
    // Message 0 is the handshake, 1 the hello, 2 the episode start, then one action per tick.
    let proxy = meddling_proxy(cell, 30, 50);
    let mut learner = remote(&proxy, Some(key), Duration::from_secs(10));
    let outcome = learner.run_episode(&mut expert(), &request(9)).unwrap();
    let lines = wait_for(&log, "ended at tick");
    let refusals: Vec<&String> = lines.iter().filter(|l| l.contains("refused: not authentic")).collect();
    assert_eq!(refusals.len(), 2, "{lines:?}");
    // The replayed action had come once already; the tampered one never came: held.
    assert_eq!(outcome.end.counters.actions_missed, 1, "{:?}", outcome.end);
    assert_eq!(outcome.end.tag.tick, TICKS, "the episode ran on to its end");
}

#[test]
fn neither_side_goes_off_the_machine_without_a_key() {
    let peg = |args: &[&str]| Command::new(env!("CARGO_BIN_EXE_peg")).args(args).output().unwrap();
    let out = peg(&["cell", "--listen", "0.0.0.0:0"]);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success());
    assert!(stderr.contains("would leave this machine unencrypted") && stderr.contains("--key"), "{stderr}");
    // A learner refuses a cell elsewhere without trying it (192.0.2.0/24 is for documentation).
    let run = scratch("no-key-train").join("run");
    let out = peg(&["train", "--cells", "192.0.2.1:7000", "--episodes", "1", "--out", run.to_str().unwrap()]);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success());
    assert!(stderr.contains("cell 192.0.2.1:7000: the learner link would leave this machine unencrypted"), "{stderr}");
}

#[test]
fn keygen_writes_a_key_only_its_owner_reads_and_never_overwrites_one() {
    use std::os::unix::fs::PermissionsExt;
    let path = scratch("keygen").join("link.key");
    let peg = |args: &[&str]| Command::new(env!("CARGO_BIN_EXE_peg")).args(args).output().unwrap();
    assert!(peg(&["keygen", "--out", path.to_str().unwrap()]).status.success());
    let written = std::fs::read(&path).unwrap();
    assert_eq!(std::fs::metadata(&path).unwrap().permissions().mode() & 0o777, 0o600);
    LinkKey::read(&path).unwrap();
    let again = peg(&["keygen", "--out", path.to_str().unwrap()]);
    assert!(!again.status.success());
    assert!(String::from_utf8_lossy(&again.stderr).contains(path.to_str().unwrap()));
    assert_eq!(std::fs::read(&path).unwrap(), written, "the key was overwritten");
    // Two keys are not the same key.
    let other = scratch("keygen-2").join("link.key");
    assert!(peg(&["keygen", "--out", other.to_str().unwrap()]).status.success());
    assert_ne!(LinkKey::read(&other).unwrap(), LinkKey::read(&path).unwrap());
}
