//! Learner-link transports: an in-process channel (the default, lockstep) and TCP (loopback or
//! further), both carrying the protocol's messages. Neither allocates per message.

use std::io::{ErrorKind, Read, Write};
use std::marker::PhantomData;
use std::net::TcpStream;
use std::sync::mpsc::{Receiver, RecvTimeoutError, SyncSender, TryRecvError, TrySendError, sync_channel};
use std::time::Duration;

use protocol::framing::FrameDecoder;
use protocol::link::{ControllerMsg, DECODER_LEN, LearnerMsg, MAX_FRAME_LEN, WireMessage, decode, encode_framed};

use crate::Error;

/// One end of the learner link: sends `Tx`, receives `Rx`.
pub trait LinkEnd<Tx, Rx> {
    /// Sends one message; never blocks for long (a full in-process queue is an error).
    fn send(&mut self, msg: &Tx) -> Result<(), Error>;
    /// Receives one message if one is waiting.
    fn try_recv(&mut self) -> Result<Option<Rx>, Error>;
    /// Receives one message, waiting at most `timeout`.
    fn recv_timeout(&mut self, timeout: Duration) -> Result<Option<Rx>, Error>;
    /// Messages that arrived damaged and were dropped so far.
    fn dropped(&self) -> u64 {
        0
    }
}

impl<Tx, Rx, T: LinkEnd<Tx, Rx> + ?Sized> LinkEnd<Tx, Rx> for Box<T> {
    fn send(&mut self, msg: &Tx) -> Result<(), Error> {
        (**self).send(msg)
    }

    fn try_recv(&mut self) -> Result<Option<Rx>, Error> {
        (**self).try_recv()
    }

    fn recv_timeout(&mut self, timeout: Duration) -> Result<Option<Rx>, Error> {
        (**self).recv_timeout(timeout)
    }

    fn dropped(&self) -> u64 {
        (**self).dropped()
    }
}

/// The controller's end of the link.
pub trait ControllerEnd: LinkEnd<ControllerMsg, LearnerMsg> {}
impl<T: LinkEnd<ControllerMsg, LearnerMsg>> ControllerEnd for T {}

/// A learner's end of the link.
pub trait LearnerEnd: LinkEnd<LearnerMsg, ControllerMsg> {}
impl<T: LinkEnd<LearnerMsg, ControllerMsg>> LearnerEnd for T {}

/// An in-process link end: two bounded channels, preallocated.
pub struct InProcess<Tx, Rx> {
    tx: SyncSender<Tx>,
    rx: Receiver<Rx>,
}

/// A connected pair of in-process ends, each queue holding `capacity` messages.
pub fn in_process(capacity: usize) -> (InProcess<ControllerMsg, LearnerMsg>, InProcess<LearnerMsg, ControllerMsg>) {
    let (to_learner, from_controller) = sync_channel(capacity);
    let (to_controller, from_learner) = sync_channel(capacity);
    (InProcess { tx: to_learner, rx: from_learner }, InProcess { tx: to_controller, rx: from_controller })
}

impl<Tx: Clone, Rx> LinkEnd<Tx, Rx> for InProcess<Tx, Rx> {
    fn send(&mut self, msg: &Tx) -> Result<(), Error> {
        match self.tx.try_send(msg.clone()) {
            Ok(()) => Ok(()),
            Err(TrySendError::Full(_)) => Err(Error::Io(std::io::Error::new(ErrorKind::WouldBlock, "link queue full"))),
            Err(TrySendError::Disconnected(_)) => Err(Error::LinkClosed),
        }
    }

    fn try_recv(&mut self) -> Result<Option<Rx>, Error> {
        match self.rx.try_recv() {
            Ok(m) => Ok(Some(m)),
            Err(TryRecvError::Empty) => Ok(None),
            Err(TryRecvError::Disconnected) => Err(Error::LinkClosed),
        }
    }

