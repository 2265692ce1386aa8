//! The HIL suite (`hil-suite`): every case starts the robot side, `hil-controller` and one or
//! more `hil-policy` processes on the wall clock, then checks what the controller did against
//! the reaction the controller's safety chain promises. Each case prints one line,
//! `HIL-CASE <name> PASS|FAIL <detail>`, and the suite ends with `HIL-SUMMARY <passed>/<total>`.
//!
//! Faults between bus and controller start [`FAULT_TICK`] ticks into the episode, while the arm
//! moves, so "hold within one tick" means something.

use std::io::{BufRead, BufReader, Read};
use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::process::{Child, ChildStdout, Command, Stdio};
use std::time::{Duration, Instant};

use protocol::can::{Frame, Node};
use rt_controller::ControllerConfig;

use crate::Error;
use crate::candump::{LogLine, read_log};
use crate::faults::FaultPlan;
use crate::processes::{ControllerSummary, LearnerFaults, PolicyReport, TickRecord};

/// The episode tick at which bus faults start.
pub const FAULT_TICK: u64 = 30;
/// State frames every tick carries: position and torque of 7 joints, the gripper, force and
/// torque of the wrist, position and orientation of the peg.
pub const STATE_FRAMES_PER_TICK: usize = 2 * protocol::can::JointIndex::COUNT + 1 + 2 + 2;
/// The state window (ms after the tick's deadline) when the robot sits behind the bridge. Under
/// software emulation the guest's wake-up alone is up to ~9 ms late, so the default 10 ms left
/// ticks without their answers now and then, and three in a row are a stale-node stop.
pub const BRIDGED_STATE_WINDOW_MS: u64 = 25;
/// The action deadline (ms after the tick's deadline) when the robot sits behind the bridge.
/// Under software emulation the whole guest now and then stalls for 20–30 ms; with the default
/// 40 ms, a stall after a late action ran the tick past the 50 ms period (a missed deadline,
/// seen once in about a dozen suites). 30 ms leaves the tick 20 ms; the policy's answers come by
/// about 20 ms (p99), and one that comes later holds that tick, as a late action should.
pub const BRIDGED_ACTION_DEADLINE_MS: u64 = 30;
/// Bit rate the bus load is quoted against (the Sawyer's CAN runs at 1 Mbit/s).
pub const BIT_RATE: f64 = 1e6;

/// Where the robot's nodes are.
#[derive(Debug, Clone)]
pub enum Topology {
    /// `hil-robot` on the same SocketCAN interface.
    Native {
        /// The interface.
        iface: String,
    },
    /// The robot runs elsewhere (the VM runner's host); `hil-bridge` puts it on the interface.
    Bridged {
        /// The interface.
        iface: String,
        /// The robot's CAN-over-UDP address.
        robot: SocketAddr,
    },
    /// No CAN at all: controller and `hil-robot` speak CAN over UDP directly (a dry run of the
    /// suite on machines without CAN; not a HIL result).
    Udp,
}

/// How the suite runs.
#[derive(Debug, Clone)]
pub struct SuiteOptions {
    /// Where the robot is.
    pub topology: Topology,
    /// Directory of the HIL binaries.
    pub bin_dir: PathBuf,
    /// Per-case logs go here.
    pub out: PathBuf,
    /// Run only the cases whose name contains this.
    pub only: Option<String>,
    /// Under software emulation (the VM runner's TCG guest, `HIL_EMULATED` set): the guest is no
    /// real-time platform, so missed deadlines are reported but not held against the controller,
    /// and a case that failed by a stale-node stop just after a stall of the controller's loop
    /// runs once more, its verdict the second run's (both are printed).
    pub emulated: bool,
    /// A controller configuration file for every `hil-controller` of the suite, whose
    /// thresholds the checks then hold it to (none: the defaults).
    pub config: Option<PathBuf>,
}

impl SuiteOptions {
    /// The configuration the suite's controllers run with.
    fn controller(&self) -> Result<ControllerConfig, Error> {
        Ok(ControllerConfig::from_file_or_default(self.config.as_deref())?)
    }
}

/// One case's verdict.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct CaseResult {
    /// The case.
    pub name: String,
    /// Whether its reaction was the one asked for.
    pub passed: bool,
    /// Figures, or what went wrong.
    pub detail: String,
}

/// One learner process of a case.
#[derive(Debug, Clone, Copy)]
struct Learner {
    episodes: u32,
    seed: u32,
    faults: LearnerFaults,
}

impl Learner {
    const fn scripted(episodes: u32, seed: u32) -> Self {
        Self {
            episodes,
            seed,
            faults: LearnerFaults { late_from: None, late_every: 1, late_by: Duration::ZERO, die_at: None },
        }
    }

    /// One episode whose every `every`-th action from [`LATE_FROM`] on comes 60 ms late.
    const fn late(every: u32) -> Self {
        let mut learner = Self::scripted(1, 1000);
        learner.faults.late_from = Some(LATE_FROM);
        learner.faults.late_every = every;
        learner.faults.late_by = Duration::from_millis(60);
        learner
    }

    /// One episode whose learner dies at [`LATE_FROM`].
    const fn dying() -> Self {
        let mut learner = Self::scripted(1, 1000);
        learner.faults.die_at = Some(LATE_FROM);
        learner
    }
}

