//! Cells as services. [`serve`] is `peg cell --listen`: one cell (the sim target and the
//! rt-controller in lockstep) behind a TCP listener, serving one learner connection at a time.
//! [`RemoteCell`] is a learner's side of one: it runs episodes over the link exactly as an
//! in-process rig does, and reconnects when the cell has gone and come back. Off this machine
//! the link must be encrypted and authenticated with a pre-shared key ([`crate::secure_link`]):
//! neither side will go without one.
//!
//! A cell that dies part way through an episode ends that episode where it stopped
//! ([`Error::Interrupted`] holds what was seen of it); the next episode waits for the cell
//! to be back, for at most the `reconnect_for` given to [`RemoteCell::new`].

use std::net::{SocketAddr, TcpListener, TcpStream, ToSocketAddrs};
use std::path::Path;
use std::thread;
use std::time::{Duration, Instant};

use rt_controller::link::{ControllerEnd, LearnerEnd, TcpControllerEnd, TcpLearnerEnd};

use crate::Error;
use crate::policy::{EpisodeOutcome, EpisodeRequest, LearnerSession, Policy};
use crate::rewards::TaskGeometry;
use crate::rig::{LockstepRig, RigConfig};
use crate::secure_link::{LinkKey, NoiseControllerEnd, NoiseLearnerEnd};

/// How long a learner waits for any message of a remote cell before calling it lost.
const MESSAGE_TIMEOUT: Duration = Duration::from_secs(30);
/// The longest pause between two connection attempts.
const MAX_BACKOFF: Duration = Duration::from_secs(2);

/// Serves learner connections on `listener`, one after another, for ever: each gets a fresh
/// controller and cell. With a `key`, every connection must complete the Noise handshake
/// first ([`crate::secure_link`]). `log` hears of every connection, refused handshake, episode
/// start and end, dropped message, and error; a connection that fails is logged and the next
/// one is served.
pub fn serve(
    config: &RigConfig,
    listener: &TcpListener,
    key: Option<&LinkKey>,
    mut log: impl FnMut(&str),
) -> Result<(), Error> {
    loop {
        let (stream, peer) = listener.accept()?;
        log(&format!("{peer}: connected"));
        let mut peer_log = |line: &str| log(&format!("{peer}: {line}"));
        let served = match key {
            Some(key) => match NoiseControllerEnd::respond(stream, key) {
                Ok(link) => serve_link(config, link, &mut peer_log),
                Err(e) => {
                    peer_log(&format!("refused: {e}"));
                    continue;
                }
            },
            None => TcpControllerEnd::new(stream)
                .map_err(Error::from)
                .and_then(|link| serve_link(config, link, &mut peer_log)),
        };
        match served {
            Ok(()) => peer_log("the learner hung up"),
            Err(e) => peer_log(&e.to_string()),
        }
    }
}

/// Serves one learner on `link` until it hangs up.
pub fn serve_link<L: ControllerEnd>(config: &RigConfig, link: L, mut log: impl FnMut(&str)) -> Result<(), Error> {
    let mut rig = LockstepRig::new(config, link)?;
    let mut dropped = 0;
    rig.serve(|_, report| {
        if report.stats.link_dropped > dropped {
            let refused = report.stats.link_dropped - dropped;
            dropped = report.stats.link_dropped;
            log(&format!("{refused} learner message(s) refused: not authentic or not decodable ({dropped} so far)"));
        }
        if let Some(tag) = report.tag.filter(|t| t.tick == 0) {
            log(&format!("episode {} started", tag.episode));
        }
        if let (Some(tag), Some(end)) = (report.tag, report.output.end) {
            log(&format!("episode {} ended at tick {}: {:?}", tag.episode, tag.tick, end));
        }
    })
}

/// A learner's connection to a cell served by [`serve`], made on first use and again after
/// the cell was lost.
pub struct RemoteCell {
    address: CellAddress,
    geometry: TaskGeometry,
    digest: u64,
    key: Option<LinkKey>,
    reconnect_for: Duration,
    session: Option<LearnerSession<Box<dyn LearnerEnd + Send>>>,
}

impl RemoteCell {
    /// A cell at `address`, for a learner built for `rig` (the cell must run the same
    /// controller configuration, and its rewards are computed with `rig`'s geometry), over a
    /// link encrypted with `key` (required unless the cell is on this machine); after a loss it
    /// is waited for at most `reconnect_for`.
    pub fn new(address: CellAddress, rig: &RigConfig, key: Option<LinkKey>, reconnect_for: Duration) -> Self {
        let (geometry, digest) = (TaskGeometry::of_cell(&rig.cell), rig.controller.digest());
        Self { address, geometry, digest, key, reconnect_for, session: None }
    }

    /// Where the cell is.
    pub fn address(&self) -> &CellAddress {
        &self.address
    }

    /// Runs one episode with `policy`, connecting first if need be. A cell lost before the
    /// episode starts is waited for and the episode tried again; one lost part way gives
    /// [`Error::Interrupted`] with what was seen, and the next call reconnects.
    pub fn run_episode(&mut self, policy: &mut dyn Policy, request: &EpisodeRequest) -> Result<EpisodeOutcome, Error> {
        let deadline = Instant::now() + self.reconnect_for;
        loop {
            let result = match self.session.as_mut() {
                Some(session) => session.run_episode(policy, request),
                None => self.connect(deadline).and_then(|s| s.run_episode(policy, request)),
            };
            match result {
                Err(e) if e.is_link_lost() => {
                    self.session = None;
                    if matches!(e, Error::Interrupted(_)) || Instant::now() >= deadline {
                        return Err(e);
                    }
                }
                other => return other,
            }
        }
    }

