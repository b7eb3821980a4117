//! `recording`: what a run leaves to look at afterwards, and the live view of it as it goes.
//!
//! The supervisor starts, watches and reports on a run; what it writes besides its report is
//! this crate's: the MCAP recording and its writer thread ([`record`], with the live view
//! [`record::live`] over the Foxglove WebSocket protocol), the recording read back and
//! recomputed bit for bit ([`replay`]), the trajectory log's format ([`trajlog`]) and its
//! writer ([`run_log`]), and the pictures of either ([`plot`]). [`events`] holds the one type
//! the supervisor hands over of its own: a fault and what was done about it.
//!
//! Nothing here starts or watches a process of a run: the supervisor feeds the writers from
//! its loop, and `replay --resim` runs a controller of one's own only through the command the
//! supervisor gives it ([`replay::main`]).

pub mod events;
pub mod plot;
pub mod record;
pub mod replay;
pub mod run_log;
pub mod trajlog;

pub use events::FaultEvent;

/// Whether `path` names an MCAP recording (by its extension, `.mcap` in any case) rather than
/// a trajectory log.
pub fn is_mcap(path: &std::path::Path) -> bool {
    path.extension()
        .is_some_and(|e| e.eq_ignore_ascii_case("mcap"))
}