/// What a case ran and recorded.
struct CaseRun {
    emulated: bool,
    /// The controller's configuration in this run.
    config: ControllerConfig,
    learners: Vec<Vec<PolicyReport>>,
    ticks: Vec<TickRecord>,
    summary: ControllerSummary,
    controller_log: Vec<LogLine>,
    robot_log: Vec<LogLine>,
}

type Check = fn(&CaseRun) -> Result<String, String>;

struct Case {
    name: &'static str,
    faults: FaultPlan,
    learners: Vec<Learner>,
    check: Check,
}

const NO_FAULTS: FaultPlan = FaultPlan {
    drop: 0.0,
    delay_ticks: 0,
    corrupt: 0.0,
    reorder: 0.0,
    duplicate: 0.0,
    silent: None,
    flood_per_tick: 0,
};

const LATE_FROM: u32 = 30;

/// The cases, in the order they run.
fn cases() -> Vec<Case> {
    vec![
        Case {
            name: "drop-all",
            faults: FaultPlan { drop: 1.0, ..NO_FAULTS },
            learners: vec![Learner::scripted(1, 1000)],
            check: check_stale_stop,
        },
        Case {
            name: "drop-some",
            faults: FaultPlan { drop: 0.02, ..NO_FAULTS },
            learners: vec![Learner::scripted(1, 1000)],
            check: check_lossy,
        },
        Case {
            name: "delay",
            faults: FaultPlan { delay_ticks: 1, ..NO_FAULTS },
            learners: vec![Learner::scripted(1, 1000)],
            check: check_stale_stop,
        },
        Case {
            name: "corrupt",
            faults: FaultPlan { corrupt: 0.05, ..NO_FAULTS },
            learners: vec![Learner::scripted(1, 1000)],
            check: check_corrupt,
        },
        Case {
            name: "reorder",
            faults: FaultPlan { reorder: 1.0, ..NO_FAULTS },
            learners: vec![Learner::scripted(1, 1000)],
            check: check_harmless,
        },
        Case {
            name: "duplicate",
            faults: FaultPlan { duplicate: 1.0, ..NO_FAULTS },
            learners: vec![Learner::scripted(1, 1000)],
            check: check_harmless,
        },
        Case {
            name: "silent-gripper",
            faults: FaultPlan { silent: Some(Node::Gripper), ..NO_FAULTS },
            learners: vec![Learner::scripted(1, 1000)],
            check: check_silent_gripper,
        },
        Case {
            name: "flood",
            faults: FaultPlan { flood_per_tick: 200, ..NO_FAULTS },
            learners: vec![Learner::scripted(1, 1000)],
            check: check_flood,
        },
        Case { name: "late-actions", faults: NO_FAULTS, learners: vec![Learner::late(1)], check: check_watchdog },
        Case { name: "some-late-actions", faults: NO_FAULTS, learners: vec![Learner::late(3)], check: check_some_late },
        Case {
            name: "learner-dies",
            faults: NO_FAULTS,
            learners: vec![Learner::dying(), Learner::scripted(1, 1001)],
            check: check_learner_dies,
        },
        // Last: under software emulation the first runs of the binaries are slowed by qemu
        // translating their code, which would count against the deadlines measured here.
        Case { name: "episodes", faults: NO_FAULTS, learners: vec![Learner::scripted(3, 1000)], check: check_episodes },
    ]
}

/// Runs the suite, printing each verdict as it comes. A plain episode runs first, unjudged:
/// under software emulation the first runs of the binaries are slowed by qemu translating their
/// code, which says nothing about the controller.
pub fn run(options: &SuiteOptions) -> Vec<CaseResult> {
    let warm_up = Case {
        name: "warm-up",
        faults: NO_FAULTS,
        learners: vec![Learner::scripted(1, 999)],
        check: |_| Ok(String::new()),
    };
    match run_case(options, &warm_up, warm_up.name) {
        Ok(run) => println!("HIL-WARMUP {:?}; {}", run.learners.first(), timing(&run)),
        Err(e) => println!("HIL-WARMUP failed: {e}"),
    }
    let mut results = Vec::new();
    for case in cases() {
        if options.only.as_deref().is_some_and(|o| !case.name.contains(o)) {
            continue;
        }
        let mut verdict = judge(options, &case, case.name);
        if options.emulated
            && !verdict.passed
            && let Some(stall) = verdict.stall.take()
        {
            println!("HIL-RETRY {} {}", case.name, verdict.detail);
            let second = judge(options, &case, &format!("{}-again", case.name));
            verdict = Verdict {
                detail: format!(
                    "{} (second run; the first ended after a stall of the emulated machine: {stall})",
                    second.detail
                ),
                ..second
            };
        }
        let result = CaseResult { name: case.name.into(), passed: verdict.passed, detail: verdict.detail };
        println!("HIL-CASE {} {} {}", result.name, if result.passed { "PASS" } else { "FAIL" }, result.detail);
        results.push(result);
    }
    let passed = results.iter().filter(|r| r.passed).count();
    println!("HIL-SUMMARY {passed}/{}", results.len());
    results
}

