//! The bus: one process's node in the run, and typed constructors of every port of the
//! contract, sized with the run's [`Limits`]. It ties the leaf modules together: the names
//! ([`crate::names`]), the payloads, the boards ([`crate::boards`]) and the doorbells
//! ([`crate::wake`]).
//!
//! | name | pattern | payload | writers -> readers |
//! |---|---|---|---|
//! | [`crate::boards`]: state, commands, epoch | blackboard | see there | plant <-> agents |
//! | [`STATE`] | publish-subscribe | `[f64]` (2n) + [`StateHeader`] | plant -> supervisor, observers |
//! | [`STATE_READY`] | doorbell (no iceoryx2 service) | - | plant -> agents |
//! | [`COMMAND_READY`] | doorbell (no iceoryx2 service) | - | agents -> plant |
//! | [`TELEMETRY`] | publish-subscribe | `[AgentTelemetry]` (n) + [`TelemetryHeader`] | plant -> supervisor |
//! | [`RECORD`] | publish-subscribe | `[f64]` (4n) + [`RecordHeader`] | plant -> supervisor (trajectory log) |
//! | [`STEP`] | publish-subscribe | `[StepEntry]` (n) + [`StepHeader`] | plant -> supervisor (recording) |
//! | [`ROSTER`] | publish-subscribe | `[RosterEntry]` (n) + [`RosterHeader`] | supervisor -> plant |
//!
//! The roster says, per agent, whether a process runs for it and the token of its current
//! incarnation; the supervisor rings [`COMMAND_READY`] after each roster so that a waiting plant
//! sees it at once. A plant started with a roster accepts an agent's messages only with that
//! token, and only from that agent's current command board.
//!
//! Every process opens the services with the same [`Limits::for_n`]; the supervisor creates
//! them before it starts any child, so the limits are the run's from the first port on.
//!
//! Samples a publisher sent stay receivable after its process exits, but only for a subscriber
//! that connected to it while it lived: a subscriber connects in `receive()`, so a reader that
//! wants the plant's last samples keeps calling `receive()` during the run (the supervisor
//! drains every few milliseconds).

use iceoryx2::node::NodeBuilder;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::{Node, NodeName, ServiceName, SignalHandlingMode, ipc};
use iceoryx2::service::port_factory::publish_subscribe;

use crate::boards::{
    self, BoardWriterError, CommandBoard, CommandReader, CommandWriter, EpochBoard, EpochReader,
    EpochWriter, StateBoard, StateBoardReader, StateBoardWriter,
};
use crate::namespace::Namespace;
use crate::payload::{
    AgentTelemetry, RecordHeader, RosterEntry, RosterHeader, StateHeader, StepEntry, StepHeader,
    TelemetryHeader,
};
use crate::wake::{Doorbell, WaitPolicy, Waiter};

// Where callers have always found them.
pub use crate::error::{OpenError, ReceiveError, SendError};
pub use crate::limits::Limits;
pub use crate::names::{
    COMMAND_READY, DoorbellName, RECORD, ROSTER, STATE, STATE_READY, STEP, TELEMETRY,
};

pub type StateService = publish_subscribe::PortFactory<ipc::Service, [f64], StateHeader>;
pub type StatePublisher = Publisher<ipc::Service, [f64], StateHeader>;
pub type StateSubscriber = Subscriber<ipc::Service, [f64], StateHeader>;
pub type StateSample = iceoryx2::sample::Sample<ipc::Service, [f64], StateHeader>;
pub type TelemetryService =
    publish_subscribe::PortFactory<ipc::Service, [AgentTelemetry], TelemetryHeader>;
pub type TelemetryPublisher = Publisher<ipc::Service, [AgentTelemetry], TelemetryHeader>;
pub type TelemetrySubscriber = Subscriber<ipc::Service, [AgentTelemetry], TelemetryHeader>;
pub type TelemetrySample =
    iceoryx2::sample::Sample<ipc::Service, [AgentTelemetry], TelemetryHeader>;
pub type RecordService = publish_subscribe::PortFactory<ipc::Service, [f64], RecordHeader>;
pub type RecordPublisher = Publisher<ipc::Service, [f64], RecordHeader>;
pub type RecordSubscriber = Subscriber<ipc::Service, [f64], RecordHeader>;
pub type StepService = publish_subscribe::PortFactory<ipc::Service, [StepEntry], StepHeader>;
pub type StepPublisher = Publisher<ipc::Service, [StepEntry], StepHeader>;
pub type StepSubscriber = Subscriber<ipc::Service, [StepEntry], StepHeader>;
pub type RosterService = publish_subscribe::PortFactory<ipc::Service, [RosterEntry], RosterHeader>;
pub type RosterPublisher = Publisher<ipc::Service, [RosterEntry], RosterHeader>;
pub type RosterSubscriber = Subscriber<ipc::Service, [RosterEntry], RosterHeader>;

