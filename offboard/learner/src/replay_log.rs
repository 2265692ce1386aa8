//! Replay persisted to disk, crash-safely and within a bound: an append-only log of
//! checksummed records, rewritten to what replay still holds once it has grown to twice
//! replay's capacity.
//!
//! ```text
//! file   := MAGIC record*
//! record := length: u32 LE | crc32(payload): u32 LE | payload: postcard(Record)
//! Record := Start { episode, observation }
//!         | Step  { episode, action, log_behaviour, rewards, terminal, last, next_observation }
//! ```
//!
//! A step's observation is not stored again: it is the observation after the step before it
//! in its episode, or the episode's `Start` (written before an episode's first step, and
//! whenever a step does not continue from where its episode's last one ended). Steps of
//! several episodes may interleave.
//!
//! Each step goes to the file in one unbuffered `write` (with its `Start`, if it needs one), so
//! a process killed at any moment leaves every earlier step whole and at most the one being
//! written torn. Opening a log reads every whole record back and cuts a torn tail off, so
//! appending continues cleanly. (A kill loses nothing the kernel has accepted; surviving power
//! loss as well needs [`ReplayLog::sync`], which the trainer calls with each checkpoint.)
//! Rewriting (compaction, and the migration of a version-1 log, which stored every step's
//! observation twice) goes through a temporary file renamed over the log, so a kill during it
//! leaves the old log or the new one, whole.

use std::borrow::Cow;
use std::collections::HashMap;
use std::fs::{File, OpenOptions};
use std::io::{BufWriter, Read, Seek, SeekFrom, Write};
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::Error;
use crate::config::Dims;
use crate::replay::{Replay, Transition};

/// The log file's first bytes and format version.
const MAGIC: &[u8; 8] = b"PEGRPLY2";
/// Version 1: one record per transition with both of its observations; read, and rewritten
/// as version 2 when opened for appending.
const MAGIC_V1: &[u8; 8] = b"PEGRPLY1";
/// The extension of the temporary file a rewrite writes beside the log.
const REWRITE_EXTENSION: &str = "rewrite";
/// Largest record accepted when reading: far above any transition, far below a damaged length.
const MAX_RECORD: usize = 1 << 20;

/// One record of the log (borrowed when written, owned when read).
#[derive(Debug, Serialize, Deserialize)]
enum Record<'a> {
    /// Where an episode's observations are taken up.
    Start { episode: u64, observation: Cow<'a, [f32]> },
    /// One step, from the observation its episode's chain has reached.
    Step {
        episode: u64,
        action: Cow<'a, [f32]>,
        log_behaviour: f32,
        rewards: Cow<'a, [f32]>,
        terminal: bool,
        last: bool,
        next_observation: Cow<'a, [f32]>,
    },
}

/// Each unfinished episode's observation after its last step in the log: where its next
/// step starts from.
type Chains = HashMap<u64, Vec<f32>>;

/// Whether two observations are the same bit for bit (so that `-0.0` is kept as it came).
fn same_bits(a: &[f32], b: &[f32]) -> bool {
    a.len() == b.len() && a.iter().zip(b).all(|(x, y)| x.to_bits() == y.to_bits())
}

/// Appends `record` to `out` with its length and checksum.
fn push_record(out: &mut Vec<u8>, record: &Record) -> Result<(), postcard::Error> {
    let payload = postcard::to_stdvec(record)?;
    out.extend_from_slice(&(payload.len() as u32).to_le_bytes());
    out.extend_from_slice(&crc32(&payload).to_le_bytes());
    out.extend_from_slice(&payload);
    Ok(())
}

/// The records of `transition` appended to `out`: a `Start` unless its episode's `chain`
/// (where its last logged step ended) is its observation, then its `Step`.
fn encode(transition: &Transition, chain: Option<&Vec<f32>>, out: &mut Vec<u8>) -> Result<(), postcard::Error> {
    let Transition { episode, observation, action, log_behaviour, rewards, terminal, last, next_observation } =
        transition;
    if !chain.is_some_and(|chain| same_bits(chain, observation)) {
        push_record(out, &Record::Start { episode: *episode, observation: Cow::Borrowed(observation) })?;
    }
    push_record(
        out,
        &Record::Step {
            episode: *episode,
            action: Cow::Borrowed(action),
            log_behaviour: *log_behaviour,
            rewards: Cow::Borrowed(rewards),
            terminal: *terminal,
            last: *last,
            next_observation: Cow::Borrowed(next_observation),
        },
    )
}

