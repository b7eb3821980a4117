//! Every name two processes of a run must spell alike: iceoryx2 services, blackboards and their
//! entry keys, doorbells and the files they live in.
//!
//! | name | what | written by -> read by |
//! |---|---|---|
//! | [`STATE`] | publish-subscribe service | plant -> supervisor, observers |
//! | [`TELEMETRY`] | publish-subscribe service | plant -> supervisor |
//! | [`RECORD`] | publish-subscribe service | plant -> supervisor (trajectory log) |
//! | [`STEP`] | publish-subscribe service | plant -> supervisor (recording) |
//! | [`ROSTER`] | publish-subscribe service | supervisor -> plant |
//! | [`state_board_name`] | blackboard per plant epoch | plant -> agents |
//! | [`command_board_name`] | blackboard per agent incarnation | agent -> plant |
//! | [`PLANT_EPOCH`] | blackboard | supervisor -> agents |
//! | [`STATE_READY`] | doorbell | plant -> agents |
//! | [`COMMAND_READY`] | doorbell | agents, supervisor -> plant |
//! | [`step_log_file_name`] | a file of words per plant epoch (a recording's steps) | plant -> supervisor |
//!
//! Between hosts (Zenoh key expressions, see [`host_key`]; not in any namespace: a run's
//! hosts meet on its listening address):
//!
//! | key expression | what | written by -> read by |
//! |---|---|---|
//! | [`HostKey::Alive`] `/<instance>` | liveliness token | `join` -> plant's host |
//! | [`HostKey::Agent`] `/<label>/<incarnation>` | liveliness token per agent incarnation | `join` -> plant's host |
//! | [`HostKey::State`] | one message per tick: the state entries its agents read | plant's host -> `join` |
//! | [`HostKey::Commands`] | one message per tick: its agents' commands | `join` -> plant's host |
//! | [`HostKey::Control`] | the run's setup, agent starts and kills, the end | plant's host -> `join` |
//! | [`HostKey::Events`] | agents started and exited, heartbeats | `join` -> plant's host |
//! | [`claim_key`] | liveliness token: the host a `join` asks to be, by its session | `join` -> plant's host |
//!
//! Every name here is relative to the run's namespace: iceoryx2 and the doorbells put the
//! namespace's prefix in front of it (see [`crate::namespace`]).

/// The plant's positions, every tick, as a sample for observers.
pub const STATE: &str = "formation/state";
/// The plant's per-tick timing record.
pub const TELEMETRY: &str = "formation/telemetry";
/// Every K-th tick's positions and commands, for the trajectory log.
pub const RECORD: &str = "formation/record";
/// Every tick's step (the `u` integrated and why), for the recording.
pub const STEP: &str = "formation/step";
/// The supervisor's roster: who is alive, with which token.
pub const ROSTER: &str = "formation/roster";

/// The agents' command boards, see [`command_board_name`].
pub const COMMANDS: &str = "formation/commands";

/// The name of the command board of agent `i` (0-based) in its incarnation `incarnation`:
/// `formation/commands/<i + 1>/<incarnation>`.
pub fn command_board_name(i: usize, incarnation: u32) -> String {
    format!("{COMMANDS}/{}/{incarnation}", i + 1)
}

/// The key of the one entry of a command board.
pub const COMMAND_KEY: u32 = 0;

/// The plant's state boards, see [`state_board_name`].
pub const STATE_BOARD: &str = "formation/state-board";

/// The name of the state board of plant epoch `epoch`: `formation/state-board/<epoch>`. Each
/// plant incarnation writes its own (a writer that died keeps its entries claimed).
pub fn state_board_name(epoch: u32) -> String {
    format!("{STATE_BOARD}/{epoch}")
}

/// The key of agent `i`'s position on a state board.
pub fn state_point_key(i: usize) -> u32 {
    u32::try_from(i).unwrap_or(u32::MAX)
}

/// The key of the header on a state board of `n` agents (the one after the last position).
pub fn state_header_key(n: usize) -> u32 {
    u32::try_from(n).unwrap_or(u32::MAX)
}

