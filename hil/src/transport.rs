//! Bus transports for the HIL processes: SocketCAN (the real thing, on vcan0 or a CAN adapter),
//! and CAN over UDP for a robot that lives outside the kernel that has the CAN bus.
//!
//! The UDP transport is the gateway the VM runner needs: under software emulation the guest runs
//! the physics about a hundred times slower than the host, far too slow for real time, so the
//! robot process runs on the host and a bridge process puts its frames on the guest's vcan0
//! (as a CAN-to-Ethernet gateway would on a real cell).

use std::collections::VecDeque;
use std::io::ErrorKind;
use std::net::{SocketAddr, UdpSocket};
use std::os::fd::AsRawFd;

use protocol::bus::CanBus;
use protocol::can::RawFrame;
use socketcan::{CanFrame, CanInterface, CanSocket, EmbeddedFrame, Frame as _, Socket, StandardId};

use crate::Error;

/// Whether this kernel has the CAN protocol family (`CONFIG_CAN`, module `can`).
pub fn can_available() -> bool {
    // Safety: a plain socket(2) call; the descriptor is closed right away.
    let fd = unsafe { libc::socket(libc::AF_CAN, libc::SOCK_RAW, libc::CAN_RAW) };
    if fd < 0 {
        return false;
    }
    // Safety: `fd` is the descriptor just opened.
    unsafe { libc::close(fd) };
    true
}

/// Makes sure the vcan interface `name` exists and is up, creating it over netlink if needed.
pub fn ensure_vcan(name: &str) -> Result<(), Error> {
    if !can_available() {
        return Err(Error::NoCan(
            "this kernel has no AF_CAN (CONFIG_CAN unset or the can module not loaded); \
             run the suite through the VM runner instead"
                .into(),
        ));
    }
    let interface = match CanInterface::open(name) {
        Ok(i) => i,
        Err(_) => CanInterface::create_vcan(name, None).map_err(|e| {
            Error::NoCan(format!(
                "cannot create {name} over netlink ({e}); creating links needs CAP_NET_ADMIN \
                 and the vcan module, or create it yourself: ip link add {name} type vcan"
            ))
        })?,
    };
    interface.bring_up().map_err(|e| Error::NoCan(format!("cannot bring {name} up: {e}")))
}

/// A classic CAN socket on one interface, non-blocking.
pub struct SocketCanBus {
    socket: CanSocket,
}

impl SocketCanBus {
    /// Opens `interface` (which must exist and be up).
    pub fn open(interface: &str) -> Result<Self, Error> {
        let socket = CanSocket::open(interface)
            .map_err(|e| Error::NoCan(format!("cannot open CAN interface {interface}: {e}")))?;
        socket.set_nonblocking(true)?;
        // A deep receive queue, so a stall of the reader (a slow guest, a page fault) delays
        // frames instead of losing them: SO_RCVBUFFORCE where privileged, else up to rmem_max.
        let size: libc::c_int = 4 << 20;
        for option in [libc::SO_RCVBUFFORCE, libc::SO_RCVBUF] {
            // Safety: setsockopt on our own descriptor with a valid int.
            let done = unsafe {
                libc::setsockopt(
                    socket.as_raw_fd(),
                    libc::SOL_SOCKET,
                    option,
                    (&size as *const libc::c_int).cast(),
                    std::mem::size_of::<libc::c_int>() as libc::socklen_t,
                )
            };
            if done == 0 {
                break;
            }
        }
        Ok(Self { socket })
    }

    /// The socket's descriptor, for poll(2).
    pub fn raw_fd(&self) -> i32 {
        self.socket.as_raw_fd()
    }
}

impl CanBus for SocketCanBus {
    type Error = Error;