/// One run of a case, judged.
struct Verdict {
    passed: bool,
    /// Figures, or what went wrong.
    detail: String,
    /// Where a failed run ended in a stale-node stop just after a stall of the controller's loop:
    /// that stall ([`stall_before_stale_stop`]).
    stall: Option<String>,
}

/// Runs `case` with its logs under `dir_name` and judges it.
fn judge(options: &SuiteOptions, case: &Case, dir_name: &str) -> Verdict {
    match run_case(options, case, dir_name) {
        Ok(run) => match (case.check)(&run) {
            Ok(detail) => Verdict { passed: true, detail, stall: None },
            Err(detail) => Verdict {
                passed: false,
                detail: format!("{detail}; {}", timing(&run)),
                stall: stall_before_stale_stop(&run.ticks, &run.config),
            },
        },
        Err(e) => Verdict { passed: false, detail: format!("did not run: {e}"), stall: None },
    }
}

/// Under software emulation the whole guest stalls now and then (20–70 ms seen on CI's
/// machines), and on a slow draw the bus round trips through the bridge and the host can stay
/// late for the ticks after it: three ticks without a node's frames are then a stale-node stop,
/// the controller's right answer to a bus it lost, but no verdict on the fault under test. This
/// finds that shape: the first stale-node stop of the run and the
/// [`stale_ticks`](rt_controller::config::SafetyConfig::stale_ticks) + 1 ticks before it, with
/// no state frame lost to the injected faults in them, and one of them whose work ran past the
/// period. It says which tick stalled, and how long.
fn stall_before_stale_stop(ticks: &[TickRecord], config: &ControllerConfig) -> Option<String> {
    let stop = ticks.iter().position(|t| t.end.as_deref().is_some_and(|e| e.starts_with("fault:stalenode")))?;
    let first = stop.saturating_sub(config.safety.stale_ticks as usize + 1);
    let lost_before = first.checked_sub(1).map_or(0, |i| ticks[i].faults.state_frames_lost);
    if ticks[stop].faults.state_frames_lost > lost_before {
        return None;
    }
    let period_us = config.tick_period * 1e6;
    let stalled = ticks[first..=stop].iter().find(|t| f64::from(t.done_late_us) > period_us)?;
    Some(format!(
        "bus tick {}'s work ended {:.1} ms after its deadline, {} tick(s) before the stop",
        stalled.bus_tick,
        f64::from(stalled.done_late_us) * 1e-3,
        ticks[stop].bus_tick.saturating_sub(stalled.bus_tick)
    ))
}

/// Ticks of the controller's log a failed case's detail ends with.
const LAST_TICKS: usize = 8;

/// What a failed case's detail adds so that a stall of the controller can be told from the
/// fault under test (the guest's logs stay in the guest): the loop's timing, and its last ticks
/// as `bus tick: wake-up lateness, work done, state frames delivered, hold` (times after the
/// tick's deadline).
fn timing(run: &CaseRun) -> String {
    let s = &run.summary;
    let last: Vec<String> = run.ticks[run.ticks.len().saturating_sub(LAST_TICKS)..]
        .iter()
        .map(|t| {
            let hold = t.hold.as_deref().unwrap_or("acted");
            format!(
                "{}: +{:.1} ms, done +{:.1} ms, {} frames, {hold}",
                t.bus_tick,
                f64::from(t.woke_late_us) * 1e-3,
                f64::from(t.done_late_us) * 1e-3,
                t.state_frames_delivered
            )
        })
        .collect();
    format!(
        "{} overruns in {} ticks, wake-up lateness max {} µs, work done max {} µs after the deadline (bus tick {}); \
         last ticks [{}]",
        s.overruns,
        s.ticks,
        s.lateness_us.max,
        s.completion_us.max,
        s.slowest_bus_tick,
        last.join("; ")
    )
}

/// A child process that is killed if it is still running when dropped.
struct Process {
    name: String,
    child: Child,
    log: PathBuf,
}

impl Process {
    fn spawn(bin_dir: &Path, name: &str, args: &[String], log: &Path) -> Result<Self, Error> {
        let stderr = std::fs::File::create(log)?;
        let child = Command::new(bin_dir.join(name))
            .args(args)
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(stderr)
            .spawn()
            .map_err(|e| Error::Process(format!("cannot start {name}: {e}")))?;
        Ok(Self { name: name.into(), child, log: log.to_path_buf() })
    }

    /// Reads stdout up to a `listening ADDR` line.
    fn listening(&mut self) -> Result<(SocketAddr, BufReader<ChildStdout>), Error> {
        let stdout = self.child.stdout.take().ok_or_else(|| Error::Process("no stdout".into()))?;
        let mut reader = BufReader::new(stdout);
        let mut line = String::new();
        reader.read_line(&mut line)?;
        let addr = line
            .trim()
            .strip_prefix("listening ")
            .and_then(|a| a.parse().ok())
            .ok_or_else(|| Error::Process(format!("{} did not start listening (said {line:?})", self.name)))?;
        Ok((addr, reader))
    }

