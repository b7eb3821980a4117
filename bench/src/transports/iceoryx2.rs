//! `iceoryx2`: the runtime's real `plant` and `agent` binaries.

use crate::protocol::{Run, RunError, Spec, Transport};

const NAME: &str = "iceoryx2";

/// The `iceoryx2` transport.
#[derive(Debug, Clone, Copy)]
pub struct Iceoryx2;

impl Transport for Iceoryx2 {
    fn name(&self) -> &'static str {
        NAME
    }

    fn carries_law(&self) -> bool {
        true
    }

    fn unavailable(&self, _spec: &Spec) -> Option<String> {
        Some("pending: the runtime's plant does not write a cycle log yet".into())
    }

    fn run(&self, spec: &Spec) -> Result<Run, RunError> {
        Err(RunError::Unavailable {
            transport: NAME,
            reason: self.unavailable(spec).unwrap_or_default(),
        })
    }
}
