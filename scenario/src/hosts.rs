//! Agents on other hosts: which agents each remote host runs (`[[hosts]]`, `--remote
//! NAME:AGENTS`), where the plant's host listens (`listen`), and the network faults
//! (`--partition NAME@TICK..TICK`, `--kill-host NAME@TICK`).

use std::fmt;
use std::net::SocketAddr;
use std::path::PathBuf;
use std::str::FromStr;

use serde::{Deserialize, Serialize};

/// Where the plant's host listens when the scenario does not say: loopback only.
pub const DEFAULT_LISTEN: &str = "tcp/127.0.0.1:7447";

/// One remote host and the agents it runs, as `[[hosts]]` in a scenario or `--remote
/// NAME:AGENTS` on the command line.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct HostSpec {
    /// The host's name, as its `supervisor join --host NAME` says.
    pub name: String,
    /// Its agents, 1-based: `"4-6"`, `"2,5,7"` or a list of numbers.
    pub agents: AgentList,
}

/// A set of 1-based agent labels: `4-6`, `2,5,7`, `1-2,6`, or in TOML a list of numbers.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(try_from = "AgentListText", into = "String")]
pub struct AgentList(Vec<usize>);

/// How a scenario file may write an [`AgentList`].
#[derive(Deserialize)]
#[serde(untagged)]
enum AgentListText {
    Text(String),
    Labels(Vec<usize>),
}

impl TryFrom<AgentListText> for AgentList {
    type Error = String;
    fn try_from(value: AgentListText) -> Result<Self, String> {
        match value {
            AgentListText::Text(text) => text.parse(),
            AgentListText::Labels(labels) if labels.is_empty() => Err("no agents".into()),
            AgentListText::Labels(labels) => Ok(Self(labels)),
        }
    }
}

impl From<AgentList> for String {
    fn from(list: AgentList) -> String {
        list.to_string()
    }
}

impl AgentList {
    /// The labels, 1-based, in the order written.
    pub fn labels(&self) -> &[usize] {
        &self.0
    }
}

impl FromStr for AgentList {
    type Err = String;
    fn from_str(text: &str) -> Result<Self, String> {
        let mut labels = Vec::new();
        for part in text.split(',') {
            let part = part.trim();
            let number = |s: &str| {
                s.trim()
                    .parse::<usize>()
                    .map_err(|_| format!("`{s}` in `{text}` is not an agent number"))
            };
            match part.split_once('-') {
                Some((a, b)) => {
                    let (a, b) = (number(a)?, number(b)?);
                    if a > b {
                        return Err(format!("`{part}` in `{text}` is an empty range"));
                    }
                    labels.extend(a..=b);
                }
                None => labels.push(number(part)?),
            }
        }
        Ok(Self(labels))
    }
}

impl fmt::Display for AgentList {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let text: Vec<String> = self.0.iter().map(usize::to_string).collect();
        f.write_str(&text.join(","))
    }
}

impl FromStr for HostSpec {
    type Err = String;
    /// `NAME:AGENTS`.
    fn from_str(text: &str) -> Result<Self, String> {
        let (name, agents) = text
            .split_once(':')
            .ok_or_else(|| format!("`{text}` is not NAME:AGENTS (as `far:4-6`)"))?;
        Ok(Self {
            name: name.trim().to_string(),
            agents: agents.parse()?,
        })
    }
}

/// Whether `name` can name a host: `[A-Za-z0-9_-]`, 1 to 40 characters (it is part of the
/// key expressions of its traffic).
pub fn check_host_name(name: &str) -> Result<(), String> {
    let ok = (1..=40).contains(&name.len())
        && name
            .chars()
            .all(|c| c.is_ascii_alphanumeric() || c == '-' || c == '_');
    if ok {
        Ok(())
    } else {
        Err(format!(
            "host name `{name}` must be 1 to 40 characters of A-Z, a-z, 0-9, `-`, `_`"
        ))
    }
}

/// How the hosts' link is carried: plain TCP, or TLS with certificates both ways.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Protocol {
    Tcp,
    Tls,
}