    /// Waits up to `timeout` for the exit; an exit that is not clean is an error.
    fn wait(&mut self, timeout: Duration) -> Result<(), Error> {
        let deadline = Instant::now() + timeout;
        loop {
            if let Some(status) = self.child.try_wait()? {
                return if status.success() {
                    Ok(())
                } else {
                    let said = std::fs::read_to_string(&self.log).unwrap_or_default();
                    let tail: String = said.chars().rev().take(300).collect::<Vec<_>>().into_iter().rev().collect();
                    Err(Error::Process(format!("{} exited with {status}: {}", self.name, tail.trim())))
                };
            }
            if Instant::now() > deadline {
                return Err(Error::Process(format!("{} still running after {timeout:?}", self.name)));
            }
            std::thread::sleep(Duration::from_millis(20));
        }
    }

    /// SIGTERM, then the clean exit.
    fn stop(&mut self) -> Result<(), Error> {
        // Safety: kill(2) on our own child's pid.
        unsafe { libc::kill(self.child.id() as libc::pid_t, libc::SIGTERM) };
        self.wait(Duration::from_secs(10))
    }
}

impl Drop for Process {
    fn drop(&mut self) {
        if matches!(self.child.try_wait(), Ok(None)) {
            let _ = self.child.kill();
            let _ = self.child.wait();
        }
    }
}

fn fault_args(plan: &FaultPlan) -> Vec<String> {
    let mut args = vec!["--fault-after".to_string(), FAULT_TICK.to_string()];
    let mut push = |name: &str, value: String| {
        args.push(format!("--{name}"));
        args.push(value);
    };
    push("drop", plan.drop.to_string());
    push("delay-ticks", plan.delay_ticks.to_string());
    push("corrupt", plan.corrupt.to_string());
    push("reorder", plan.reorder.to_string());
    push("duplicate", plan.duplicate.to_string());
    push("flood", plan.flood_per_tick.to_string());
    if let Some(node) = plan.silent {
        push("silent-node", node.id().to_string());
    }
    args
}

fn learner_args(learner: &Learner, controller: SocketAddr, config: Option<&Path>) -> Vec<String> {
    let mut args = vec![
        "--connect".to_string(),
        controller.to_string(),
        "--episodes".into(),
        learner.episodes.to_string(),
        "--seed".into(),
        learner.seed.to_string(),
        "--orientation".into(),
        "right".into(),
    ];
    let f = learner.faults;
    if let Some(t) = f.late_from {
        args.extend(["--late-from".into(), t.to_string(), "--late-every".into(), f.late_every.to_string()]);
        args.extend(["--late-by-ms".into(), f.late_by.as_millis().to_string()]);
    }
    if let Some(t) = f.die_at {
        args.extend(["--die-at".into(), t.to_string()]);
    }
    if let Some(config) = config {
        args.extend(["--config".into(), s(config)]);
    }
    args
}

fn s(path: &Path) -> String {
    path.display().to_string()
}

fn run_case(options: &SuiteOptions, case: &Case, dir_name: &str) -> Result<CaseRun, Error> {
    let dir = options.out.join(dir_name);
    std::fs::create_dir_all(&dir)?;
    let robot_log = dir.join("robot.log");
    let controller_log = dir.join("controller.log");
    let tick_log = dir.join("ticks.jsonl");
    let bins = &options.bin_dir;
    // The robot side, and how the controller reaches it.
    let (mut robot, bus_args) = match &options.topology {
        Topology::Native { iface } => {
            let args = vec!["--iface".into(), iface.clone(), "--candump".into(), s(&robot_log)];
            (Process::spawn(bins, "hil-robot", &args, &dir.join("robot.err"))?, vec!["--iface".into(), iface.clone()])
        }
        Topology::Bridged { iface, robot } => {
            let args = vec![
                "--iface".into(),
                iface.clone(),
                "--udp".into(),
                robot.to_string(),
                "--candump".into(),
                s(&robot_log),
            ];
            // The robot's answers cross the guest's network and the host and back: give them
            // 25 ms instead of 10 before the tick counts them missing.
            let bus = vec![
                "--iface".into(),
                iface.clone(),
                "--state-window-ms".into(),
                BRIDGED_STATE_WINDOW_MS.to_string(),
                "--action-deadline-ms".into(),
                BRIDGED_ACTION_DEADLINE_MS.to_string(),
            ];
            (Process::spawn(bins, "hil-bridge", &args, &dir.join("bridge.err"))?, bus)
        }
        Topology::Udp => {
            let args = vec!["--udp-bind".into(), "127.0.0.1:0".into(), "--candump".into(), s(&robot_log)];
            let mut robot = Process::spawn(bins, "hil-robot", &args, &dir.join("robot.err"))?;
            let (addr, _) = robot.listening()?;
            (robot, vec!["--udp-bind".into(), "127.0.0.1:0".into(), "--udp-peer".into(), addr.to_string()])
        }
    };
    let mut args = bus_args;
    args.extend(["--listen".into(), "127.0.0.1:0".into(), "--learners".into(), case.learners.len().to_string()]);
    args.extend(["--tick-log".into(), s(&tick_log), "--candump".into(), s(&controller_log)]);
    args.extend(fault_args(&case.faults));
    if let Some(config) = &options.config {
        args.extend(["--config".into(), s(config)]);
    }
    let mut controller = Process::spawn(bins, "hil-controller", &args, &dir.join("controller.err"))?;
    let (address, mut controller_out) = controller.listening()?;
    let mut learners = Vec::new();
    for (i, learner) in case.learners.iter().enumerate() {
        let mut policy = Process::spawn(
            bins,
            "hil-policy",
            &learner_args(learner, address, options.config.as_deref()),
            &dir.join(format!("policy{i}.err")),
        )?;
        let mut stdout = String::new();
        if let Some(out) = policy.child.stdout.as_mut() {
            out.read_to_string(&mut stdout)?;
        }
        policy.wait(Duration::from_secs(60))?;
        learners.push(stdout.lines().filter_map(|l| serde_json::from_str::<PolicyReport>(l).ok()).collect());
    }
    controller.wait(Duration::from_secs(20))?;
    let mut rest = String::new();
    controller_out.read_to_string(&mut rest)?;
    let summary = rest
        .lines()
        .find_map(|l| l.strip_prefix("summary ").and_then(|j| serde_json::from_str(j).ok()))
        .ok_or_else(|| Error::Process("hil-controller printed no summary".into()))?;
    robot.stop()?;
    let ticks = std::fs::read_to_string(&tick_log)?
        .lines()
        .map(|l| serde_json::from_str(l).map_err(|e| Error::Process(format!("tick log: {e}"))))
        .collect::<Result<_, _>>()?;
    let read = |p: &Path| -> Result<Vec<LogLine>, Error> { read_log(BufReader::new(std::fs::File::open(p)?)) };
    Ok(CaseRun {
        emulated: options.emulated,
        config: options.controller()?,
        learners,
        ticks,
        summary,
        controller_log: read(&controller_log)?,
        robot_log: read(&robot_log)?,
    })
}

