//! The std runner: gives the pure tick its time and its transports.
//!
//! A tick in three calls, so a lockstep driver can step the cell and a policy in between:
//!
//! 1. [`Runner::begin_tick`]: take the learner's control messages (handshake, episode start, stop),
//!    send a pending cell reset, then SYNC;
//! 2. [`Runner::sense`]: read the nodes' answers into the bus snapshot, start a reset episode, and
//!    send the learner this tick's observation;
//! 3. [`Runner::finish_tick`]: take the learner's action for that observation, run
//!    [`Controller::tick`], send the commands (and the episode's end).
//!
//! [`Runner::run_realtime`] drives the same three calls at 20 Hz on the wall clock with absolute
//! deadlines (`clock_nanosleep(TIMER_ABSTIME)`), counts overruns and records wake-up lateness.

use std::time::Duration;

use protocol::bus::CanBus;
use protocol::can::{Frame, NmtState, Node};
use protocol::link::{ControllerMsg, EpisodeStart, Hello, LearnerMsg, PROTOCOL_VERSION, RejectReason, Tag};

use crate::Error;
use crate::bus_state::BusSnapshot;
use crate::controller::{Controller, TickInput, TickOutput};
use crate::link::ControllerEnd;
use crate::rt_heap;

/// What the runner keeps besides the controller's own configuration (whose
/// [`DeadlineConfig`](crate::config::DeadlineConfig) times it).
#[derive(Debug, Clone, PartialEq)]
pub struct RunnerConfig {
    /// Real time: how many ticks of wake-up lateness and completion to keep for the percentiles.
    pub lateness_samples: usize,
}

impl Default for RunnerConfig {
    fn default() -> Self {
        Self { lateness_samples: 1 << 16 }
    }
}

/// What the runner counted.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct RunnerStats {
    /// Ticks run.
    pub ticks: u64,
    /// Frames that failed to decode (dropped).
    pub bus_decode_errors: u64,
    /// Frames the bus refused to send.
    pub bus_send_errors: u64,
    /// Actions that arrived for an observation other than the one awaited.
    pub stale_actions: u64,
    /// Learner-link messages the link dropped as undecodable or unauthenticated
    /// ([`LinkEnd::dropped`](crate::link::LinkEnd::dropped)).
    pub link_dropped: u64,
    /// Ticks whose work ended after the next tick's deadline (real time).
    pub overruns: u64,
    /// Calls the control path (observe and tick) made to the system allocator. Counted only
    /// where [`crate::rt_heap::RtAllocator`] is the global allocator; it must stay 0.
    pub control_path_allocations: u64,
}

#[derive(Debug, Clone, Copy, PartialEq)]
enum Episode {
    Idle,
    Resetting { start: EpisodeStart, sequence: u8, since: u32, sent: bool },
    Running,
}

/// A tick's result as the runner saw it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TickReport {
    /// The bus tick number.
    pub bus_tick: u32,
    /// The observation this tick answered (none while no episode runs).
    pub tag: Option<Tag>,
    /// What the controller decided (hold while no episode runs).
    pub output: TickOutput,
    /// The runner's counters after this tick.
    pub stats: RunnerStats,
    /// How long after its deadline the real-time loop woke for this tick, µs (0 outside
    /// [`Runner::run_realtime`]).
    pub woke_late_us: u32,
    /// How long after its deadline this tick's work ended, µs (0 outside
    /// [`Runner::run_realtime`]); past the period is an overrun.
    pub done_late_us: u32,
}

/// Drives a [`Controller`] over a robot bus and a learner link.
pub struct Runner<L: ControllerEnd> {
    controller: Controller,
    link: L,
    snapshot: BusSnapshot,
    bus_tick: u32,
    handshaken: bool,
    episode: Episode,
    reset_sequence: u8,
    /// The observation whose answer this tick waits for.
    awaiting: Option<Tag>,
    action: Option<protocol::link::ActionMsg>,
    stale_this_tick: u32,
    stop: bool,
    stats: RunnerStats,
    lateness: LatencySamples,
    completion: LatencySamples,
    /// The bus tick whose work ended latest after its deadline, and how late (ns).
    slowest: (u32, u64),
}