/// The board that names the current plant epoch, written by the supervisor before it starts
/// a plant; 0 when nobody wrote it (a plant started by hand).
pub const PLANT_EPOCH: &str = "formation/plant-epoch";

/// The key of the one entry of the epoch board.
pub const EPOCH_KEY: u32 = 0;

/// One of the run's doorbells (see [`crate::wake`]): a futex word in a file of the namespace,
/// not an iceoryx2 service.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct DoorbellName(&'static str);

impl DoorbellName {
    pub const fn as_str(self) -> &'static str {
        self.0
    }
}

impl std::fmt::Display for DoorbellName {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.0)
    }
}

/// Rung by the plant after each state.
pub const STATE_READY: DoorbellName = DoorbellName("formation/state-ready");
/// Rung by an agent after each command, and by the supervisor after each roster.
pub const COMMAND_READY: DoorbellName = DoorbellName("formation/command-ready");

/// The iceoryx2 node name of the plant (what `iox2 node list` shows).
pub const PLANT_NODE: &str = "plant";
/// The iceoryx2 node name of the supervisor.
pub const SUPERVISOR_NODE: &str = "supervisor";

/// The iceoryx2 node name of agent `i` (0-based): `agent-<i + 1>`.
pub fn agent_node_name(i: usize) -> String {
    format!("agent-{}", i + 1)
}

/// The iceoryx2 node name of a spare agent process (it keeps it once it is an agent).
pub const SPARE_NODE: &str = "spare";

/// The root of every key expression between hosts.
pub const HOSTS: &str = "formation/hosts";

/// The key expressions of one remote host's traffic: `formation/hosts/<host>/<what>`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum HostKey {
    /// The host's liveliness token (followed by its `join`'s instance).
    Alive,
    /// The liveliness tokens of its agents' incarnations (followed by label and incarnation).
    Agent,
    /// Plant's host -> host: the state its agents read, per tick.
    State,
    /// Host -> plant's host: its agents' commands, per tick.
    Commands,
    /// Plant's host -> host: setup, starts, kills, the end.
    Control,
    /// Host -> plant's host: agents started and exited, heartbeats.
    Events,
}

impl HostKey {
    pub const fn as_str(self) -> &'static str {
        match self {
            HostKey::Alive => "alive",
            HostKey::Agent => "agents",
            HostKey::State => "state",
            HostKey::Commands => "commands",
            HostKey::Control => "control",
            HostKey::Events => "events",
        }
    }
}

/// The key expression of `what` of host `host`; `*` as `host` matches every host.
pub fn host_key(host: &str, what: HostKey) -> String {
    format!("{HOSTS}/{host}/{}", what.as_str())
}

/// The liveliness token of host `host`'s `join` instance `instance`.
pub fn host_alive_key(host: &str, instance: u64) -> String {
    format!("{}/{instance:016x}", host_key(host, HostKey::Alive))
}

/// The liveliness token of agent `i`'s (0-based) incarnation `incarnation` on host `host`.
pub fn host_agent_key(host: &str, i: usize, incarnation: u32) -> String {
    format!("{}/{}/{incarnation}", host_key(host, HostKey::Agent), i + 1)
}

/// The host a key expression under [`HOSTS`] is of, and what follows its name.
pub fn parse_host_key(key: &str) -> Option<(&str, &str)> {
    key.strip_prefix(HOSTS)?.strip_prefix('/')?.split_once('/')
}

/// The root of the claims: `formation/claims/<session>/<host>`, the host name a `join` asks
/// for, under its Zenoh session's id. Over TLS the plant's host compares it with the name on
/// the certificate of that session's link, and lists a `join` whose certificate names another
/// host as refused (access control keeps every host's traffic under its own name).
pub const CLAIMS: &str = "formation/claims";

/// The claim of `join` session `session` (a Zenoh id) to be host `host`.
pub fn claim_key(session: &str, host: &str) -> String {
    format!("{CLAIMS}/{session}/{host}")
}

/// The session and the host of a claim's key expression.
pub fn parse_claim_key(key: &str) -> Option<(&str, &str)> {
    key.strip_prefix(CLAIMS)?.strip_prefix('/')?.split_once('/')
}