    /// Connects and shakes hands, trying again (with a growing pause) until `deadline`.
    fn connect(&mut self, deadline: Instant) -> Result<&mut LearnerSession<Box<dyn LearnerEnd + Send>>, Error> {
        let mut pause = Duration::from_millis(50);
        let session = loop {
            let attempt = self.address.connect(self.key.is_some()).and_then(|stream| {
                let link: Box<dyn LearnerEnd + Send> = match &self.key {
                    Some(key) => Box::new(NoiseLearnerEnd::initiate(stream, key)?),
                    None => Box::new(TcpLearnerEnd::new(stream)?),
                };
                LearnerSession::connect(link, self.geometry, self.digest, MESSAGE_TIMEOUT)
            });
            match attempt {
                Ok(session) => break session,
                Err(e) if !e.is_link_lost() => return Err(e),
                Err(_) if Instant::now() + pause < deadline => {
                    thread::sleep(pause);
                    pause = (pause * 2).min(MAX_BACKOFF);
                }
                Err(e) => {
                    return Err(Error::Link(format!(
                        "cell {} unreachable for {:?}: {e}",
                        self.address, self.reconnect_for
                    )));
                }
            }
        };
        Ok(self.session.insert(session))
    }
}

/// A cell's address, `HOST:PORT` (a name or an IP address), checked when given and resolved
/// at every connection (a restarted cell may have moved).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct CellAddress(String);

impl CellAddress {
    /// Checks that `text` is `HOST:PORT` with a port from 1 to 65535.
    pub fn parse(text: &str) -> Result<Self, Error> {
        let text = text.trim();
        let bad = |why: &str| Error::Usage(format!("cell address {text:?}: {why} (expected HOST:PORT)"));
        let (host, port) = text.rsplit_once(':').ok_or_else(|| bad("no port"))?;
        let usable = match host.strip_prefix('[').and_then(|h| h.strip_suffix(']')) {
            Some(v6) => v6.parse::<std::net::Ipv6Addr>().is_ok(),
            None => !host.is_empty() && !host.contains([':', '[', ']']) && !host.contains(char::is_whitespace),
        };
        if !usable {
            return Err(bad("no usable host (an IPv6 address goes in brackets)"));
        }
        match port.parse::<u16>() {
            Ok(p) if p > 0 => Ok(Self(text.to_string())),
            _ => Err(bad("the port must be a number from 1 to 65535")),
        }
    }

    /// A comma-separated list, `ADDR,ADDR,…`.
    pub fn parse_list(text: &str) -> Result<Vec<Self>, Error> {
        let addresses =
            text.split(',').filter(|a| !a.trim().is_empty()).map(Self::parse).collect::<Result<Vec<_>, _>>()?;
        if addresses.is_empty() {
            return Err(Error::Usage("no cell address given".into()));
        }
        Ok(addresses)
    }

    /// A file of addresses: one per line; blank lines and lines starting with `#` are skipped.
    pub fn read_list(path: &Path) -> Result<Vec<Self>, Error> {
        let text = std::fs::read_to_string(path).map_err(|e| Error::file(path, e))?;
        let bad = |message: String| Error::Format { path: path.display().to_string(), message };
        let mut addresses = Vec::new();
        for (n, line) in text.lines().enumerate() {
            let line = line.trim();
            if line.is_empty() || line.starts_with('#') {
                continue;
            }
            addresses.push(Self::parse(line).map_err(|e| bad(format!("line {}: {e}", n + 1)))?);
        }
        if addresses.is_empty() {
            return Err(bad("holds no cell address (one HOST:PORT per line)".into()));
        }
        Ok(addresses)
    }

    /// Resolves the address and connects to the first of its socket addresses that answers;
    /// without `encrypted`, only to an address of this machine.
    fn connect(&self, encrypted: bool) -> Result<TcpStream, Error> {
        let resolved: Vec<SocketAddr> = self.0.to_socket_addrs()?.collect();
        if !encrypted && resolved.iter().any(|a| !a.ip().is_loopback()) {
            return Err(Error::Usage(format!(
                "cell {}: the learner link would leave this machine unencrypted; give --key FILE (the cell's key, \
                 from `peg keygen`)",
                self.0
            )));
        }
        let mut last = Error::Link(format!("{} resolves to no address", self.0));
        for address in resolved {
            match TcpStream::connect_timeout(&address, Duration::from_secs(5)) {
                Ok(stream) => return Ok(stream),
                Err(e) => last = e.into(),
            }
        }
        Err(last)
    }
}

impl std::fmt::Display for CellAddress {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.0)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn addresses_are_host_and_port_and_anything_else_is_refused_saying_why() {
        for good in ["127.0.0.1:7000", "cell-3.lab:65535", "[::1]:7000", " localhost:1 "] {
            assert_eq!(CellAddress::parse(good).unwrap().to_string(), good.trim());
        }
        for (bad, why) in [
            ("cell", "no port"),
            (":7000", "no usable host"),
            ("a b:7000", "no usable host"),
            ("::1:7000", "no usable host"),
            ("host:0", "from 1 to 65535"),
            ("host:65536", "from 1 to 65535"),
            ("host:-1", "from 1 to 65535"),
            ("host:", "from 1 to 65535"),
        ] {
            let error = CellAddress::parse(bad).unwrap_err().to_string();
            assert!(error.contains(why) && error.contains(bad.trim()), "{bad}: {error}");
        }
        let list = CellAddress::parse_list("a:1, b:2,,c:3").unwrap();
        assert_eq!(list.iter().map(ToString::to_string).collect::<Vec<_>>(), ["a:1", "b:2", "c:3"]);
        assert!(CellAddress::parse_list(" , ").is_err());
        assert!(CellAddress::parse_list("a:1,b").unwrap_err().to_string().contains("\"b\""));
    }
}