impl<L: ControllerEnd> Runner<L> {
    /// A runner around a controller and the controller's end of the learner link.
    pub fn new(controller: Controller, link: L, config: RunnerConfig) -> Self {
        let lateness = LatencySamples::with_capacity(config.lateness_samples);
        let completion = LatencySamples::with_capacity(config.lateness_samples);
        Self {
            controller,
            link,
            snapshot: BusSnapshot::default(),
            bus_tick: 0,
            handshaken: false,
            episode: Episode::Idle,
            reset_sequence: 0,
            awaiting: None,
            action: None,
            stale_this_tick: 0,
            stop: false,
            stats: RunnerStats::default(),
            lateness,
            completion,
            slowest: (0, 0),
        }
    }

    /// The controller.
    pub fn controller(&self) -> &Controller {
        &self.controller
    }

    /// The counters so far.
    pub fn stats(&self) -> RunnerStats {
        self.stats
    }

    /// This tick's bus snapshot.
    pub fn snapshot(&self) -> &BusSnapshot {
        &self.snapshot
    }

    /// Whether an episode runs now.
    pub fn episode_running(&self) -> bool {
        self.episode == Episode::Running
    }

    /// Whether no episode runs or is being reset.
    pub fn idle(&self) -> bool {
        self.episode == Episode::Idle
    }

    /// Waits up to `timeout` for any learner message and handles it; true if one came. Lockstep
    /// drivers idle on this between episodes.
    pub fn wait_for_learner(&mut self, timeout: Duration) -> Result<bool, Error> {
        match self.link.recv_timeout(timeout)? {
            Some(msg) => self.handle(msg).map(|()| true),
            None => Ok(false),
        }
    }

    fn send_frame(&mut self, bus: &mut impl CanBus, frame: &Frame) -> Result<(), Error> {
        let raw = frame.encode()?;
        if bus.send(&raw).is_err() {
            self.stats.bus_send_errors += 1;
        }
        Ok(())
    }

    fn reply(&mut self, msg: ControllerMsg) -> Result<(), Error> {
        self.link.send(&msg)
    }

    fn handle(&mut self, msg: LearnerMsg) -> Result<(), Error> {
        match msg {
            LearnerMsg::Hello(hello) => {
                let digest = self.controller.config().digest();
                if hello.protocol_version != PROTOCOL_VERSION {
                    self.reply(ControllerMsg::Rejected(RejectReason::VersionMismatch {
                        controller_version: PROTOCOL_VERSION,
                    }))
                } else if hello.config_digest != digest {
                    self.reply(ControllerMsg::Rejected(RejectReason::DigestMismatch { controller_digest: digest }))
                } else {
                    self.handshaken = true;
                    self.reply(ControllerMsg::Hello(Hello {
                        protocol_version: PROTOCOL_VERSION,
                        config_digest: digest,
                    }))
                }
            }
            LearnerMsg::StartEpisode(start) => {
                if !self.handshaken || self.episode != Episode::Idle {
                    return self.reply(ControllerMsg::Rejected(RejectReason::NotNow));
                }
                self.reset_sequence = self.reset_sequence.wrapping_add(1);
                self.episode =
                    Episode::Resetting { start, sequence: self.reset_sequence, since: self.bus_tick, sent: false };
                Ok(())
            }
            LearnerMsg::Action(a) => {
                if Some(a.tag) == self.awaiting {
                    if self.action.replace(a).is_some() {
                        self.stale_this_tick += 1;
                    }
                } else {
                    self.stale_this_tick += 1;
                }
                Ok(())
            }
            LearnerMsg::Stop(_) => {
                self.stop = true;
                Ok(())
            }
        }
    }

