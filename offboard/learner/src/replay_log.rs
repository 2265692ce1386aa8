//! Replay persisted to disk, crash-safely: an append-only log of checksummed records.
//!
//! ```text
//! file   := MAGIC record*
//! record := length: u32 LE | crc32(payload): u32 LE | payload: postcard(Transition)
//! ```
//!
//! Each record goes to the file in one unbuffered `write`, so a process killed at any moment
//! leaves every earlier record whole and at most the one being written torn. Opening a log
//! reads every whole record back and cuts a torn tail off, so appending continues cleanly.
//! (A kill loses nothing the kernel has accepted; surviving power loss as well needs
//! [`ReplayLog::sync`], which the trainer calls with each checkpoint.)

use std::fs::{File, OpenOptions};
use std::io::{Read, Seek, SeekFrom, Write};
use std::path::{Path, PathBuf};

use crate::Error;
use crate::config::Dims;
use crate::replay::{Replay, Transition};

/// The log file's first bytes and format version.
const MAGIC: &[u8; 8] = b"PEGRPLY1";
/// Largest record accepted when reading: far above any transition, far below a damaged length.
const MAX_RECORD: usize = 1 << 20;

/// An open replay log, positioned at its end.
#[derive(Debug)]
pub struct ReplayLog {
    file: File,
    path: PathBuf,
}

/// What opening a log found.
#[derive(Debug, Clone, PartialEq)]
pub struct Recovered {
    /// Every whole record, in order.
    pub transitions: Vec<Transition>,
    /// Bytes of a torn or damaged tail that were cut off (0 after a clean shutdown).
    pub discarded_bytes: u64,
}

/// Every whole record of a log's `bytes` (read from `path`), and how many bytes after them are
/// torn or damaged.
fn parse(bytes: &[u8], path: &Path) -> Result<Recovered, Error> {
    if bytes.len() < MAGIC.len() || &bytes[..MAGIC.len()] != MAGIC {
        return Err(Error::format(path, "not a replay log"));
    }
    let mut transitions = Vec::new();
    let mut at = MAGIC.len();
    while let Some(header) = bytes.get(at..at + 8) {
        let length = u32::from_le_bytes([header[0], header[1], header[2], header[3]]) as usize;
        let crc = u32::from_le_bytes([header[4], header[5], header[6], header[7]]);
        let Some(payload) = bytes.get(at + 8..at + 8 + length).filter(|_| length <= MAX_RECORD) else { break };
        if crc32(payload) != crc {
            break;
        }
        let Ok(transition) = postcard::from_bytes::<Transition>(payload) else { break };
        transitions.push(transition);
        at += 8 + length;
    }
    Ok(Recovered { transitions, discarded_bytes: (bytes.len() - at) as u64 })
}

/// CRC-32 (ISO-HDLC) of `bytes`: the checksum of the learner's files (this log, checkpoints).
pub(crate) fn crc32(bytes: &[u8]) -> u32 {
    crc::Crc::<u32>::new(&crc::CRC_32_ISO_HDLC).checksum(bytes)
}

impl ReplayLog {
    /// Opens the log at `path`, creating it if absent, and reads back what it holds; a torn
    /// tail is cut off so that appending continues cleanly.
    pub fn open(path: &Path) -> Result<(Self, Recovered), Error> {
        let io = |e| Error::io(path, e);
        let mut file = OpenOptions::new().read(true).append(true).create(true).open(path).map_err(io)?;
        let mut bytes = Vec::new();
        file.read_to_end(&mut bytes).map_err(io)?;
        if bytes.is_empty() {
            file.write_all(MAGIC).map_err(io)?;
            let log = Self { file, path: path.to_path_buf() };
            return Ok((log, Recovered { transitions: Vec::new(), discarded_bytes: 0 }));
        }
        let recovered = parse(&bytes, path)?;
        if recovered.discarded_bytes > 0 {
            file.set_len(bytes.len() as u64 - recovered.discarded_bytes).map_err(io)?;
            file.seek(SeekFrom::End(0)).map_err(io)?;
        }
        Ok((Self { file, path: path.to_path_buf() }, recovered))
    }

    /// Reads what the log at `path` holds without changing the file (another run's log, say):
    /// a torn tail is left where it is, and reported.
    pub fn read(path: &Path) -> Result<Recovered, Error> {
        let bytes = std::fs::read(path).map_err(|e| Error::io(path, e))?;
        if bytes.is_empty() {
            return Err(Error::format(path, "empty: not a replay log"));
        }
        parse(&bytes, path)
    }

    /// Appends one transition as one record.
    pub fn append(&mut self, transition: &Transition) -> Result<(), Error> {
        let payload = postcard::to_stdvec(transition)
            .map_err(|e| Error::format(&self.path, format!("encoding a record: {e}")))?;
        let mut record = Vec::with_capacity(payload.len() + 8);
        record.extend_from_slice(&(payload.len() as u32).to_le_bytes());
        record.extend_from_slice(&crc32(&payload).to_le_bytes());
        record.extend_from_slice(&payload);
        self.file.write_all(&record).map_err(|e| Error::io(&self.path, e))
    }

    /// Forces what was appended to stable storage.
    pub fn sync(&self) -> Result<(), Error> {
        self.file.sync_data().map_err(|e| Error::io(&self.path, e))
    }