impl Protocol {
    pub fn as_str(self) -> &'static str {
        match self {
            Protocol::Tcp => "tcp",
            Protocol::Tls => "tls",
        }
    }
}

/// An endpoint `tcp/ADDR:PORT` or `tls/ADDR:PORT` (an IP address, not a name).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Endpoint {
    pub protocol: Protocol,
    pub addr: SocketAddr,
}

impl Endpoint {
    pub fn is_tls(&self) -> bool {
        self.protocol == Protocol::Tls
    }

    /// Only this machine can reach it: a loopback address.
    pub fn is_loopback(&self) -> bool {
        self.addr.ip().is_loopback()
    }
}

impl FromStr for Endpoint {
    type Err = String;
    fn from_str(text: &str) -> Result<Self, String> {
        let (protocol, addr) = if let Some(addr) = text.strip_prefix("tcp/") {
            (Protocol::Tcp, addr)
        } else if let Some(addr) = text.strip_prefix("tls/") {
            (Protocol::Tls, addr)
        } else {
            return Err(format!(
                "`{text}` is not tcp/ADDR:PORT or tls/ADDR:PORT (as tcp/127.0.0.1:7447)"
            ));
        };
        let addr = addr
            .parse::<SocketAddr>()
            .map_err(|_| format!("`{addr}` in `{text}` is not an IP address and port"))?;
        Ok(Self { protocol, addr })
    }
}

impl fmt::Display for Endpoint {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}/{}", self.protocol.as_str(), self.addr)
    }
}

/// The scenario's `[tls]` table (and `--tls-ca`, `--tls-cert`, `--tls-key`): the PEM files of
/// a host's side of mutual TLS. Both sides present their certificate and check the other's
/// against the CA; the host name a `join` may take is its certificate's.
#[derive(Debug, Clone, PartialEq, Eq, Default, Serialize, Deserialize, clap::Args)]
#[serde(deny_unknown_fields, default)]
pub struct TlsSpec {
    /// The CA that signed every host's certificate (PEM), for `tls/` endpoints.
    #[arg(
        id = "tls_ca",
        long = "tls-ca",
        value_name = "FILE",
        help_heading = "Hosts"
    )]
    #[serde(skip_serializing_if = "Option::is_none")]
    pub ca: Option<PathBuf>,
    /// This host's certificate (PEM), signed by the CA; its common name is the host's name
    /// (`supervisor certs` writes one per host).
    #[arg(
        id = "tls_cert",
        long = "tls-cert",
        value_name = "FILE",
        help_heading = "Hosts"
    )]
    #[serde(skip_serializing_if = "Option::is_none")]
    pub cert: Option<PathBuf>,
    /// This host's private key (PEM), of its certificate.
    #[arg(
        id = "tls_key",
        long = "tls-key",
        value_name = "FILE",
        help_heading = "Hosts"
    )]
    #[serde(skip_serializing_if = "Option::is_none")]
    pub key: Option<PathBuf>,
}

/// The three files of a [`TlsSpec`], all given.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct TlsFiles {
    pub ca: PathBuf,
    pub cert: PathBuf,
    pub key: PathBuf,
}

impl TlsSpec {
    /// True when no file is given.
    pub fn is_default(&self) -> bool {
        *self == Self::default()
    }

    /// Checks the table against the endpoint it is for: a `tls/` endpoint needs all three
    /// files, a `tcp/` one none (files given for a plain link would secure nothing, silently).
    /// `flag` is how the endpoint was given (`--listen`, `--connect`).
    pub fn files_for(&self, endpoint: &Endpoint, flag: &str) -> Result<Option<TlsFiles>, String> {
        match (endpoint.protocol, &self.ca, &self.cert, &self.key) {
            (Protocol::Tls, Some(ca), Some(cert), Some(key)) => Ok(Some(TlsFiles {
                ca: ca.clone(),
                cert: cert.clone(),
                key: key.clone(),
            })),
            (Protocol::Tls, ..) => {
                let missing: Vec<&str> = [
                    ("--tls-ca", self.ca.is_none()),
                    ("--tls-cert", self.cert.is_none()),
                    ("--tls-key", self.key.is_none()),
                ]
                .into_iter()
                .filter_map(|(f, missing)| missing.then_some(f))
                .collect();
                Err(format!(
                    "{flag} {endpoint} needs {} (`[tls]` ca, cert, key; `supervisor certs` \
                     writes them)",
                    missing.join(", ")
                ))
            }
            (Protocol::Tcp, None, None, None) => Ok(None),
            (Protocol::Tcp, ..) => Err(format!(
                "certificates are given but {flag} {endpoint} is plain TCP: use \
                 {flag} tls/{}",
                endpoint.addr
            )),
        }
    }
}