    fn drain_link(&mut self) -> Result<(), Error> {
        while let Some(msg) = self.link.try_recv()? {
            self.handle(msg)?;
        }
        Ok(())
    }

    /// Phase 1: control messages, a pending cell reset, SYNC.
    pub fn begin_tick(&mut self, bus: &mut impl CanBus) -> Result<(), Error> {
        self.drain_link()?;
        self.bus_tick = self.bus_tick.wrapping_add(1);
        self.snapshot.begin_tick(self.bus_tick);
        if let Episode::Resetting { start, sequence, since, sent } = self.episode {
            if self.bus_tick.wrapping_sub(since) > self.controller.config().deadlines.reset_timeout_ticks {
                self.episode = Episode::Idle;
                self.reply(ControllerMsg::Rejected(RejectReason::ResetFailed))?;
            } else if !sent {
                let reset = Frame::CellReset { seed: start.seed, orientation: start.orientation, sequence };
                self.send_frame(bus, &reset)?;
                self.episode = Episode::Resetting { start, sequence, since, sent: true };
            }
        }
        self.send_frame(bus, &Frame::Sync { tick: self.bus_tick })
    }

    /// Reads every frame waiting on the bus into the snapshot.
    fn read_bus(&mut self, bus: &mut impl CanBus) -> Result<(), Error> {
        loop {
            let raw = match bus.try_recv() {
                Ok(Some(raw)) => raw,
                Ok(None) => return Ok(()),
                Err(e) => return Err(Error::Bus(format!("{e:?}"))),
            };
            let frame = match Frame::decode(&raw) {
                Ok(f) => f,
                Err(_) => {
                    self.stats.bus_decode_errors += 1;
                    continue;
                }
            };
            if let (Frame::CellResetDone { sequence, ok, .. }, Episode::Resetting { start, sequence: expected, .. }) =
                (frame, self.episode)
            {
                if sequence == expected {
                    self.start_episode(start, ok)?;
                }
                continue;
            }
            self.snapshot.absorb(&frame);
        }
    }

    fn start_episode(&mut self, start: EpisodeStart, ok: bool) -> Result<(), Error> {
        if !ok {
            self.episode = Episode::Idle;
            return self.reply(ControllerMsg::Rejected(RejectReason::ResetFailed));
        }
        self.controller.start_episode(start.tag.episode);
        self.episode = Episode::Running;
        self.stop = false;
        self.reply(ControllerMsg::EpisodeStarted(start))
    }

    /// Phase 2: the nodes' state frames, and the observation to the learner.
    pub fn sense(&mut self, bus: &mut impl CanBus) -> Result<(), Error> {
        self.read_bus(bus)?;
        self.awaiting = None;
        self.action = None;
        if self.episode == Episode::Running {
            let before = rt_heap::system_calls_on_this_thread();
            let observation = self.controller.observe(&self.snapshot);
            self.stats.control_path_allocations += rt_heap::system_calls_on_this_thread() - before;
            if let Some(obs) = observation {
                self.awaiting = Some(obs.tag);
                self.reply(ControllerMsg::Observation(obs))?;
            }
        }
        Ok(())
    }

    /// Phase 3: the action, the tick, the commands.
    pub fn finish_tick(&mut self, bus: &mut impl CanBus) -> Result<TickReport, Error> {
        self.read_bus(bus)?;
        self.drain_link()?;
        let report = self.command(bus)?;
        if let Some(end) = report.output.end {
            self.reply(ControllerMsg::EpisodeEnd(end))?;
        }
        Ok(report)
    }

