//! A recording's steps as the plant writes them: one file of words per plant epoch, in shared
//! memory, that the plant appends every tick's step to (before it integrates, as it would send
//! it) and that the supervisor reads when it pleases, at the end of a lockstep run, so that no
//! process of the tick's path copies a step while the run ticks.
//!
//! Layout, in 64-bit words: a header of [`HEADER_WORDS`] (magic, n, epoch, first tick,
//! capacity in ticks, ticks committed), then one slot per tick of [`slot_words`]`(n)`: the
//! [`StepHeader`] in [`STEP_HEADER_WORDS`], then each agent's [`StepEntry`] in
//! [`ENTRY_WORDS`]. The plant writes a slot, then raises the committed count (release); a
//! reader reads only committed slots (acquire), which are never written again. A plant that
//! dies mid-tick leaves that tick uncommitted, as an unsent sample would be.
//!
//! The plant makes the file under a temporary name and renames it once its header is written,
//! so a file under [`names::step_log_file_name`] always has its header. The supervisor removes
//! it once it has read it (a crashed run's is removed with its namespace's files).

use std::path::{Path, PathBuf};
use std::sync::atomic::Ordering::{Acquire, Relaxed, Release};

use platform::shm::{MapError, SharedWords};

use crate::names::{self, SHM_DIR};
use crate::namespace::Namespace;
use crate::payload::{StepEntry, StepHeader};

/// The first word of a step log.
pub const MAGIC: u64 = u64::from_le_bytes(*b"fmsteps1");
/// Header words: magic, n, epoch, first tick, capacity, committed; padded to a cache line.
pub const HEADER_WORDS: usize = 8;
/// Words of a slot's [`StepHeader`].
pub const STEP_HEADER_WORDS: usize = 6;
/// Words of one [`StepEntry`].
pub const ENTRY_WORDS: usize = 5;
/// The most a step log may hold, in bytes: past it, a plant sends its steps as samples.
pub const MAX_BYTES: usize = 1 << 30;

const COMMITTED: usize = 5;

/// Words of one tick's slot for `n` agents.
pub fn slot_words(n: usize) -> usize {
    STEP_HEADER_WORDS + n * ENTRY_WORDS
}

/// Where the step log of plant epoch `epoch` of `namespace` is.
pub fn path(namespace: &Namespace, epoch: u32) -> PathBuf {
    Path::new(SHM_DIR).join(names::step_log_file_name(&namespace.prefix(), epoch))
}

/// The ticks a step log of `n` agents holds for a plant that runs `ticks` ticks, within
/// [`MAX_BYTES`].
pub fn capacity(n: usize, ticks: u64) -> u64 {
    let most = ((MAX_BYTES / 8).saturating_sub(HEADER_WORDS) / slot_words(n)) as u64;
    ticks.min(most)
}

/// The words of a log of `n` agents and `capacity` ticks, header included; `None` past what a
/// `usize` counts.
fn log_words(n: usize, capacity: u64) -> Option<usize> {
    usize::try_from(capacity)
        .ok()?
        .checked_mul(slot_words(n))?
        .checked_add(HEADER_WORDS)
}

fn split(word: u64) -> (u32, u32) {
    (word as u32, (word >> 32) as u32)
}

fn join(low: u32, high: u32) -> u64 {
    u64::from(low) | (u64::from(high) << 32)
}

/// The plant's side: appends steps until the log is full.
#[derive(Debug)]
pub struct StepLogWriter {
    words: SharedWords,
    n: usize,
    capacity: u64,
    committed: u64,
}

impl StepLogWriter {
    /// Makes the log of plant epoch `epoch` of `namespace` for `capacity` ticks from `first`,
    /// every page of it faulted in now (a stale file of that name is replaced).
    pub fn create(
        namespace: &Namespace,
        epoch: u32,
        n: usize,
        first: u64,
        capacity: u64,
    ) -> Result<Self, MapError> {
        let path = path(namespace, epoch);
        let making = path.with_extension("making");
        std::fs::remove_file(&making).ok();
        let words = SharedWords::create(&making, log_words(n, capacity).unwrap_or(usize::MAX))?;
        for (at, value) in [MAGIC, n as u64, u64::from(epoch), first, capacity]
            .into_iter()
            .enumerate()
        {
            words[at].store(value, Relaxed);
        }
        words[COMMITTED].store(0, Release);
        std::fs::rename(&making, &path).map_err(|source| {
            std::fs::remove_file(&making).ok();
            MapError::Create {
                path: path.clone(),
                source,
            }
        })?;
        Ok(Self {
            words,
            n,
            capacity,
            committed: 0,
        })
    }

    /// Appends the step `h` with agent `i`'s entry `entry(i)`, and commits it; false (and
    /// nothing written) when the log is full.
    pub fn push(&mut self, h: &StepHeader, entry: impl Fn(usize) -> StepEntry) -> bool {
        if self.committed >= self.capacity {
            return false;
        }
        let at = HEADER_WORDS + self.committed as usize * slot_words(self.n);
        let slot = &self.words[at..at + slot_words(self.n)];
        let header = [
            h.tick,
            h.published_ns,
            h.cycle_ns,
            h.period_ns,
            h.late_ns,
            join(h.epoch, h.n),
        ];
        for (w, v) in slot.iter().zip(header) {
            w.store(v, Relaxed);
        }
        for (i, words) in slot[STEP_HEADER_WORDS..]
            .chunks_exact(ENTRY_WORDS)
            .enumerate()
        {
            let e = entry(i);
            let values = [
                e.u[0].to_bits(),
                e.u[1].to_bits(),
                e.answered_tick,
                join(e.latency_ns, e.status),
                join(e.incarnation, e.reserved),
            ];
            for (w, v) in words.iter().zip(values) {
                w.store(v, Relaxed);
            }
        }
        self.committed += 1;
        self.words[COMMITTED].store(self.committed, Release);
        true
    }
}

