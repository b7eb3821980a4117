//! The implementations of [`crate::protocol::Transport`].

pub mod floor;
pub mod iceoryx2;
pub mod threads;
pub mod udp;

use crate::protocol::Transport;

/// Every transport, in report order.
pub const NAMES: [&str; 6] = [
    "iceoryx2",
    "iceoryx2-before",
    "udp",
    "threads",
    "floor",
    "floor-block",
];

/// The transport called `name` on the command line.
pub fn by_name(name: &str) -> Option<Box<dyn Transport>> {
    Some(match name {
        "iceoryx2" => Box::new(iceoryx2::Iceoryx2 { before: false }),
        "iceoryx2-before" => Box::new(iceoryx2::Iceoryx2 { before: true }),
        "udp" => Box::new(udp::Udp),
        "threads" => Box::new(threads::Threads),
        "floor" => Box::new(floor::Floor { poll: true }),
        "floor-block" => Box::new(floor::Floor { poll: false }),
        _ => return None,
    })
}
