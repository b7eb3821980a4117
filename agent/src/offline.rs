//! A controller run offline, on observations read from stdin: how `supervisor replay --resim
//! --controller PATH` asks a controller of one's own what it would have commanded.
//!
//! `EXE --offline --id I --scenario FILE`: the controller is made and initialised as agent `I`
//! of the scenario, then every line on stdin is one observation, `TICK X Y XJ YJ ...` (the
//! agent's position, then its neighbours' in the order of the scenario's neighbourhood), each
//! number a 64-bit float's bits in hexadecimal, so that nothing is lost in decimal. Each line
//! is answered on stdout with `UX UY` in the same form, or `error ` and the controller's error
//! (newlines as `\n`). The end of stdin ends the process.

use std::io::{BufRead, Write};

use controller::{Controller, Observation, RunInfo, checked};
use scenario::Scenario;

/// The flags of the offline mode.
#[derive(Debug, clap::Parser)]
#[command(about = "A controller on observations read from stdin (supervisor replay --resim)")]
pub struct OfflineCli {
    /// Run offline (this mode).
    #[arg(long)]
    pub offline: bool,
    /// The agent the controller is, 1-based.
    #[arg(long)]
    pub id: usize,
    /// The run's scenario (TOML).
    #[arg(long, value_name = "FILE")]
    pub scenario: String,
}

/// A 64-bit float as the protocol writes it.
pub fn encode(x: f64) -> String {
    format!("{:016x}", x.to_bits())
}

/// A number of the protocol, `None` if it is not one.
pub fn decode(word: &str) -> Option<f64> {
    u64::from_str_radix(word, 16).ok().map(f64::from_bits)
}

/// Runs `controller` offline as `cli` says; the exit code (2: bad input).
pub fn run<C: Controller>(cli: &OfflineCli, mut controller: C) -> u8 {
    match serve(cli, &mut controller) {
        Ok(()) => 0,
        Err(e) => {
            eprintln!("error: agent {} (offline): {e}", cli.id);
            2
        }
    }
}

fn serve<C: Controller>(cli: &OfflineCli, controller: &mut C) -> Result<(), String> {
    let setup = Scenario::load(&cli.scenario)
        .and_then(|s| s.build_trusted())
        .map_err(|e| e.to_string())?;
    let n = setup.formation.n();
    if cli.id == 0 || cli.id > n {
        return Err(format!("--id must be in 1..={n}, got {}", cli.id));
    }
    let agent = cli.id - 1;
    let hood = setup.scenario.formation.neighbours;
    let neighbour_ids: Vec<usize> = hood
        .of(&setup.formation, agent)
        .iter()
        .map(|j| j + 1)
        .collect();
    let dt = setup.scenario.formation.dt;
    controller
        .init(&RunInfo {
            id: cli.id,
            n,
            dt,
            neighbourhood: hood,
            neighbour_ids: &neighbour_ids,
            params: &setup.scenario.run.controller.params,
        })
        .map_err(|e| format!("controller {} at init: {e}", e.verb()))?;
    let mut positions = vec![[0.0; 2]; 1 + neighbour_ids.len()];
    let stdin = std::io::stdin().lock();
    let mut stdout = std::io::stdout().lock();
    for line in stdin.lines() {
        let line = line.map_err(|e| format!("cannot read stdin: {e}"))?;
        let mut words = line.split_whitespace();
        let tick = words
            .next()
            .and_then(|w| w.parse::<u64>().ok())
            .ok_or_else(|| format!("`{line}` does not start with a tick"))?;
        for p in positions.iter_mut() {
            for x in p.iter_mut() {
                *x = words
                    .next()
                    .and_then(decode)
                    .ok_or_else(|| format!("`{line}` lacks a position"))?;
            }
        }
        let obs = Observation {
            tick,
            t: tick as f64 * dt,
            dt,
            id: cli.id,
            n,
            position: positions[0],
            neighbour_ids: &neighbour_ids,
            neighbours: &positions[1..],
        };
        let answer = match controller.step(&obs).and_then(checked) {
            Ok(u) => format!("{} {}", encode(u[0]), encode(u[1])),
            Err(e) => format!(
                "error controller {} at tick {tick}: {}",
                e.verb(),
                e.to_string().replace('\n', "\\n")
            ),
        };
        writeln!(stdout, "{answer}")
            .and_then(|()| stdout.flush())
            .map_err(|e| format!("cannot write stdout: {e}"))?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn numbers_cross_bit_for_bit() {
        for x in [0.1, -0.0, f64::MIN_POSITIVE, 1e300, f64::NAN] {
            let back = decode(&encode(x)).expect("a number");
            assert_eq!(back.to_bits(), x.to_bits());
        }
        assert_eq!(decode("zz"), None);
    }
}
