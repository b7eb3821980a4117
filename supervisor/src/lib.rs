//! The parts of the supervisor that other crates and tests read too: the trajectory log format
//! ([`trajlog`]) and its pictures ([`plot`]).

pub mod plot;
pub mod trajlog;
