//! The candump log format (`candump -l`), which `canplayer`, `candump -r` and Wireshark read:
//!
//! ```text
//! (1702512345.123456) vcan0 181#A0860100B80B1401
//! ```
//!
//! one frame a line: the timestamp in seconds with microseconds, the interface, and the classic
//! frame as three hex digits of id, `#`, and up to eight data bytes in hex.

use std::fmt::Write as _;
use std::io::{BufRead, Write};

use protocol::bus::CanBus;
use protocol::can::RawFrame;

use crate::Error;

/// One logged frame.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct LogLine {
    /// Microseconds since the Unix epoch.
    pub timestamp_us: u64,
    /// Interface name.
    pub interface: String,
    /// The frame.
    pub frame: RawFrame,
}

/// Formats one line (without the newline).
pub fn format_line(line: &LogLine) -> String {
    let mut s = format!(
        "({}.{:06}) {} {:03X}#",
        line.timestamp_us / 1_000_000,
        line.timestamp_us % 1_000_000,
        line.interface,
        line.frame.id
    );
    for b in line.frame.payload() {
        let _ = write!(s, "{b:02X}");
    }
    s
}

/// Parses one line; anything that is not a classic frame in candump's log format is an error.
pub fn parse_line(text: &str) -> Result<LogLine, Error> {
    let bad = |why: &str| Error::Candump(format!("{why}: {text:?}"));
    let mut parts = text.split_whitespace();
    let stamp = parts.next().ok_or_else(|| bad("empty line"))?;
    let interface = parts.next().ok_or_else(|| bad("no interface"))?.to_owned();
    let frame = parts.next().ok_or_else(|| bad("no frame"))?;
    if parts.next().is_some() {
        return Err(bad("trailing fields"));
    }
    let stamp =
        stamp.strip_prefix('(').and_then(|s| s.strip_suffix(')')).ok_or_else(|| bad("timestamp not in parentheses"))?;
    let (secs, micros) = stamp.split_once('.').ok_or_else(|| bad("timestamp without fraction"))?;
    if micros.len() != 6 {
        return Err(bad("timestamp fraction is not six digits"));
    }
    let secs: u64 = secs.parse().map_err(|_| bad("timestamp seconds"))?;
    let micros: u64 = micros.parse().map_err(|_| bad("timestamp microseconds"))?;
    let (id, data) = frame.split_once('#').ok_or_else(|| bad("frame without #"))?;
    if id.len() != 3 {
        return Err(bad("not a classic 11-bit id"));
    }
    let id = u16::from_str_radix(id, 16).map_err(|_| bad("id is not hex"))?;
    if data.len() % 2 != 0 || data.len() > 16 {
        return Err(bad("data is not 0–8 whole bytes"));
    }
    let bytes: Vec<u8> = (0..data.len() / 2)
        .map(|i| u8::from_str_radix(&data[2 * i..2 * i + 2], 16))
        .collect::<Result<_, _>>()
        .map_err(|_| bad("data is not hex"))?;
    let frame = RawFrame::new(id, &bytes).map_err(|e| bad(&e.to_string()))?;
    Ok(LogLine { timestamp_us: secs * 1_000_000 + micros, interface, frame })
}

/// Writes frames to a candump log as they pass.
pub struct CandumpWriter<W: Write> {
    out: W,
    interface: String,
}

impl<W: Write> CandumpWriter<W> {
    /// A writer logging frames of `interface` into `out`.
    pub fn new(out: W, interface: &str) -> Self {
        Self { out, interface: interface.to_owned() }
    }

    /// Logs one frame with its timestamp.
    pub fn log(&mut self, timestamp_us: u64, frame: &RawFrame) -> Result<(), Error> {
        let line = LogLine { timestamp_us, interface: self.interface.clone(), frame: *frame };
        writeln!(self.out, "{}", format_line(&line))?;
        Ok(())
    }

    /// Flushes and returns the sink.
    pub fn finish(mut self) -> Result<W, Error> {
        self.out.flush()?;
        Ok(self.out)
    }
}