// ---- checks -------------------------------------------------------------------------------

fn ensure(condition: bool, message: impl FnOnce() -> String) -> Result<(), String> {
    if condition { Ok(()) } else { Err(message()) }
}

/// The single episode of a case's `learner`.
fn only_episode(run: &CaseRun, learner: usize) -> Result<&PolicyReport, String> {
    match run.learners.get(learner).map(Vec::as_slice) {
        Some([report]) => Ok(report),
        other => Err(format!("learner {learner} reported {other:?}, not one episode")),
    }
}

/// The tick records of the episode the faults hit (from the first running tick to its end).
fn episode_ticks(run: &CaseRun) -> &[TickRecord] {
    let start = run.ticks.iter().position(|t| t.episode_tick.is_some()).unwrap_or(run.ticks.len());
    let len = run.ticks[start..].iter().position(|t| t.end.is_some()).map_or(run.ticks.len() - start, |i| i + 1);
    &run.ticks[start..start + len]
}

/// Index (in `ticks`) of the first tick with the faults active.
fn arming(ticks: &[TickRecord]) -> Result<usize, String> {
    ticks.iter().position(|t| t.fault_active).ok_or_else(|| "the faults never became active".to_string())
}

/// The learner was told exactly the end the controller logged.
fn end_reported(run: &CaseRun, report: &PolicyReport) -> Result<String, String> {
    let logged = episode_ticks(run).last().and_then(|t| t.end.clone()).unwrap_or_default();
    ensure(logged == report.end_reason, || {
        format!("the controller ended with {logged:?} but the learner was told {:?}", report.end_reason)
    })?;
    Ok(logged)
}

/// Ticks before a fault in which the arm must have moved for "it held" to mean anything. More
/// than one: the tick just before may itself have held for the emulated bus's timing (answers
/// after the state window), which is not the fault under test.
const MOVING_BEFORE: usize = 3;

/// The arm moved in the [`MOVING_BEFORE`] ticks before tick `i` and holds from `i` (or `i + 1`)
/// on: zero velocity, a hold reason.
fn holds_from(ticks: &[TickRecord], i: usize) -> Result<usize, String> {
    ensure(moving_before(ticks, i), || format!("the arm was not moving before tick {i}"))?;
    let first = (i..ticks.len().min(i + 2))
        .find(|&k| ticks[k].hold.is_some())
        .ok_or_else(|| format!("no hold within one tick of the fault (tick {i}): {:?}", &ticks[i..]))?;
    ensure(ticks[first..].iter().all(|t| t.max_joint_speed == 0.0), || "moved again after holding".into())?;
    Ok(first - i)
}

/// Whether the arm moved in one of the [`MOVING_BEFORE`] ticks before `ticks[i]`.
fn moving_before(ticks: &[TickRecord], i: usize) -> bool {
    ticks[i.saturating_sub(MOVING_BEFORE)..i].iter().any(|t| t.max_joint_speed > 0.0)
}

fn check_stale_stop(run: &CaseRun) -> Result<String, String> {
    let report = only_episode(run, 0)?;
    let ticks = episode_ticks(run);
    let armed = arming(ticks)?;
    let lag = holds_from(ticks, armed)?;
    let end = end_reported(run, report)?;
    ensure(end.starts_with("fault:stalenode"), || format!("ended with {end}, not a stale-node fault"))?;
    let stale = run.config.safety.stale_ticks as usize;
    let stopped_after = ticks.len() - 1 - armed;
    ensure(stopped_after <= stale + 1, || format!("stopped {stopped_after} ticks after the fault, limit {stale}"))?;
    Ok(format!("held {lag} tick(s) after the fault, stopped {stopped_after} ticks later with {end}, reported"))
}