    fn send(&mut self, frame: &RawFrame) -> Result<(), Error> {
        let id = StandardId::new(frame.id).ok_or(Error::BadFrame("identifier above 0x7FF"))?;
        let can = CanFrame::new(id, frame.payload()).ok_or(Error::BadFrame("more than 8 data bytes"))?;
        // A full transmit queue refuses the frame (the caller counts it), as on real hardware.
        self.socket.write_frame(&can).map_err(Error::Io)
    }

    fn try_recv(&mut self) -> Result<Option<RawFrame>, Error> {
        loop {
            match self.socket.read_frame() {
                Ok(CanFrame::Data(f)) => {
                    // Extended identifiers are not on our bus map; they are skipped like any
                    // foreign traffic.
                    let Some(id) = u16::try_from(f.raw_id()).ok().filter(|_| !f.is_extended()) else {
                        continue;
                    };
                    return RawFrame::new(id, f.data()).map(Some).map_err(|_| Error::BadFrame("invalid frame"));
                }
                // Remote and error frames carry no data for us.
                Ok(_) => continue,
                Err(e) if e.kind() == ErrorKind::WouldBlock => return Ok(None),
                Err(e) => return Err(Error::Io(e)),
            }
        }
    }
}

/// Bytes of one frame in a UDP datagram: identifier (u16, little endian), length, 8 data bytes.
pub const UDP_RECORD: usize = 11;
/// Frames per datagram, at most (keeps a datagram inside one Ethernet MTU).
pub const UDP_FRAMES_PER_DATAGRAM: usize = 128;

/// CAN frames over UDP, batched: frames sent are buffered and leave in one datagram when
/// [`UdpCanBus::flush`] is called, when the batch is full, or when `try_recv` finds nothing more
/// to read (the end of a burst of answers). The peer is fixed, or learnt from the last datagram.
pub struct UdpCanBus {
    socket: UdpSocket,
    peer: Option<SocketAddr>,
    outgoing: Vec<u8>,
    incoming: VecDeque<RawFrame>,
    /// Records that failed to decode (dropped).
    pub bad_records: u64,
}

impl UdpCanBus {
    /// A bus on `socket` (made non-blocking) talking to `peer`, or to whoever last sent to it.
    pub fn new(socket: UdpSocket, peer: Option<SocketAddr>) -> Result<Self, Error> {
        socket.set_nonblocking(true)?;
        Ok(Self {
            socket,
            peer,
            outgoing: Vec::with_capacity(UDP_RECORD * UDP_FRAMES_PER_DATAGRAM),
            incoming: VecDeque::new(),
            bad_records: 0,
        })
    }

    /// The socket's descriptor, for poll(2).
    pub fn raw_fd(&self) -> i32 {
        self.socket.as_raw_fd()
    }

    /// Sends the peer an empty datagram, so it learns this socket's address.
    pub fn announce(&mut self) -> Result<(), Error> {
        if let Some(peer) = self.peer {
            self.socket.send_to(&[], peer)?;
        }
        Ok(())
    }

    /// Sends the buffered frames now (dropped if no peer is known yet).
    pub fn flush(&mut self) -> Result<(), Error> {
        if self.outgoing.is_empty() {
            return Ok(());
        }
        let result = match self.peer {
            Some(peer) => match self.socket.send_to(&self.outgoing, peer) {
                Ok(_) => Ok(()),
                // Nobody listening yet (ICMP port unreachable): like a bus without nodes.
                Err(e) if e.kind() == ErrorKind::ConnectionRefused => Ok(()),
                Err(e) => Err(Error::Io(e)),
            },
            None => Ok(()),
        };
        self.outgoing.clear();
        result
    }

    fn receive_datagrams(&mut self) -> Result<(), Error> {
        let mut buffer = [0u8; UDP_RECORD * UDP_FRAMES_PER_DATAGRAM];
        loop {
            match self.socket.recv_from(&mut buffer) {
                Ok((n, from)) => {
                    self.peer = Some(from);
                    for record in buffer[..n].chunks(UDP_RECORD) {
                        match decode_record(record) {
                            Some(frame) => self.incoming.push_back(frame),
                            None => self.bad_records += 1,
                        }
                    }
                }
                Err(e) if e.kind() == ErrorKind::WouldBlock => return Ok(()),
                Err(e) if e.kind() == ErrorKind::ConnectionRefused => continue,
                Err(e) => return Err(Error::Io(e)),
            }
        }
    }
}

