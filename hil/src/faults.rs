//! Fault injection between the robot bus and the controller.
//!
//! A [`FaultInjector`] keeps the faults' state (delayed frames, the frame held back for
//! reordering, its random stream); [`FaultInjector::wrap`] puts it in front of any bus endpoint for
//! one call. Faults act on what the controller receives; the controller's own frames pass, and its
//! SYNC frames mark the ticks that delays count in.

use std::collections::VecDeque;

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

/// What the injector did.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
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
        }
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

    /// This injector in front of `bus` for one use.
    pub fn wrap<'a, B: CanBus>(&'a mut self, bus: &'a mut B) -> Faulty<'a, B> {
        Faulty { injector: self, bus }
    }

    fn on_sent(&mut self, frame: &RawFrame) {
        if matches!(Frame::decode(frame), Ok(Frame::Sync { .. })) {
            self.tick += 1;
            for i in 0..self.plan.flood_per_tick {
                let id = 0x001 + (i % 0x00F) as u16;
                if let Ok(f) = RawFrame::new(id, &[0xFF; 8]) {
                    self.ready.push_back(f);
                    self.stats.flooded += 1;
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
    }

    /// Applies the plan to one received frame; what comes out goes to `ready`.
    fn on_received(&mut self, mut frame: RawFrame) {
        let p = self.plan;
        let silenced = p.silent.is_some_and(|node| Frame::decode(&frame).is_ok_and(|f| f.sender() == node));
        if silenced || (p.drop > 0.0 && self.uniform() < p.drop) {
            self.stats.dropped += 1;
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

/// An injector in front of a bus endpoint.
pub struct Faulty<'a, B: CanBus> {
    injector: &'a mut FaultInjector,
    bus: &'a mut B,
}

impl<B: CanBus> CanBus for Faulty<'_, B> {
    type Error = B::Error;

    fn send(&mut self, frame: &RawFrame) -> Result<(), B::Error> {
        self.injector.on_sent(frame);
        self.bus.send(frame)
    }

    fn try_recv(&mut self) -> Result<Option<RawFrame>, B::Error> {
        while self.injector.ready.is_empty() {
            match self.bus.try_recv()? {
                Some(frame) => self.injector.on_received(frame),
                None => {
                    // Nothing more this tick: a frame held for reordering goes out now.
                    if let Some(f) = self.injector.held.take() {
                        self.injector.ready.push_back(f);
                    }
                    break;
                }
            }
        }
        Ok(self.injector.ready.pop_front())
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
    fn pass(injector: &mut FaultInjector, input: &[RawFrame]) -> Vec<RawFrame> {
        let mut bus = InProcessBus::<256>::new();
        {
            let mut c = bus.endpoint(Side::Controller);
            let sync = Frame::Sync { tick: 1 }.encode().unwrap();
            injector.wrap(&mut c).send(&sync).unwrap();
        }
        {
            let mut r = bus.endpoint(Side::Robot);
            for f in input {
                r.send(f).unwrap();
            }
            while r.try_recv().unwrap().is_some() {}
        }
        let mut c = bus.endpoint(Side::Controller);
        let mut faulty = injector.wrap(&mut c);
        std::iter::from_fn(|| faulty.try_recv().unwrap()).collect()
    }

    #[test]
    fn no_plan_passes_everything_in_order() {
        let mut inj = FaultInjector::new(FaultPlan::default(), 1);
        assert_eq!(pass(&mut inj, &frames(10)), frames(10));
    }

    #[test]
    fn each_fault_does_what_it_says() {
        let input = frames(200);
        let mut drop = FaultInjector::new(FaultPlan { drop: 0.5, ..FaultPlan::default() }, 2);
        let out = pass(&mut drop, &input);
        assert!((70..130).contains(&out.len()), "{} of 200 survived", out.len());
        assert_eq!(drop.stats().dropped as usize, 200 - out.len());

        let mut corrupt = FaultInjector::new(FaultPlan { corrupt: 1.0, ..FaultPlan::default() }, 3);
        let out = pass(&mut corrupt, &input);
        assert_eq!(out.len(), 200);
        assert!(out.iter().zip(&input).all(|(a, b)| {
            let flipped: u32 = a.data.iter().zip(b.data).map(|(x, y)| (x ^ y).count_ones()).sum();
            flipped == 1
        }));

        let mut dup = FaultInjector::new(FaultPlan { duplicate: 1.0, ..FaultPlan::default() }, 4);
        assert_eq!(pass(&mut dup, &input[..5]).len(), 10);

        let mut reorder = FaultInjector::new(FaultPlan { reorder: 1.0, ..FaultPlan::default() }, 5);
        let out = pass(&mut reorder, &input[..4]);
        assert_eq!(out, vec![input[1], input[0], input[3], input[2]]);

        let mut flood = FaultInjector::new(FaultPlan { flood_per_tick: 30, ..FaultPlan::default() }, 6);
        let out = pass(&mut flood, &input[..3]);
        assert_eq!(out.len(), 33);
        assert!(out[..30].iter().all(|f| f.id < 0x010));
    }

    #[test]
    fn a_silent_node_and_delays() {
        let joint = RawFrame::new(0x181, &[0; 8]).unwrap();
        let gripper = protocol::can::Frame::Gripper { state: Default::default(), tick: 0 }.encode().unwrap();
        let mut silent = FaultInjector::new(FaultPlan { silent: Some(Node::Gripper), ..FaultPlan::default() }, 7);
        assert_eq!(pass(&mut silent, &[joint, gripper, joint]), vec![joint, joint]);

        let mut delay = FaultInjector::new(FaultPlan { delay_ticks: 1, ..FaultPlan::default() }, 8);
        assert!(pass(&mut delay, &[joint]).is_empty(), "delivered before its tick");
        assert_eq!(pass(&mut delay, &[]), vec![joint], "due one SYNC later");
    }
}
