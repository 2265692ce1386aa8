//! The learner link for leaving the machine: authenticated and encrypted with Noise
//! (`Noise_NNpsk0_25519_ChaChaPoly_BLAKE2s`: fresh ephemeral keys each connection, and a
//! pre-shared key that both ends must hold).
//!
//! The handshake comes before any other message; the prologue binds the learner-link protocol
//! version, so a peer without the key or of another version cannot complete it. After it, each
//! message goes on the TCP stream as a two-byte big-endian length, its nonce (eight bytes,
//! big-endian, one more than the sender's last) and the Noise transport message encrypted
//! under that nonce. A message whose nonce is not above the last one accepted (a replay), or
//! that fails to authenticate (tampered with, or of another session), is dropped and counted
//! ([`LinkEnd::dropped`]), and the stream goes on with the next; to the controller it is an
//! action that never came, so it holds zero velocity. (With implicit nonces, one dropped
//! message would make every later one fail.) A length that no message can have means the
//! stream cannot be followed any more: the link is closed.

use std::io::{ErrorKind, Read, Write};
use std::marker::PhantomData;
use std::net::TcpStream;
use std::path::Path;
use std::time::Duration;

use protocol::link::{ControllerMsg, LearnerMsg, MAX_MESSAGE_LEN, WireMessage, decode, encode};
use rt_controller::link::LinkEnd;

use crate::Error;

/// The Noise protocol of the link.
pub const NOISE_PARAMS: &str = "Noise_NNpsk0_25519_ChaChaPoly_BLAKE2s";
/// Bytes of a pre-shared key.
pub const KEY_LEN: usize = 32;
/// Authentication tag of every Noise message.
const TAG_LEN: usize = 16;
/// Bytes of a transport message's explicit nonce.
const NONCE_LEN: usize = 8;
/// The shortest transport message: a nonce and the tag of an empty payload.
const MIN_SEALED: usize = NONCE_LEN + TAG_LEN;
/// The longest transport message: a nonce, the longest link message and its tag.
const MAX_SEALED: usize = NONCE_LEN + MAX_MESSAGE_LEN + TAG_LEN;
/// The longest handshake message of the pattern: an ephemeral public key and an empty payload's tag.
const MAX_HANDSHAKE: usize = 32 + TAG_LEN;
/// Bytes read ahead of decoding.
const INBOX_LEN: usize = 16 * (2 + MAX_SEALED);
/// How long either side waits for the other's handshake message.
const HANDSHAKE_TIMEOUT: Duration = Duration::from_secs(5);

/// A pre-shared key: 32 bytes, stored as 64 hexadecimal digits in a file of its own.
#[derive(Clone, PartialEq, Eq)]
pub struct LinkKey([u8; KEY_LEN]);

impl std::fmt::Debug for LinkKey {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("LinkKey(…)")
    }
}

impl LinkKey {
    /// Reads a key file: 64 hexadecimal digits, surrounding white space ignored.
    pub fn read(path: &Path) -> Result<Self, Error> {
        let text = std::fs::read_to_string(path).map_err(|e| Error::file(path, e))?;
        let bad = |message: &str| Error::Format { path: path.display().to_string(), message: message.into() };
        let digits = text.trim();
        if digits.len() != 2 * KEY_LEN || !digits.bytes().all(|b| b.is_ascii_hexdigit()) {
            return Err(bad("not a link key: expected 64 hexadecimal digits (`peg keygen` writes one)"));
        }
        let mut key = [0u8; KEY_LEN];
        for (byte, pair) in key.iter_mut().zip(digits.as_bytes().chunks(2)) {
            let pair = std::str::from_utf8(pair).map_err(|_| bad("not a link key"))?;
            *byte = u8::from_str_radix(pair, 16).map_err(|_| bad("not a link key"))?;
        }
        Ok(Self(key))
    }

    /// A new random key written to `path`, readable by its owner alone; an existing file is
    /// never overwritten.
    pub fn generate(path: &Path) -> Result<Self, Error> {
        use std::os::unix::fs::OpenOptionsExt;
        let mut key = [0u8; KEY_LEN];
        let random = Path::new("/dev/urandom");
        std::fs::File::open(random).and_then(|mut f| f.read_exact(&mut key)).map_err(|e| Error::file(random, e))?;
        let text: String = key.iter().map(|b| format!("{b:02x}")).chain(["\n".to_string()]).collect();
        let mut file = std::fs::OpenOptions::new()
            .write(true)
            .create_new(true)
            .mode(0o600)
            .open(path)
            .map_err(|e| Error::file(path, e))?;
        file.write_all(text.as_bytes()).and_then(|()| file.sync_all()).map_err(|e| Error::file(path, e))?;
        Ok(Self(key))
    }