/// A remote host validated for a swarm of `n`: its 0-based agents, sorted.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Host {
    pub name: String,
    /// 0-based, sorted, each agent once.
    pub agents: Vec<usize>,
    /// Standby `join`s to wait for before the host's agents are first started (`--standby`).
    pub standbys: usize,
}

/// `--partition NAME@FROM..TO`: the host's traffic is cut for ticks `from..=to`.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Partition {
    /// Index into the run's hosts.
    pub host: usize,
    pub from: u64,
    pub to: u64,
}

/// `--kill-host NAME@TICK`: the host's `join` is killed at tick `tick`, with its agents.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct HostKill {
    /// Index into the run's hosts.
    pub host: usize,
    pub tick: u64,
}

/// The hosts part of a validated run.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct HostPlan {
    pub hosts: Vec<Host>,
    /// Where the plant's host listens; `None` when there are no remote hosts.
    pub listen: Option<Endpoint>,
    /// The plant's host's certificates, when it listens on `tls/`.
    pub tls: Option<TlsFiles>,
    pub partitions: Vec<Partition>,
    pub kills: Vec<HostKill>,
}

impl HostPlan {
    /// The host that runs agent `i` (0-based), if it is remote.
    pub fn host_of(&self, i: usize) -> Option<usize> {
        self.hosts.iter().position(|h| h.agents.contains(&i))
    }
}

fn host_index(hosts: &[Host], name: &str, text: &str) -> Result<usize, String> {
    hosts.iter().position(|h| h.name == name).ok_or_else(|| {
        format!("unknown host `{name}` in `{text}` (the hosts are the run's --remote)")
    })
}

