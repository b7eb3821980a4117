//! Two network namespaces joined by a veth pair, made by a test and removed when it ends (also
//! when it fails), for runs across a real link: the run's host at [`NetPair::RUN_ADDR`], the
//! second host at [`NetPair::JOIN_ADDR`]. Their names carry the test process's pid, so
//! concurrent test runs never share one, and the pairs a crashed test left are removed by the
//! next one (their pid is gone).

use std::process::Command;
use std::sync::OnceLock;
use std::sync::atomic::{AtomicU32, Ordering};

/// What every name of a pair begins with.
const PREFIX: &str = "fmh";

/// Pairs made by this process so far.
static MADE: AtomicU32 = AtomicU32::new(0);

/// Prints that a test needing root skipped, and says whether it must.
pub fn skipped_without_root(test: &str) -> bool {
    if is_root() {
        return false;
    }
    println!("skipped: {test} needs root (network namespaces)");
    eprintln!("skipped: {test} needs root (network namespaces)");
    true
}

/// True when this process runs as root (network namespaces need it).
pub fn is_root() -> bool {
    std::fs::read_to_string("/proc/self/status")
        .ok()
        .and_then(|s| {
            s.lines()
                .find_map(|l| l.strip_prefix("Uid:"))
                .and_then(|l| l.split_whitespace().nth(1).map(|e| e == "0"))
        })
        .unwrap_or(false)
}

/// The command that installs `nft`, as a failure names it.
const NFT_INSTALL: &str = "apt-get install -y nftables";

/// Whether `nft` runs here.
fn has_nft() -> bool {
    Command::new("nft")
        .arg("--version")
        .output()
        .is_ok_and(|o| o.status.success())
}

/// Runs `apt-get` with `args`, its output kept for a failure's message.
fn apt_get(args: &[&str]) -> Result<(), String> {
    let out = Command::new("apt-get")
        .args(["-o", "DPkg::Lock::Timeout=300"])
        .args(args)
        .env("DEBIAN_FRONTEND", "noninteractive")
        .output()
        .map_err(|e| format!("cannot run apt-get: {e}"))?;
    if out.status.success() {
        return Ok(());
    }
    let stderr = String::from_utf8_lossy(&out.stderr);
    Err(format!(
        "apt-get {} failed ({}): {}",
        args.join(" "),
        out.status,
        stderr.trim()
    ))
}

/// Installs `nftables` as root, once for all test processes (behind [`APT_LOCK`]); an
/// error names what is missing and the command that installs it.
fn install_nft() -> Result<(), String> {
    if has_nft() {
        return Ok(());
    }
    if !is_root() {
        return Err(format!(
            "`nft` is missing, and only root can install it: run `sudo {NFT_INSTALL}`"
        ));
    }
    let lock = crate::install_lock()?;
    // Another test process may have installed it while this one waited for the lock.
    let installed = if has_nft() {
        Ok(())
    } else {
        eprintln!("note: `nft` is missing: {NFT_INSTALL}");
        apt_get(&["install", "-y", "nftables"]).or_else(|_| {
            apt_get(&["update"]).and_then(|()| apt_get(&["install", "-y", "nftables"]))
        })
    };
    drop(lock);
    installed.map_err(|e| {
        format!("`nft` is missing and installing it failed: {e}; run `{NFT_INSTALL}`")
    })?;
    if has_nft() {
        Ok(())
    } else {
        Err(format!("`nft` is still missing after `{NFT_INSTALL}`"))
    }
}

/// Makes sure `nft` runs here, installing it when it is missing (as root, once, behind the install lock); panics
/// with the reason and the command that installs it otherwise.
pub fn ensure_nft() {
    static READY: OnceLock<Result<(), String>> = OnceLock::new();
    if let Err(e) = READY.get_or_init(install_nft) {
        panic!("{e}");
    }
}

fn ip(args: &[&str]) {
    let status = Command::new("ip")
        .args(args)
        .status()
        .unwrap_or_else(|e| panic!("cannot run ip {args:?}: {e}"));
    assert!(status.success(), "ip {args:?} failed: {status}");
}

/// The pairs a crashed test run left (their pid is gone): removed.
fn remove_stale() {
    let Ok(out) = Command::new("ip").args(["netns", "list"]).output() else {
        return;
    };
    for line in String::from_utf8_lossy(&out.stdout).lines() {
        let Some(name) = line.split_whitespace().next() else {
            continue;
        };
        let Some(pid) = name
            .strip_prefix(PREFIX)
            .and_then(|rest| rest.split('-').next())
            .and_then(|pid| pid.parse::<u32>().ok())
        else {
            continue;
        };
        if !platform::process::exists(pid) {
            Command::new("ip")
                .args(["netns", "del", name])
                .status()
                .ok();
        }
    }
}