    fn builder(&self) -> Result<snow::Builder<'_>, snow::Error> {
        let params = NOISE_PARAMS.parse()?;
        snow::Builder::new(params).psk(0, &self.0)?.prologue(PROLOGUE)
    }
}

/// Bound into every handshake: the link's name and protocol version (a test keeps the two in
/// step).
const PROLOGUE: &[u8] = b"peg-cell learner link, protocol version 1";

/// A link end over TCP, encrypted and authenticated with Noise.
pub struct NoiseTcp<Tx, Rx> {
    stream: TcpStream,
    transport: snow::StatelessTransportState,
    /// The nonce of the next message sent.
    send_nonce: u64,
    /// The nonce of the last message accepted (none yet: `None`).
    received_nonce: Option<u64>,
    inbox: Box<[u8; INBOX_LEN]>,
    inbox_len: usize,
    dropped: u64,
    _types: PhantomData<fn(Tx) -> Rx>,
}

/// The controller's (cell's) end.
pub type NoiseControllerEnd = NoiseTcp<ControllerMsg, LearnerMsg>;
/// A learner's end.
pub type NoiseLearnerEnd = NoiseTcp<LearnerMsg, ControllerMsg>;

/// A failed handshake: not a lost link (trying again would not help), but a peer without the
/// key, of another protocol version, or not speaking Noise.
fn handshake_error(e: impl std::fmt::Display) -> Error {
    Error::Controller(rt_controller::Error::Handshake(format!(
        "Noise handshake failed (a peer without the key, of another protocol version, or not encrypting?): {e}"
    )))
}

impl<Tx: WireMessage, Rx: WireMessage> NoiseTcp<Tx, Rx> {
    /// The learner's side: starts the handshake on a connected stream.
    pub fn initiate(mut stream: TcpStream, key: &LinkKey) -> Result<Self, Error> {
        let mut handshake = key.builder().and_then(snow::Builder::build_initiator).map_err(handshake_error)?;
        let mut message = [0u8; MAX_HANDSHAKE];
        let n = handshake.write_message(&[], &mut message).map_err(handshake_error)?;
        write_framed(&mut stream, &message[..n])?;
        let reply = read_handshake(&mut stream)?;
        handshake.read_message(&reply, &mut [0u8; MAX_HANDSHAKE]).map_err(handshake_error)?;
        Self::established(stream, handshake)
    }

    /// The cell's side: answers the handshake of a stream just accepted.
    pub fn respond(mut stream: TcpStream, key: &LinkKey) -> Result<Self, Error> {
        let mut handshake = key.builder().and_then(snow::Builder::build_responder).map_err(handshake_error)?;
        let first = read_handshake(&mut stream)?;
        handshake.read_message(&first, &mut [0u8; MAX_HANDSHAKE]).map_err(handshake_error)?;
        let mut message = [0u8; MAX_HANDSHAKE];
        let n = handshake.write_message(&[], &mut message).map_err(handshake_error)?;
        write_framed(&mut stream, &message[..n])?;
        Self::established(stream, handshake)
    }

    fn established(stream: TcpStream, handshake: snow::HandshakeState) -> Result<Self, Error> {
        stream.set_nodelay(true)?;
        stream.set_read_timeout(None)?;
        Ok(Self {
            stream,
            transport: handshake.into_stateless_transport_mode().map_err(handshake_error)?,
            send_nonce: 0,
            received_nonce: None,
            inbox: Box::new([0; INBOX_LEN]),
            inbox_len: 0,
            dropped: 0,
            _types: PhantomData,
        })
    }