/// Moves `transition`'s episode's chain past it, once it is in the file.
fn advance(chains: &mut Chains, transition: &Transition) {
    if transition.last {
        chains.remove(&transition.episode);
    } else {
        chains.insert(transition.episode, transition.next_observation.clone());
    }
}

/// What a log's bytes hold.
struct Parsed {
    recovered: Recovered,
    /// The format version of the file.
    version: u8,
    /// The unfinished episodes' chains at the end of the whole records.
    chains: Chains,
}

/// Every whole record of a log's `bytes` (read from `path`), and how many bytes after them are
/// torn or damaged (a step whose episode has no observation to start from counts as damage).
fn parse(bytes: &[u8], path: &Path) -> Result<Parsed, Error> {
    let version = match bytes.get(..MAGIC.len()) {
        Some(magic) if magic == MAGIC => 2,
        Some(magic) if magic == MAGIC_V1 => 1,
        _ => return Err(Error::format(path, "not a replay log")),
    };
    let mut transitions = Vec::new();
    let mut chains = Chains::new();
    let mut at = MAGIC.len();
    while let Some(header) = bytes.get(at..at + 8) {
        let length = u32::from_le_bytes([header[0], header[1], header[2], header[3]]) as usize;
        let crc = u32::from_le_bytes([header[4], header[5], header[6], header[7]]);
        let Some(payload) = bytes.get(at + 8..at + 8 + length).filter(|_| length <= MAX_RECORD) else { break };
        if crc32(payload) != crc {
            break;
        }
        if version == 1 {
            let Ok(transition) = postcard::from_bytes::<Transition>(payload) else { break };
            transitions.push(transition);
        } else {
            match postcard::from_bytes::<Record>(payload) {
                Ok(Record::Start { episode, observation }) => {
                    chains.insert(episode, observation.into_owned());
                }
                Ok(Record::Step { episode, action, log_behaviour, rewards, terminal, last, next_observation }) => {
                    let Some(observation) = chains.remove(&episode) else { break };
                    let next_observation = next_observation.into_owned();
                    if !last {
                        chains.insert(episode, next_observation.clone());
                    }
                    transitions.push(Transition {
                        episode,
                        observation,
                        action: action.into_owned(),
                        log_behaviour,
                        rewards: rewards.into_owned(),
                        terminal,
                        last,
                        next_observation,
                    });
                }
                Err(_) => break,
            }
        }
        at += 8 + length;
    }
    Ok(Parsed { recovered: Recovered { transitions, discarded_bytes: (bytes.len() - at) as u64 }, version, chains })
}

/// CRC-32 (ISO-HDLC) of `bytes`: the checksum of the learner's files (this log, checkpoints).
pub(crate) fn crc32(bytes: &[u8]) -> u32 {
    crc::Crc::<u32>::new(&crc::CRC_32_ISO_HDLC).checksum(bytes)
}

/// An open replay log, positioned at its end.
#[derive(Debug)]
pub struct ReplayLog {
    file: File,
    path: PathBuf,
    chains: Chains,
}

/// What opening a log found.
#[derive(Debug, Clone, PartialEq)]
pub struct Recovered {
    /// Every transition the whole records hold, in order.
    pub transitions: Vec<Transition>,
    /// Bytes of a torn or damaged tail that were cut off (0 after a clean shutdown).
    pub discarded_bytes: u64,
}