fn check_silent_gripper(run: &CaseRun) -> Result<String, String> {
    let detail = check_stale_stop(run)?;
    let expected = format!("fault:stalenode({})", Node::Gripper.id());
    let end = &only_episode(run, 0)?.end_reason;
    ensure(*end == expected, || format!("ended with {end}, expected {expected}"))?;
    Ok(detail)
}

/// Every running tick held zero velocity exactly when some of its state frames had not reached
/// the controller, and acted otherwise; returns how many ticks were incomplete.
fn holds_exactly_when_incomplete(ticks: &[TickRecord]) -> Result<usize, String> {
    let mut incomplete = 0;
    for t in ticks.iter().filter(|t| t.end.is_none()) {
        if t.state_frames_delivered < STATE_FRAMES_PER_TICK {
            incomplete += 1;
            ensure(t.hold.is_some() && t.max_joint_speed == 0.0, || {
                format!("tick {} missed state frames but moved: {t:?}", t.bus_tick)
            })?;
        } else {
            ensure(t.hold.as_deref() != Some("BusIncomplete"), || {
                format!("tick {} held for an incomplete bus although all its state frames came: {t:?}", t.bus_tick)
            })?;
        }
    }
    Ok(incomplete)
}

fn check_lossy(run: &CaseRun) -> Result<String, String> {
    let report = only_episode(run, 0)?;
    let ticks = episode_ticks(run);
    let incomplete = holds_exactly_when_incomplete(ticks)?;
    let lost = ticks.last().map_or(0, |t| t.faults.state_frames_lost);
    ensure(lost > 0 && incomplete > 0, || "no tick lost a state frame".into())?;
    let end = end_reported(run, report)?;
    Ok(format!(
        "{lost} state frames dropped; the {incomplete} ticks missing some held zero velocity, the rest acted; \
         ended with {end}, reported"
    ))
}

fn check_corrupt(run: &CaseRun) -> Result<String, String> {
    let report = only_episode(run, 0)?;
    let ticks = episode_ticks(run);
    let corrupted = ticks.last().map_or(0, |t| t.faults.corrupted);
    ensure(corrupted > 0, || "nothing was corrupted".into())?;
    let limit = rt_controller::RobotModel::sawyer_2f85()
        .map_err(|e| e.to_string())?
        .joints
        .iter()
        .fold(0.0, |m: f64, j| m.max(j.velocity));
    let fastest = ticks.iter().fold(0.0, |m: f64, t| m.max(t.max_joint_speed));
    ensure(fastest <= limit, || format!("commanded {fastest} rad/s, above every joint's limit {limit}"))?;
    let end = end_reported(run, report)?;
    let decode_errors = ticks.last().map_or(0, |t| t.decode_errors);
    Ok(format!(
        "{corrupted} frames corrupted, {decode_errors} refused by the decoder, fastest command {fastest:.3} rad/s \
         (limit {limit}); ended with {end}, reported"
    ))
}

/// Succeeds as without the fault, and holds only on ticks whose state frames had not all
/// reached the controller. (Those are the bus's timing, answers after the state window, not the
/// fault; they are reported.)
fn check_harmless(run: &CaseRun) -> Result<String, String> {
    let report = only_episode(run, 0)?;
    ensure(report.success, || format!("the episode failed: {report:?}"))?;
    let ticks = episode_ticks(run);
    let late_bus = holds_exactly_when_incomplete(ticks)?;
    let f = ticks.last().map(|t| t.faults).unwrap_or_default();
    ensure(f.reordered + f.duplicated > 0, || "no frame was reordered or duplicated".into())?;
    end_reported(run, report)?;
    Ok(format!(
        "succeeded at tick {} with {} frames reordered, {} duplicated, no hold caused by them \
         ({late_bus} ticks whose answers missed the state window held)",
        report.end_tick, f.reordered, f.duplicated
    ))
}

fn check_flood(run: &CaseRun) -> Result<String, String> {
    let report = only_episode(run, 0)?;
    ensure(report.success, || format!("the episode failed under the flood: {report:?}"))?;
    let last = run.ticks.last().ok_or("no ticks")?;
    ensure(last.faults.flooded > 0, || "nothing was flooded".into())?;
    ensure(last.decode_errors == last.faults.flooded, || {
        format!(
            "{} flood frames but {} decode errors: some were taken for real",
            last.faults.flooded, last.decode_errors
        )
    })?;
    end_reported(run, report)?;
    Ok(format!("succeeded at tick {}; all {} flood frames ignored", report.end_tick, last.faults.flooded))
}

/// The first tick of the episode at or after `tick`.
fn at_episode_tick(ticks: &[TickRecord], tick: u32) -> Result<usize, String> {
    ticks
        .iter()
        .position(|t| t.episode_tick.is_some_and(|e| e >= tick))
        .ok_or_else(|| format!("the episode never reached tick {tick}"))
}