/// Two network namespaces and the veth pair between them.
#[derive(Debug)]
pub struct NetPair {
    /// The run's host.
    pub run_ns: String,
    /// The second host.
    pub join_ns: String,
}

impl NetPair {
    pub const RUN_ADDR: &'static str = "10.213.0.1";
    pub const JOIN_ADDR: &'static str = "10.213.0.2";

    /// Makes the pair (as root).
    pub fn create() -> Self {
        remove_stale();
        let id = format!(
            "{}-{}",
            std::process::id(),
            MADE.fetch_add(1, Ordering::Relaxed)
        );
        let pair = Self {
            run_ns: format!("{PREFIX}{id}r"),
            join_ns: format!("{PREFIX}{id}j"),
        };
        // The pair exists from here: dropped (removed) whatever fails next.
        ip(&["netns", "add", &pair.run_ns]);
        ip(&["netns", "add", &pair.join_ns]);
        let (vr, vj) = (format!("fmv{id}r"), format!("fmv{id}j"));
        ip(&[
            "link",
            "add",
            &vr,
            "netns",
            &pair.run_ns,
            "type",
            "veth",
            "peer",
            "name",
            &vj,
            "netns",
            &pair.join_ns,
        ]);
        for (ns, dev, addr) in [
            (&pair.run_ns, &vr, Self::RUN_ADDR),
            (&pair.join_ns, &vj, Self::JOIN_ADDR),
        ] {
            ip(&["-n", ns, "addr", "add", &format!("{addr}/24"), "dev", dev]);
            ip(&["-n", ns, "link", "set", dev, "up"]);
            ip(&["-n", ns, "link", "set", "lo", "up"]);
        }
        pair
    }

    /// `cmd` run inside network namespace `ns` (`ip netns exec`, which becomes the program).
    pub fn inside(ns: &str, cmd: &Command) -> Command {
        let mut wrapped = Command::new("ip");
        wrapped
            .args(["netns", "exec", ns])
            .arg(cmd.get_program())
            .args(cmd.get_args());
        wrapped
    }

    /// Drops `percent` % of the TCP packets into and out of `ns`, at random (nftables), with a
    /// counter; the table goes with the namespace.
    pub fn lose_tcp(ns: &str, percent: u32) {
        ensure_nft();
        let rules = format!(
            "table inet fmloss {{\n\
             chain input {{ type filter hook input priority 0; \
             meta l4proto tcp numgen random mod 100 < {percent} counter drop; }}\n\
             chain output {{ type filter hook output priority 0; \
             meta l4proto tcp numgen random mod 100 < {percent} counter drop; }}\n}}\n"
        );
        let file = std::env::temp_dir().join(format!("{ns}.nft"));
        std::fs::write(&file, rules).expect("the nft rules file is written");
        let out = Command::new("ip")
            .args(["netns", "exec", ns, "nft", "-f"])
            .arg(&file)
            .output()
            .unwrap_or_else(|e| panic!("cannot run `ip netns exec {ns} nft -f`: {e}"));
        std::fs::remove_file(&file).ok();
        assert!(
            out.status.success(),
            "nft -f in {ns} failed ({}): {}",
            out.status,
            String::from_utf8_lossy(&out.stderr).trim()
        );
    }

    /// Packets the rules of [`NetPair::lose_tcp`] dropped in `ns` so far.
    pub fn dropped(ns: &str) -> u64 {
        ensure_nft();
        let out = Command::new("ip")
            .args([
                "netns", "exec", ns, "nft", "list", "table", "inet", "fmloss",
            ])
            .output()
            .unwrap_or_else(|e| panic!("cannot run `ip netns exec {ns} nft list`: {e}"));
        assert!(
            out.status.success(),
            "nft list table in {ns} failed ({}): {}",
            out.status,
            String::from_utf8_lossy(&out.stderr).trim()
        );
        let text = String::from_utf8_lossy(&out.stdout);
        text.split_whitespace()
            .collect::<Vec<_>>()
            .windows(2)
            .filter(|w| w[0] == "packets")
            .filter_map(|w| w[1].parse::<u64>().ok())
            .sum()
    }
}

impl Drop for NetPair {
    fn drop(&mut self) {
        for ns in [&self.run_ns, &self.join_ns] {
            Command::new("ip").args(["netns", "del", ns]).status().ok();
        }
    }
}