    /// Runs the tick on what this tick gathered and sends its commands (and goes idle if the
    /// episode ends).
    fn command(&mut self, bus: &mut impl CanBus) -> Result<TickReport, Error> {
        let input = TickInput {
            bus: self.snapshot.clone(),
            action: self.action.take(),
            stale_actions: core::mem::take(&mut self.stale_this_tick),
            stop: core::mem::take(&mut self.stop),
        };
        self.stats.stale_actions += u64::from(input.stale_actions);
        self.stats.link_dropped = self.link.dropped();
        let tag = self.awaiting.take();
        let before = rt_heap::system_calls_on_this_thread();
        let output = self.controller.tick(&input);
        self.stats.control_path_allocations += rt_heap::system_calls_on_this_thread() - before;
        for frame in output.command_frames(self.bus_tick) {
            self.send_frame(bus, &frame)?;
        }
        if self.bus_tick.is_multiple_of(self.controller.config().deadlines.heartbeat_ticks) {
            self.send_frame(bus, &Frame::Heartbeat { node: Node::Controller, state: NmtState::Operational })?;
        }
        if output.end.is_some() {
            self.episode = Episode::Idle;
        }
        self.stats.ticks += 1;
        Ok(TickReport { bus_tick: self.bus_tick, tag, output, stats: self.stats, woke_late_us: 0, done_late_us: 0 })
    }

    /// The learner is gone (the link closed): stop a running episode in this tick, with zero
    /// velocity commanded and the reason `Stopped`, and go idle. Nobody is told; the report of
    /// that tick is returned. A reset in progress is simply dropped.
    pub fn abandon_episode(&mut self, bus: &mut impl CanBus) -> Result<Option<TickReport>, Error> {
        match self.episode {
            Episode::Idle => Ok(None),
            Episode::Resetting { .. } => {
                self.episode = Episode::Idle;
                Ok(None)
            }
            Episode::Running => {
                self.action = None;
                self.stop = true;
                self.command(bus).map(Some)
            }
        }
    }

    /// A new learner replaces the one that went away; it must shake hands again.
    pub fn reconnect(&mut self, link: L) {
        self.link = link;
        self.handshaken = false;
    }

    /// Waits for the learner's action until `timeout` (real time), handling anything else that
    /// arrives meanwhile. Returns as soon as the awaited action is in.
    pub fn wait_for_action(&mut self, timeout: Duration) -> Result<(), Error> {
        let deadline = clock::now_ns() + timeout.as_nanos() as u64;
        while self.awaiting.is_some() && self.action.is_none() {
            let now = clock::now_ns();
            if now >= deadline {
                break;
            }
            if let Some(msg) = self.link.recv_timeout(Duration::from_nanos(deadline - now))? {
                self.handle(msg)?;
            }
        }
        Ok(())
    }

    /// Runs ticks at `period` on the wall clock until `keep_going` says stop. Each tick: wake at
    /// its absolute deadline, SYNC, wait for the state frames (at most the state window after the
    /// SYNC), observe, wait for the action (at most the action deadline after the deadline), tick,
    /// command. A tick that wakes late still starts at once, so the loop catches up. The control
    /// path is warmed up (see [`Controller::warm_up`]) before the first deadline.
    pub fn run_realtime<B: CanBus>(
        &mut self,
        bus: &mut B,
        period: Duration,
        mut keep_going: impl FnMut(&TickReport) -> bool,
    ) -> Result<TimingReport, Error> {
        self.controller.warm_up();
        let period_ns = period.as_nanos() as u64;
        let windows = &self.controller.config().deadlines;
        let (state_window, action_deadline) =
            (Duration::from_secs_f64(windows.state_window), Duration::from_secs_f64(windows.action_deadline));
        let mut deadline = clock::now_ns() + period_ns;
        self.lateness.clear();
        self.completion.clear();
        self.slowest = (0, 0);
        loop {
            clock::sleep_until_ns(deadline);
            let woke_late = clock::now_ns().saturating_sub(deadline);
            self.lateness.record(woke_late);
            self.begin_tick(bus)?;
            // The state window counts from the SYNC just sent, not from the deadline: after a
            // stall of this loop the ticks that catch up still give the nodes their whole window,
            // and the controller's own lateness is not charged to them as staleness (three such
            // ticks in a row were a stale-node stop). The action deadline stays on the deadline,
            // so that those ticks end on time and the loop catches up.
            let state_by = clock::now_ns() + state_window.as_nanos() as u64;
            loop {
                self.read_bus(bus)?;
                if self.snapshot.complete() || clock::now_ns() >= state_by {
                    break;
                }
                std::thread::sleep(Duration::from_micros(200));
            }
            self.sense(bus)?;
            let action_by = deadline + action_deadline.as_nanos() as u64;
            self.wait_for_action(Duration::from_nanos(action_by.saturating_sub(clock::now_ns())))?;
            let mut report = self.finish_tick(bus)?;
            let done = clock::now_ns().saturating_sub(deadline);
            report.woke_late_us = whole_micros(woke_late);
            report.done_late_us = whole_micros(done);
            self.completion.record(done);
            if done > self.slowest.1 {
                self.slowest = (report.bus_tick, done);
            }
            if done > period_ns {
                self.stats.overruns += 1;
            }
            if !keep_going(&report) {
                break;
            }
            deadline += period_ns;
        }
        Ok(self.timing_report())
    }

