//! Fault injection between the robot bus and the controller.
//!
//! A [`FaultInjector`] keeps the faults' state (delayed frames, the frame held back for
//! reordering, its random stream); a [`Faulty`] bus puts it in front of a bus endpoint, sharing it
//! with whoever reports on it. Faults act on what the controller receives; the controller's own
//! frames pass, its SYNC frames mark the ticks that delays count in, and its cell resets mark
//! episode starts, so a plan can be armed a number of ticks into each episode.

use std::cell::RefCell;
use std::collections::VecDeque;
use std::rc::Rc;

use protocol::bus::CanBus;
use protocol::can::{Frame, Node, RawFrame};

/// Which faults to inject, and how often. Probabilities are per received frame.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct FaultPlan {
    /// Drop a frame.
    pub drop: f64,
    /// Hold every frame back this many ticks.
    pub delay_ticks: u32,
    /// Flip one random bit of a frame's data.
    pub corrupt: f64,
    /// Swap a frame with the next one.
    pub reorder: f64,
    /// Deliver a frame twice.
    pub duplicate: f64,
    /// Drop everything this node sends.
    pub silent: Option<Node>,
    /// Frames at the highest-priority ids (0x001…) injected per tick.
    pub flood_per_tick: u32,
}

/// What the injector did (also what each line of the controller's tick log carries).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
pub struct FaultStats {
    /// Frames dropped (including a silent node's).
    pub dropped: u64,
    /// Frames delayed.
    pub delayed: u64,
    /// Frames corrupted.
    pub corrupted: u64,
    /// Frames reordered.
    pub reordered: u64,
    /// Frames duplicated.
    pub duplicated: u64,
    /// Flood frames injected.
    pub flooded: u64,
    /// State frames (joint, gripper, wrist, peg) that were dropped or delayed.
    pub state_frames_lost: u64,
}

/// The faults' state across calls.
pub struct FaultInjector {
    plan: FaultPlan,
    rng: u64,
    tick: u64,
    delayed: VecDeque<(u64, RawFrame)>,
    ready: VecDeque<RawFrame>,
    held: Option<RawFrame>,
    stats: FaultStats,
    /// Ticks into each episode before the plan applies (`None`: from the start).
    arm_after: Option<u64>,
    /// SYNCs since the last cell reset.
    episode_ticks: u64,
    /// The tick byte of the last SYNC.
    sync_tick: u8,
    /// Ids of this tick's state frames handed to the controller so far.
    delivered: Vec<u16>,
}

