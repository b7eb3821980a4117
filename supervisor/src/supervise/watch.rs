//! What the supervisor saw of the state: the newest positions the current plant published.

use formation::Vector2;
use wire::StateHeader;

/// The newest state seen.
#[derive(Debug, Clone, PartialEq)]
pub struct Watch {
    /// The newest positions, `x_1, y_1, ...`.
    pub p: Vec<f64>,
    pub tick: u64,
    pub t: f64,
    /// Epoch of the newest state.
    pub epoch: Option<u32>,
    /// A state was seen.
    pub seen: bool,
    /// The final state was seen.
    pub final_seen: bool,
    /// The final state says the run was stopped early.
    pub stopped: bool,
}

impl Watch {
    /// Nothing seen yet: the initial positions.
    pub fn new(initial: &[Vector2<f64>]) -> Self {
        Self {
            p: initial.iter().flat_map(|p| [p.x, p.y]).collect(),
            tick: 0,
            t: 0.0,
            epoch: None,
            seen: false,
            final_seen: false,
            stopped: false,
        }
    }

    pub fn points(&self) -> Vec<Vector2<f64>> {
        self.p
            .chunks_exact(2)
            .map(|xy| Vector2::new(xy[0], xy[1]))
            .collect()
    }

    /// Takes a state sample if it is the plant of `epoch`'s (a dead plant's samples are not);
    /// true if it is the final state.
    pub fn take(&mut self, header: &StateHeader, positions: &[f64], epoch: u32) -> bool {
        if positions.len() != self.p.len() || header.epoch != epoch {
            return false;
        }
        self.p.copy_from_slice(positions);
        self.tick = header.tick;
        self.t = header.t;
        self.epoch = Some(header.epoch);
        self.seen = true;
        if header.is_final() {
            self.final_seen = true;
            self.stopped = header.is_stopped();
        }
        header.is_final()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn only_the_current_plant_s_states_are_taken() {
        let mut w = Watch::new(&[Vector2::new(1.0, 2.0), Vector2::new(3.0, 4.0)]);
        assert_eq!(w.points()[1], Vector2::new(3.0, 4.0));
        let mut h = StateHeader {
            tick: 7,
            t: 0.35,
            epoch: 0,
            ..StateHeader::default()
        };
        assert!(!w.take(&h, &[0.0; 4], 1), "a dead plant's state");
        assert!(!w.take(&h, &[0.0; 6], 0), "a state of another swarm");
        assert!(!w.seen);
        h.epoch = 1;
        assert!(!w.take(&h, &[5.0, 6.0, 7.0, 8.0], 1));
        assert_eq!((w.tick, w.t, w.epoch, w.seen), (7, 0.35, Some(1), true));
        assert_eq!(w.p, [5.0, 6.0, 7.0, 8.0]);
        assert!(!w.final_seen);
        h.flags = StateHeader::FINAL | StateHeader::STOPPED;
        assert!(w.take(&h, &[5.0, 6.0, 7.0, 8.0], 1));
        assert!(w.final_seen && w.stopped);
    }
}
