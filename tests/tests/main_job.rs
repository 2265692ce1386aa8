//! The main job end to end: controller, cell and scripted expert wired as `peg run` wires them.

use std::sync::{Arc, Mutex};
use std::time::Duration;

use offboard::expert::{ExpertConfig, ExpertGeometry, ScriptedExpert};
use offboard::policy::{EpisodeOutcome, EpisodeRequest, Policy};
use offboard::rig::{LinkKind, RigConfig, run_episodes};
use protocol::link::{ControllerMsg, EndReason, LearnerMsg, ObservationMsg, OrientationRequest};
use rt_controller::link::{InProcess, LinkEnd, in_process};
use rt_controller::rt_heap::{self, RtAllocator};
use rt_controller::runner::TickReport;

#[global_allocator]
static ALLOCATOR: RtAllocator = RtAllocator;

fn request(seed: u32, orientation: OrientationRequest, record: bool) -> EpisodeRequest {
    EpisodeRequest { episode: 1, seed, orientation, stop_on_success: true, record }
}

fn expert(config: &RigConfig, expert: ExpertConfig) -> offboard::rig::PolicyFactory {
    let geometry = ExpertGeometry::of_cell(&config.cell);
    Box::new(move || Box::new(ScriptedExpert::new(geometry, expert)) as Box<dyn Policy + Send>)
}

/// Runs one episode and returns its outcome and every tick report.
fn run_one(
    config: &RigConfig,
    policy: offboard::rig::PolicyFactory,
    request: EpisodeRequest,
) -> (EpisodeOutcome, Vec<TickReport>) {
    let outcome = Arc::new(Mutex::new(None));
    let sink = outcome.clone();
    let mut reports = Vec::new();
    run_episodes(
        config,
        policy,
        vec![request],
        move |o| *sink.lock().unwrap() = Some(o.clone()),
        |_, r| reports.push(*r),
    )
    .unwrap();
    let outcome = outcome.lock().unwrap().take().expect("the episode finished");
    (outcome, reports)
}

#[test]
fn scripted_expert_inserts_a_right_peg_and_allocates_nothing_in_the_control_path() {
    let config = RigConfig::default();
    let (outcome, reports) =
        run_one(&config, expert(&config, ExpertConfig::default()), request(11, OrientationRequest::Right, false));
    assert!(outcome.success.succeeded(), "{:?}", outcome.end);
    assert_eq!(outcome.reorientations, 0);
    assert_eq!(outcome.end.reason, EndReason::Stopped);
    // The whole episode through the real runner: the control path never reached the system
    // allocator (the cell and the learner did, which is fine).
    assert!(rt_heap::stats().installed);
    let last = reports.last().unwrap();
    assert!(last.stats.ticks > 100);
    assert_eq!(last.stats.control_path_allocations, 0);
}

#[test]
fn scripted_expert_reorients_a_wrong_peg_then_inserts() {
    let config = RigConfig::default();
    let (outcome, _) =
        run_one(&config, expert(&config, ExpertConfig::default()), request(12, OrientationRequest::Wrong, false));
    assert!(outcome.success.succeeded(), "{:?}", outcome.end);
    assert!(outcome.reorientations >= 1);
    let first = outcome.first.unwrap().observation.peg_pose;
    assert_eq!(
        sim_target::truth::tip_orientation(&offboard::pose::isometry(&first)),
        sim_target::TipOrientation::Wrong
    );
}

#[test]
fn pushing_a_wrong_peg_stops_the_episode_in_the_tick_the_wrench_limit_is_crossed() {
    let config = RigConfig::default();
    let pusher = ExpertConfig { reorient: false, blocked_force: f64::INFINITY, ..ExpertConfig::default() };
    let req = EpisodeRequest { record: true, ..request(13, OrientationRequest::Wrong, true) };
    let (outcome, reports) = run_one(&config, expert(&config, pusher), req);
    assert_eq!(outcome.end.reason, EndReason::WrenchLimit);
    let limit = config.controller.safety.force_limit as f32;
    let over = |obs: &ObservationMsg| obs.observation.wrist_force.iter().any(|f| f.abs() > limit);
    let steps = &outcome.steps;
    let last = steps.last().unwrap();
    assert_eq!(last.observation.tag.tick, outcome.end.tag.tick, "the episode ended at the last observed tick");
    assert!(over(&last.observation), "the last observation is over the limit");
    assert!(steps[..steps.len() - 1].iter().all(|s| !over(&s.observation)), "the limit was crossed earlier");
    // The arm stops: the ending tick commands zero velocity, hold.
    let end_tick = reports.iter().find(|r| r.output.end.is_some()).unwrap();
    assert_eq!(end_tick.output.joint_velocity, [0.0; 7]);
    assert_eq!(end_tick.output.mode, protocol::can::CommandMode::Hold);
}

