//! The trajectory log: one JSON object per line, a header then one line per logged tick.
//!
//! Written by `supervisor run --log FILE --log-every K`, read by `supervisor plot`.
//!
//! ```text
//! {"kind":"header","version":1,"n":6,"law":"augmented","leader":1,"phi0":0.0,"orientation":"ccw",
//!  "tree":[[1,2],[2,3],...],"dt":0.05,"steps":3000,"log_every":10,"lambda_min":0.07,
//!  "mode":"lockstep","maneuver_anchor":null,"reference":null}
//! {"kind":"tick","tick":0,"t":0.0,"positions":[[x,y],...],"commands":[[ux,uy],...],
//!  "symmetry":{"edge_max":..,"self_max":..,"cnv_full":..},"reference":null,"timing":null}
//! {"kind":"fault","tick":300,"agent":2,"cause":"killed","injected":true,"restarted":true,
//!  "recovered_tick":350}
//! {"kind":"held","agent":2,"ticks":[[300,349]]}
//! ```
//!
//! After the last tick line the supervisor writes one `fault` line per entry of the report's
//! `faults.events[]` (`agent` null for the plant) and, when the run made a report, one `held`
//! line per agent that was held, with its `agents[].held` ranges, so that a plot can say why
//! the symmetry error stalls. A run without faults or holds writes neither: its log is as it
//! was before these kinds. A reader skips a line of a kind it does not know (after the header): logs
//! from before these kinds read as they did, and a later kind does not stop this reader.
//!
//! Conventions (the writer of a log keeps them, the reader relies on them):
//! - agent labels in the header (`leader`, `tree`) are 1-based, as in scenarios and reports;
//! - a tick line holds the state at `t = tick * dt` *before* that tick's step: `positions` are
//!   `p(t_k)` and `commands` the `u(t_k)` computed from them (null when not known, e.g. for the
//!   final state `tick = steps`, which has no step after it);
//! - ticks `0, K, 2K, ...` are logged, and the final state `tick = steps` too
//!   ([`TrajectoryLog::wants`] says which);
//! - for the maneuver law the symmetry metrics are measured in the moving frame
//!   `zeta = R(theta)^T (p - r) / s` and `reference` holds `r, theta, s` at `t`
//!   ([`LogMeter`] does both);
//! - a number that is not finite (a diverging run) is written as `null` and read back as NaN.

use std::fs::File;
use std::io::{BufRead as _, BufReader, BufWriter, Write as _};
use std::path::{Path, PathBuf};

use formation::{
    Formation, Law, ManeuverAnchor, ManeuverFeedforward, Orientation, Reference, ReferenceState,
    Symmetry, SymmetryMeter, Vector2,
};
use scenario::{Mode, Setup};
use serde::{Deserialize, Deserializer, Serialize};
use thiserror::Error;

/// The version of the line format written in every header.
pub const LOG_VERSION: u32 = 1;

/// The first line of a log: what was run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LogHeader {
    /// Line format version ([`LOG_VERSION`]).
    pub version: u32,
    /// Number of agents.
    pub n: usize,
    pub law: Law,
    /// 1-based leader of an anchored law, else null.
    pub leader: Option<usize>,
    /// Angle of vertex 1 of the reference polygon, radians.
    pub phi0: f64,
    pub orientation: Orientation,
    /// The interaction tree's links, 1-based.
    pub tree: Vec<[usize; 2]>,
    /// Time step, seconds.
    pub dt: f64,
    /// Number of ticks of the run.
    pub steps: u64,
    /// Every how many ticks a line is written.
    pub log_every: u64,
    /// The predicted convergence rate of the symmetry error, 1/s.
    pub lambda_min: f64,
    pub mode: Mode,
    /// Maneuver law: how the leader's anchor turns; null for static laws.
    pub maneuver_anchor: Option<ManeuverAnchor>,
    /// Maneuver law: how the reference's motion enters a step; absent for static laws (and
    /// in logs written before there was a choice, which were all `tangent`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub maneuver_feedforward: Option<ManeuverFeedforward>,
    /// Maneuver law: the reference trajectory; null for static laws.
    pub reference: Option<Reference>,
}

