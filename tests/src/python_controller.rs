//! A Python with `formation_runtime` (the package in `python/`), for the tests of Python
//! controllers: the venv of [`crate::recording::python`], with the package built from this
//! tree and installed into it, again whenever its sources changed since.

use std::path::{Path, PathBuf};
use std::process::Command;

/// What an installed package was built from: a stamp of it is kept in the venv.
const SOURCES: [&str; 8] = [
    "python",
    "agent",
    "controller",
    "wire",
    "platform",
    "scenario",
    "formation",
    "Cargo.lock",
];

/// The venv's file that says which sources its `formation_runtime` was built from.
const STAMP: &str = "formation_runtime.stamp";

fn workspace() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("..")
        .canonicalize()
        .expect("the workspace's root exists")
}

/// The venv's Python with `formation_runtime`, `numpy`, `mcap` and `jsonschema`, built and
/// installed when missing or older than its sources. Panics with pip's error and the
/// command to run by hand if that fails.
pub fn python_with_runtime() -> PathBuf {
    static READY: std::sync::OnceLock<Result<PathBuf, String>> = std::sync::OnceLock::new();
    READY
        .get_or_init(|| {
            let python = crate::recording::python();
            install(&python).map(|()| python)
        })
        .clone()
        .unwrap_or_else(|e| panic!("{e}"))
}

/// Whether `python` has the package built from `stamp`'s sources, and the rest.
fn installed(python: &Path, stamp: &Path, sources: &str) -> bool {
    std::fs::read_to_string(stamp).is_ok_and(|s| s == sources)
        && Command::new(python)
            .args(["-c", "import formation_runtime, numpy, mcap, jsonschema"])
            .output()
            .is_ok_and(|o| o.status.success())
}

fn install(python: &Path) -> Result<(), String> {
    let root = workspace();
    let sources = sources_hash(&root)?;
    let stamp = stamp_of(python);
    if installed(python, &stamp, &sources) {
        return Ok(());
    }
    let _lock = crate::install_lock()?;
    // Another test process may have installed it while this one waited for the lock.
    if installed(python, &stamp, &sources) {
        return Ok(());
    }
    // Not the outer `cargo test`'s target directory, whose lock it holds while the tests run.
    let target = root.join("target/python-build");
    let env = [
        ("CARGO_TARGET_DIR", target.display().to_string()),
        ("CARGO_PROFILE_RELEASE_LTO", "false".into()),
        ("CARGO_PROFILE_RELEASE_CODEGEN_UNITS", "16".into()),
    ];
    let by_hand = format!(
        "cd {} && {} {} -m pip install ./python",
        root.display(),
        env.iter()
            .map(|(k, v)| format!("{k}={v}"))
            .collect::<Vec<_>>()
            .join(" "),
        python.display()
    );
    let mut pip = Command::new(python);
    pip.args(["-m", "pip", "install", "--quiet", "./python"])
        .current_dir(&root)
        .envs(env);
    // What the outer cargo tells its test process is not for the nested build.
    for (key, _) in std::env::vars_os() {
        let key = key.to_string_lossy();
        if key.starts_with("CARGO_PKG_")
            || key.starts_with("CARGO_BIN_")
            || key.starts_with("CARGO_CRATE_")
            || key == "CARGO_MANIFEST_DIR"
            || key == "CARGO_MANIFEST_PATH"
            || key == "CARGO_PRIMARY_PACKAGE"
        {
            pip.env_remove(&*key);
        }
    }
    let out = pip
        .output()
        .map_err(|e| format!("cannot run {}: {e}; by hand: {by_hand}", python.display()))?;
    if !out.status.success() {
        // pip prints the build's own output (cargo's errors) on stdout.
        let said = format!(
            "{}\n{}",
            String::from_utf8_lossy(&out.stdout),
            String::from_utf8_lossy(&out.stderr)
        );
        let lines: Vec<&str> = said.trim().lines().collect();
        let tail = lines[lines.len().saturating_sub(60)..].join("\n");
        return Err(format!(
            "installing formation_runtime failed ({}):\n{tail}\nby hand: {by_hand}",
            out.status
        ));
    }
    std::fs::write(&stamp, &sources)
        .map_err(|e| format!("cannot write {}: {e}", stamp.display()))?;
    if installed(python, &stamp, &sources) {
        Ok(())
    } else {
        Err(format!(
            "pip installed formation_runtime but {} cannot import it; by hand: {by_hand}",
            python.display()
        ))
    }
}

/// The stamp beside `python`'s venv (`VENV/bin/python` -> `VENV/formation_runtime.stamp`).
fn stamp_of(python: &Path) -> PathBuf {
    let bin = python.parent().unwrap_or(Path::new("."));
    bin.parent().unwrap_or(bin).join(STAMP)
}

/// A hash of every file of [`SOURCES`] (their `src/`, manifests and the lock file), by path
/// and contents: FNV-1a, the same on every build of the tests.
fn sources_hash(root: &Path) -> Result<String, String> {
    let mut files = Vec::new();
    for source in SOURCES {
        let path = root.join(source);
        if path.is_file() {
            files.push(path);
        } else {
            files.push(path.join("Cargo.toml"));
            if source == "python" {
                files.push(path.join("pyproject.toml"));
            }
            walk(&path.join("src"), &mut files)?;
        }
    }
    files.sort();
    let mut hash: u64 = 0xcbf2_9ce4_8422_2325;
    let mut eat = |bytes: &[u8]| {
        for &b in bytes {
            hash ^= u64::from(b);
            hash = hash.wrapping_mul(0x0100_0000_01b3);
        }
    };
    for file in &files {
        let bytes =
            std::fs::read(file).map_err(|e| format!("cannot read {}: {e}", file.display()))?;
        eat(file
            .strip_prefix(root)
            .unwrap_or(file)
            .as_os_str()
            .as_encoded_bytes());
        eat(&(bytes.len() as u64).to_le_bytes());
        eat(&bytes);
    }
    Ok(format!("{hash:016x} {} files\n", files.len()))
}

fn walk(dir: &Path, files: &mut Vec<PathBuf>) -> Result<(), String> {
    let entries =
        std::fs::read_dir(dir).map_err(|e| format!("cannot list {}: {e}", dir.display()))?;
    for entry in entries {
        let path = entry
            .map_err(|e| format!("cannot list {}: {e}", dir.display()))?
            .path();
        if path.is_dir() {
            walk(&path, files)?;
        } else {
            files.push(path);
        }
    }
    Ok(())
}