impl ReplayLog {
    /// Opens the log at `path`, creating it if absent, and reads back what it holds; a torn
    /// tail is cut off so that appending continues cleanly, and a version-1 log is rewritten
    /// in this version.
    pub fn open(path: &Path) -> Result<(Self, Recovered), Error> {
        let io = |e| Error::io(path, e);
        // What a rewrite killed before its rename left: the log itself is whole.
        let _ = std::fs::remove_file(path.with_extension(REWRITE_EXTENSION));
        let mut file = OpenOptions::new().read(true).append(true).create(true).open(path).map_err(io)?;
        let mut bytes = Vec::new();
        file.read_to_end(&mut bytes).map_err(io)?;
        if bytes.is_empty() {
            file.write_all(MAGIC).map_err(io)?;
            let log = Self { file, path: path.to_path_buf(), chains: Chains::new() };
            return Ok((log, Recovered { transitions: Vec::new(), discarded_bytes: 0 }));
        }
        let Parsed { recovered, version, chains } = parse(&bytes, path)?;
        let whole = bytes.len() as u64;
        drop(bytes);
        if version == 1 {
            drop(file);
            let (log, _) = Self::rewrite(path, recovered.transitions.iter().cloned())?;
            return Ok((log, recovered));
        }
        if recovered.discarded_bytes > 0 {
            file.set_len(whole - recovered.discarded_bytes).map_err(io)?;
            file.seek(SeekFrom::End(0)).map_err(io)?;
        }
        Ok((Self { file, path: path.to_path_buf(), chains }, recovered))
    }

    /// Reads what the log at `path` holds without changing the file (another run's log, say):
    /// a torn tail is left where it is, and reported; a version-1 log is read as it is.
    pub fn read(path: &Path) -> Result<Recovered, Error> {
        let bytes = std::fs::read(path).map_err(|e| Error::io(path, e))?;
        if bytes.is_empty() {
            return Err(Error::format(path, "empty: not a replay log"));
        }
        Ok(parse(&bytes, path)?.recovered)
    }

    /// Replaces the log at `path` with one holding `transitions`, atomically (a temporary file
    /// beside it, synced, renamed over it, the directory synced); the new log, open for
    /// appending, and how many transitions it holds. On an error the old log is left whole
    /// and the temporary file removed.
    pub fn rewrite(path: &Path, transitions: impl Iterator<Item = Transition>) -> Result<(Self, usize), Error> {
        let tmp = path.with_extension(REWRITE_EXTENSION);
        let mut chains = Chains::new();
        let mut count = 0;
        let written = File::create(&tmp).map_err(|e| Error::io(&tmp, e)).and_then(|file| {
            let mut out = BufWriter::new(file);
            out.write_all(MAGIC).map_err(|e| Error::io(&tmp, e))?;
            let mut record = Vec::new();
            for transition in transitions {
                record.clear();
                encode(&transition, chains.get(&transition.episode), &mut record).map_err(|e| encoding(&tmp, e))?;
                out.write_all(&record).map_err(|e| Error::io(&tmp, e))?;
                advance(&mut chains, &transition);
                count += 1;
            }
            let file = out.into_inner().map_err(|e| Error::io(&tmp, e.into_error()))?;
            file.sync_all().map_err(|e| Error::io(&tmp, e))
        });
        if let Err(e) = written {
            let _ = std::fs::remove_file(&tmp);
            return Err(e);
        }
        std::fs::rename(&tmp, path).map_err(|e| Error::io(path, e))?;
        let dir = path.parent().filter(|p| !p.as_os_str().is_empty()).unwrap_or(Path::new("."));
        File::open(dir).and_then(|d| d.sync_all()).map_err(|e| Error::io(dir, e))?;
        let file = OpenOptions::new().append(true).open(path).map_err(|e| Error::io(path, e))?;
        Ok((Self { file, path: path.to_path_buf(), chains }, count))
    }

