//! Remote cells against in-process ones, and what the network costs per tick.
//!
//! ```sh
//! cargo bench -p offboard --bench link -- [EPISODES]   # default 6 per actor
//! ```
//!
//! 1. Round trip of one tick's messages (an observation out, an action back) over each
//!    transport: the in-process channel, TCP on loopback, and TCP with Noise; medians of
//!    batches. Noise's cost per message is half the difference to plain TCP.
//! 2. Environment ticks per second, all actors together, for the scripted expert: 1 and 2
//!    in-process actors (threads, each with its own cell), and 1 and 2 remote cells (`peg cell`
//!    processes on loopback, plain and with Noise), each driven by an actor thread here.

mod common;

use std::io::{BufRead, BufReader};
use std::net::{TcpListener, TcpStream};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use offboard::expert::{ExpertConfig, ExpertGeometry, ScriptedExpert};
use offboard::policy::{EpisodeRequest, Policy};
use offboard::remote::{CellAddress, RemoteCell};
use offboard::rig::{PolicyFactory, RigConfig, run_episodes};
use offboard::secure_link::{LinkKey, NoiseControllerEnd, NoiseLearnerEnd};
use protocol::link::{
    Action, ActionMsg, ControllerMsg, LearnerMsg, Observation, ObservationMsg, OrientationRequest, Tag,
};
use rt_controller::link::{LinkEnd, TcpControllerEnd, TcpLearnerEnd, in_process};

use common::median;

const ROUND_TRIPS: usize = 2000;
const BATCHES: usize = 7;
const ROUNDS: usize = 3;

/// Median microseconds per round trip: the controller end sends an observation, the learner
/// end answers with an action.
fn round_trip<C, L>(mut controller: C, mut learner: L) -> f64
where
    C: LinkEnd<ControllerMsg, LearnerMsg>,
    L: LinkEnd<LearnerMsg, ControllerMsg> + Send + 'static,
{
    let answering = std::thread::spawn(move || {
        while let Ok(Some(ControllerMsg::Observation(o))) = learner.recv_timeout(Duration::from_secs(5)) {
            let action = LearnerMsg::Action(ActionMsg { tag: o.tag, action: Action::default() });
            if learner.send(&action).is_err() {
                break;
            }
        }
    });
    let mut batches = Vec::new();
    for batch in 0..BATCHES {
        let start = Instant::now();
        for tick in 0..ROUND_TRIPS {
            let tag = Tag { episode: batch as u32, tick: tick as u32 };
            let observation = ObservationMsg { tag, observation: Observation::default() };
            controller.send(&ControllerMsg::Observation(observation)).unwrap();
            match controller.recv_timeout(Duration::from_secs(5)).unwrap() {
                Some(LearnerMsg::Action(a)) if a.tag == tag => {}
                other => panic!("expected the action for {tag:?}, got {other:?}"),
            }
        }
        batches.push(start.elapsed().as_secs_f64() * 1e6 / ROUND_TRIPS as f64);
    }
    drop(controller);
    answering.join().unwrap();
    median(batches)
}

fn tcp_pair() -> (TcpStream, TcpStream) {
    let listener = TcpListener::bind("127.0.0.1:0").unwrap();
    let learner = TcpStream::connect(listener.local_addr().unwrap()).unwrap();
    (listener.accept().unwrap().0, learner)
}

/// A `peg cell` process on loopback, and its address.
fn start_cell(key: Option<&std::path::Path>) -> (Child, String) {
    let mut command = Command::new(env!("CARGO_BIN_EXE_peg"));
    command.args(["cell", "--listen", "127.0.0.1:0"]);
    if let Some(key) = key {
        command.arg("--key").arg(key);
    }
    let mut child = command.stdout(Stdio::piped()).stderr(Stdio::null()).spawn().unwrap();
    let mut first = String::new();
    BufReader::new(child.stdout.take().unwrap()).read_line(&mut first).unwrap();
    let address = first.trim().strip_prefix("listening on ").unwrap().to_string();
    (child, address)
}

fn requests(actor: u32, episodes: u32) -> Vec<EpisodeRequest> {
    (0..episodes)
        .map(|i| EpisodeRequest {
            episode: i + 1,
            seed: 90_000 + actor * 1000 + i,
            orientation: OrientationRequest::Random,
            stop_on_success: false,
            record: false,
        })
        .collect()
}

fn expert(rig: &RigConfig) -> ScriptedExpert {
    ScriptedExpert::new(ExpertGeometry::of_cell(&rig.cell), ExpertConfig::default())
}

