//! The implementations of [`crate::protocol::Transport`].

pub mod floor;
pub mod iceoryx2;
pub mod python;
pub mod remote;
pub mod threads;
pub mod timer;
pub mod udp;
pub mod zenoh;

use crate::protocol::Transport;

/// Every transport, in report order. `floor` stands for its [`floor::VARIANTS`].
pub const NAMES: [&str; 19] = [
    "iceoryx2",
    "iceoryx2-before",
    "iceoryx2-fifo",
    "iceoryx2-fifo-plant",
    "python",
    "udp",
    "zenoh",
    "remote",
    "remote-tls",
    "threads",
    "floor",
    "floor-poll",
    "floor-poll-per-agent",
    "floor-poll-runtime",
    "floor-packed",
    "floor-keep-core",
    "floor-block",
    "timer",
    "timer-fifo",
];

/// The transports `name` stands for on the command line: `floor` for its variants, any other
/// name for itself.
pub fn expand(name: &str) -> Vec<&str> {
    if name == "floor" {
        floor::VARIANTS.to_vec()
    } else {
        vec![name]
    }
}

/// The transport called `name` on the command line (`floor` is its variants, see
/// [`floor::VARIANTS`]).
pub fn by_name(name: &str) -> Option<Box<dyn Transport>> {
    use floor::{Floor, PollRule};
    Some(match name {
        "iceoryx2" => Box::new(iceoryx2::Iceoryx2::default()),
        "iceoryx2-before" => Box::new(iceoryx2::Iceoryx2 {
            before: true,
            ..Default::default()
        }),
        "iceoryx2-fifo" => Box::new(iceoryx2::Iceoryx2 {
            fifo: iceoryx2::Fifo::PlantAndAgents,
            ..Default::default()
        }),
        "iceoryx2-fifo-plant" => Box::new(iceoryx2::Iceoryx2 {
            fifo: iceoryx2::Fifo::Plant,
            ..Default::default()
        }),
        "python" => Box::new(python::Python),
        "udp" => Box::new(udp::Udp),
        "zenoh" => Box::new(zenoh::Zenoh),
        "remote" => Box::new(remote::Remote { tls: false }),
        "remote-tls" => Box::new(remote::Remote { tls: true }),
        "threads" => Box::new(threads::Threads),
        "floor-poll" => Box::new(Floor {
            poll: Some(PollRule::Fixed),
            packed: false,
            keep_core: false,
        }),
        "floor-poll-per-agent" => Box::new(Floor {
            poll: Some(PollRule::PerAgent),
            packed: false,
            keep_core: false,
        }),
        "floor-poll-runtime" => Box::new(Floor {
            poll: Some(PollRule::Runtime),
            packed: false,
            keep_core: false,
        }),
        "floor-packed" => Box::new(Floor {
            poll: Some(PollRule::Runtime),
            packed: true,
            keep_core: false,
        }),
        "floor-keep-core" => Box::new(Floor {
            poll: Some(PollRule::Runtime),
            packed: false,
            keep_core: true,
        }),
        "floor-block" => Box::new(Floor {
            poll: None,
            packed: false,
            keep_core: false,
        }),
        "timer" => Box::new(timer::Timer { fifo: false }),
        "timer-fifo" => Box::new(timer::Timer { fifo: true }),
        _ => return None,
    })
}