    /// Appends one transition: its step, and its episode's start where the log needs one.
    pub fn append(&mut self, transition: &Transition) -> Result<(), Error> {
        let mut record = Vec::new();
        encode(transition, self.chains.get(&transition.episode), &mut record).map_err(|e| encoding(&self.path, e))?;
        self.file.write_all(&record).map_err(|e| Error::io(&self.path, e))?;
        advance(&mut self.chains, transition);
        Ok(())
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

/// A record that postcard could not encode (a programming error, reported, not a panic).
fn encoding(path: &Path, e: postcard::Error) -> Error {
    Error::format(path, format!("encoding a record: {e}"))
}

/// Replay with its log: the one writer of both. Each transition is checked, then logged, then
/// inserted, so the log never holds what replay would refuse, and what replay holds survives a
/// kill. Once the log holds twice the transitions replay can, it is rewritten to what replay
/// holds, so the log stays within about twice replay's size however long the run.
#[derive(Debug)]
pub struct LoggedReplay {
    replay: Replay,
    log: ReplayLog,
    dims: Dims,
    tasks: usize,
    /// Transitions in the log file now.
    logged: usize,
}

impl LoggedReplay {
    /// Opens (or creates) the log at `path` and restores what it holds into a replay of
    /// `capacity` transitions; an episode the log holds only part of is closed where it stops.
    /// Refuses a log with a transition that does not fit `dims` and `tasks`.
    pub fn open(path: &Path, capacity: usize, dims: Dims, tasks: usize) -> Result<(Self, u64), Error> {
        let (log, recovered) = ReplayLog::open(path)?;
        let logged = recovered.transitions.len();
        let mut replay = Replay::new(capacity);
        for (i, t) in recovered.transitions.into_iter().enumerate() {
            t.check(dims, tasks).map_err(|e| Error::format(path, format!("record {i}: {e}")))?;
            replay.push(t);
        }
        replay.close_open();
        let mut logged_replay = Self { replay, log, dims, tasks, logged };
        logged_replay.compact_when_due()?;
        Ok((logged_replay, recovered.discarded_bytes))
    }

    /// Checks `transition`, logs it, then stores it.
    pub fn insert(&mut self, transition: Transition) -> Result<(), Error> {
        transition.check(self.dims, self.tasks)?;
        self.log.append(&transition)?;
        self.logged += 1;
        self.replay.push(transition);
        self.compact_when_due()
    }

    /// Rewrites the log to what replay holds once it holds twice replay's capacity.
    fn compact_when_due(&mut self) -> Result<(), Error> {
        if self.logged <= 2 * self.replay.capacity() {
            return Ok(());
        }
        let path = self.log.path().to_path_buf();
        let (log, logged) = ReplayLog::rewrite(&path, self.replay.held())?;
        (self.log, self.logged) = (log, logged);
        Ok(())
    }

    /// The replay, for sampling.
    pub fn replay(&self) -> &Replay {
        &self.replay
    }

    /// Transitions in the log file (at most about twice replay's capacity).
    pub fn logged(&self) -> usize {
        self.logged
    }

    /// Forces the log to stable storage.
    pub fn sync(&self) -> Result<(), Error> {
        self.log.sync()
    }
}

#[cfg(test)]
mod tests {
    use proptest::prelude::*;

    use super::*;

    /// Step `i` of a run of episodes of 10 steps, each step continuing from the last.
    fn transition(i: u64) -> Transition {
        let observation = |i: u64| vec![i as f32, -(i as f32) * 0.5, 1e-3];
        Transition {
            episode: i / 10,
            observation: observation(i),
            action: vec![0.25, -1.5],
            log_behaviour: -2.5 - i as f32,
            rewards: vec![0.0, 1.0, i as f32 / 7.0],
            terminal: i % 10 == 9 && i % 20 == 19,
            last: i % 10 == 9,
            next_observation: observation(i + 1),
        }
    }

    fn scratch(name: &str) -> PathBuf {
        let dir = std::env::temp_dir().join(format!("peg-replay-log-{}-{name}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("replay.log");
        let _ = std::fs::remove_file(&path);
        path
    }

    /// The file's length after each of `transitions` is appended to a new log at `path`.
    fn write_log(path: &Path, transitions: &[Transition]) -> Vec<u64> {
        let (mut log, _) = ReplayLog::open(path).unwrap();
        transitions
            .iter()
            .map(|t| {
                log.append(t).unwrap();
                std::fs::metadata(path).unwrap().len()
            })
            .collect()
    }

    /// A version-1 log of `transitions`, as the earlier build wrote it.
    fn v1_bytes(transitions: &[Transition]) -> Vec<u8> {
        let mut bytes = MAGIC_V1.to_vec();
        for t in transitions {
            let payload = postcard::to_stdvec(t).unwrap();
            bytes.extend_from_slice(&(payload.len() as u32).to_le_bytes());
            bytes.extend_from_slice(&crc32(&payload).to_le_bytes());
            bytes.extend_from_slice(&payload);
        }
        bytes
    }

    #[test]
    fn a_torn_tail_loses_only_the_record_being_written() {
        // The last step continues its episode (25), or starts one, with a start record (21).
        for count in [25, 21] {
            let path = scratch("torn");
            let written: Vec<Transition> = (0..count).map(transition).collect();
            let lengths = write_log(&path, &written);
            let (whole, last) = (lengths[count as usize - 1], count as usize - 1);
            // Every cut inside the last step's bytes, as a kill mid-write would leave it.
            let last_write = whole - lengths[last - 1];
            for cut in 1..last_write {
                let bytes = std::fs::read(&path).unwrap();
                let torn = scratch("torn-copy");
                std::fs::write(&torn, &bytes[..(whole - cut) as usize]).unwrap();
                // Reading leaves the file as it is; opening to append cuts the torn tail.
                assert_eq!(ReplayLog::read(&torn).unwrap().transitions, written[..last], "cut {cut}");
                assert_eq!(std::fs::metadata(&torn).unwrap().len(), whole - cut, "read changed the file");
                let (mut log, recovered) = ReplayLog::open(&torn).unwrap();
                assert_eq!(recovered.transitions, written[..last], "cut {cut}");
                // A whole start record before the torn step may stay; it holds no step.
                assert!(recovered.discarded_bytes <= last_write - cut, "cut {cut}");
                // Appending after recovery continues a clean log.
                log.append(&written[last]).unwrap();
                drop(log);
                assert_eq!(ReplayLog::open(&torn).unwrap().1.transitions, written);
            }
            let (_, recovered) = ReplayLog::open(&path).unwrap();
            assert_eq!(recovered.transitions, written);
            assert_eq!(recovered.discarded_bytes, 0);
        }
    }

    #[test]
    fn damage_stops_the_read_at_the_damaged_record_and_foreign_files_are_refused() {
        let path = scratch("damaged");
        let lengths = write_log(&path, &(0..5).map(transition).collect::<Vec<_>>());
        let mut bytes = std::fs::read(&path).unwrap();
        // A bit inside the third step's record.
        bytes[lengths[1] as usize + 12] ^= 0x01;
        std::fs::write(&path, &bytes).unwrap();
        let (_, recovered) = ReplayLog::open(&path).unwrap();
        assert_eq!(recovered.transitions, (0..2).map(transition).collect::<Vec<_>>());
        std::fs::write(&path, b"something else entirely").unwrap();
        assert!(matches!(ReplayLog::open(&path), Err(Error::Format { .. })));
        assert!(matches!(ReplayLog::read(&path), Err(Error::Format { .. })));
        std::fs::write(&path, b"").unwrap();
        assert!(matches!(ReplayLog::read(&path), Err(Error::Format { .. })));
    }

    #[test]
    fn each_observation_is_stored_once_and_a_version_1_log_is_read_then_rewritten() {
        // Episodes as the cell makes them: 168 observation values, 5 actions, 7 rewards.
        let episode = |e: u64| -> Vec<Transition> {
            let observation = |t: usize| (0..168).map(|k| (e as f32) + t as f32 * 0.01 + k as f32).collect();
            (0..100)
                .map(|t| Transition {
                    episode: e,
                    observation: observation(t),
                    action: vec![0.1; 5],
                    log_behaviour: -3.0,
                    rewards: vec![0.5; 7],
                    terminal: false,
                    last: t == 99,
                    next_observation: observation(t + 1),
                })
                .collect()
        };
        let transitions: Vec<Transition> = (0..4).flat_map(episode).collect();
        let path = scratch("sizes");
        let v1 = v1_bytes(&transitions);
        std::fs::write(&path, &v1).unwrap();
        assert_eq!(ReplayLog::read(&path).unwrap().transitions, transitions);
        assert_eq!(std::fs::read(&path).unwrap(), v1, "reading changed a version-1 log");
        let (_, recovered) = ReplayLog::open(&path).unwrap();
        assert_eq!(recovered.transitions, transitions);
        let v2 = std::fs::read(&path).unwrap();
        assert_eq!(&v2[..MAGIC.len()], MAGIC, "opening did not rewrite the version-1 log");
        assert_eq!(ReplayLog::read(&path).unwrap().transitions, transitions);
        let per_transition = |bytes: usize| (bytes - MAGIC.len()) as f64 / transitions.len() as f64;
        let (before, after) = (per_transition(v1.len()), per_transition(v2.len()));
        // One observation (672 bytes) less per step; one more per episode, in its start.
        assert!(after < 0.55 * before, "{before:.0} -> {after:.0} bytes per transition");
    }

    #[test]
    fn the_log_stays_within_twice_replay_and_reopening_restores_what_replay_held() {
        let path = scratch("compaction");
        let dims = Dims { observation: 3, action: 2 };
        let (mut replay, _) = LoggedReplay::open(&path, 50, dims, 3).unwrap();
        let mut largest = 0;
        for i in 0..400 {
            replay.insert(transition(i)).unwrap();
            assert!(replay.logged() <= 100, "the log holds {} transitions", replay.logged());
            largest = largest.max(std::fs::metadata(&path).unwrap().len());
        }
        let held: Vec<Transition> = replay.replay().held().collect();
        assert_eq!(held.len(), 50);
        assert_eq!(held[0], transition(350), "replay kept other than the newest 50");
        drop(replay);
        assert!(!path.with_extension(REWRITE_EXTENSION).exists(), "a temporary file was left");
        // A rewrite killed before its rename leaves its temporary file; opening removes it.
        std::fs::write(path.with_extension(REWRITE_EXTENSION), b"half a rewrite").unwrap();
        let (reopened, _) = LoggedReplay::open(&path, 50, dims, 3).unwrap();
        assert_eq!(reopened.replay().held().collect::<Vec<_>>(), held);
        assert!(!path.with_extension(REWRITE_EXTENSION).exists(), "a stale temporary file was kept");
        let one_record = std::fs::metadata(&path).unwrap().len() / 50;
        assert!(largest < 110 * one_record, "the log reached {largest} bytes");
    }

    /// Transitions of up to three episodes, interleaved, where a step sometimes does not
    /// continue from its episode's last one (a gap, or a signed zero that compares equal).
    fn arbitrary_steps() -> impl Strategy<Value = Vec<Transition>> {
        let step =
            (0u64..3, any::<bool>(), prop::sample::select(vec![0.0f32, -0.0, 1.5, f32::MIN_POSITIVE]), any::<bool>());
        prop::collection::vec(step, 1..60).prop_map(|steps| {
            let mut chains: HashMap<u64, Vec<f32>> = HashMap::new();
            steps
                .into_iter()
                .enumerate()
                .map(|(i, (episode, gap, value, last))| {
                    let continued = chains.get(&episode).filter(|_| !gap).cloned();
                    let observation = continued.unwrap_or_else(|| vec![value, i as f32]);
                    let next_observation = vec![-value, i as f32 + 0.5];
                    if last {
                        chains.remove(&episode);
                    } else {
                        chains.insert(episode, next_observation.clone());
                    }
                    Transition {
                        episode,
                        observation,
                        action: vec![value],
                        log_behaviour: -1.0,
                        rewards: vec![i as f32],
                        terminal: last && gap,
                        last,
                        next_observation,
                    }
                })
                .collect()
        })
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(64))]

        #[test]
        fn any_sequence_of_steps_reads_back_bit_for_bit_across_reopenings(
            steps in arbitrary_steps(),
            split in 0usize..60,
        ) {
            let path = scratch("arbitrary");
            let split = split.min(steps.len());
            write_log(&path, &steps[..split]);
            // Reopened part way: the chains of the episodes still open carry on.
            let (mut log, recovered) = ReplayLog::open(&path).unwrap();
            prop_assert_eq!(&recovered.transitions, &steps[..split].to_vec());
            for t in &steps[split..] {
                log.append(t).unwrap();
            }
            let read = ReplayLog::read(&path).unwrap().transitions;
            let bits = |ts: &[Transition]| -> Vec<Vec<u32>> {
                ts.iter().map(|t| t.observation.iter().chain(&t.next_observation).map(|x| x.to_bits()).collect()).collect()
            };
            prop_assert_eq!(bits(&read), bits(&steps));
            prop_assert_eq!(read, steps);
        }
    }
}