impl LogHeader {
    /// The header of a run of `setup` that logs every `log_every` ticks.
    pub fn new(setup: &Setup, log_every: u64) -> Self {
        let f = &setup.formation;
        let s = &setup.scenario;
        let maneuver = f.law() == Law::Maneuver;
        Self {
            version: LOG_VERSION,
            n: f.n(),
            law: f.law(),
            leader: f.law().is_anchored().then_some(f.leader() + 1),
            phi0: s.formation.phi0,
            orientation: s.formation.orientation,
            tree: f
                .tree()
                .edges()
                .iter()
                .map(|e| [e.i + 1, e.j + 1])
                .collect(),
            dt: s.formation.dt,
            steps: s.formation.steps,
            log_every,
            lambda_min: setup.spectrum().lambda_min,
            mode: s.run.mode,
            maneuver_anchor: maneuver.then_some(f.maneuver_anchor()),
            maneuver_feedforward: maneuver.then_some(f.maneuver_feedforward()),
            reference: maneuver.then(|| f.reference().clone()),
        }
    }

    /// Checks what a reader relies on; `Err` holds the reason.
    fn check(&self) -> Result<(), String> {
        if self.version != LOG_VERSION {
            return Err(format!(
                "log format version {} is not supported (this build reads version {LOG_VERSION})",
                self.version
            ));
        }
        if self.n == 0 {
            return Err("n must be at least 1".into());
        }
        if let Some([a, b]) = self
            .tree
            .iter()
            .find(|[a, b]| *a == 0 || *b == 0 || *a > self.n || *b > self.n)
        {
            return Err(format!("tree link [{a}, {b}] is outside 1..={}", self.n));
        }
        if self.leader.is_some_and(|l| l == 0 || l > self.n) {
            return Err(format!("leader is outside 1..={}", self.n));
        }
        if !(self.dt.is_finite() && self.dt > 0.0) {
            return Err(format!("dt must be > 0, got {}", self.dt));
        }
        if self.log_every == 0 {
            return Err("log_every must be at least 1".into());
        }
        Ok(())
    }
}

/// The symmetry residuals of one logged tick (see [`formation::Symmetry`]).
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SymmetryRecord {
    #[serde(deserialize_with = "f64_or_nan")]
    pub edge_max: f64,
    #[serde(deserialize_with = "f64_or_nan")]
    pub self_max: f64,
    #[serde(deserialize_with = "f64_or_nan")]
    pub cnv_full: f64,
}

impl From<Symmetry> for SymmetryRecord {
    fn from(s: Symmetry) -> Self {
        Self {
            edge_max: s.edge_max,
            self_max: s.self_max,
            cnv_full: s.cnv_full,
        }
    }
}

/// The maneuver reference at one logged tick.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ReferenceRecord {
    /// Translation `r(t)`, world frame.
    #[serde(deserialize_with = "point_or_nan")]
    pub r: [f64; 2],
    /// Rotation `theta(t)`, radians.
    #[serde(deserialize_with = "f64_or_nan")]
    pub theta: f64,
    /// Scale `s(t)`.
    #[serde(deserialize_with = "f64_or_nan")]
    pub s: f64,
}

impl From<ReferenceState> for ReferenceRecord {
    fn from(chi: ReferenceState) -> Self {
        Self {
            r: [chi.r.x, chi.r.y],
            theta: chi.theta,
            s: chi.s,
        }
    }
}

/// How long one tick took, microseconds.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TimingRecord {
    /// From the tick's start to the last command it used.
    #[serde(deserialize_with = "f64_or_nan")]
    pub cycle_us: f64,
    /// From the previous tick's start to this one's.
    #[serde(deserialize_with = "f64_or_nan")]
    pub period_us: f64,
}

/// One logged tick.
///
/// Keep one record and refill it (see [`TickRecord::set_positions`]) so that logging allocates
/// nothing after the first tick.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TickRecord {
    pub tick: u64,
    /// `tick * dt`, seconds.
    pub t: f64,
    /// `p_i(t)`, one `[x, y]` per agent, world frame.
    #[serde(deserialize_with = "points_or_nan")]
    pub positions: Vec<[f64; 2]>,
    /// `u_i(t)`, one `[ux, uy]` per agent, or `None` when not known.
    #[serde(deserialize_with = "opt_points_or_nan")]
    pub commands: Option<Vec<[f64; 2]>>,
    pub symmetry: SymmetryRecord,
    /// The maneuver reference at `t`, `None` for static laws.
    pub reference: Option<ReferenceRecord>,
    pub timing: Option<TimingRecord>,
}