impl FaultInjector {
    /// An injector following `plan`, its random stream seeded with `seed`.
    pub fn new(plan: FaultPlan, seed: u64) -> Self {
        Self {
            plan,
            rng: seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) | 1,
            tick: 0,
            delayed: VecDeque::new(),
            ready: VecDeque::new(),
            held: None,
            stats: FaultStats::default(),
            arm_after: None,
            episode_ticks: 0,
            sync_tick: 0,
            delivered: Vec::new(),
        }
    }

    /// The plan applies only from `ticks` SYNCs after each cell reset; before that every frame
    /// passes untouched.
    pub fn arm_after_reset(mut self, ticks: u64) -> Self {
        self.arm_after = Some(ticks);
        self
    }

    /// Whether the plan applies now.
    pub fn active(&self) -> bool {
        self.arm_after.is_none_or(|t| self.episode_ticks >= t)
    }

    /// How many distinct state frames of the current tick have been handed to the controller:
    /// all of them means the controller had what it needed, whatever the faults did.
    pub fn state_frames_delivered(&self) -> usize {
        self.delivered.len()
    }

    /// Shares the injector so it can sit in front of a bus and still be read.
    pub fn shared(self) -> Rc<RefCell<Self>> {
        Rc::new(RefCell::new(self))
    }

    /// What it has done so far.
    pub fn stats(&self) -> FaultStats {
        self.stats
    }

    /// Changes the plan (faults can start mid-run).
    pub fn set_plan(&mut self, plan: FaultPlan) {
        self.plan = plan;
    }

    fn uniform(&mut self) -> f64 {
        // xorshift64*: fast, reproducible, good enough for fault coin flips.
        self.rng ^= self.rng >> 12;
        self.rng ^= self.rng << 25;
        self.rng ^= self.rng >> 27;
        (self.rng.wrapping_mul(0x2545_F491_4F6C_DD1D) >> 11) as f64 / (1u64 << 53) as f64
    }

    fn on_sent(&mut self, frame: &RawFrame) {
        match Frame::decode(frame) {
            Ok(Frame::CellReset { .. }) => self.episode_ticks = 0,
            Ok(Frame::Sync { tick }) => {
                self.sync_tick = tick as u8;
                self.on_sync();
            }
            _ => {}
        }
    }

    fn on_sync(&mut self) {
        self.delivered.clear();
        self.tick += 1;
        self.episode_ticks += 1;
        if self.active() {
            for i in 0..self.plan.flood_per_tick {
                let id = 0x001 + (i % 0x00F) as u16;
                if let Ok(f) = RawFrame::new(id, &[0xFF; 8]) {
                    self.ready.push_back(f);
                    self.stats.flooded += 1;
                }
            }
        }
        while let Some(&(due, f)) = self.delayed.front() {
            if due > self.tick {
                break;
            }
            self.delayed.pop_front();
            self.ready.push_back(f);
        }
    }

    /// Applies the plan to one received frame; what comes out goes to `ready`.
    fn on_received(&mut self, mut frame: RawFrame) {
        if !self.active() {
            self.ready.push_back(frame);
            return;
        }
        let p = self.plan;
        let decoded = Frame::decode(&frame);
        let is_state = decoded.as_ref().ok().and_then(state_tick).is_some();
        let silenced = p.silent.is_some_and(|node| decoded.is_ok_and(|f| f.sender() == node));
        if silenced || (p.drop > 0.0 && self.uniform() < p.drop) {
            self.stats.dropped += 1;
            self.stats.state_frames_lost += u64::from(is_state);
            return;
        }
        if p.corrupt > 0.0 && self.uniform() < p.corrupt && frame.len > 0 {
            let bit = (self.uniform() * f64::from(frame.len) * 8.0) as usize;
            frame.data[bit / 8] ^= 1 << (bit % 8);
            self.stats.corrupted += 1;
        }
        if p.delay_ticks > 0 {
            self.delayed.push_back((self.tick + u64::from(p.delay_ticks), frame));
            self.stats.delayed += 1;
            self.stats.state_frames_lost += u64::from(is_state);
            return;
        }
        let duplicate = p.duplicate > 0.0 && self.uniform() < p.duplicate;
        if let Some(previous) = self.held.take() {
            self.ready.push_back(frame);
            self.ready.push_back(previous);
        } else if p.reorder > 0.0 && self.uniform() < p.reorder {
            self.held = Some(frame);
            self.stats.reordered += 1;
        } else {
            self.ready.push_back(frame);
        }
        if duplicate {
            self.ready.push_back(frame);
            self.stats.duplicated += 1;
        }
    }
}

/// The tick byte of a frame that carries a node's per-tick state (what the controller needs
/// every tick); `None` for every other frame.
fn state_tick(frame: &Frame) -> Option<u8> {
    match *frame {
        Frame::JointState { tick, .. }
        | Frame::JointTorque { tick, .. }
        | Frame::Gripper { tick, .. }
        | Frame::WristForce { tick, .. }
        | Frame::WristTorque { tick, .. }
        | Frame::PegPosition { tick, .. }
        | Frame::PegOrientation { tick, .. } => Some(tick),
        _ => None,
    }
}

/// An injector in front of a bus endpoint.
pub struct Faulty<B: CanBus> {
    injector: Rc<RefCell<FaultInjector>>,
    bus: B,
}

impl<B: CanBus> Faulty<B> {
    /// `injector` in front of `bus`.
    pub fn new(injector: Rc<RefCell<FaultInjector>>, bus: B) -> Self {
        Self { injector, bus }
    }

    /// The bus behind the faults.
    pub fn into_inner(self) -> B {
        self.bus
    }
}

impl<B: CanBus> CanBus for Faulty<B> {
    type Error = B::Error;

    fn send(&mut self, frame: &RawFrame) -> Result<(), B::Error> {
        self.injector.borrow_mut().on_sent(frame);
        self.bus.send(frame)
    }