/// The liveliness token of a run's plant's host while it serves remote hosts: a `join` ends
/// when it goes.
pub const RUN_ALIVE: &str = "formation/run/alive";

/// The iceoryx2 node name of the bridge of the plant's host to the remote hosts.
pub const BRIDGE_NODE: &str = "bridge";
/// The iceoryx2 node name of `supervisor join` on a remote host.
pub const JOIN_NODE: &str = "join";

/// Where the run's shared-memory files live: iceoryx2's and the doorbells.
pub const SHM_DIR: &str = "/dev/shm";

/// File-name suffix of a doorbell.
pub const DOORBELL_SUFFIX: &str = ".doorbell";

/// The file name (in [`SHM_DIR`]) of doorbell `doorbell` in the namespace with file-name prefix
/// `prefix`: `<prefix><doorbell>.doorbell`, every character of `doorbell` that is not ASCII
/// alphanumeric replaced by `-`.
pub fn doorbell_file_name(prefix: &str, doorbell: &str) -> String {
    let name: String = doorbell
        .chars()
        .map(|c| if c.is_ascii_alphanumeric() { c } else { '-' })
        .collect();
    format!("{prefix}{name}{DOORBELL_SUFFIX}")
}

/// File-name suffix of a plant epoch's step log ([`crate::step_log`]).
pub const STEP_LOG_SUFFIX: &str = ".steps";

/// The file name (in [`SHM_DIR`]) of the step log of plant epoch `epoch` in the namespace with
/// file-name prefix `prefix`: `<prefix>steps-<epoch>.steps`.
pub fn step_log_file_name(prefix: &str, epoch: u32) -> String {
    format!("{prefix}steps-{epoch}{STEP_LOG_SUFFIX}")
}

#[cfg(test)]
mod tests {
    use super::*;

    /// What `iox2 node list` shows of a run's processes.
    #[test]
    fn node_names_are_the_roles_with_1_based_agents() {
        assert_eq!(agent_node_name(0), "agent-1");
        assert_eq!(agent_node_name(1023), "agent-1024");
        assert_eq!((PLANT_NODE, SUPERVISOR_NODE), ("plant", "supervisor"));
    }

    #[test]
    fn board_names_carry_the_label_and_the_incarnation() {
        assert_eq!(command_board_name(0, 0), "formation/commands/1/0");
        assert_eq!(command_board_name(6, 12), "formation/commands/7/12");
        assert_eq!(state_board_name(3), "formation/state-board/3");
    }

    #[test]
    fn the_header_key_follows_the_last_position() {
        assert_eq!(state_point_key(0), 0);
        assert_eq!(state_header_key(8), 8);
        assert_ne!(state_header_key(8), state_point_key(7));
    }

    #[test]
    fn host_keys_name_the_host_and_what() {
        assert_eq!(host_key("far", HostKey::State), "formation/hosts/far/state");
        assert_eq!(
            host_key("*", HostKey::Commands),
            "formation/hosts/*/commands"
        );
        assert_eq!(
            host_alive_key("far", 255),
            "formation/hosts/far/alive/00000000000000ff"
        );
        assert_eq!(
            host_agent_key("far", 3, 2),
            "formation/hosts/far/agents/4/2"
        );
        assert_eq!(
            parse_host_key("formation/hosts/far/agents/4/2"),
            Some(("far", "agents/4/2"))
        );
        assert_eq!(parse_host_key("formation/other/far/x"), None);
        assert_eq!(claim_key("a1b2", "far"), "formation/claims/a1b2/far");
        assert_eq!(
            parse_claim_key("formation/claims/a1b2/far"),
            Some(("a1b2", "far"))
        );
        assert_eq!(parse_claim_key("formation/hosts/far/alive"), None);
    }

    #[test]
    fn doorbell_files_keep_their_names() {
        assert_eq!(
            doorbell_file_name("fm_abc1_", STATE_READY.as_str()),
            "fm_abc1_formation-state-ready.doorbell"
        );
        assert_eq!(
            doorbell_file_name("fm_abc1_", COMMAND_READY.as_str()),
            "fm_abc1_formation-command-ready.doorbell"
        );
    }
}
