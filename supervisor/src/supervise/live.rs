//! The live status line on stderr: how far the run is, its symmetry error, its cycle time and
//! its agents, redrawn in place a few times a second.

use std::io::Write as _;
use std::time::{Duration, Instant};

use formation::{Formation, Vector2};
use recording::trajlog::LogMeter;

/// The line is redrawn this often.
const PERIOD: Duration = Duration::from_millis(200);

/// What the line shows.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Status {
    pub tick: u64,
    pub steps: u64,
    pub t: f64,
    pub cnv_full: f64,
    pub cycle_p99_us: Option<f64>,
    pub agents_alive: usize,
    pub n: usize,
    /// Fault events so far.
    pub faults: usize,
    pub restarts: u64,
}

/// The text of the line.
pub fn line(s: &Status) -> String {
    let cycle = s
        .cycle_p99_us
        .map_or("-".to_string(), |us| format!("{us:.0} us"));
    let faults = if s.faults == 0 {
        String::new()
    } else {
        format!("  faults {}  restarts {}", s.faults, s.restarts)
    };
    format!(
        "tick {}/{}  t {:.2}  cnv_full {:.2e}  cycle p99 {}  agents {}/{}{}",
        s.tick, s.steps, s.t, s.cnv_full, cycle, s.agents_alive, s.n, faults
    )
}

/// The line on stderr.
pub struct LiveLine {
    meter: LogMeter,
    drawn: Option<Instant>,
}

impl LiveLine {
    pub fn new(formation: &Formation) -> Self {
        Self {
            meter: LogMeter::new(formation),
            drawn: None,
        }
    }

    /// True when the line is to be redrawn at `now`.
    pub fn due(&self, now: Instant) -> bool {
        self.drawn.is_none_or(|t| now.duration_since(t) >= PERIOD)
    }

    /// Draws `status` with the symmetry error of `positions` (at time `status.t`).
    pub fn draw(&mut self, now: Instant, mut status: Status, positions: &[Vector2<f64>]) {
        self.drawn = Some(now);
        status.cnv_full = self.meter.measure(status.t, positions).0.cnv_full;
        eprint!("\r\x1b[K{}", line(&status));
        std::io::stderr().flush().ok();
    }

    /// Removes the line.
    pub fn clear(&self) {
        eprint!("\r\x1b[K");
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn status() -> Status {
        Status {
            tick: 120,
            steps: 3000,
            t: 6.0,
            cnv_full: 0.012345,
            cycle_p99_us: Some(41.6),
            agents_alive: 6,
            n: 6,
            faults: 0,
            restarts: 0,
        }
    }

    #[test]
    fn the_line_shows_progress_symmetry_cycle_and_agents() {
        assert_eq!(
            line(&status()),
            "tick 120/3000  t 6.00  cnv_full 1.23e-2  cycle p99 42 us  agents 6/6"
        );
        let troubled = Status {
            cycle_p99_us: None,
            agents_alive: 5,
            faults: 2,
            restarts: 1,
            ..status()
        };
        assert_eq!(
            line(&troubled),
            "tick 120/3000  t 6.00  cnv_full 1.23e-2  cycle p99 -  agents 5/6  faults 2  restarts 1"
        );
    }

    #[test]
    fn the_line_is_redrawn_five_times_a_second() {
        let setup = scenario::Scenario::default().build().unwrap();
        let mut live = LiveLine::new(&setup.formation);
        let t0 = Instant::now();
        assert!(live.due(t0));
        live.drawn = Some(t0);
        assert!(!live.due(t0 + Duration::from_millis(199)));
        assert!(live.due(t0 + Duration::from_millis(200)));
    }
}