/// One process's attachment to a run: its node in the run's namespace and the run's limits.
/// Every port of the runtime is made here, with the contract's settings.
#[derive(Debug)]
pub struct Bus {
    node: Node<ipc::Service>,
    limits: Limits,
    namespace: Namespace,
}

fn service_name(name: &str) -> Result<ServiceName, OpenError> {
    ServiceName::new(name).map_err(|e| OpenError::new(name, e))
}

impl Bus {
    /// Creates this process's node `node_name` in `namespace`. Signal handling of iceoryx2 is
    /// disabled: see [`crate::signals`].
    pub fn open(namespace: &Namespace, node_name: &str, limits: Limits) -> Result<Self, OpenError> {
        let what = || format!("node {node_name} in namespace {namespace}");
        let name = NodeName::new(node_name).map_err(|e| OpenError::new(what(), e))?;
        let node = NodeBuilder::new()
            .name(&name)
            .config(&namespace.config())
            .signal_handling_mode(SignalHandlingMode::Disabled)
            .create::<ipc::Service>()
            .map_err(|e| OpenError::new(what(), e))?;
        Ok(Self {
            node,
            limits,
            namespace: namespace.clone(),
        })
    }

    pub fn limits(&self) -> &Limits {
        &self.limits
    }

    pub fn namespace(&self) -> &Namespace {
        &self.namespace
    }

    pub fn node(&self) -> &Node<ipc::Service> {
        &self.node
    }

    /// The state service: `2n` positions per sample, history 1 so a late reader gets the latest.
    pub fn state_service(&self) -> Result<StateService, OpenError> {
        let l = &self.limits;
        self.node
            .service_builder(&service_name(STATE)?)
            .publish_subscribe::<[f64]>()
            .user_header::<StateHeader>()
            .max_publishers(l.plant_slots)
            .max_subscribers(l.agent_slots + l.observer_slots)
            .max_nodes(l.max_nodes)
            .history_size(1)
            .subscriber_max_buffer_size(l.state_buffer)
            .subscriber_max_borrowed_samples(2)
            .enable_safe_overflow(true)
            .open_or_create()
            .map_err(|e| OpenError::new(STATE, e))
    }

    /// The telemetry service: one record per tick for the supervisor.
    pub fn telemetry_service(&self) -> Result<TelemetryService, OpenError> {
        let l = &self.limits;
        self.node
            .service_builder(&service_name(TELEMETRY)?)
            .publish_subscribe::<[AgentTelemetry]>()
            .user_header::<TelemetryHeader>()
            .max_publishers(l.plant_slots)
            .max_subscribers(l.observer_slots)
            .max_nodes(l.max_nodes)
            .history_size(0)
            .subscriber_max_buffer_size(l.telemetry_buffer)
            .subscriber_max_borrowed_samples(2)
            .enable_safe_overflow(true)
            .open_or_create()
            .map_err(|e| OpenError::new(TELEMETRY, e))
    }

    /// The trajectory record service: every K-th tick's positions and commands.
    pub fn record_service(&self) -> Result<RecordService, OpenError> {
        let l = &self.limits;
        self.node
            .service_builder(&service_name(RECORD)?)
            .publish_subscribe::<[f64]>()
            .user_header::<RecordHeader>()
            .max_publishers(l.plant_slots)
            .max_subscribers(2)
            .max_nodes(l.max_nodes)
            .history_size(0)
            .subscriber_max_buffer_size(l.record_buffer)
            .subscriber_max_borrowed_samples(2)
            .enable_safe_overflow(true)
            .open_or_create()
            .map_err(|e| OpenError::new(RECORD, e))
    }

    /// The plant's trajectory record publisher, sized for `4n` numbers.
    pub fn record_publisher(&self, service: &RecordService) -> Result<RecordPublisher, OpenError> {
        service
            .publisher_builder()
            .initial_max_slice_len(4 * self.limits.n)
            .max_loaned_samples(2)
            .create()
            .map_err(|e| OpenError::new("the record publisher", e))
    }

    pub fn record_subscriber(
        &self,
        service: &RecordService,
    ) -> Result<RecordSubscriber, OpenError> {
        service
            .subscriber_builder()
            .buffer_size(self.limits.record_buffer)
            .create()
            .map_err(|e| OpenError::new("the record subscriber", e))
    }