    /// Where the log lives.
    pub fn path(&self) -> &Path {
        &self.path
    }
}

/// Replay with its log: the one writer of both. Each transition is checked, then logged, then
/// inserted, so the log never holds what replay would refuse, and what replay holds survives a
/// kill.
#[derive(Debug)]
pub struct LoggedReplay {
    replay: Replay,
    log: ReplayLog,
    dims: Dims,
    tasks: usize,
}

impl LoggedReplay {
    /// Opens (or creates) the log at `path` and restores what it holds into a replay of
    /// `capacity` transitions; an episode the log holds only part of is closed where it stops.
    /// Refuses a log with a transition that does not fit `dims` and `tasks`.
    pub fn open(path: &Path, capacity: usize, dims: Dims, tasks: usize) -> Result<(Self, u64), Error> {
        let (log, recovered) = ReplayLog::open(path)?;
        let mut replay = Replay::new(capacity);
        for (i, t) in recovered.transitions.into_iter().enumerate() {
            t.check(dims, tasks).map_err(|e| Error::format(path, format!("record {i}: {e}")))?;
            replay.push(t);
        }
        replay.close_open();
        Ok((Self { replay, log, dims, tasks }, recovered.discarded_bytes))
    }

    /// Checks `transition`, logs it, then stores it.
    pub fn insert(&mut self, transition: Transition) -> Result<(), Error> {
        transition.check(self.dims, self.tasks)?;
        self.log.append(&transition)?;
        self.replay.push(transition);
        Ok(())
    }

    /// The replay, for sampling.
    pub fn replay(&self) -> &Replay {
        &self.replay
    }

    /// Forces the log to stable storage.
    pub fn sync(&self) -> Result<(), Error> {
        self.log.sync()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn transition(i: u64) -> Transition {
        Transition {
            episode: i / 10,
            observation: vec![i as f32, -(i as f32) * 0.5, 1e-3],
            action: vec![0.25, -1.5],
            log_behaviour: -2.5 - i as f32,
            rewards: vec![0.0, 1.0, i as f32 / 7.0],
            terminal: i % 10 == 9 && i % 20 == 19,
            last: i % 10 == 9,
            next_observation: vec![(i + 1) as f32, 0.0, 2.0],
        }
    }

    fn scratch(name: &str) -> PathBuf {
        let dir = std::env::temp_dir().join(format!("peg-replay-log-{}-{name}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        dir.join("replay.log")
    }

    #[test]
    fn a_torn_tail_loses_only_the_record_being_written() {
        let path = scratch("torn");
        let _ = std::fs::remove_file(&path);
        let (mut log, recovered) = ReplayLog::open(&path).unwrap();
        assert!(recovered.transitions.is_empty());
        let written: Vec<Transition> = (0..25).map(transition).collect();
        for t in &written {
            log.append(t).unwrap();
        }
        drop(log);
        let whole = std::fs::metadata(&path).unwrap().len();
        // Every cut inside the last record, as a kill mid-write would leave it.
        let last_record = 8 + postcard::to_stdvec(&written[24]).unwrap().len() as u64;
        for cut in 1..last_record {
            let bytes = std::fs::read(&path).unwrap();
            let torn = scratch("torn-copy");
            std::fs::write(&torn, &bytes[..(whole - cut) as usize]).unwrap();
            // Reading leaves the file as it is; opening to append cuts the torn tail.
            assert_eq!(ReplayLog::read(&torn).unwrap().transitions, written[..24], "cut {cut}");
            assert_eq!(std::fs::metadata(&torn).unwrap().len(), whole - cut, "read changed the file");
            let (mut log, recovered) = ReplayLog::open(&torn).unwrap();
            assert_eq!(recovered.transitions, written[..24], "cut {cut}");
            assert_eq!(recovered.discarded_bytes, last_record - cut);
            // Appending after recovery continues a clean log.
            log.append(&written[24]).unwrap();
            drop(log);
            assert_eq!(ReplayLog::open(&torn).unwrap().1.transitions, written);
        }
        let (_, recovered) = ReplayLog::open(&path).unwrap();
        assert_eq!(recovered.transitions, written);
        assert_eq!(recovered.discarded_bytes, 0);
    }

    #[test]
    fn damage_stops_the_read_at_the_damaged_record_and_foreign_files_are_refused() {
        let path = scratch("damaged");
        let _ = std::fs::remove_file(&path);
        let (mut log, _) = ReplayLog::open(&path).unwrap();
        for i in 0..5 {
            log.append(&transition(i)).unwrap();
        }
        drop(log);
        let mut bytes = std::fs::read(&path).unwrap();
        let third = MAGIC.len() + 2 * (8 + postcard::to_stdvec(&transition(0)).unwrap().len());
        bytes[third + 12] ^= 0x01;
        std::fs::write(&path, &bytes).unwrap();
        let (_, recovered) = ReplayLog::open(&path).unwrap();
        assert_eq!(recovered.transitions, (0..2).map(transition).collect::<Vec<_>>());
        std::fs::write(&path, b"something else entirely").unwrap();
        assert!(matches!(ReplayLog::open(&path), Err(Error::Format { .. })));
        assert!(matches!(ReplayLog::read(&path), Err(Error::Format { .. })));
        std::fs::write(&path, b"").unwrap();
        assert!(matches!(ReplayLog::read(&path), Err(Error::Format { .. })));
    }
}
