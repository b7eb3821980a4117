//! The directory in which an agent whose controller failed leaves its error
//! ([`wire::env::FAILURE_DIR_VAR`]), so that the run's summary can say it again once the agent
//! is given up: the agents' stderr reaches the terminal directly, interleaved with everything
//! else the run printed.

use std::path::{Path, PathBuf};

/// The prefix of the notes directories in the temporary directory; the supervisor's pid follows.
const PREFIX: &str = "formation-failures-";

/// The run's notes directory, removed when dropped.
#[derive(Debug)]
pub struct FailureNotes {
    dir: Option<PathBuf>,
}

impl FailureNotes {
    /// Makes this supervisor's directory, after removing those of supervisors that are gone (a
    /// run that crashed). Without one (the temporary directory is not writable), errors go to
    /// stderr only, which is said once.
    pub fn create() -> Self {
        let tmp = std::env::temp_dir();
        remove_orphans(&tmp);
        let dir = tmp.join(format!("{PREFIX}{}", std::process::id()));
        match std::fs::create_dir_all(&dir) {
            Ok(()) => Self { dir: Some(dir) },
            Err(e) => {
                eprintln!(
                    "warning: cannot make {}: {e}; a failed controller's error will not be \
                     repeated in the summary",
                    dir.display()
                );
                Self { dir: None }
            }
        }
    }

    /// The directory, to give the agents.
    pub fn dir(&self) -> Option<&Path> {
        self.dir.as_deref()
    }

    /// The last error agent `id` (1-based) left, if any.
    pub fn of(&self, id: usize) -> Option<String> {
        let text = std::fs::read_to_string(wire::env::failure_note(self.dir()?, id)).ok()?;
        let text = text.trim_end();
        (!text.is_empty()).then(|| text.to_string())
    }
}

impl Drop for FailureNotes {
    fn drop(&mut self) {
        if let Some(dir) = &self.dir {
            std::fs::remove_dir_all(dir).ok();
        }
    }
}

/// Removes the notes directories in `tmp` of supervisors that no longer run.
fn remove_orphans(tmp: &Path) {
    let Ok(entries) = std::fs::read_dir(tmp) else {
        return;
    };
    for entry in entries.flatten() {
        let name = entry.file_name();
        let Some(pid) = name
            .to_str()
            .and_then(|n| n.strip_prefix(PREFIX))
            .and_then(|pid| pid.parse::<u32>().ok())
        else {
            continue;
        };
        if !Path::new(&format!("/proc/{pid}")).exists() {
            std::fs::remove_dir_all(entry.path()).ok();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_note_left_is_read_back_and_the_directory_goes_with_the_run() {
        let notes = FailureNotes::create();
        let dir = notes.dir().expect("a notes directory").to_path_buf();
        assert_eq!(notes.of(3), None);
        std::fs::write(
            wire::env::failure_note(&dir, 3),
            "controller raised\nTraceback\n",
        )
        .unwrap();
        assert_eq!(notes.of(3).as_deref(), Some("controller raised\nTraceback"));
        drop(notes);
        assert!(!dir.exists());
    }

    #[test]
    fn the_directory_of_a_supervisor_that_is_gone_is_removed() {
        let tmp = std::env::temp_dir();
        // Beyond the kernel's largest pid (2^22): no process has it.
        let orphan = tmp.join(format!("{PREFIX}{}", 4_194_305 + std::process::id() % 1000));
        std::fs::create_dir_all(&orphan).unwrap();
        // Pid 1 always runs.
        let alive = tmp.join(format!("{PREFIX}1"));
        let made = !alive.exists();
        std::fs::create_dir_all(&alive).unwrap();
        remove_orphans(&tmp);
        assert!(!orphan.exists());
        assert!(alive.exists());
        if made {
            std::fs::remove_dir(&alive).ok();
        }
    }
}