#[test]
fn recorded_episodes_replay_bit_for_bit_and_same_seeds_repeat() {
    let config = RigConfig { link: LinkKind::Tcp, ..RigConfig::default() };
    let (a, _) =
        run_one(&config, expert(&config, ExpertConfig::default()), request(15, OrientationRequest::Random, true));
    let (b, _) = run_one(
        &RigConfig::default(),
        expert(&config, ExpertConfig::default()),
        request(15, OrientationRequest::Random, true),
    );
    // Two runs with the same seed (over TCP and in process): bit-identical observations.
    let bits =
        |o: &EpisodeOutcome| o.steps.iter().map(|s| postcard::to_stdvec(&s.observation).unwrap()).collect::<Vec<_>>();
    assert_eq!(bits(&a), bits(&b));
    assert_eq!(a.end, b.end);
    let dir = std::path::Path::new(env!("CARGO_TARGET_TMPDIR")).join("recordings");
    let file = offboard::recording::save(&dir, &config, &a).unwrap();
    let report = offboard::recording::replay(&file).unwrap();
    assert!(report.contains("bit for bit"), "{report}");
    // A tampered recording is caught.
    let text = std::fs::read_to_string(&file).unwrap();
    let mut lines: Vec<String> = text.lines().map(str::to_owned).collect();
    let mid = lines.len() / 2;
    let mut step: serde_json::Value = serde_json::from_str(&lines[mid]).unwrap();
    step["action"]["linear_velocity"][0] = serde_json::json!(0.04);
    lines[mid] = step.to_string();
    let bad = dir.join("tampered.jsonl");
    std::fs::write(&bad, lines.join("\n") + "\n").unwrap();
    assert!(offboard::recording::replay(&bad).is_err());
}

/// The controller's end of an in-process link on which every message it waited for is
/// followed by one that is still in flight: the next poll without waiting finds nothing.
struct InFlightAfterWait {
    link: InProcess<ControllerMsg, LearnerMsg>,
    in_flight: bool,
}

impl LinkEnd<ControllerMsg, LearnerMsg> for InFlightAfterWait {
    fn send(&mut self, msg: &ControllerMsg) -> Result<(), rt_controller::Error> {
        self.link.send(msg)
    }

    fn try_recv(&mut self) -> Result<Option<LearnerMsg>, rt_controller::Error> {
        if std::mem::take(&mut self.in_flight) { Ok(None) } else { self.link.try_recv() }
    }

    fn recv_timeout(&mut self, timeout: Duration) -> Result<Option<LearnerMsg>, rt_controller::Error> {
        let msg = self.link.recv_timeout(timeout)?;
        self.in_flight = msg.is_some();
        Ok(msg)
    }
}

#[test]
fn a_success_ends_the_lockstep_episode_in_its_tick_however_late_the_learners_messages_arrive() {
    let config = RigConfig::default();
    let req = request(11, OrientationRequest::Right, true);
    let (prompt, _) = run_one(&config, expert(&config, ExpertConfig::default()), req);
    assert!(prompt.success.succeeded(), "{:?}", prompt.end);

    let (controller_end, learner_end) = in_process(64);
    let (geometry, digest) = (offboard::rewards::TaskGeometry::of_cell(&config.cell), config.controller.digest());
    let policy = expert(&config, ExpertConfig::default());
    let learner = std::thread::spawn(move || {
        let timeout = Duration::from_secs(30);
        let mut session = offboard::policy::LearnerSession::connect(learner_end, geometry, digest, timeout).unwrap();
        session.run_episode(policy().as_mut(), &req).unwrap()
    });
    let link = InFlightAfterWait { link: controller_end, in_flight: false };
    offboard::rig::LockstepRig::new(&config, link).unwrap().serve(|_, _| {}).unwrap();
    let late = learner.join().unwrap();
    // The stop reached the controller with the success tick's action, not a tick later.
    assert_eq!(late.end, prompt.end);
    assert_eq!(late.steps.len(), prompt.steps.len());
    assert_eq!(late.end.tag.tick, prompt.success.succeeded_at.unwrap());
}