    /// Wake-up lateness and completion percentiles and overruns of the real-time loop so far.
    pub fn timing_report(&self) -> TimingReport {
        TimingReport {
            ticks: self.stats.ticks,
            overruns: self.stats.overruns,
            lateness_us: self.lateness.summary(),
            completion_us: self.completion.summary(),
            slowest_bus_tick: self.slowest.0,
        }
    }
}

/// Nanoseconds as whole microseconds, saturating at `u32::MAX` (over an hour).
fn whole_micros(ns: u64) -> u32 {
    (ns / 1000).min(u64::from(u32::MAX)) as u32
}

/// Durations of the last ticks in µs, in storage reserved up front so that recording one
/// inside the loop never allocates; once full, the oldest is overwritten.
#[derive(Debug, Clone)]
struct LatencySamples {
    samples: Vec<u32>,
    /// Where the next sample goes once full.
    next: usize,
}

impl LatencySamples {
    fn with_capacity(capacity: usize) -> Self {
        Self { samples: Vec::with_capacity(capacity.max(1)), next: 0 }
    }

    fn clear(&mut self) {
        self.samples.clear();
        self.next = 0;
    }

    fn record(&mut self, ns: u64) {
        let us = whole_micros(ns);
        if self.samples.len() < self.samples.capacity() {
            self.samples.push(us);
        } else {
            self.samples[self.next] = us;
            self.next = (self.next + 1) % self.samples.len();
        }
    }

    /// Median, 99th percentile and largest (outside the loop: this sorts a copy).
    fn summary(&self) -> Percentiles {
        let mut sorted = self.samples.clone();
        sorted.sort_unstable();
        let pick = |q: f64| sorted.get(((sorted.len() as f64 - 1.0) * q).round() as usize).copied().unwrap_or(0);
        Percentiles { p50: pick(0.5), p99: pick(0.99), max: sorted.last().copied().unwrap_or(0) }
    }
}

/// Median, 99th percentile and largest of a real-time duration, µs.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
pub struct Percentiles {
    /// Median.
    pub p50: u32,
    /// 99th percentile.
    pub p99: u32,
    /// Largest.
    pub max: u32,
}

/// Timing of a real-time run.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct TimingReport {
    /// Ticks run.
    pub ticks: u64,
    /// Ticks whose work ended after the next tick's deadline.
    pub overruns: u64,
    /// How late the loop woke after each deadline, µs.
    pub lateness_us: Percentiles,
    /// How long after its deadline each tick's work ended, µs: the margin to the period is what
    /// a stall may take before it becomes an overrun.
    pub completion_us: Percentiles,
    /// The bus tick whose work ended latest (the one `completion_us.max` is of).
    pub slowest_bus_tick: u32,
}