fn check_watchdog(run: &CaseRun) -> Result<String, String> {
    let report = only_episode(run, 0)?;
    let ticks = episode_ticks(run);
    let first_late = at_episode_tick(ticks, LATE_FROM)?;
    let lag = holds_from(ticks, first_late)?;
    // A tick whose state frames missed the window holds for the bus before its action is looked
    // at, so it neither shows nor counts a missing action; every other tick held for the action.
    let bus_late =
        |t: &TickRecord| t.hold.as_deref() == Some("BusIncomplete") && t.state_frames_delivered < STATE_FRAMES_PER_TICK;
    let (_end_tick, held) = ticks[first_late + lag..].split_last().ok_or("the episode has no end tick")?;
    let bus_held = held.iter().filter(|t| bus_late(t)).count();
    if let Some(t) = held.iter().find(|t| !bus_late(t) && t.hold.as_deref() != Some("MissingAction")) {
        return Err(format!("tick {} held for {:?}, not a missing action", t.bus_tick, t.hold));
    }
    let end = end_reported(run, report)?;
    ensure(end == "watchdog", || format!("ended with {end}, not the watchdog"))?;
    let k = run.config.safety.watchdog_ticks as usize;
    let after = ticks.len() - first_late - bus_held;
    ensure(after <= k + 1, || format!("the watchdog fired {after} ticks after the first late action (K = {k})"))?;
    Ok(format!(
        "held {lag} tick(s) after the first late action, watchdog after {after} ticks (K = {k}; \
         {bus_held} ticks held for the bus not counted), reported"
    ))
}

fn check_some_late(run: &CaseRun) -> Result<String, String> {
    let report = only_episode(run, 0)?;
    ensure(report.success, || format!("the episode failed: {report:?}"))?;
    ensure(report.end_reason != "watchdog", || "the watchdog fired on intermittent lateness".into())?;
    let ticks = episode_ticks(run);
    let missing = ticks.iter().filter(|t| t.hold.as_deref() == Some("MissingAction")).count();
    ensure(missing > 0, || "no tick held for a late action".into())?;
    ensure(missing as u32 == report.actions_missed, || {
        format!("{missing} ticks held but the controller counted {} missed", report.actions_missed)
    })?;
    Ok(format!(
        "{missing} late actions each held zero velocity for their tick; still succeeded at tick {}",
        report.end_tick
    ))
}

fn check_learner_dies(run: &CaseRun) -> Result<String, String> {
    ensure(run.learners.first().is_some_and(Vec::is_empty), || "the dying learner reported an episode".into())?;
    let lost = run
        .ticks
        .iter()
        .position(|t| t.end.as_deref() == Some("learner_lost"))
        .ok_or("the controller never noticed the learner was gone")?;
    let record = &run.ticks[lost];
    ensure(record.max_joint_speed == 0.0 && record.hold.is_some(), || {
        format!("no hold when the learner vanished: {record:?}")
    })?;
    let at = record.episode_tick.unwrap_or(0);
    ensure(at <= LATE_FROM + 1, || format!("noticed at episode tick {at}, the learner died at {LATE_FROM}"))?;
    ensure(moving_before(&run.ticks, lost), || "the arm was not moving when the learner died".into())?;
    let second = only_episode(run, 1)?;
    ensure(second.success, || format!("the next learner's episode failed: {second:?}"))?;
    ensure(run.summary.learners_lost == 1, || format!("{} learners counted lost", run.summary.learners_lost))?;
    Ok(format!(
        "stopped at episode tick {at} with zero velocity; the next learner succeeded at tick {}",
        second.end_tick
    ))
}

/// Frames per sender side, so two observers' logs compare despite interleaving.
fn split_by_sender(log: &[LogLine]) -> (Vec<protocol::can::RawFrame>, Vec<protocol::can::RawFrame>) {
    let from_controller = |l: &&LogLine| Frame::decode(&l.frame).is_ok_and(|f| f.sender() == Node::Controller);
    let ours = log.iter().filter(from_controller).map(|l| l.frame).collect();
    let theirs = log.iter().filter(|l| !from_controller(l)).map(|l| l.frame).collect();
    (ours, theirs)
}

/// Whether `needle` appears in `haystack` as one contiguous run.
fn contains_run<T: PartialEq>(haystack: &[T], needle: &[T]) -> bool {
    needle.is_empty() || haystack.windows(needle.len()).any(|w| w == needle)
}

/// Bits of a classic base frame on the wire, without stuffing: 47 of framing plus the data.
fn frame_bits(line: &LogLine) -> f64 {
    47.0 + 8.0 * f64::from(line.frame.len)
}