    /// The step record service: every tick's step, for the recording.
    pub fn step_service(&self) -> Result<StepService, OpenError> {
        let l = &self.limits;
        self.node
            .service_builder(&service_name(STEP)?)
            .publish_subscribe::<[StepEntry]>()
            .user_header::<StepHeader>()
            .max_publishers(l.plant_slots)
            .max_subscribers(2)
            .max_nodes(l.max_nodes)
            .history_size(0)
            .subscriber_max_buffer_size(l.step_buffer)
            .subscriber_max_borrowed_samples(2)
            .enable_safe_overflow(true)
            .open_or_create()
            .map_err(|e| OpenError::new(STEP, e))
    }

    /// The plant's step record publisher, sized for `n` entries.
    pub fn step_publisher(&self, service: &StepService) -> Result<StepPublisher, OpenError> {
        service
            .publisher_builder()
            .initial_max_slice_len(self.limits.n)
            .max_loaned_samples(2)
            .create()
            .map_err(|e| OpenError::new("the step publisher", e))
    }

    pub fn step_subscriber(&self, service: &StepService) -> Result<StepSubscriber, OpenError> {
        service
            .subscriber_builder()
            .buffer_size(self.limits.step_buffer)
            .create()
            .map_err(|e| OpenError::new("the step subscriber", e))
    }

    /// The roster service: one writer (the supervisor), read by the plant; history 1 so that a
    /// (re)started plant gets the current roster at once.
    pub fn roster_service(&self) -> Result<RosterService, OpenError> {
        let l = &self.limits;
        self.node
            .service_builder(&service_name(ROSTER)?)
            .publish_subscribe::<[RosterEntry]>()
            .user_header::<RosterHeader>()
            .max_publishers(2)
            .max_subscribers(l.plant_slots + l.observer_slots)
            .max_nodes(l.max_nodes)
            .history_size(1)
            .subscriber_max_buffer_size(4)
            .subscriber_max_borrowed_samples(2)
            .enable_safe_overflow(true)
            .open_or_create()
            .map_err(|e| OpenError::new(ROSTER, e))
    }

    /// The supervisor's roster publisher, sized for `n` entries.
    pub fn roster_publisher(&self, service: &RosterService) -> Result<RosterPublisher, OpenError> {
        service
            .publisher_builder()
            .initial_max_slice_len(self.limits.n)
            .max_loaned_samples(2)
            .create()
            .map_err(|e| OpenError::new("the roster publisher", e))
    }

    /// A roster reader that also receives the roster published before it connected.
    pub fn roster_subscriber(
        &self,
        service: &RosterService,
    ) -> Result<RosterSubscriber, OpenError> {
        service
            .subscriber_builder()
            .buffer_size(4)
            .history_request(1)
            .create()
            .map_err(|e| OpenError::new("a roster subscriber", e))
    }

    /// The doorbell rung after each state (a name: see [`crate::wake`]; it has no iceoryx2
    /// service, and opening it cannot fail).
    pub fn state_ready_service(&self) -> Result<DoorbellName, OpenError> {
        Ok(STATE_READY)
    }

    /// The doorbell rung after each command and each roster (a name: see [`crate::wake`]; it
    /// has no iceoryx2 service, and opening it cannot fail).
    pub fn command_ready_service(&self) -> Result<DoorbellName, OpenError> {
        Ok(COMMAND_READY)
    }

    /// Creates every service of the run (the supervisor does this before starting children).
    pub fn create_all(&self) -> Result<Services, OpenError> {
        Ok(Services {
            state: self.state_service()?,
            state_ready: STATE_READY,
            command_boards: (0..self.limits.n)
                .map(|i| self.command_board(i, 0))
                .collect::<Result<_, _>>()?,
            command_ready: COMMAND_READY,
            epoch: self.epoch_board()?,
            state_board: self.state_board(0)?,
            telemetry: self.telemetry_service()?,
            roster: self.roster_service()?,
        })
    }

    /// The plant's state publisher, sized for `2n` positions.
    pub fn state_publisher(&self, service: &StateService) -> Result<StatePublisher, OpenError> {
        service
            .publisher_builder()
            .initial_max_slice_len(2 * self.limits.n)
            .max_loaned_samples(2)
            .create()
            .map_err(|e| OpenError::new("the state publisher", e))
    }

    /// A state reader that also receives the latest sample published before it connected.
    pub fn state_subscriber(&self, service: &StateService) -> Result<StateSubscriber, OpenError> {
        service
            .subscriber_builder()
            .buffer_size(self.limits.state_buffer)
            .history_request(1)
            .create()
            .map_err(|e| OpenError::new("a state subscriber", e))
    }