    fn try_recv(&mut self) -> Result<Option<RawFrame>, B::Error> {
        let mut injector = self.injector.borrow_mut();
        while injector.ready.is_empty() {
            match self.bus.try_recv()? {
                Some(frame) => injector.on_received(frame),
                None => {
                    // Nothing more this tick: a frame held for reordering goes out now.
                    if let Some(f) = injector.held.take() {
                        injector.ready.push_back(f);
                    }
                    break;
                }
            }
        }
        let frame = injector.ready.pop_front();
        if let Some(f) = &frame
            && let Ok(decoded) = Frame::decode(f)
            && state_tick(&decoded) == Some(injector.sync_tick)
            && !injector.delivered.contains(&f.id)
        {
            injector.delivered.push(f.id);
        }
        Ok(frame)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use protocol::bus::{InProcessBus, Side};

    fn frames(n: u8) -> Vec<RawFrame> {
        (0..n).map(|i| RawFrame::new(0x181, &[i, 0, 0, 0, 0, 0, 0, 0]).unwrap()).collect()
    }

    /// Sends `input` from the robot side and receives through the injector after one SYNC.
    fn pass(injector: &Rc<RefCell<FaultInjector>>, input: &[RawFrame]) -> Vec<RawFrame> {
        let mut bus = InProcessBus::<256>::new();
        {
            let sync = Frame::Sync { tick: 1 }.encode().unwrap();
            Faulty::new(injector.clone(), bus.endpoint(Side::Controller)).send(&sync).unwrap();
        }
        {
            let mut r = bus.endpoint(Side::Robot);
            for f in input {
                r.send(f).unwrap();
            }
            while r.try_recv().unwrap().is_some() {}
        }
        let mut faulty = Faulty::new(injector.clone(), bus.endpoint(Side::Controller));
        std::iter::from_fn(|| faulty.try_recv().unwrap()).collect()
    }

    fn injector(plan: FaultPlan, seed: u64) -> Rc<RefCell<FaultInjector>> {
        FaultInjector::new(plan, seed).shared()
    }

    #[test]
    fn no_plan_passes_everything_in_order() {
        let inj = injector(FaultPlan::default(), 1);
        assert_eq!(pass(&inj, &frames(10)), frames(10));
    }

    #[test]
    fn each_fault_does_what_it_says() {
        let input = frames(200);
        let drop = injector(FaultPlan { drop: 0.5, ..FaultPlan::default() }, 2);
        let out = pass(&drop, &input);
        assert!((70..130).contains(&out.len()), "{} of 200 survived", out.len());
        assert_eq!(drop.borrow().stats().dropped as usize, 200 - out.len());

        let corrupt = injector(FaultPlan { corrupt: 1.0, ..FaultPlan::default() }, 3);
        let out = pass(&corrupt, &input);
        assert_eq!(out.len(), 200);
        assert!(out.iter().zip(&input).all(|(a, b)| {
            let flipped: u32 = a.data.iter().zip(b.data).map(|(x, y)| (x ^ y).count_ones()).sum();
            flipped == 1
        }));

        let dup = injector(FaultPlan { duplicate: 1.0, ..FaultPlan::default() }, 4);
        assert_eq!(pass(&dup, &input[..5]).len(), 10);

        let reorder = injector(FaultPlan { reorder: 1.0, ..FaultPlan::default() }, 5);
        let out = pass(&reorder, &input[..4]);
        assert_eq!(out, vec![input[1], input[0], input[3], input[2]]);

        let flood = injector(FaultPlan { flood_per_tick: 30, ..FaultPlan::default() }, 6);
        let out = pass(&flood, &input[..3]);
        assert_eq!(out.len(), 33);
        assert!(out[..30].iter().all(|f| f.id < 0x010));
    }

    #[test]
    fn a_silent_node_and_delays() {
        let joint = RawFrame::new(0x181, &[0; 8]).unwrap();
        let gripper = protocol::can::Frame::Gripper { state: Default::default(), tick: 0 }.encode().unwrap();
        let silent = injector(FaultPlan { silent: Some(Node::Gripper), ..FaultPlan::default() }, 7);
        assert_eq!(pass(&silent, &[joint, gripper, joint]), vec![joint, joint]);

        let delay = injector(FaultPlan { delay_ticks: 1, ..FaultPlan::default() }, 8);
        assert!(pass(&delay, &[joint]).is_empty(), "delivered before its tick");
        assert_eq!(pass(&delay, &[]), vec![joint], "due one SYNC later");
    }

    #[test]
    fn an_armed_plan_waits_its_ticks_after_each_reset() {
        let gripper = Frame::Gripper { state: Default::default(), tick: 0 }.encode().unwrap();
        let inj = FaultInjector::new(FaultPlan { drop: 1.0, ..FaultPlan::default() }, 9).arm_after_reset(2).shared();
        let reset = Frame::CellReset { seed: 1, orientation: protocol::link::OrientationRequest::Right, sequence: 1 };
        let mut bus = InProcessBus::<4>::new();
        let send_reset = |bus: &mut InProcessBus<4>| {
            Faulty::new(inj.clone(), bus.endpoint(Side::Controller)).send(&reset.encode().unwrap()).unwrap();
        };
        send_reset(&mut bus);
        assert_eq!(pass(&inj, &[gripper]), vec![gripper], "tick 1 of the episode: not armed yet");
        assert!(!inj.borrow().active());
        assert_eq!(pass(&inj, &[gripper]), vec![], "tick 2: armed");
        assert!(inj.borrow().active());
        assert_eq!(inj.borrow().stats().state_frames_lost, 1);
        send_reset(&mut bus);
        assert_eq!(pass(&inj, &[gripper]), vec![gripper], "a new episode starts unarmed");
    }
}