    fn recv_timeout(&mut self, timeout: Duration) -> Result<Option<Rx>, Error> {
        match self.rx.recv_timeout(timeout) {
            Ok(m) => Ok(Some(m)),
            Err(RecvTimeoutError::Timeout) => Ok(None),
            Err(RecvTimeoutError::Disconnected) => Err(Error::LinkClosed),
        }
    }
}

/// A link end over a TCP stream: each message one COBS + CRC-32 frame.
pub struct Tcp<Tx, Rx> {
    stream: TcpStream,
    decoder: Box<FrameDecoder<DECODER_LEN>>,
    read_buf: [u8; 512],
    read_len: usize,
    read_pos: usize,
    dropped: u64,
    _types: PhantomData<fn(Tx) -> Rx>,
}

impl<Tx: WireMessage, Rx: WireMessage> Tcp<Tx, Rx> {
    /// Wraps a connected stream (Nagle off: every message is latency-critical).
    pub fn new(stream: TcpStream) -> Result<Self, Error> {
        stream.set_nodelay(true)?;
        Ok(Self {
            stream,
            decoder: Box::new(FrameDecoder::new()),
            read_buf: [0; 512],
            read_len: 0,
            read_pos: 0,
            dropped: 0,
            _types: PhantomData,
        })
    }

    /// Decodes buffered bytes until a message is complete.
    fn next_buffered(&mut self) -> Option<Rx> {
        while self.read_pos < self.read_len {
            let byte = self.read_buf[self.read_pos];
            self.read_pos += 1;
            match self.decoder.push(byte) {
                None => {}
                Some(Ok(payload)) => match decode::<Rx>(payload) {
                    Ok(msg) => return Some(msg),
                    Err(_) => self.dropped += 1,
                },
                Some(Err(_)) => self.dropped += 1,
            }
        }
        None
    }

    /// Reads what the socket has (waiting per the socket's timeout), then decodes.
    fn fill_and_decode(&mut self) -> Result<Option<Rx>, Error> {
        if let Some(m) = self.next_buffered() {
            return Ok(Some(m));
        }
        loop {
            match self.stream.read(&mut self.read_buf) {
                Ok(0) => return Err(Error::LinkClosed),
                Ok(n) => {
                    self.read_len = n;
                    self.read_pos = 0;
                    if let Some(m) = self.next_buffered() {
                        return Ok(Some(m));
                    }
                }
                Err(e) if matches!(e.kind(), ErrorKind::WouldBlock | ErrorKind::TimedOut) => return Ok(None),
                Err(e) if e.kind() == ErrorKind::Interrupted => {}
                Err(e) => return Err(e.into()),
            }
        }
    }
}

impl<Tx: WireMessage, Rx: WireMessage> LinkEnd<Tx, Rx> for Tcp<Tx, Rx> {
    fn send(&mut self, msg: &Tx) -> Result<(), Error> {
        let mut out = [0u8; MAX_FRAME_LEN];
        let frame = encode_framed(msg, &mut out)?;
        self.stream.write_all(frame).map_err(|e| match e.kind() {
            ErrorKind::BrokenPipe | ErrorKind::ConnectionReset => Error::LinkClosed,
            _ => Error::Io(e),
        })
    }

    fn try_recv(&mut self) -> Result<Option<Rx>, Error> {
        self.stream.set_nonblocking(true)?;
        let r = self.fill_and_decode();
        self.stream.set_nonblocking(false)?;
        r
    }

    fn recv_timeout(&mut self, timeout: Duration) -> Result<Option<Rx>, Error> {
        if let Some(m) = self.next_buffered() {
            return Ok(Some(m));
        }
        self.stream.set_read_timeout(Some(timeout.max(Duration::from_micros(1))))?;
        self.fill_and_decode()
    }

    fn dropped(&self) -> u64 {
        self.dropped
    }
}

/// The controller's end over TCP.
pub type TcpControllerEnd = Tcp<ControllerMsg, LearnerMsg>;
/// A learner's end over TCP.
pub type TcpLearnerEnd = Tcp<LearnerMsg, ControllerMsg>;
