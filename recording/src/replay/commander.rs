//! What `replay --resim` recomputes the commands with: the recording's built-in law, or a
//! controller of one's own run offline (`EXE --offline`, see `agent::offline`), one process per
//! agent, asked for each command on the recorded observations.

use std::io::{BufRead, BufReader, Write};
use std::process::{Child, ChildStdin, ChildStdout, Command, Stdio};

use agent::offline::{decode, encode};
use formation::{AgentLaw, Neighbours, Vector2};

use super::read::Recording;

/// Recomputes one agent's command.
pub trait Commander {
    /// Agent `agent`'s (0-based) command for the state of tick `tick`, whose positions are `p`.
    fn command(&mut self, agent: usize, tick: u64, p: &[[f64; 2]]) -> Result<[f64; 2], String>;
}

/// The law's command for agent `law.id()` at tick `tick`, from the positions `p` of that tick.
pub fn law_command(law: &AgentLaw, dt: f64, tick: u64, p: &[[f64; 2]]) -> Option<[f64; 2]> {
    let at = |j: usize| p.get(j).map(|q| Vector2::new(q[0], q[1]));
    let p_self = at(law.id())?;
    let mut neighbors = [Vector2::zeros(); 2];
    let count = law.neighbors().len().min(2);
    for (slot, &j) in neighbors.iter_mut().zip(law.neighbors()) {
        *slot = at(j)?;
    }
    let u = law.command(tick as f64 * dt, p_self, &neighbors[..count]);
    Some([u.x, u.y])
}

/// The recording's own built-in law.
pub struct Laws {
    laws: Vec<AgentLaw>,
    dt: f64,
}

impl Laws {
    pub fn of(recording: &Recording) -> Self {
        Self {
            laws: recording.setup.formation.agent_laws(),
            dt: recording.setup.scenario.formation.dt,
        }
    }
}

impl Commander for Laws {
    fn command(&mut self, agent: usize, tick: u64, p: &[[f64; 2]]) -> Result<[f64; 2], String> {
        let law = self
            .laws
            .get(agent)
            .ok_or_else(|| format!("no agent {}", agent + 1))?;
        law_command(law, self.dt, tick, p).ok_or_else(|| "positions missing".to_string())
    }
}

/// One offline controller process per agent.
pub struct Offline {
    agents: Vec<OfflineAgent>,
    /// The scenario file the processes read; removed with this.
    scenario: std::path::PathBuf,
}

struct OfflineAgent {
    child: Child,
    stdin: ChildStdin,
    stdout: BufReader<ChildStdout>,
    /// This agent, then the neighbours it reads (0-based).
    reads: Vec<usize>,
    line: String,
}

impl Offline {
    /// Starts `program --offline --id I --scenario FILE` for every agent of `recording`
    /// (`program` makes the command that runs the controller, its leading arguments given).
    pub fn start(program: &dyn Fn() -> Command, recording: &Recording) -> Result<Self, String> {
        let text = recording
            .setup
            .scenario
            .to_toml()
            .map_err(|e| format!("cannot write the recording's scenario: {e}"))?;
        let scenario =
            std::env::temp_dir().join(format!("formation-resim-{}.toml", std::process::id()));
        std::fs::write(&scenario, text)
            .map_err(|e| format!("cannot write {}: {e}", scenario.display()))?;
        let mut offline = Self {
            agents: Vec::new(),
            scenario,
        };
        let formation = &recording.setup.formation;
        let hood: Neighbours = recording.setup.scenario.formation.neighbours;
        for i in 0..formation.n() {
            let mut command: Command = program();
            command
                .arg("--offline")
                .arg("--id")
                .arg((i + 1).to_string())
                .arg("--scenario")
                .arg(&offline.scenario)
                .stdin(Stdio::piped())
                .stdout(Stdio::piped());
            let mut child = command
                .spawn()
                .map_err(|e| format!("cannot start the controller for agent {}: {e}", i + 1))?;
            let (Some(stdin), Some(stdout)) = (child.stdin.take(), child.stdout.take()) else {
                return Err("the controller's pipes are missing".into());
            };
            let reads = std::iter::once(i).chain(hood.of(formation, i)).collect();
            offline.agents.push(OfflineAgent {
                child,
                stdin,
                stdout: BufReader::new(stdout),
                reads,
                line: String::new(),
            });
        }
        Ok(offline)
    }
}

impl Commander for Offline {
    fn command(&mut self, agent: usize, tick: u64, p: &[[f64; 2]]) -> Result<[f64; 2], String> {
        let a = self
            .agents
            .get_mut(agent)
            .ok_or_else(|| format!("no agent {}", agent + 1))?;
        let mut line = tick.to_string();
        for &j in &a.reads {
            let q = p.get(j).ok_or("positions missing")?;
            line.push(' ');
            line.push_str(&encode(q[0]));
            line.push(' ');
            line.push_str(&encode(q[1]));
        }
        line.push('\n');
        let gone =
            |e: std::io::Error| format!("the controller of agent {} is gone: {e}", agent + 1);
        a.stdin.write_all(line.as_bytes()).map_err(gone)?;
        a.stdin.flush().map_err(gone)?;
        a.line.clear();
        let read = a.stdout.read_line(&mut a.line).map_err(gone)?;
        if read == 0 {
            return Err(format!(
                "the controller of agent {} ended without an answer (see its error above)",
                agent + 1
            ));
        }
        let answer = a.line.trim_end();
        if let Some(error) = answer.strip_prefix("error ") {
            return Err(format!(
                "agent {}: {}",
                agent + 1,
                error.replace("\\n", "\n")
            ));
        }
        let mut words = answer.split_whitespace().map(decode);
        match (words.next().flatten(), words.next().flatten()) {
            (Some(x), Some(y)) => Ok([x, y]),
            _ => Err(format!(
                "the controller of agent {} answered `{answer}`",
                agent + 1
            )),
        }
    }
}

impl Drop for Offline {
    fn drop(&mut self) {
        for mut a in self.agents.drain(..) {
            // The end of its stdin ends it.
            drop(a.stdin);
            a.child.wait().ok();
        }
        std::fs::remove_file(&self.scenario).ok();
    }
}
