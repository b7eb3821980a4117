//! The parts of the supervisor that other crates and tests read too: the report of a run and
//! its JSON keys ([`report`]), the trajectory log format ([`trajlog`]) and its pictures
//! ([`plot`]).

pub mod plot;
pub mod report;
pub mod trajlog;