/// A step log could not be read.
#[derive(Debug, thiserror::Error)]
pub enum StepLogError {
    #[error(transparent)]
    Map(#[from] MapError),
    #[error("{path} is not a step log of {n} agents")]
    Foreign { path: PathBuf, n: usize },
}

/// The supervisor's side: reads what was committed.
#[derive(Debug)]
pub struct StepLogReader {
    words: SharedWords,
    n: usize,
    capacity: u64,
    /// The plant epoch that wrote it.
    pub epoch: u32,
}

impl StepLogReader {
    /// Opens the log of plant epoch `epoch`; `Ok(None)` while the plant has not made it.
    pub fn open(namespace: &Namespace, epoch: u32, n: usize) -> Result<Option<Self>, StepLogError> {
        let path = path(namespace, epoch);
        if !path.exists() {
            return Ok(None);
        }
        let words = SharedWords::open(&path)?;
        let mut header = [0u64; HEADER_WORDS];
        for (h, w) in header.iter_mut().zip(words.iter()) {
            *h = w.load(Acquire);
        }
        let capacity = header[4];
        let fits = log_words(n, capacity).is_some_and(|need| need <= words.len());
        if words.len() < HEADER_WORDS
            || header[0] != MAGIC
            || header[1] != n as u64
            || header[2] != u64::from(epoch)
            || !fits
        {
            return Err(StepLogError::Foreign { path, n });
        }
        Ok(Some(Self {
            words,
            n,
            capacity,
            epoch,
        }))
    }

    /// Ticks committed so far.
    pub fn committed(&self) -> u64 {
        self.words[COMMITTED].load(Acquire).min(self.capacity)
    }

    /// The step in slot `slot` (below [`StepLogReader::committed`]), its entries into
    /// `entries`.
    pub fn read(&self, slot: u64, entries: &mut Vec<StepEntry>) -> StepHeader {
        let at = HEADER_WORDS + slot as usize * slot_words(self.n);
        let words = &self.words[at..at + slot_words(self.n)];
        let w = |i: usize| words[i].load(Relaxed);
        let (epoch, n) = split(w(5));
        let header = StepHeader {
            tick: w(0),
            published_ns: w(1),
            cycle_ns: w(2),
            period_ns: w(3),
            late_ns: w(4),
            epoch,
            n,
        };
        entries.clear();
        entries.extend(
            words[STEP_HEADER_WORDS..]
                .chunks_exact(ENTRY_WORDS)
                .map(|e| {
                    let (latency_ns, status) = split(e[3].load(Relaxed));
                    let (incarnation, reserved) = split(e[4].load(Relaxed));
                    StepEntry {
                        u: [
                            f64::from_bits(e[0].load(Relaxed)),
                            f64::from_bits(e[1].load(Relaxed)),
                        ],
                        answered_tick: e[2].load(Relaxed),
                        latency_ns,
                        status,
                        incarnation,
                        reserved,
                    }
                }),
        );
        header
    }

    /// The file.
    pub fn path(&self) -> &Path {
        self.words.path()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn steps_are_read_back_exactly_and_only_once_committed_and_a_full_log_refuses_more() {
        let ns = Namespace::unique();
        let n = 3;
        assert!(StepLogReader::open(&ns, 2, n).unwrap().is_none());
        let mut w = StepLogWriter::create(&ns, 2, n, 10, 2).unwrap();
        let r = StepLogReader::open(&ns, 2, n).unwrap().expect("made");
        assert_eq!(r.committed(), 0);
        let entry = |tick: u64| {
            move |i: usize| StepEntry {
                u: [0.1 * i as f64 - tick as f64, f64::MIN_POSITIVE],
                answered_tick: if i == 1 { StepEntry::NO_TICK } else { tick - 1 },
                latency_ns: 1000 + i as u32,
                status: i as u32,
                incarnation: 7,
                reserved: 0,
            }
        };
        let header = |tick| StepHeader {
            tick,
            published_ns: 5,
            cycle_ns: u64::MAX,
            period_ns: 3,
            late_ns: 0,
            epoch: 2,
            n: n as u32,
        };
        assert!(w.push(&header(10), entry(10)));
        assert_eq!(r.committed(), 1);
        let mut entries = Vec::new();
        assert_eq!(r.read(0, &mut entries), header(10));
        let expected: Vec<StepEntry> = (0..n).map(entry(10)).collect();
        assert_eq!(entries, expected);
        assert!(w.push(&header(11), entry(11)));
        assert!(!w.push(&header(12), entry(12)), "full");
        assert_eq!(r.committed(), 2);
        assert_eq!(r.read(1, &mut entries).tick, 11);
        assert!(matches!(
            StepLogReader::open(&ns, 2, n + 1),
            Err(StepLogError::Foreign { .. })
        ));
        let path = r.path().to_path_buf();
        drop((w, r));
        std::fs::remove_file(path).unwrap();
    }

    #[test]
    fn a_log_holds_at_most_its_budget() {
        assert_eq!(capacity(64, 1000), 1000);
        let most = capacity(64, u64::MAX);
        assert!(most as usize * slot_words(64) * 8 <= MAX_BYTES, "{most}");
        assert!((most as usize + 1) * slot_words(64) * 8 + HEADER_WORDS * 8 > MAX_BYTES);
    }
}