/// Validates the hosts of a swarm of `n`: names, agents in range and on one host each, the
/// listening address, the faults' hosts and ticks. Errors name the field.
pub fn plan(
    n: usize,
    specs: &[HostSpec],
    listen: Option<&str>,
    tls: &TlsSpec,
    partitions: &[String],
    kills: &[String],
    standby: &[String],
) -> Result<HostPlan, (&'static str, String)> {
    let mut hosts: Vec<Host> = Vec::new();
    let mut owner: Vec<Option<&str>> = vec![None; n];
    for spec in specs {
        check_host_name(&spec.name).map_err(|e| ("hosts", e))?;
        if hosts.iter().any(|h| h.name == spec.name) {
            return Err(("hosts", format!("host `{}` is given twice", spec.name)));
        }
        let mut agents = Vec::new();
        for &label in spec.agents.labels() {
            if label == 0 || label > n {
                return Err((
                    "hosts",
                    format!("agent {label} of host `{}` is outside 1..={n}", spec.name),
                ));
            }
            if let Some(other) = owner[label - 1] {
                return Err((
                    "hosts",
                    format!(
                        "agent {label} is given to host `{other}` and to host `{}`",
                        spec.name
                    ),
                ));
            }
            owner[label - 1] = Some(&spec.name);
            agents.push(label - 1);
        }
        agents.sort_unstable();
        hosts.push(Host {
            name: spec.name.clone(),
            agents,
            standbys: 0,
        });
    }
    for name in standby {
        let h = hosts
            .iter()
            .position(|h| h.name == name.trim())
            .ok_or_else(|| {
                (
                    "standby",
                    format!("unknown host `{name}` (the hosts are the run's --remote)"),
                )
            })?;
        hosts[h].standbys += 1;
    }
    let listen = match listen {
        Some(text) => Some(text.parse::<Endpoint>().map_err(|e| ("listen", e))?),
        None if hosts.is_empty() => None,
        None => Some(
            DEFAULT_LISTEN
                .parse::<Endpoint>()
                .map_err(|e| ("listen", e))?,
        ),
    };
    if listen.is_some() && hosts.is_empty() {
        return Err((
            "listen",
            "is for remote hosts, and none is given (--remote NAME:AGENTS)".into(),
        ));
    }
    let tls = match &listen {
        Some(endpoint) => tls
            .files_for(endpoint, "--listen")
            .map_err(|e| ("tls", e))?,
        None if tls.is_default() => None,
        None => {
            return Err((
                "tls",
                "is for remote hosts, and none is given (--remote NAME:AGENTS)".into(),
            ));
        }
    };
    let partitions = partitions
        .iter()
        .map(|text| {
            let (name, range) = text
                .split_once('@')
                .ok_or_else(|| format!("`{text}` is not NAME@FROM..TO"))?;
            let (from, to) = range
                .split_once("..")
                .ok_or_else(|| format!("`{text}` is not NAME@FROM..TO"))?;
            let tick = |s: &str| {
                s.trim()
                    .parse::<u64>()
                    .map_err(|_| format!("`{s}` in `{text}` is not a tick"))
            };
            let (from, to) = (tick(from)?, tick(to)?);
            if from > to || from == 0 {
                return Err(format!(
                    "`{text}`: the ticks must be FROM..TO with 1 <= FROM <= TO"
                ));
            }
            Ok(Partition {
                host: host_index(&hosts, name.trim(), text)?,
                from,
                to,
            })
        })
        .collect::<Result<Vec<_>, String>>()
        .map_err(|e| ("partition", e))?;
    let kills = kills
        .iter()
        .map(|text| {
            let (name, tick) = text
                .split_once('@')
                .ok_or_else(|| format!("`{text}` is not NAME@TICK"))?;
            let tick = tick
                .trim()
                .parse::<u64>()
                .map_err(|_| format!("`{tick}` in `{text}` is not a tick"))?;
            Ok(HostKill {
                host: host_index(&hosts, name.trim(), text)?,
                tick,
            })
        })
        .collect::<Result<Vec<_>, String>>()
        .map_err(|e| ("kill_host", e))?;
    Ok(HostPlan {
        hosts,
        listen,
        tls,
        partitions,
        kills,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn spec(text: &str) -> HostSpec {
        text.parse().unwrap()
    }

    #[test]
    fn agent_lists_are_ranges_and_lists() {
        assert_eq!(spec("far:4-6").agents.labels(), [4, 5, 6]);
        assert_eq!(spec("far:2,5,7").agents.labels(), [2, 5, 7]);
        assert_eq!(spec("far:1-2, 6").agents.labels(), [1, 2, 6]);
        assert!("far".parse::<HostSpec>().is_err());
        assert!("far:6-4".parse::<HostSpec>().is_err());
        assert!("far:x".parse::<HostSpec>().is_err());
    }

    #[test]
    fn a_plan_refuses_overlaps_ranges_and_unknown_hosts() {
        let ok = plan(
            6,
            &[spec("far:4-6")],
            None,
            &TlsSpec::default(),
            &["far@10..20".into()],
            &[],
            &[],
        )
        .unwrap();
        assert_eq!(ok.hosts[0].agents, [3, 4, 5]);
        assert_eq!(ok.listen, Some(DEFAULT_LISTEN.parse().unwrap()));
        assert_eq!(ok.host_of(4), Some(0));
        assert_eq!(ok.host_of(0), None);
        let err = |r: Result<HostPlan, (&'static str, String)>| r.unwrap_err();
        let (field, why) = err(plan(
            6,
            &[spec("a:1-3"), spec("b:3-4")],
            None,
            &TlsSpec::default(),
            &[],
            &[],
            &[],
        ));
        assert_eq!(field, "hosts");
        assert!(why.contains("agent 3"), "{why}");
        assert!(
            err(plan(
                6,
                &[spec("a:7")],
                None,
                &TlsSpec::default(),
                &[],
                &[],
                &[]
            ))
            .1
            .contains("outside")
        );
        assert!(
            err(plan(
                6,
                &[spec("a b:1")],
                None,
                &TlsSpec::default(),
                &[],
                &[],
                &[]
            ))
            .1
            .contains("host name")
        );
        let (field, why) = err(plan(
            6,
            &[spec("a:1")],
            None,
            &TlsSpec::default(),
            &["b@1..2".into()],
            &[],
            &[],
        ));
        assert_eq!(field, "partition");
        assert!(why.contains("unknown host `b`"), "{why}");
        assert_eq!(
            err(plan(
                6,
                &[spec("a:1")],
                None,
                &TlsSpec::default(),
                &[],
                &["b@3".into()],
                &[]
            ))
            .0,
            "kill_host"
        );
        assert_eq!(
            err(plan(
                6,
                &[spec("a:1")],
                Some("1.2.3.4:5"),
                &TlsSpec::default(),
                &[],
                &[],
                &[]
            ))
            .0,
            "listen"
        );
        assert_eq!(
            err(plan(
                6,
                &[spec("a:1")],
                Some("tcp/host:5"),
                &TlsSpec::default(),
                &[],
                &[],
                &[]
            ))
            .0,
            "listen"
        );
        assert_eq!(
            err(plan(
                6,
                &[],
                Some("tcp/127.0.0.1:5"),
                &TlsSpec::default(),
                &[],
                &[],
                &[]
            ))
            .0,
            "listen"
        );
    }

    #[test]
    fn a_tls_endpoint_needs_the_three_files_and_a_tcp_one_none() {
        let files = TlsSpec {
            ca: Some("ca.pem".into()),
            cert: Some("plant.pem".into()),
            key: Some("plant.key".into()),
        };
        let tls = plan(
            6,
            &[spec("far:4-6")],
            Some("tls/10.0.0.1:7447"),
            &files,
            &[],
            &[],
            &[],
        )
        .unwrap();
        assert!(tls.listen.unwrap().is_tls());
        assert!(!tls.listen.unwrap().is_loopback());
        assert_eq!(tls.listen.unwrap().to_string(), "tls/10.0.0.1:7447");
        assert_eq!(tls.tls.unwrap().cert, std::path::Path::new("plant.pem"));
        let no_key = TlsSpec {
            key: None,
            ..files.clone()
        };
        let (field, why) = plan(
            6,
            &[spec("far:4-6")],
            Some("tls/10.0.0.1:7447"),
            &no_key,
            &[],
            &[],
            &[],
        )
        .unwrap_err();
        assert_eq!(field, "tls");
        assert!(
            why.contains("--tls-key") && !why.contains("--tls-ca"),
            "{why}"
        );
        let (field, why) = plan(6, &[spec("far:4-6")], None, &files, &[], &[], &[]).unwrap_err();
        assert_eq!(field, "tls");
        assert!(
            why.contains("plain TCP") && why.contains("tls/127.0.0.1:7447"),
            "{why}"
        );
        assert_eq!(
            plan(6, &[], None, &files, &[], &[], &[]).unwrap_err().0,
            "tls"
        );
        let plain = plan(
            6,
            &[spec("far:4-6")],
            None,
            &TlsSpec::default(),
            &[],
            &[],
            &[],
        )
        .unwrap();
        assert_eq!(plain.tls, None);
        assert!(plain.listen.unwrap().is_loopback());
        assert!("udp/1.2.3.4:5".parse::<Endpoint>().is_err());
    }

    #[test]
    fn standbys_are_counted_per_host_and_must_name_one() {
        let twice = ["far".to_string(), "far".to_string()];
        let ok = plan(
            6,
            &[spec("near:1"), spec("far:4-6")],
            None,
            &TlsSpec::default(),
            &[],
            &[],
            &twice,
        )
        .unwrap();
        assert_eq!(ok.hosts[0].standbys, 0);
        assert_eq!(ok.hosts[1].standbys, 2);
        let (field, why) = plan(
            6,
            &[spec("far:4-6")],
            None,
            &TlsSpec::default(),
            &[],
            &[],
            &["near".into()],
        )
        .unwrap_err();
        assert_eq!(field, "standby");
        assert!(why.contains("unknown host `near`"), "{why}");
    }
}
