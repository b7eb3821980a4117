//! How deep idle CPUs may sleep: a PM QoS request for the CPUs' wake-up latency
//! (`/dev/cpu_dma_latency`), as `cyclictest` and the realtime guides of Linux make one.
//!
//! An idle CPU enters the deepest idle state whose exit latency the request allows. On a
//! virtual machine that state is a halt, and a halted virtual CPU comes back only when the
//! host schedules it again: a timer that expires there fires hundreds of microseconds late,
//! and a process woken there starts as late. A request of 0 keeps idle CPUs polling (the
//! kernel's `POLL` idle state), which ends the moment there is work: what a process on the CPU
//! then costs is a wake-up without an interrupt. The CPUs' time spent polling is idle time, not
//! any process's, but a polling CPU draws power (or its host's time) all along.
//!
//! The request holds while the file stays open and ends when it is closed, by the kernel,
//! however the process ends: a crashed process leaves no request behind.

use std::fs::{File, OpenOptions};
use std::io::{self, Write as _};

use thiserror::Error;

/// The PM QoS device of the CPUs' wake-up latency.
pub const CPU_LATENCY_DEVICE: &str = "/dev/cpu_dma_latency";

/// A wake-up latency request could not be made.
#[derive(Debug, Error)]
pub enum CpuLatencyError {
    /// The device takes a signed 32-bit value.
    #[error(
        "a CPU wake-up latency of {us} us is more than the device takes (at most {} us)",
        i32::MAX
    )]
    TooLarge { us: u32 },
    /// The device could not be opened or written.
    #[error(
        "cannot ask for a CPU wake-up latency of {us} us ({source}): it needs write access to \
         {CPU_LATENCY_DEVICE} (root's)"
    )]
    Device { us: u32, source: io::Error },
}

/// A wake-up latency request in force; it ends when this is dropped.
#[derive(Debug)]
pub struct CpuLatencyRequest {
    us: u32,
    _device: File,
}

impl CpuLatencyRequest {
    /// Asks that no CPU take longer than `us` microseconds to wake from idle, until the request
    /// is dropped. The kernel takes the least of all requests in force.
    pub fn new(us: u32) -> Result<Self, CpuLatencyError> {
        let fail = |source| CpuLatencyError::Device { us, source };
        // The device takes the request as a native-endian s32.
        let value = i32::try_from(us).map_err(|_| CpuLatencyError::TooLarge { us })?;
        let mut device = OpenOptions::new()
            .write(true)
            .open(CPU_LATENCY_DEVICE)
            .map_err(fail)?;
        device.write_all(&value.to_ne_bytes()).map_err(fail)?;
        Ok(Self {
            us,
            _device: device,
        })
    }

    /// The latency asked for, microseconds.
    pub fn us(&self) -> u32 {
        self.us
    }
}

/// The latency in force now (the least of every process's request, or the kernel's default
/// when there is none), microseconds; `None` where the device cannot be read.
pub fn cpu_latency_in_force() -> Option<u32> {
    use std::io::Read as _;
    let mut bytes = [0u8; 4];
    File::open(CPU_LATENCY_DEVICE)
        .and_then(|mut f| f.read_exact(&mut bytes))
        .ok()?;
    u32::try_from(i32::from_ne_bytes(bytes)).ok()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_request_holds_while_it_lives_and_ends_with_it() {
        // Runs as root, as the tests here do: the device is root's.
        let request = CpuLatencyRequest::new(7).expect("a request of 7 us");
        assert_eq!(request.us(), 7);
        let in_force = cpu_latency_in_force().expect("readable where writable");
        assert!(in_force <= 7, "in force: {in_force} us");
        drop(request);
        assert!(matches!(
            CpuLatencyRequest::new(u32::MAX),
            Err(CpuLatencyError::TooLarge { us: u32::MAX })
        ));
        // Another process may hold a request of its own, at most as low as ours was.
        let after = cpu_latency_in_force().expect("readable");
        assert!(after >= in_force, "after: {after} us, before {in_force} us");
    }
}