/// A bus endpoint that logs every frame it sends and receives, as `candump -l` on the same
/// interface would show them, stamped with the wall clock.
pub struct Tapped<B: CanBus, W: Write> {
    bus: B,
    log: CandumpWriter<W>,
    /// The first error writing the log (logging never stops the bus).
    pub log_error: Option<Error>,
}

impl<B: CanBus, W: Write> Tapped<B, W> {
    /// Logs the traffic of `bus` into `log`.
    pub fn new(bus: B, log: CandumpWriter<W>) -> Self {
        Self { bus, log, log_error: None }
    }

    fn record(&mut self, frame: &RawFrame) {
        let now_us = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map(|d| d.as_micros() as u64)
            .unwrap_or(0);
        if let Err(e) = self.log.log(now_us, frame) {
            self.log_error.get_or_insert(e);
        }
    }

    /// Flushes the log and returns the bus and the log's sink.
    pub fn finish(self) -> Result<(B, W), Error> {
        if let Some(e) = self.log_error {
            return Err(e);
        }
        Ok((self.bus, self.log.finish()?))
    }
}

impl<B: CanBus, W: Write> CanBus for Tapped<B, W> {
    type Error = B::Error;

    fn send(&mut self, frame: &RawFrame) -> Result<(), B::Error> {
        self.bus.send(frame)?;
        self.record(frame);
        Ok(())
    }

    fn try_recv(&mut self) -> Result<Option<RawFrame>, B::Error> {
        let frame = self.bus.try_recv()?;
        if let Some(f) = &frame {
            self.record(f);
        }
        Ok(frame)
    }
}

/// Reads every line of a candump log.
pub fn read_log(input: impl BufRead) -> Result<Vec<LogLine>, Error> {
    input.lines().map(|l| parse_line(l?.trim_end())).collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use protocol::can::{Frame, JointIndex, Status};

    #[test]
    fn lines_round_trip_and_match_candump_s_layout() {
        let frame = Frame::JointState {
            joint: JointIndex::new(0).unwrap(),
            position: 0.1,
            velocity: 0.6,
            tick: 20,
            status: Status { enabled: true, ..Status::default() },
        }
        .encode()
        .unwrap();
        let line = LogLine { timestamp_us: 1_702_512_345_000_123, interface: "vcan0".into(), frame };
        let text = format_line(&line);
        assert_eq!(text, "(1702512345.000123) vcan0 181#A0860100B80B1404");
        assert_eq!(parse_line(&text).unwrap(), line);
        let empty = LogLine { frame: RawFrame::new(0x7FF, &[]).unwrap(), ..line.clone() };
        assert_eq!(parse_line(&format_line(&empty)).unwrap(), empty);
    }

    #[test]
    fn malformed_lines_are_errors() {
        for bad in [
            "",
            "(1.000001) vcan0",
            "1.000001 vcan0 080#00",
            "(1.1) vcan0 080#00",
            "(1.000001) vcan0 80#00",
            "(1.000001) vcan0 12345678#00",
            "(1.000001) vcan0 080#0",
            "(1.000001) vcan0 080#000102030405060708",
            "(1.000001) vcan0 080#zz",
            "(1.000001) vcan0 800#00",
            "(1.000001) vcan0 080#00 extra",
        ] {
            assert!(parse_line(bad).is_err(), "{bad:?} parsed");
        }
    }

    #[test]
    fn a_log_reads_back_what_was_written() {
        let frames: Vec<RawFrame> = (0..50u8).map(|i| RawFrame::new(0x100 + u16::from(i), &[i; 5]).unwrap()).collect();
        let mut w = CandumpWriter::new(Vec::new(), "vcan0");
        for (i, f) in frames.iter().enumerate() {
            w.log(1_000_000 + i as u64 * 500, f).unwrap();
        }
        let bytes = w.finish().unwrap();
        let lines = read_log(bytes.as_slice()).unwrap();
        assert_eq!(lines.iter().map(|l| l.frame).collect::<Vec<_>>(), frames);
        assert_eq!(lines[3].timestamp_us, 1_001_500);
    }
}