/// What the operating system granted for real-time operation.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RealtimeSetup {
    /// SCHED_FIFO at the given priority, or why not.
    pub sched_fifo: Result<i32, String>,
    /// All memory locked (no page faults in the loop), or why not.
    pub mlockall: Result<(), String>,
}

impl std::fmt::Display for RealtimeSetup {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match &self.sched_fifo {
            Ok(p) => write!(f, "SCHED_FIFO priority {p}")?,
            Err(e) => write!(f, "SCHED_FIFO refused ({e}); running at normal priority, expect more jitter")?,
        }
        match &self.mlockall {
            Ok(()) => write!(f, "; memory locked"),
            Err(e) => write!(f, "; mlockall refused ({e}); page faults may add latency"),
        }
    }
}

/// Asks for SCHED_FIFO at `priority` for the calling thread and locks all memory.
pub fn request_realtime(priority: i32) -> RealtimeSetup {
    let last_error = || std::io::Error::last_os_error().to_string();
    let param = libc::sched_param { sched_priority: priority };
    // Safety: plain syscalls on the calling thread with a valid parameter block.
    let fifo = unsafe { libc::sched_setscheduler(0, libc::SCHED_FIFO, &param) };
    let sched_fifo = if fifo == 0 { Ok(priority) } else { Err(last_error()) };
    // Safety: as above.
    let lock = unsafe { libc::mlockall(libc::MCL_CURRENT | libc::MCL_FUTURE) };
    let mlockall = if lock == 0 { Ok(()) } else { Err(last_error()) };
    RealtimeSetup { sched_fifo, mlockall }
}

/// The monotonic clock, in nanoseconds, with absolute sleeps.
pub mod clock {
    fn to_ns(ts: &libc::timespec) -> u64 {
        ts.tv_sec as u64 * 1_000_000_000 + ts.tv_nsec as u64
    }

    /// Nanoseconds on CLOCK_MONOTONIC.
    pub fn now_ns() -> u64 {
        let mut ts = libc::timespec { tv_sec: 0, tv_nsec: 0 };
        // Safety: `ts` is a valid out-parameter.
        unsafe { libc::clock_gettime(libc::CLOCK_MONOTONIC, &mut ts) };
        to_ns(&ts)
    }

    /// Sleeps until CLOCK_MONOTONIC reaches `deadline_ns` (returns at once if it has).
    pub fn sleep_until_ns(deadline_ns: u64) {
        let ts = libc::timespec {
            tv_sec: (deadline_ns / 1_000_000_000) as libc::time_t,
            tv_nsec: (deadline_ns % 1_000_000_000) as libc::c_long,
        };
        // Safety: valid timespec; a signal interruption (EINTR) just retries.
        while unsafe { libc::clock_nanosleep(libc::CLOCK_MONOTONIC, libc::TIMER_ABSTIME, &ts, std::ptr::null_mut()) }
            == libc::EINTR
        {}
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn latency_samples_keep_the_newest_and_summarise_them() {
        let mut samples = LatencySamples::with_capacity(4);
        for ms in [9, 1, 2, 3] {
            samples.record(ms * 1_000_000);
        }
        assert_eq!(samples.summary(), Percentiles { p50: 3000, p99: 9000, max: 9000 });
        // Full: the oldest (9 ms) goes first.
        samples.record(4_000_000);
        assert_eq!(samples.summary(), Percentiles { p50: 3000, p99: 4000, max: 4000 });
        let capacity = samples.samples.capacity();
        samples.record(u64::MAX);
        assert_eq!(samples.summary().max, u32::MAX, "saturates instead of wrapping");
        assert_eq!(samples.samples.capacity(), capacity, "recording never grows the storage");
        samples.clear();
        assert_eq!(samples.summary(), Percentiles::default());
    }
}
