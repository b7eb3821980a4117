//! The supervisor's ports on the run's bus: it creates every service of the run, reads the
//! state, the telemetry and the trajectory records, and publishes the roster and the plant's
//! epoch.

use anyhow::Result;
use wire::boards::EpochWriter;
use wire::payload::{PlantEpoch, RosterEntry, RosterHeader};
use wire::services::{
    ROSTER, RecordSubscriber, RosterPublisher, Services, StateSubscriber, StepSubscriber,
    TelemetrySubscriber,
};
use wire::{Bus, Doorbell, Limits, Namespace, SendError};

use super::next_boards::NextBoards;

/// The supervisor's ports. Fields drop in order: the node last.
pub struct Ports {
    pub state: StateSubscriber,
    pub telemetry: TelemetrySubscriber,
    /// With a trajectory log or a recording only.
    pub record: Option<RecordSubscriber>,
    /// With a recording only.
    pub step: Option<StepSubscriber>,
    roster: RosterPublisher,
    roster_version: u64,
    command_bell: Doorbell,
    /// Names the current plant epoch: which state board the agents read.
    epoch: EpochWriter,
    /// The command boards of the agents' next incarnations.
    next_boards: NextBoards,
    _services: Services,
    bus: Bus,
}

impl Ports {
    /// Creates every service of a run of `n` agents and `spares` spares in `namespace` and
    /// opens the ports (`records`: the trajectory records' too; `steps`: the step records' too).
    pub fn open(
        namespace: &Namespace,
        n: usize,
        spares: usize,
        records: bool,
        steps: bool,
    ) -> Result<Self> {
        let limits = Limits::for_swarm(n, spares);
        let bus = Bus::open(namespace, wire::names::SUPERVISOR_NODE, limits)?;
        let services = bus.create_all()?;
        Ok(Self {
            state: bus.state_subscriber(&services.state)?,
            telemetry: bus.telemetry_subscriber(&services.telemetry)?,
            record: if records {
                Some(bus.record_subscriber(&bus.record_service()?)?)
            } else {
                None
            },
            step: if steps {
                Some(bus.step_subscriber(&bus.step_service()?)?)
            } else {
                None
            },
            roster: bus.roster_publisher(&services.roster)?,
            roster_version: 0,
            command_bell: bus.doorbell(&services.command_ready)?,
            epoch: bus.epoch_writer(&services.epoch)?,
            // With spares only: as the plant, which opens them (see `plant::inbox`).
            next_boards: NextBoards::new(if spares > 0 { n } else { 0 }),
            _services: services,
            bus,
        })
    }

    /// Publishes a new version of the roster of `n` agents (`entry(i)` for agent `i`) and
    /// rings the plant's doorbell as [`wire::wake::ROSTER_RINGER`]; the plant stops after the
    /// tick `pause_at`.
    pub fn publish_roster(
        &mut self,
        n: usize,
        pause_at: u64,
        entry: impl Fn(usize) -> RosterEntry,
    ) -> Result<()> {
        self.roster_version += 1;
        let mut sample = self
            .roster
            .loan_slice_uninit(n)
            .map_err(|e| SendError::new(ROSTER, e))?;
        *sample.user_header_mut() = RosterHeader {
            version: self.roster_version,
            pause_at,
            n: n as u32,
            reserved: 0,
        };
        let sample = sample.write_from_fn(entry);
        sample.send().map_err(|e| SendError::new(ROSTER, e))?;
        // As the roster's ringer: the plant asks its roster subscriber only after this ring.
        self.command_bell.ring_as(wire::wake::ROSTER_RINGER)?;
        Ok(())
    }

    /// A (re)started plant gets the current roster as soon as it subscribes.
    pub fn offer_roster(&self) -> Result<()> {
        wire::services::offer_roster(&self.roster)?;
        Ok(())
    }

    /// Makes one missing board of an agent's next incarnation, agents being in
    /// `incarnations` now (see [`NextBoards`]).
    pub fn make_next_board(&mut self, incarnations: impl IntoIterator<Item = u32>) {
        let Some((i, incarnation)) = self.next_boards.wanted(incarnations) else {
            return;
        };
        match self.bus.command_board(i, incarnation) {
            Ok(board) => self.next_boards.made(i, incarnation, board),
            Err(e) => {
                eprintln!(
                    "warning: cannot make agent {}'s next command board ahead (its restart \
                     will): {e}",
                    i + 1
                );
                self.next_boards.failed();
            }
        }
    }

    /// The agents follow the plant of `epoch` to its state board.
    pub fn name_epoch(&mut self, epoch: u32) {
        self.epoch.write(PlantEpoch { epoch, reserved: 0 });
    }
}