    pub fn telemetry_publisher(
        &self,
        service: &TelemetryService,
    ) -> Result<TelemetryPublisher, OpenError> {
        service
            .publisher_builder()
            .initial_max_slice_len(self.limits.n)
            .max_loaned_samples(2)
            .create()
            .map_err(|e| OpenError::new("the telemetry publisher", e))
    }

    pub fn telemetry_subscriber(
        &self,
        service: &TelemetryService,
    ) -> Result<TelemetrySubscriber, OpenError> {
        service
            .subscriber_builder()
            .buffer_size(self.limits.telemetry_buffer)
            .create()
            .map_err(|e| OpenError::new("a telemetry subscriber", e))
    }

    /// The ringing side of a doorbell (see [`crate::wake`]).
    pub fn doorbell(&self, doorbell: &DoorbellName) -> Result<Doorbell, OpenError> {
        Doorbell::open(&self.namespace, doorbell.as_str())
            .map_err(|e| OpenError::new("a doorbell", e))
    }

    /// The waiting side of a doorbell, with the given wait policy.
    pub fn waiter(&self, doorbell: &DoorbellName, policy: WaitPolicy) -> Result<Waiter, OpenError> {
        Waiter::open(&self.namespace, doorbell.as_str(), policy)
            .map_err(|e| OpenError::new("a waiter", e))
    }

    /// The command board of agent `i`'s incarnation `incarnation` (opened, or created by the
    /// first process that needs it).
    pub fn command_board(&self, i: usize, incarnation: u32) -> Result<CommandBoard, OpenError> {
        boards::command_board(&self.node, &self.limits, i, incarnation)
    }

    /// The state board of plant epoch `epoch`: `n` positions and a header (opened, or created
    /// by the first process that needs it).
    pub fn state_board(&self, epoch: u32) -> Result<StateBoard, OpenError> {
        boards::state_board(&self.node, &self.limits, epoch)
    }

    /// The board that says which plant epoch is current (written by the supervisor).
    pub fn epoch_board(&self) -> Result<EpochBoard, OpenError> {
        boards::epoch_board(&self.node, &self.limits)
    }

    /// The writing end of agent `i`'s command board: for one process only.
    pub fn command_writer(&self, board: &CommandBoard) -> Result<CommandWriter, BoardWriterError> {
        boards::command_writer(board)
    }

    /// A reading end of a command board.
    pub fn command_reader(&self, board: &CommandBoard) -> Result<CommandReader, OpenError> {
        boards::command_reader(board)
    }

    /// The supervisor's writing end of the epoch board.
    pub fn epoch_writer(&self, board: &EpochBoard) -> Result<EpochWriter, BoardWriterError> {
        boards::epoch_writer(board)
    }

    /// A reading end of the epoch board.
    pub fn epoch_reader(&self, board: &EpochBoard) -> Result<EpochReader, OpenError> {
        boards::epoch_reader(board)
    }

    /// The plant's writing end of a state board.
    pub fn state_board_writer(
        &self,
        board: &StateBoard,
    ) -> Result<StateBoardWriter, BoardWriterError> {
        StateBoardWriter::new(board, self.limits.n)
    }

    /// A reading end of a state board for the positions of agents `agents` (0-based) only.
    pub fn state_board_reader(
        &self,
        board: &StateBoard,
        agents: &[usize],
    ) -> Result<StateBoardReader, OpenError> {
        StateBoardReader::new(board, agents, self.limits.n)
    }
}

/// Delivers the roster's history (the current roster) to readers that connected since the
/// last send. iceoryx2 hands a new subscriber its history only when the publisher sends or
/// updates its connections, so a publisher that sends rarely calls this often.
pub fn offer_roster(publisher: &RosterPublisher) -> Result<(), SendError> {
    use iceoryx2::port::update_connections::UpdateConnections as _;
    publisher
        .update_connections()
        .map_err(|e| SendError::new(ROSTER, e))
}

/// Every service of a run, held open (by the supervisor) for the run's lifetime.
#[derive(Debug)]
pub struct Services {
    pub state: StateService,
    pub state_ready: DoorbellName,
    /// The boards of every agent's first incarnation.
    pub command_boards: Vec<CommandBoard>,
    pub command_ready: DoorbellName,
    pub epoch: EpochBoard,
    /// The state board of the first plant.
    pub state_board: StateBoard,
    pub telemetry: TelemetryService,
    pub roster: RosterService,
}