impl TickRecord {
    /// Replaces the positions, reusing the record's buffer.
    pub fn set_positions(&mut self, p: &[Vector2<f64>]) {
        self.positions.clear();
        self.positions.extend(p.iter().map(|v| [v.x, v.y]));
    }

    /// Replaces the commands (`None`: not known), reusing the record's buffer.
    pub fn set_commands(&mut self, u: Option<&[Vector2<f64>]>) {
        match u {
            None => self.commands = None,
            Some(u) => {
                let c = self.commands.get_or_insert_with(Vec::new);
                c.clear();
                c.extend(u.iter().map(|v| [v.x, v.y]));
            }
        }
    }

    /// The positions as vectors.
    pub fn points(&self) -> impl Iterator<Item = Vector2<f64>> + '_ {
        self.positions.iter().map(|p| Vector2::new(p[0], p[1]))
    }
}

/// One process lost and what became of it: an entry of the report's `faults.events[]`.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct FaultRecord {
    /// The newest tick when it happened.
    pub tick: u64,
    /// 1-based agent, `None` for the plant.
    pub agent: Option<usize>,
    /// As in the report: `killed`, `chaos`, `hung`, `exited`, `plant-killed`, ...
    pub cause: String,
    pub injected: bool,
    /// A new process was started for it (or a spare took its place).
    pub restarted: bool,
    /// The tick its replacement first answered (a new plant: the tick it resumed at).
    pub recovered_tick: Option<u64>,
}

impl FaultRecord {
    /// The plant's faults, as opposed to an agent's.
    pub fn is_plant(&self) -> bool {
        self.agent.is_none()
    }

    /// A hang (injected or found), as opposed to a process that died or was killed.
    pub fn is_hang(&self) -> bool {
        matches!(self.cause.as_str(), "hung" | "never-connected")
    }
}

impl From<&crate::events::FaultEvent> for FaultRecord {
    fn from(e: &crate::events::FaultEvent) -> Self {
        Self {
            tick: e.tick,
            agent: e.agent,
            cause: e.cause.to_string(),
            injected: e.injected,
            restarted: e.restarted,
            recovered_tick: e.recovered_tick,
        }
    }
}

/// The ticks one agent was held still (`u = 0`): the report's `agents[].held`.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct HeldRecord {
    /// 1-based agent.
    pub agent: usize,
    /// Inclusive ranges `[first, last]`, increasing.
    pub ticks: Vec<[u64; 2]>,
}

/// Measures the symmetry residuals a log records: in the world frame for static laws, in the
/// moving frame `zeta = R(theta)^T (p - r) / s` for the maneuver law.
///
/// `cnv_full` costs `O(n^2)`: measured in release builds here, about 0.3 us a tick at n = 6,
/// 27 us at n = 64 and 7 ms at n = 1024, so measure off the tick's critical path or log sparsely
/// for large swarms. Writing a line costs about 2 us (n = 6), 7 us (n = 64), 110 us (n = 1024).
#[derive(Debug, Clone)]
pub struct LogMeter {
    meter: SymmetryMeter,
    reference: Option<Reference>,
    zeta: Vec<Vector2<f64>>,
    points: Vec<Vector2<f64>>,
}

impl LogMeter {
    pub fn new(formation: &Formation) -> Self {
        Self {
            meter: SymmetryMeter::new(formation),
            reference: (formation.law() == Law::Maneuver).then(|| formation.reference().clone()),
            zeta: Vec::with_capacity(formation.n()),
            points: Vec::with_capacity(formation.n()),
        }
    }

    /// The residuals of `p` at time `t`, and the reference there (maneuver only).
    /// Allocates nothing once the first call has sized the scratch buffer. Costs `O(n^2)`.
    pub fn measure(
        &mut self,
        t: f64,
        p: &[Vector2<f64>],
    ) -> (SymmetryRecord, Option<ReferenceRecord>) {
        match &self.reference {
            None => (self.meter.measure(p).into(), None),
            Some(reference) => {
                let chi = reference.at(t);
                self.zeta.clear();
                self.zeta.extend(
                    p.iter()
                        .map(|p_in_world| chi.formation_from_world(*p_in_world)),
                );
                (self.meter.measure(&self.zeta).into(), Some(chi.into()))
            }
        }
    }