    /// The first whole message in the inbox, decrypted and decoded; those that fail to
    /// authenticate or decode are dropped on the way.
    fn next_buffered(&mut self) -> Result<Option<Rx>, rt_controller::Error> {
        loop {
            if self.inbox_len < 2 {
                return Ok(None);
            }
            let len = usize::from(u16::from_be_bytes([self.inbox[0], self.inbox[1]]));
            if !(MIN_SEALED..=MAX_SEALED).contains(&len) {
                // No message has this length: the stream cannot be followed.
                return Err(rt_controller::Error::LinkClosed);
            }
            if self.inbox_len < 2 + len {
                return Ok(None);
            }
            let sealed = &self.inbox[2..2 + len];
            let mut nonce = [0u8; NONCE_LEN];
            nonce.copy_from_slice(&sealed[..NONCE_LEN]);
            let nonce = u64::from_be_bytes(nonce);
            let mut plain = [0u8; MAX_MESSAGE_LEN];
            let fresh = self.received_nonce.is_none_or(|last| nonce > last);
            let opened = fresh
                .then(|| self.transport.read_message(nonce, &sealed[NONCE_LEN..], &mut plain).ok())
                .flatten()
                .and_then(|n| decode::<Rx>(&plain[..n]).ok());
            self.inbox.copy_within(2 + len..self.inbox_len, 0);
            self.inbox_len -= 2 + len;
            match opened {
                Some(msg) => {
                    self.received_nonce = Some(nonce);
                    return Ok(Some(msg));
                }
                None => self.dropped += 1,
            }
        }
    }

    /// Reads what the socket has (waiting per the socket's timeout), then decodes.
    fn fill_and_decode(&mut self) -> Result<Option<Rx>, rt_controller::Error> {
        if let Some(m) = self.next_buffered()? {
            return Ok(Some(m));
        }
        loop {
            match self.stream.read(&mut self.inbox[self.inbox_len..]) {
                Ok(0) => return Err(rt_controller::Error::LinkClosed),
                Ok(n) => {
                    self.inbox_len += n;
                    if let Some(m) = self.next_buffered()? {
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

impl<Tx: WireMessage, Rx: WireMessage> LinkEnd<Tx, Rx> for NoiseTcp<Tx, Rx> {
    fn send(&mut self, msg: &Tx) -> Result<(), rt_controller::Error> {
        let mut plain = [0u8; MAX_MESSAGE_LEN];
        let plain = encode(msg, &mut plain)?;
        let mut out = [0u8; 2 + MAX_SEALED];
        let nonce = self.send_nonce;
        out[2..2 + NONCE_LEN].copy_from_slice(&nonce.to_be_bytes());
        let n = self.transport.write_message(nonce, plain, &mut out[2 + NONCE_LEN..]).map_err(std::io::Error::other)?;
        self.send_nonce += 1;
        let len = NONCE_LEN + n;
        out[..2].copy_from_slice(&(len as u16).to_be_bytes());
        self.stream.write_all(&out[..2 + len]).map_err(|e| match e.kind() {
            ErrorKind::BrokenPipe | ErrorKind::ConnectionReset => rt_controller::Error::LinkClosed,
            _ => rt_controller::Error::Io(e),
        })
    }

    fn try_recv(&mut self) -> Result<Option<Rx>, rt_controller::Error> {
        self.stream.set_nonblocking(true)?;
        let r = self.fill_and_decode();
        self.stream.set_nonblocking(false)?;
        r
    }

    fn recv_timeout(&mut self, timeout: Duration) -> Result<Option<Rx>, rt_controller::Error> {
        if let Some(m) = self.next_buffered()? {
            return Ok(Some(m));
        }
        self.stream.set_read_timeout(Some(timeout.max(Duration::from_micros(1))))?;
        self.fill_and_decode()
    }

    fn dropped(&self) -> u64 {
        self.dropped
    }
}

fn write_framed(stream: &mut TcpStream, message: &[u8]) -> Result<(), Error> {
    let mut out = [0u8; 2 + MAX_HANDSHAKE];
    out[..2].copy_from_slice(&(message.len() as u16).to_be_bytes());
    out[2..2 + message.len()].copy_from_slice(message);
    Ok(stream.write_all(&out[..2 + message.len()])?)
}

/// One handshake message, within [`HANDSHAKE_TIMEOUT`].
fn read_handshake(stream: &mut TcpStream) -> Result<Vec<u8>, Error> {
    stream.set_read_timeout(Some(HANDSHAKE_TIMEOUT))?;
    let mut len = [0u8; 2];
    stream.read_exact(&mut len).map_err(handshake_error)?;
    let len = usize::from(u16::from_be_bytes(len));
    if len > MAX_HANDSHAKE {
        return Err(handshake_error(format!("a handshake message of {len} bytes")));
    }
    let mut message = vec![0u8; len];
    stream.read_exact(&mut message).map_err(handshake_error)?;
    Ok(message)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_prologue_names_the_protocol_version_in_use() {
        let version = protocol::link::PROTOCOL_VERSION.to_string();
        assert!(PROLOGUE.ends_with(format!("protocol version {version}").as_bytes()));
    }
}