/// Ticks per second of `actors` threads, each running `episodes` on a cell: in-process when
/// `cells` is empty, else on `cells[actor]` over the network (with `key`, through Noise).
fn ticks_per_second(actors: usize, episodes: u32, cells: &[String], key: Option<&LinkKey>) -> f64 {
    let rig = RigConfig::default();
    let start = Instant::now();
    let ticks: u64 = std::thread::scope(|scope| {
        let handles: Vec<_> = (0..actors)
            .map(|actor| {
                let rig = rig.clone();
                let cell = cells.get(actor).cloned();
                scope.spawn(move || -> u64 {
                    let mut ticks = 0;
                    let requests = requests(actor as u32, episodes);
                    match cell {
                        None => {
                            let policy = expert(&rig);
                            let factory: PolicyFactory = Box::new(move || Box::new(policy) as Box<dyn Policy + Send>);
                            run_episodes(&rig, factory, requests, |o| ticks += u64::from(o.end.tag.tick), |_, _| {})
                                .unwrap();
                        }
                        Some(address) => {
                            let address = CellAddress::parse(&address).unwrap();
                            let mut remote = RemoteCell::new(address, &rig, key.cloned(), Duration::from_secs(10));
                            let mut policy = expert(&rig);
                            for request in &requests {
                                ticks += u64::from(remote.run_episode(&mut policy, request).unwrap().end.tag.tick);
                            }
                        }
                    }
                    ticks
                })
            })
            .collect();
        handles.into_iter().map(|h| h.join().unwrap()).sum()
    });
    ticks as f64 / start.elapsed().as_secs_f64()
}

fn main() {
    let episodes: u32 = match std::env::args().skip(1).find(|a| !a.starts_with("--")).map(|a| a.parse()) {
        None => 6,
        Some(Ok(n)) if n > 0 => n,
        Some(_) => {
            eprintln!("link: EPISODES must be a whole number ≥ 1");
            std::process::exit(2);
        }
    };
    println!(
        "round trip of one tick's messages (observation out, action back), median of {BATCHES} × {ROUND_TRIPS}, \
         then over {ROUNDS} interleaved rounds:"
    );
    let key_path = std::env::temp_dir().join(format!("peg-link-bench-{}.key", std::process::id()));
    let _ = std::fs::remove_file(&key_path);
    let key = LinkKey::generate(&key_path).unwrap();
    let (mut inproc, mut tcp, mut noise) = (Vec::new(), Vec::new(), Vec::new());
    for _ in 0..ROUNDS {
        let (controller, learner) = in_process(64);
        inproc.push(round_trip(controller, learner));
        let (c, l) = tcp_pair();
        tcp.push(round_trip(TcpControllerEnd::new(c).unwrap(), TcpLearnerEnd::new(l).unwrap()));
        let (c, l) = tcp_pair();
        let responder_key = key.clone();
        let responder = std::thread::spawn(move || NoiseControllerEnd::respond(c, &responder_key).unwrap());
        let learner = NoiseLearnerEnd::initiate(l, &key).unwrap();
        noise.push(round_trip(responder.join().unwrap(), learner));
    }
    let (inproc, tcp, noise) = (median(inproc), median(tcp), median(noise));
    println!("  in-process channel   {inproc:8.1} µs");
    println!("  TCP, loopback        {tcp:8.1} µs");
    println!("  TCP + Noise          {noise:8.1} µs   ({:.1} µs per message for Noise)", (noise - tcp) / 2.0);
    let deadlines = rt_controller::ControllerConfig::default().deadlines;
    println!(
        "  (the budget, unchanged: the observation goes out at most {:.0} ms after SYNC, the action is due {:.0} ms \
         after it)",
        deadlines.state_window * 1e3,
        deadlines.action_deadline * 1e3
    );

    println!(
        "\nenvironment ticks per second, scripted expert, {episodes} full episodes per actor, all actors together:"
    );
    for actors in [1, 2] {
        let local = ticks_per_second(actors, episodes, &[], None);
        let plain: Vec<(Child, String)> = (0..actors).map(|_| start_cell(None)).collect();
        let addresses: Vec<String> = plain.iter().map(|(_, a)| a.clone()).collect();
        let remote = ticks_per_second(actors, episodes, &addresses, None);
        let keyed: Vec<(Child, String)> = (0..actors).map(|_| start_cell(Some(&key_path))).collect();
        let addresses: Vec<String> = keyed.iter().map(|(_, a)| a.clone()).collect();
        let encrypted = ticks_per_second(actors, episodes, &addresses, Some(&key));
        for (mut child, _) in plain.into_iter().chain(keyed) {
            let _ = child.kill();
            let _ = child.wait();
        }
        println!(
            "  {actors} actor(s): in-process {local:7.0}, remote cells {remote:7.0} ({:.2}×), remote + Noise {encrypted:7.0} ({:.2}×)",
            remote / local,
            encrypted / local
        );
    }
    let _ = std::fs::remove_file(&key_path);
}