fn check_episodes(run: &CaseRun) -> Result<String, String> {
    let reports = run.learners.first().ok_or("no learner")?;
    let (c_sent, c_received) = split_by_sender(&run.controller_log);
    let (r_received, r_sent) = split_by_sender(&run.robot_log);
    let span_us = match (run.controller_log.first(), run.controller_log.last()) {
        (Some(a), Some(b)) => b.timestamp_us.saturating_sub(a.timestamp_us),
        _ => 0,
    };
    let bits: f64 = run.controller_log.iter().map(frame_bits).sum();
    let load = if span_us > 0 { bits / (span_us as f64 * 1e-6) / BIT_RATE } else { 0.0 };
    let ticks: Vec<String> = reports.iter().map(|r| r.end_tick.to_string()).collect();
    let s = &run.summary;
    let slowest = run.ticks.iter().find(|t| t.bus_tick == s.slowest_bus_tick);
    let slowest = match slowest {
        Some(t) => {
            format!("bus tick {} (episode tick {:?}, hold {:?}, end {:?})", t.bus_tick, t.episode_tick, t.hold, t.end)
        }
        None => format!("bus tick {}", s.slowest_bus_tick),
    };
    let figures = format!(
        "{}/{} succeeded (ticks {}), {} missed deadlines in {} ticks{}, wake-up lateness p50 {} / p99 {} / max {} µs, \
         work done p50 {} / p99 {} / max {} µs after the deadline (slowest: {slowest}), \
         bus load {:.1} % of 1 Mbit/s ({} frames in {:.1} s), candump: controller sent {} / robot side got {}, \
         robot side sent {} / controller got {}",
        reports.iter().filter(|r| r.success).count(),
        reports.len(),
        ticks.join(", "),
        s.overruns,
        s.ticks,
        if run.emulated { " (software emulation: reported, not asserted)" } else { "" },
        s.lateness_us.p50,
        s.lateness_us.p99,
        s.lateness_us.max,
        s.completion_us.p50,
        s.completion_us.p99,
        s.completion_us.max,
        load * 100.0,
        run.controller_log.len(),
        span_us as f64 * 1e-6,
        c_sent.len(),
        r_received.len(),
        r_sent.len(),
        c_received.len(),
    );
    let verdict = (|| {
        ensure(reports.len() == 3, || "not 3 episodes".into())?;
        ensure(reports.iter().all(|r| r.success), || "not every episode succeeded".into())?;
        // Under software emulation the whole guest stalls now and then (20-70 ms seen on CI's
        // machine, with the host idle), which no controller can keep a 50 ms deadline through.
        ensure(run.emulated || run.summary.overruns == 0, || "deadlines were missed".into())?;
        ensure(!c_sent.is_empty() && !c_received.is_empty(), || "the controller's candump log is empty".into())?;
        // Each end's log holds the other's frames as one unbroken run: nothing lost, altered,
        // reordered or invented in between. (Either end may log a few frames the other was not
        // yet, or no longer, listening for.)
        ensure(contains_run(&r_received, &c_sent), || "the robot did not receive what the controller sent".into())?;
        ensure(contains_run(&r_sent, &c_received), || "the controller did not receive what the robot sent".into())
    })();
    match verdict {
        Ok(()) => Ok(figures),
        Err(e) => Err(format!("{e}; {figures}")),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::faults::FaultStats;

    /// A running tick with all its state frames, done `done_ms` after its deadline.
    fn tick(bus_tick: u32, done_ms: u32) -> TickRecord {
        TickRecord {
            bus_tick,
            episode_tick: Some(bus_tick),
            hold: None,
            end: None,
            max_joint_speed: 0.1,
            fault_active: true,
            faults: FaultStats::default(),
            state_frames_delivered: STATE_FRAMES_PER_TICK,
            decode_errors: 0,
            stale_actions: 0,
            woke_late_us: 300,
            done_late_us: done_ms * 1000,
        }
    }

    /// Ticks 0–9, tick `stalled` done 62 ms after its deadline, then two ticks without frames and
    /// a stale-node stop at tick 9.
    fn stale_stop_after(stalled: u32) -> Vec<TickRecord> {
        let mut ticks: Vec<_> = (0..10).map(|t| tick(t, if t == stalled { 62 } else { 20 })).collect();
        for t in &mut ticks[7..] {
            t.state_frames_delivered = 0;
            t.hold = Some("BusIncomplete".into());
        }
        ticks[9].end = Some("fault:stalenode(8)".into());
        ticks
    }

    #[test]
    fn a_stale_stop_just_after_an_overrun_is_a_stall() {
        let config = ControllerConfig::default();
        let stall = stall_before_stale_stop(&stale_stop_after(6), &config).expect("a stall");
        assert!(stall.starts_with("bus tick 6's work ended 62.0 ms after its deadline, 3 tick(s)"), "{stall}");
    }

    #[test]
    fn a_stale_stop_without_a_recent_overrun_is_no_stall() {
        let config = ControllerConfig::default();
        // The overrun came five ticks before the stop: the frames stayed away on their own.
        assert_eq!(stall_before_stale_stop(&stale_stop_after(4), &config), None);
        // No overrun at all.
        assert_eq!(stall_before_stale_stop(&stale_stop_after(99), &config), None);
    }

    #[test]
    fn frames_the_faults_took_make_a_stale_stop_no_stall() {
        let config = ControllerConfig::default();
        let mut ticks = stale_stop_after(6);
        for t in &mut ticks[8..] {
            t.faults.state_frames_lost = 19;
        }
        assert_eq!(stall_before_stale_stop(&ticks, &config), None);
    }

    #[test]
    fn a_run_that_ended_otherwise_is_no_stall() {
        let config = ControllerConfig::default();
        let mut ticks = stale_stop_after(6);
        ticks[9].end = Some("watchdog".into());
        assert_eq!(stall_before_stale_stop(&ticks, &config), None);
    }
}
