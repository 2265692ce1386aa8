//! How the controller and the robot's nodes reach the CAN bus, and an in-process bus for lockstep runs.

use heapless::Deque;

use crate::Error;
use crate::can::RawFrame;

/// A CAN bus endpoint, whatever carries it (in-process queues, SocketCAN, a fault injector).
pub trait CanBus {
    /// The transport's error.
    type Error: core::fmt::Debug;
    /// Queues one frame for transmission; never blocks.
    fn send(&mut self, frame: &RawFrame) -> Result<(), Self::Error>;
    /// Takes one received frame if any is waiting; never blocks.
    fn try_recv(&mut self) -> Result<Option<RawFrame>, Self::Error>;
}

/// The two sides of an in-process bus.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Side {
    /// The controller.
    Controller,
    /// All of the robot's nodes.
    Robot,
}

/// A bus between the controller and the robot's nodes held in memory: two fixed queues of `N` frames.
///
/// Like a real bus, each side receives what the other sent, in order; a full queue refuses the
/// frame with [`Error::BusOverflow`] (as a CAN controller's full transmit buffer would).
pub struct InProcessBus<const N: usize> {
    to_controller: Deque<RawFrame, N>,
    to_robot: Deque<RawFrame, N>,
}

impl<const N: usize> Default for InProcessBus<N> {
    fn default() -> Self {
        Self::new()
    }
}

impl<const N: usize> InProcessBus<N> {
    /// An empty bus.
    pub const fn new() -> Self {
        Self { to_controller: Deque::new(), to_robot: Deque::new() }
    }

    /// The endpoint of one side, borrowing the bus while it is used.
    pub fn endpoint(&mut self, side: Side) -> Endpoint<'_, N> {
        Endpoint { bus: self, side }
    }

    /// Frames waiting for each side: (controller, robot).
    pub fn pending(&self) -> (usize, usize) {
        (self.to_controller.len(), self.to_robot.len())
    }
}

/// One side's view of an [`InProcessBus`].
pub struct Endpoint<'a, const N: usize> {
    bus: &'a mut InProcessBus<N>,
    side: Side,
}

impl<const N: usize> CanBus for Endpoint<'_, N> {
    type Error = Error;

    fn send(&mut self, frame: &RawFrame) -> Result<(), Error> {
        let queue = match self.side {
            Side::Controller => &mut self.bus.to_robot,
            Side::Robot => &mut self.bus.to_controller,
        };
        queue.push_back(*frame).map_err(|_| Error::BusOverflow)
    }

    fn try_recv(&mut self) -> Result<Option<RawFrame>, Error> {
        let queue = match self.side {
            Side::Controller => &mut self.bus.to_controller,
            Side::Robot => &mut self.bus.to_robot,
        };
        Ok(queue.pop_front())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn frames_cross_in_order_and_overflow_is_an_error() {
        let mut bus = InProcessBus::<2>::new();
        let a = RawFrame::new(0x080, &[1, 0, 0, 0]).unwrap();
        let b = RawFrame::new(0x080, &[2, 0, 0, 0]).unwrap();
        {
            let mut c = bus.endpoint(Side::Controller);
            c.send(&a).unwrap();
            c.send(&b).unwrap();
            assert_eq!(c.send(&a), Err(Error::BusOverflow));
            assert_eq!(c.try_recv(), Ok(None));
        }
        let mut r = bus.endpoint(Side::Robot);
        assert_eq!(r.try_recv(), Ok(Some(a)));
        assert_eq!(r.try_recv(), Ok(Some(b)));
        assert_eq!(r.try_recv(), Ok(None));
    }
}
