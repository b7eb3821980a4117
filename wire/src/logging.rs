//! iceoryx2's log, said in the runtime's own words.
//!
//! iceoryx2 prints its log lines in a format of its own (`0 [W] "origin"` and the message on
//! the next line, behind `| `). A user of the runtime should see only the runtime's lines, in
//! its `warning:`/`error:` style: [`init`] installs a logger that writes each of iceoryx2's
//! messages at or above the level in force as one such line, and drops the one warning that
//! says nothing true of a run (see [`line()`]).

use iceoryx2::prelude::LogLevel;
use iceoryx2_log::Log;

/// The logger [`init`] installs.
struct RuntimeLogger;

impl Log for RuntimeLogger {
    fn log(
        &self,
        log_level: LogLevel,
        origin: core::fmt::Arguments,
        formatted_message: core::fmt::Arguments,
    ) {
        let origin = origin.to_string();
        let message = formatted_message.to_string();
        if let Some(line) = line(log_level, &origin, &message) {
            eprintln!("{line}");
        }
    }
}

static LOGGER: RuntimeLogger = RuntimeLogger;

/// The runtime's line for one of iceoryx2's messages, `None` for a message not to show.
///
/// Dropped: `Config::global_config()` saying that no config file was loaded. Every node of a
/// run is made with the run's own config ([`crate::Namespace`]); iceoryx2 looks for a global
/// one only when it cleans up a dead node whose details it can no longer read, and the
/// defaults it then uses are right for that.
pub fn line(level: LogLevel, origin: &str, message: &str) -> Option<String> {
    let origin = origin.trim().trim_matches('"');
    if origin == "Config::global_config()" && message.starts_with("No config file was loaded") {
        return None;
    }
    let kind = match level {
        LogLevel::Trace | LogLevel::Debug | LogLevel::Info => "note",
        LogLevel::Warn => "warning",
        LogLevel::Error | LogLevel::Fatal => "error",
    };
    let message = message.split_whitespace().collect::<Vec<_>>().join(" ");
    Some(if origin.is_empty() {
        format!("{kind}: iceoryx2: {message}")
    } else {
        format!("{kind}: iceoryx2: {message} ({origin})")
    })
}

/// Installs the runtime's logger for iceoryx2 (once per process: later calls keep it) and sets
/// iceoryx2's log level to `Warn`, unless [`crate::env::LOG_LEVEL_VAR`] (`IOX2_LOG_LEVEL`) says
/// otherwise. iceoryx2 logs at `Info` by default, which is noise for a user of the runtime.
pub fn init() {
    iceoryx2::prelude::set_logger(&LOGGER);
    iceoryx2::prelude::set_log_level_from_env_or(LogLevel::Warn);
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_missing_global_config_file_is_not_shown() {
        assert_eq!(
            line(
                LogLevel::Warn,
                "Config::global_config()",
                "No config file was loaded, a config with default values will be used."
            ),
            None
        );
    }

    #[test]
    fn other_messages_are_one_line_of_the_runtime_s_own() {
        assert_eq!(
            line(LogLevel::Warn, "\"Node\"", "a node\nwent away").as_deref(),
            Some("warning: iceoryx2: a node went away (Node)")
        );
        assert_eq!(
            line(LogLevel::Error, "", "it failed").as_deref(),
            Some("error: iceoryx2: it failed")
        );
        assert_eq!(
            line(
                LogLevel::Warn,
                "Config::global_config()",
                "A failure occurred"
            )
            .as_deref(),
            Some("warning: iceoryx2: A failure occurred (Config::global_config())")
        );
    }
}
