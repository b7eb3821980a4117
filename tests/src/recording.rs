//! Recordings (`run --record FILE.mcap`) as the tests handle them: the Python reader that
//! checks them (a library this project did not write), and copies with a message changed or
//! dropped, made with the `mcap` crate.

use std::borrow::Cow;
use std::path::{Path, PathBuf};
use std::process::Command;

/// The environment variable naming the Python interpreter with `mcap` and `jsonschema`
/// installed (`.ci/run` sets it); by default the workspace's `target/ci-venv`.
pub const PYTHON_VAR: &str = "FORMATION_PYTHON";

/// Whether `python` can import the reader, its decompressors, the validator and the
/// WebSocket client (for the live view).
fn has_reader(python: &Path) -> bool {
    Command::new(python)
        .args(["-c", "import mcap, zstandard, lz4, jsonschema, websockets"])
        .output()
        .is_ok_and(|o| o.status.success())
}

/// Makes the workspace's venv `venv` with `mcap` and `jsonschema` from the registry, as
/// `.ci/run` does, so that `cargo test` on a fresh machine needs no step before it. Once per
/// test process; what fails is said in the test's failure.
fn make_venv(venv: &Path) -> Result<(), String> {
    static MADE: std::sync::OnceLock<Result<(), String>> = std::sync::OnceLock::new();
    MADE.get_or_init(|| {
        let run = |program: &Path, args: &[&str]| -> Result<(), String> {
            let out = Command::new(program)
                .args(args)
                .output()
                .map_err(|e| format!("{}: {e}", program.display()))?;
            if out.status.success() {
                Ok(())
            } else {
                Err(format!(
                    "{} {}: {}",
                    program.display(),
                    args.join(" "),
                    String::from_utf8_lossy(&out.stderr).trim()
                ))
            }
        };
        let _lock = crate::install_lock()?;
        // Another test process may have made it while this one waited for the lock.
        if has_reader(&venv.join("bin/python")) {
            return Ok(());
        }
        let venv_arg = venv.to_string_lossy();
        run(Path::new("python3"), &["-m", "venv", &venv_arg])?;
        run(
            &venv.join("bin/pip"),
            &[
                "install",
                "--quiet",
                "mcap",
                "zstandard",
                "lz4",
                "jsonschema",
                "websockets",
            ],
        )
    })
    .clone()
}

/// The Python interpreter that reads recordings: `FORMATION_PYTHON`, or the workspace's
/// `target/ci-venv`, made when it is missing. A missing reader fails the test: a recording
/// nobody outside this project has read is not tested.
pub fn python() -> PathBuf {
    let venv = Path::new(env!("CARGO_MANIFEST_DIR")).join("../target/ci-venv");
    let path = std::env::var_os(PYTHON_VAR).map_or_else(|| venv.join("bin/python"), PathBuf::from);
    let made = if has_reader(&path) || std::env::var_os(PYTHON_VAR).is_some() {
        Ok(())
    } else {
        make_venv(&venv)
    };
    assert!(
        has_reader(&path),
        "no Python with mcap and jsonschema at {} ({PYTHON_VAR}; making the venv: {made:?}): \
         run .ci/run, or `python3 -m venv target/ci-venv && target/ci-venv/bin/pip install mcap \
         zstandard lz4 jsonschema websockets`",
        path.display()
    );
    path
}

/// Runs the Python checker on `recording` against the run's report (a file) and returns its
/// summary; panics with its message if a check fails.
pub fn python_check(recording: &Path, report: &Path) -> serde_json::Value {
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("python/check_recording.py");
    let out = Command::new(python())
        .arg(&script)
        .arg(recording)
        .arg(report)
        .output()
        .expect("python runs");
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "the Python reader refused {}:\n{stdout}\n{}",
        recording.display(),
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_str(stdout.trim()).expect("the checker prints JSON")
}

/// Copies the recording `from` to `to`, every message through `edit(topic, data)` (`None`
/// drops it), with its metadata and attachments.
pub fn rewrite(from: &Path, to: &Path, mut edit: impl FnMut(&str, &[u8]) -> Option<Vec<u8>>) {
    let buf = std::fs::read(from).expect("the recording");
    let file = std::io::BufWriter::new(std::fs::File::create(to).expect("the copy"));
    let mut writer = mcap::WriteOptions::new()
        .compression(None)
        .create(file)
        .expect("an MCAP writer");
    for record in mcap::read::LinearReader::new(&buf).expect("an MCAP file") {
        match record.expect("a whole file") {
            mcap::records::Record::Metadata(m) => writer.write_metadata(&m).unwrap(),
            mcap::records::Record::Attachment { header, data, .. } => writer
                .attach(&mcap::Attachment {
                    log_time: header.log_time,
                    create_time: header.create_time,
                    name: header.name,
                    media_type: header.media_type,
                    data,
                })
                .unwrap(),
            _ => {}
        }
    }
    for message in mcap::MessageStream::new(&buf).expect("an MCAP file") {
        let mut message = message.expect("a whole file");
        if let Some(data) = edit(&message.channel.topic, &message.data) {
            message.data = Cow::Owned(data);
            writer.write(&message).unwrap();
        }
    }
    writer.finish().unwrap();
}

/// The `(tick, epoch)` of every `/replay/step` the file holds, as far as it can be read.
pub fn step_ticks(path: &Path) -> Vec<(u64, u64)> {
    let buf = std::fs::read(path).expect("the recording");
    let Ok(stream) =
        mcap::MessageStream::new_with_options(&buf, mcap::read::Options::IgnoreEndMagic.into())
    else {
        return Vec::new();
    };
    stream
        .map_while(Result::ok)
        .filter(|m| m.channel.topic == "/replay/step")
        .map(|m| {
            let v: serde_json::Value = serde_json::from_slice(&m.data).unwrap();
            (v["tick"].as_u64().unwrap(), v["epoch"].as_u64().unwrap())
        })
        .collect()
}