impl Drop for UdpCanBus {
    /// Frames still buffered go out: a frame logged as sent must not be lost at exit.
    fn drop(&mut self) {
        let _ = self.flush();
    }
}

fn encode_record(frame: &RawFrame, out: &mut Vec<u8>) {
    out.extend_from_slice(&frame.id.to_le_bytes());
    out.push(frame.len);
    out.extend_from_slice(&frame.data);
}

fn decode_record(record: &[u8]) -> Option<RawFrame> {
    let &[lo, hi, len, ref data @ ..] = record else { return None };
    let data: &[u8; 8] = data.try_into().ok()?;
    RawFrame::new(u16::from_le_bytes([lo, hi]), data.get(..usize::from(len))?).ok()
}

impl CanBus for UdpCanBus {
    type Error = Error;

    fn send(&mut self, frame: &RawFrame) -> Result<(), Error> {
        encode_record(frame, &mut self.outgoing);
        if self.outgoing.len() >= UDP_RECORD * UDP_FRAMES_PER_DATAGRAM {
            self.flush()?;
        }
        Ok(())
    }

    fn try_recv(&mut self) -> Result<Option<RawFrame>, Error> {
        if self.incoming.is_empty() {
            self.receive_datagrams()?;
        }
        let frame = self.incoming.pop_front();
        if frame.is_none() {
            self.flush()?;
        }
        Ok(frame)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn records_round_trip_and_garbage_is_refused() {
        let frame = RawFrame::new(0x181, &[1, 2, 3]).unwrap();
        let mut bytes = Vec::new();
        encode_record(&frame, &mut bytes);
        assert_eq!(bytes.len(), UDP_RECORD);
        assert_eq!(decode_record(&bytes), Some(frame));
        assert_eq!(decode_record(&bytes[..5]), None, "short record");
        bytes[2] = 9;
        assert_eq!(decode_record(&bytes), None, "length above 8");
        bytes[2] = 3;
        bytes[1] = 0x08;
        assert_eq!(decode_record(&bytes), None, "identifier above 0x7FF");
    }

    #[test]
    fn frames_cross_udp_in_one_batch() {
        let a = UdpSocket::bind("127.0.0.1:0").unwrap();
        let b = UdpSocket::bind("127.0.0.1:0").unwrap();
        let b_addr = b.local_addr().unwrap();
        let mut sender = UdpCanBus::new(a, Some(b_addr)).unwrap();
        let mut receiver = UdpCanBus::new(b, None).unwrap();
        let frames: Vec<_> = (0..40u8).map(|i| RawFrame::new(0x180 + u16::from(i), &[i; 8]).unwrap()).collect();
        for f in &frames {
            sender.send(f).unwrap();
        }
        assert_eq!(sender.try_recv().unwrap(), None, "nothing to read; this flushes the batch");
        let mut got = Vec::new();
        let deadline = std::time::Instant::now() + std::time::Duration::from_secs(2);
        while got.len() < frames.len() && std::time::Instant::now() < deadline {
            if let Some(f) = receiver.try_recv().unwrap() {
                got.push(f);
            }
        }
        assert_eq!(got, frames);
        // The receiver learnt its peer and can answer.
        receiver.send(&frames[0]).unwrap();
        receiver.flush().unwrap();
        let deadline = std::time::Instant::now() + std::time::Duration::from_secs(2);
        let mut answer = None;
        while answer.is_none() && std::time::Instant::now() < deadline {
            answer = sender.try_recv().unwrap();
        }
        assert_eq!(answer, Some(frames[0]));
    }
}