    /// Fills `record`'s `symmetry` and `reference` from its `t` and `positions`.
    pub fn fill(&mut self, record: &mut TickRecord) {
        let mut p = std::mem::take(&mut self.points);
        p.clear();
        p.extend(record.points());
        let (symmetry, reference) = self.measure(record.t, &p);
        record.symmetry = symmetry;
        record.reference = reference;
        self.points = p;
    }
}

/// Why a log could not be written or read. Every variant names the file; the I/O variants
/// carry their cause as the error's `source()` (print the chain, e.g. anyhow's `{:#}`).
#[derive(Debug, Error)]
pub enum LogError {
    #[error("cannot create trajectory log {}", path.display())]
    Create {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("cannot write trajectory log {}", path.display())]
    Write {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("{}: tick {tick}: {message}", path.display())]
    Record {
        path: PathBuf,
        tick: u64,
        message: String,
    },
    #[error("cannot read trajectory log {}", path.display())]
    Read {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("{}: the file is empty, not a trajectory log", path.display())]
    Empty { path: PathBuf },
    #[error("{}:{line}: {message}", path.display())]
    Bad {
        path: PathBuf,
        /// 1-based line number.
        line: usize,
        message: String,
    },
}

/// The line types of a log, tagged by `"kind"`.
#[derive(Serialize)]
#[serde(tag = "kind", rename_all = "lowercase")]
enum LineOut<'a> {
    Header(&'a LogHeader),
    Tick(&'a TickRecord),
    Fault(&'a FaultRecord),
    Held(&'a HeldRecord),
}

#[derive(Deserialize)]
#[serde(tag = "kind", rename_all = "lowercase")]
enum LineIn {
    Header(LogHeader),
    Tick(TickRecord),
    Fault(FaultRecord),
    Held(HeldRecord),
}

/// Only a line's kind, to tell a kind this build does not know from a bad line of one it does.
#[derive(Deserialize)]
struct KindOnly {
    kind: String,
}

/// The kinds [`LineIn`] reads.
const KNOWN_KINDS: [&str; 4] = ["header", "tick", "fault", "held"];

/// A buffered trajectory log being written.
///
/// ```ignore
/// let header = LogHeader::new(&setup, log_every);
/// let mut meter = LogMeter::new(&setup.formation);
/// let mut log = TrajectoryLog::create("run.jsonl", &header)?;
/// let mut record = TickRecord::default();
/// for tick in 0..=steps {
///     if log.wants(tick) {
///         record.tick = tick;
///         record.t = tick as f64 * dt;
///         record.set_positions(&p);
///         meter.fill(&mut record);
///         log.write_tick(&record)?;
///     }
/// }
/// log.finish()?;
/// ```
#[derive(Debug)]
pub struct TrajectoryLog {
    out: BufWriter<File>,
    path: PathBuf,
    n: usize,
    log_every: u64,
    steps: u64,
}

impl TrajectoryLog {
    /// Creates (or truncates) `path` and writes the header line.
    pub fn create(path: impl AsRef<Path>, header: &LogHeader) -> Result<Self, LogError> {
        let path = path.as_ref().to_path_buf();
        let file = File::create(&path).map_err(|source| LogError::Create {
            path: path.clone(),
            source,
        })?;
        let mut log = Self {
            out: BufWriter::with_capacity(1 << 16, file),
            path,
            n: header.n,
            log_every: header.log_every.max(1),
            steps: header.steps,
        };
        log.write_line(&LineOut::Header(header))?;
        Ok(log)
    }

    /// True for the ticks a log holds: every `log_every`-th and the final state `tick = steps`.
    pub fn wants(&self, tick: u64) -> bool {
        tick.is_multiple_of(self.log_every) || tick == self.steps
    }

    /// Appends one tick line (buffered; no allocation).
    ///
    /// The record must hold one position (and, if any, one command) per agent.
    pub fn write_tick(&mut self, record: &TickRecord) -> Result<(), LogError> {
        let counts_match = record.positions.len() == self.n
            && record.commands.as_ref().is_none_or(|c| c.len() == self.n);
        if !counts_match {
            return Err(LogError::Record {
                path: self.path.clone(),
                tick: record.tick,
                message: format!(
                    "{} positions and {} commands for {} agents",
                    record.positions.len(),
                    record.commands.as_ref().map_or(0, Vec::len),
                    self.n
                ),
            });
        }
        self.write_line(&LineOut::Tick(record))
    }

    /// Appends a fault line (after the last tick: see the module's notes).
    pub fn write_fault(&mut self, fault: &FaultRecord) -> Result<(), LogError> {
        self.write_line(&LineOut::Fault(fault))
    }

    /// Appends the held ticks of one agent.
    pub fn write_held(&mut self, held: &HeldRecord) -> Result<(), LogError> {
        if held.agent == 0 || held.agent > self.n {
            return Err(LogError::Record {
                path: self.path.clone(),
                tick: held.ticks.first().map_or(0, |r| r[0]),
                message: format!("held ticks of agent {} of {}", held.agent, self.n),
            });
        }
        self.write_line(&LineOut::Held(held))
    }

    /// Flushes the buffer and syncs the file to disk. Dropping a log without `finish` flushes
    /// too but cannot report an error.
    pub fn finish(mut self) -> Result<(), LogError> {
        let path = self.path.clone();
        let write_error = |source| LogError::Write {
            path: path.clone(),
            source,
        };
        self.out.flush().map_err(write_error)?;
        self.out.get_ref().sync_all().map_err(write_error)
    }

    fn write_line(&mut self, line: &LineOut<'_>) -> Result<(), LogError> {
        let write_error = |source| LogError::Write {
            path: self.path.clone(),
            source,
        };
        serde_json::to_writer(&mut self.out, line).map_err(|e| write_error(e.into()))?;
        self.out.write_all(b"\n").map_err(write_error)
    }
}

/// A whole log, read back.
#[derive(Debug, Clone, PartialEq)]
pub struct Trajectory {
    pub header: LogHeader,
    pub ticks: Vec<TickRecord>,
    /// The run's faults, in the order they happened (none in a log from before fault lines).
    pub faults: Vec<FaultRecord>,
    /// Per agent (0-based index), the ticks it was held still; `None` when the log has no
    /// `held` line (no agent held, an older log, or a run that made no report).
    pub held: Option<Vec<Vec<[u64; 2]>>>,
}

impl Trajectory {
    /// A trajectory with no faults and no held ticks known.
    pub fn new(header: LogHeader, ticks: Vec<TickRecord>) -> Self {
        Self {
            header,
            ticks,
            faults: Vec::new(),
            held: None,
        }
    }
}

/// Reads a log written by [`TrajectoryLog`]. Errors name the file and the 1-based line.
pub fn read_log(path: impl AsRef<Path>) -> Result<Trajectory, LogError> {
    let path = path.as_ref();
    let file = File::open(path).map_err(|source| LogError::Read {
        path: path.to_path_buf(),
        source,
    })?;
    let bad = |line: usize, message: String| LogError::Bad {
        path: path.to_path_buf(),
        line,
        message,
    };
    let mut header: Option<LogHeader> = None;
    let mut ticks = Vec::new();
    let mut faults = Vec::new();
    let mut held: Option<Vec<Vec<[u64; 2]>>> = None;
    for (index, text) in BufReader::new(file).lines().enumerate() {
        let line = index + 1;
        let text = text.map_err(|source| match source.kind() {
            std::io::ErrorKind::InvalidData => bad(line, "not UTF-8 text".into()),
            _ => LogError::Read {
                path: path.to_path_buf(),
                source,
            },
        })?;
        if text.trim().is_empty() {
            continue;
        }
        let parsed: LineIn = match serde_json::from_str(&text) {
            Ok(parsed) => parsed,
            Err(e) => match serde_json::from_str::<KindOnly>(&text) {
                // A kind of a later build, after the header: not this reader's to judge.
                Ok(k) if header.is_some() && !KNOWN_KINDS.contains(&k.kind.as_str()) => continue,
                _ => return Err(bad(line, json_message(&e))),
            },
        };
        match (parsed, &header) {
            (LineIn::Header(h), None) => {
                h.check()
                    .map_err(|m| bad(line, format!("bad header: {m}")))?;
                header = Some(h);
            }
            (LineIn::Header(_), Some(_)) => {
                return Err(bad(line, "a second header line".into()));
            }
            (LineIn::Tick(_), None) => {
                return Err(bad(
                    line,
                    "a tick line before the header: the first line must have \"kind\":\"header\""
                        .into(),
                ));
            }
            (LineIn::Tick(t), Some(h)) => {
                check_tick(&t, h, ticks.last()).map_err(|m| bad(line, m))?;
                ticks.push(t);
            }
            (LineIn::Fault(_) | LineIn::Held(_), None) => {
                return Err(bad(
                    line,
                    "a fault or held line before the header: the first line must have \"kind\":\"header\""
                        .into(),
                ));
            }
            (LineIn::Fault(f), Some(h)) => {
                if f.agent.is_some_and(|a| a == 0 || a > h.n) {
                    return Err(bad(line, format!("fault of an agent outside 1..={}", h.n)));
                }
                faults.push(f);
            }
            (LineIn::Held(r), Some(h)) => {
                if r.agent == 0 || r.agent > h.n {
                    return Err(bad(
                        line,
                        format!("held ticks of an agent outside 1..={}", h.n),
                    ));
                }
                if let Some([a, b]) = r.ticks.iter().find(|[a, b]| a > b) {
                    return Err(bad(line, format!("held range [{a}, {b}] goes backwards")));
                }
                held.get_or_insert_with(|| vec![Vec::new(); h.n])[r.agent - 1].extend(r.ticks);
            }
        }
    }
    let header = header.ok_or_else(|| LogError::Empty {
        path: path.to_path_buf(),
    })?;
    Ok(Trajectory {
        header,
        ticks,
        faults,
        held,
    })
}

fn check_tick(t: &TickRecord, h: &LogHeader, previous: Option<&TickRecord>) -> Result<(), String> {
    if t.positions.len() != h.n {
        return Err(format!(
            "tick {}: {} positions, the header says n = {}",
            t.tick,
            t.positions.len(),
            h.n
        ));
    }
    if let Some(c) = &t.commands
        && c.len() != h.n
    {
        return Err(format!(
            "tick {}: {} commands, the header says n = {}",
            t.tick,
            c.len(),
            h.n
        ));
    }
    if let Some(p) = previous
        && t.tick <= p.tick
    {
        return Err(format!(
            "tick {} does not follow tick {} (ticks must increase)",
            t.tick, p.tick
        ));
    }
    Ok(())
}

/// serde_json's message without its "at line 1 column N" (each line is parsed alone).
fn json_message(e: &serde_json::Error) -> String {
    let text = e.to_string();
    let suffix = format!(" at line {} column {}", e.line(), e.column());
    match text.strip_suffix(&suffix) {
        Some(message) if e.column() > 0 => format!("{message} (column {})", e.column()),
        Some(message) => message.to_string(),
        None => text,
    }
}

fn f64_or_nan<'de, D: Deserializer<'de>>(d: D) -> Result<f64, D::Error> {
    Ok(Option::<f64>::deserialize(d)?.unwrap_or(f64::NAN))
}

fn nan_point(p: [Option<f64>; 2]) -> [f64; 2] {
    p.map(|v| v.unwrap_or(f64::NAN))
}

/// A point `[x, y]` whose coordinates may be `null` (JSON has no NaN; serde_json writes NaN as
/// `null`): `null` reads back as NaN. Also used by the recording's messages.
pub(crate) fn point_or_nan<'de, D: Deserializer<'de>>(d: D) -> Result<[f64; 2], D::Error> {
    Ok(nan_point(<[Option<f64>; 2]>::deserialize(d)?))
}

/// [`point_or_nan`] for a list of points.
pub(crate) fn points_or_nan<'de, D: Deserializer<'de>>(d: D) -> Result<Vec<[f64; 2]>, D::Error> {
    let points = Vec::<[Option<f64>; 2]>::deserialize(d)?;
    Ok(points.into_iter().map(nan_point).collect())
}

fn opt_points_or_nan<'de, D: Deserializer<'de>>(d: D) -> Result<Option<Vec<[f64; 2]>>, D::Error> {
    let points = Option::<Vec<[Option<f64>; 2]>>::deserialize(d)?;
    Ok(points.map(|p| p.into_iter().map(nan_point).collect()))
}
