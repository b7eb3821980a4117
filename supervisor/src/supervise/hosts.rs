//! Agents on other hosts, as the supervision loop handles them.
//!
//! The bridge ([`bridge::PlantBridge`]) carries the ticks; this module decides about the
//! hosts. A host's `join` is adopted when its liveliness token appears (a second `join` of the
//! same host waits as a standby until the first is gone); it is given the run's setup, and its
//! agents are started through it with the incarnations and tokens the supervisor picks, as for
//! its own agents, and handled by the same liveness and restart state machines.
//!
//! - **A host is lost** when its token goes or nothing came from it for [`bridge::LEASE`]:
//!   its agents are marked down in the roster at once (held, `u = 0`, like a dead agent)
//!   without being given up on.
//! - **It comes back** (heard again, the same `join`): its agents are up again and resume;
//!   that is one partition of the host.
//! - **It is replaced** (another `join` of it adopted): the old processes are taken as
//!   killed, and restarted through the new `join` as the restart policy says.
//!
//! - **It never comes** (no `join` adopted `startup_timeout_ms` after the run's start): the
//!   run ends with an error that names the host and its `join` command, or, with
//!   `allow_missing_hosts`, its agents are marked down (held, `u = 0`) so that the plant
//!   neither waits for their hellos nor for their answers in each tick; a `join` that comes
//!   later starts them.
//!
//! Lockstep: the host faults (`--partition`, `--kill-host`) stop the plant at their tick, like
//! the agents' faults, until their effect is seen: the cut host found lost, the healed one
//! heard again, the killed one gone (and, when a standby `join` took over, its agents'
//! new incarnations connected through it). A partition then holds the host's agents for
//! exactly its ticks, and a replaced host's for a tick or two, whatever the machine's speed.

use std::os::unix::process::ExitStatusExt as _;
use std::process::ExitStatus;
use std::time::{Duration, Instant};

use anyhow::Result;
use bridge::message::{AgentSignal, Control, Event, Setup};
use bridge::{HostEvent, LEASE, PlantBridge, RemoteHost, RemotePartition};
use wire::payload::RosterEntry;
use wire::{AgentTelemetry, Limits, TelemetryHeader};

use super::events::Fault;
use super::{Supervisor, now_ns};
use crate::report::{HostReport, HostRtt, RefusedHost};
use crate::run_children::Role;

/// How long a host fault may hold the plant before the run goes on without its effect.
const FAULT_PATIENCE: Duration = Duration::from_secs(10);

/// What a host fault does.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum HostFaultKind {
    /// A partition begins: done once the host is found lost.
    Cut,
    /// It ends: done once the host is heard again.
    Heal,
    /// `--kill-host`: done once the host is gone.
    Kill,
}

#[derive(Debug, Clone, Copy)]
struct HostFault {
    tick: u64,
    host: usize,
    kind: HostFaultKind,
    /// When the plant first stopped for it.
    since: Option<Instant>,
    /// `--kill-host`: the `join` it killed.
    killed: u64,
}

/// One remote host as the supervisor tracks it.
#[derive(Debug)]
pub(super) struct HostSlot {
    pub name: String,
    pub agents: Vec<usize>,
    /// The adopted `join` (0: none yet).
    pub instance: u64,
    /// Other `join`s of the host that wait.
    pub standby: Vec<u64>,
    /// Standbys the run waits for before it first starts the host's agents (`--standby`).
    pub standbys_wanted: usize,
    /// The host's agents were started once: the standbys wanted no longer hold anything.
    pub started: bool,
    /// The adopted `join`'s liveliness token is there.
    pub token: bool,
    /// The adopted `join` has the run's setup.
    pub set_up: bool,
    /// Considered reachable: its agents are served.
    pub up: bool,
    /// Times the host was lost and came back with the same `join`.
    pub partitions: u32,
    /// Times it was lost.
    pub losses: u32,
    /// `join`s adopted.
    pub joins: u32,
    /// Ticks in which some agent of the host was held.
    pub degraded_ticks: u64,
}

/// The remote hosts of a run.
pub(super) struct Remote {
    pub bridge: PlantBridge,
    pub hosts: Vec<HostSlot>,
    /// Hosts that connected with a name the run does not know.
    pub unknown: Vec<String>,
    /// Over TLS: `join`s whose certificate names another host than the one they asked for.
    pub refused: Vec<RefusedHost>,
    faults: Vec<HostFault>,
    /// The hosts that had not joined by the startup timeout were dealt with.
    missing_checked: bool,
}

impl Remote {
    /// The tick the plant stops at next for a host fault.
    pub fn next_tick(&self) -> Option<u64> {
        self.faults.first().map(|f| f.tick)
    }
}

impl Supervisor<'_> {
    /// Starts the bridge when the run has remote hosts.
    pub(super) fn start_remote(&mut self) -> Result<()> {
        let plan = &self.setup.hosts;
        let Some(listen) = plan.listen else {
            return Ok(());
        };
        let formation = &self.setup.formation;
        let hosts: Vec<RemoteHost> = plan
            .hosts
            .iter()
            .map(|h| {
                let mut watched: Vec<usize> = h
                    .agents
                    .iter()
                    .flat_map(|&i| {
                        let mut read = vec![i];
                        read.extend_from_slice(formation.agent_law(i).neighbors());
                        read
                    })
                    .collect();
                watched.sort_unstable();
                watched.dedup();
                RemoteHost {
                    name: h.name.clone(),
                    agents: h.agents.clone(),
                    watched,
                }
            })
            .collect();
        let partitions = plan
            .partitions
            .iter()
            .map(|p| RemotePartition {
                host: p.host,
                from: p.from,
                to: p.to,
            })
            .collect();
        let tls = plan.tls.as_ref().map(tls_files);
        let bridge = PlantBridge::start(
            self.namespace,
            Limits::for_n(self.n),
            &listen.to_string(),
            tls.as_ref(),
            hosts,
            partitions,
        )?;
        let mut faults: Vec<HostFault> = plan
            .partitions
            .iter()
            .flat_map(|p| {
                [
                    (p.from, p.host, HostFaultKind::Cut),
                    (p.to + 1, p.host, HostFaultKind::Heal),
                ]
            })
            .chain(
                plan.kills
                    .iter()
                    .map(|k| (k.tick, k.host, HostFaultKind::Kill)),
            )
            .map(|(tick, host, kind)| HostFault {
                tick,
                host,
                kind,
                since: None,
                killed: 0,
            })
            .collect();
        faults.sort_by_key(|f| f.tick);
        for (h, host) in plan.hosts.iter().enumerate() {
            for &i in &host.agents {
                self.agents[i].host = Some(h);
            }
        }
        eprintln!(
            "note: waiting for {} on {listen}",
            plan.hosts
                .iter()
                .map(|h| format!("host {} ({})", h.name, join_command(plan, &h.name)))
                .collect::<Vec<_>>()
                .join(", ")
        );
        self.remote = Some(Remote {
            bridge,
            hosts: plan
                .hosts
                .iter()
                .map(|h| HostSlot {
                    name: h.name.clone(),
                    agents: h.agents.clone(),
                    instance: 0,
                    standby: Vec::new(),
                    standbys_wanted: h.standbys,
                    started: false,
                    token: false,
                    set_up: false,
                    up: false,
                    partitions: 0,
                    losses: 0,
                    joins: 0,
                    degraded_ticks: 0,
                })
                .collect(),
            unknown: Vec::new(),
            refused: Vec::new(),
            faults,
            missing_checked: false,
        });
        Ok(())
    }

    /// The setup of host `h`'s `join`.
    fn host_setup(&self, h: usize) -> Setup {
        let agents = self
            .remote
            .as_ref()
            .map(|r| r.hosts[h].agents.iter().map(|&i| i as u32).collect())
            .unwrap_or_default();
        Setup {
            scenario: self.scenario_text.clone(),
            n: self.n as u32,
            agents,
            poll_us: self.config.children.poll_us,
            agent_timeout_ms: self.setup.scenario.run.agent_timeout_ms,
        }
    }

    fn send_host(&self, h: usize, control: &Control) {
        if let Some(r) = &self.remote
            && let Err(e) = r.bridge.send(h, control)
        {
            eprintln!("warning: host {}: {e}", r.hosts[h].name);
        }
    }

    /// Starts remote agent `i` through its host (now if the host is up, else when it is).
    pub(super) fn spawn_remote(&mut self, i: usize, h: usize) {
        let a = &mut self.agents[i];
        a.pid = None;
        // Watched from its start, once its host has started it.
        a.liveness.ended();
        a.restarts.started();
        a.start_pending = true;
        self.roster_dirty = true;
        self.send_pending_starts(h);
    }

    fn send_pending_starts(&mut self, h: usize) {
        let Some(r) = &mut self.remote else { return };
        let host = &mut r.hosts[h];
        if !(host.up && host.set_up) {
            return;
        }
        // The first start waits for the standbys asked for, so that a fault on the host
        // (`--kill-host`) finds its successor there whatever the order the `join`s came in.
        if !host.started && host.standby.len() < host.standbys_wanted {
            return;
        }
        host.started = true;
        let instance = host.instance;
        let agents = host.agents.clone();
        for i in agents {
            if !self.agents[i].start_pending {
                continue;
            }
            self.agents[i].start_pending = false;
            self.agents[i].start_sent_to = instance;
            let control = Control::Start {
                instance,
                agent: i as u32,
                incarnation: self.agents[i].incarnation,
                token: self.agents[i].token,
            };
            self.send_host(h, &control);
        }
    }

    /// Signals remote agent `i`'s process through its host.
    pub(super) fn signal_remote(&self, i: usize, h: usize, signal: AgentSignal) -> bool {
        let Some(r) = &self.remote else { return false };
        let host = &r.hosts[h];
        if !host.up {
            return false;
        }
        let control = Control::Signal {
            instance: host.instance,
            agent: i as u32,
            incarnation: self.agents[i].incarnation,
            signal,
        };
        self.send_host(h, &control);
        true
    }

    /// The roster's word on the remote agents, for the bridge's check of their commands.
    pub(super) fn roster_to_bridge(&self) {
        let Some(r) = &self.remote else { return };
        for host in &r.hosts {
            for &i in &host.agents {
                let a = &self.agents[i];
                r.bridge.set_roster(i, a.incarnation, a.token);
            }
        }
    }

    /// Counts the ticks in which some agent of each host was held.
    pub(super) fn count_host_degraded(&mut self, h: &TelemetryHeader, agents: &[AgentTelemetry]) {
        if h.is_startup() || h.is_final() {
            return;
        }
        let Some(r) = &mut self.remote else { return };
        for host in &mut r.hosts {
            if host.agents.iter().any(|&i| {
                agents
                    .get(i)
                    .is_some_and(|a| a.status != AgentTelemetry::USED)
            }) {
                host.degraded_ticks += 1;
            }
        }
    }

    /// What the bridge reported since the last call, and each host's liveness.
    pub(super) fn poll_hosts(&mut self) -> Result<()> {
        let Some(r) = &self.remote else {
            return Ok(());
        };
        for event in r.bridge.events() {
            match event {
                HostEvent::Unknown { name } => {
                    let r = self.remote.as_mut().expect("remote hosts");
                    if !r.unknown.contains(&name) {
                        eprintln!("warning: an unknown host `{name}` connected; it gets nothing");
                        r.unknown.push(name);
                    }
                }
                HostEvent::Claimed { asked, certificate } => self.host_claimed(asked, certificate),
                HostEvent::Appeared { host, instance } => self.host_appeared(host, instance)?,
                HostEvent::Vanished { host, instance } => self.host_vanished(host, instance)?,
                HostEvent::Event { host, event } => self.host_event(host, event)?,
            }
        }
        self.check_missing_hosts()?;
        let Some(r) = &self.remote else {
            return Ok(());
        };
        for h in 0..r.hosts.len() {
            let r = self.remote.as_ref().expect("remote hosts");
            let (up, token, instance) = (r.hosts[h].up, r.hosts[h].token, r.hosts[h].instance);
            let silent = r.bridge.silent_for(h);
            if up && silent > LEASE {
                self.host_lost(h);
            } else if !up && token && instance != 0 && silent < LEASE / 2 && !self.ending {
                self.host_back(h);
            }
        }
        Ok(())
    }

    /// `startup_timeout_ms` after the run's start, the hosts no `join` came for end the run,
    /// or with `allow_missing_hosts` are held. Without this the plant took their agents, up in
    /// the roster, for connecting: it started the first tick only at its own startup timeout,
    /// and then waited `agent_timeout_ms` in every tick for answers that could not come.
    fn check_missing_hosts(&mut self) -> Result<()> {
        let timeout = Duration::from_millis(self.setup.scenario.run.startup_timeout_ms);
        let Some(r) = &mut self.remote else {
            return Ok(());
        };
        if r.missing_checked || self.ending || self.start.elapsed() < timeout {
            return Ok(());
        }
        r.missing_checked = true;
        let missing: Vec<usize> = (0..r.hosts.len())
            .filter(|&h| r.hosts[h].joins == 0)
            .collect();
        if missing.is_empty() {
            return Ok(());
        }
        let names: Vec<String> = missing.iter().map(|&h| r.hosts[h].name.clone()).collect();
        if !self.setup.scenario.run.allow_missing_hosts {
            let (it, its) = match names.len() {
                1 => ("it", "its"),
                _ => ("them", "their"),
            };
            // The plant ends the run as on a stop, and the agents with it: the shutdown that
            // follows then finds them gone instead of waiting its grace for each.
            self.children.signal(Role::Plant, platform::Signal::Term);
            anyhow::bail!(
                "{} did not join within startup_timeout_ms ({} ms); start {it} with {}, or pass \
                 --allow-missing-hosts (scenario `allow_missing_hosts = true`) to run with {its} \
                 agents held",
                hosts_phrase(&names),
                timeout.as_millis(),
                names
                    .iter()
                    .map(|n| format!("`{}`", join_command(&self.setup.hosts, n)))
                    .collect::<Vec<_>>()
                    .join(" and "),
            );
        }
        for &h in &missing {
            let r = self.remote.as_ref().expect("remote hosts");
            let host = &r.hosts[h];
            let agents = host.agents.clone();
            eprintln!(
                "warning: host {} did not join within {} ms; its agents ({}) are held until it \
                 does ({})",
                host.name,
                timeout.as_millis(),
                agents
                    .iter()
                    .map(|i| (i + 1).to_string())
                    .collect::<Vec<_>>()
                    .join(", "),
                join_command(&self.setup.hosts, &host.name)
            );
            let name = host.name.clone();
            self.recording.note(self.watch.tick, now_ns(), || {
                format!("host {name} did not join; its agents are held")
            });
            for i in agents {
                let a = &mut self.agents[i];
                a.status = RosterEntry::DOWN;
                a.held_by_host = true;
                a.liveness.ended();
            }
        }
        self.roster_dirty = true;
        Ok(())
    }

    /// Over TLS, a `join` asked to be host `asked` on a link whose certificate names
    /// `certificate`. Access control already gave that link nothing but its certificate's
    /// host; a claim of another name is listed as refused, a name the run does not know as
    /// unknown.
    fn host_claimed(&mut self, asked: String, certificate: String) {
        let r = self.remote.as_mut().expect("remote hosts");
        let known = r.hosts.iter().any(|h| h.name == asked);
        match judge_claim(known, asked, certificate) {
            Claim::Host => {}
            Claim::Unknown(name) => {
                if !r.unknown.contains(&name) {
                    eprintln!("warning: an unknown host `{name}` connected; it gets nothing");
                    r.unknown.push(name);
                }
            }
            Claim::Refused(refused) => {
                if !r.refused.contains(&refused) {
                    eprintln!(
                        "warning: refused a join as host {}: {}; it gets nothing",
                        refused.host, refused.reason
                    );
                    r.refused.push(refused);
                }
            }
        }
    }

    fn host_appeared(&mut self, h: usize, instance: u64) -> Result<()> {
        let r = self.remote.as_mut().expect("remote hosts");
        let host = &mut r.hosts[h];
        if host.instance == instance {
            host.token = true;
            return Ok(());
        }
        if host.instance != 0 && host.token {
            if !host.standby.contains(&instance) {
                eprintln!(
                    "note: a second join of host {} waits until the first is gone",
                    host.name
                );
                host.standby.push(instance);
                self.send_pending_starts(h);
            }
            return Ok(());
        }
        self.adopt(h, instance)
    }

    /// Takes `join` `instance` as host `h`'s; the agents of an older one are taken as killed.
    fn adopt(&mut self, h: usize, instance: u64) -> Result<()> {
        let r = self.remote.as_mut().expect("remote hosts");
        let host = &mut r.hosts[h];
        let replaced = host.instance != 0;
        // Its agents may be held as missing (`allow_missing_hosts`): they start now.
        let first_join = host.joins == 0;
        host.instance = instance;
        host.token = true;
        host.set_up = false;
        host.up = true;
        host.joins += 1;
        host.standby.retain(|&s| s != instance);
        let missing = if host.started {
            0
        } else {
            host.standbys_wanted.saturating_sub(host.standby.len())
        };
        r.bridge.adopt(h, instance);
        let name = host.name.clone();
        let agents = host.agents.clone();
        eprintln!("note: host {name} joined");
        if missing > 0 {
            eprintln!(
                "note: host {name}'s agents start once {missing} more join(s) of it wait as standbys (--standby)"
            );
        }
        self.send_host(
            h,
            &Control::Setup {
                instance,
                setup: self.host_setup(h),
            },
        );
        if replaced {
            for &i in &agents {
                if let Some(pid) = self.agents[i].pid {
                    if self.agents[i].kill.is_none() {
                        self.agents[i].kill = Some(Fault {
                            cause: "host-lost",
                            injected: false,
                            at_ns: now_ns(),
                            at_tick: self.watch.tick,
                        });
                    }
                    // SIGKILL, as the host's end took it.
                    self.agent_exited(i, pid, ExitStatus::from_raw(9))?;
                }
            }
        }
        for &i in &agents {
            let a = &mut self.agents[i];
            if first_join && a.held_by_host && a.status == RosterEntry::DOWN {
                // Connecting, as a started agent is: up once the plant uses its command.
                a.status = RosterEntry::STARTING;
            }
            a.held_by_host = false;
            // A start the old `join` never carried out goes to the new one. The processes it
            // did start were taken as killed above, and their restarts (new incarnations,
            // new tokens) are the restart policy's.
            if a.pid.is_none() && a.start_sent_to != 0 && a.start_sent_to != instance {
                a.start_pending = true;
            }
        }
        self.roster_dirty = true;
        Ok(())
    }

    fn host_vanished(&mut self, h: usize, instance: u64) -> Result<()> {
        let r = self.remote.as_mut().expect("remote hosts");
        let host = &mut r.hosts[h];
        host.standby.retain(|&s| s != instance);
        if host.instance != instance {
            return Ok(());
        }
        host.token = false;
        let name = host.name.clone();
        let standby = host.standby.first().copied();
        if host.up {
            eprintln!("warning: host {name} is gone (its liveliness token was withdrawn)");
            self.host_lost(h);
        }
        if let Some(next) = standby
            && !self.ending
        {
            self.adopt(h, next)?;
        }
        Ok(())
    }

    fn host_event(&mut self, h: usize, event: Event) -> Result<()> {
        let r = self.remote.as_mut().expect("remote hosts");
        let host = &mut r.hosts[h];
        if event.instance() != host.instance {
            return Ok(());
        }
        match event {
            Event::Heartbeat {
                set_up, running, ..
            } => {
                // Events come in order: an agent process the host no longer runs, whose exit
                // was not heard (a partition dropped it), ended unseen.
                let gone: Vec<(usize, u32)> = host
                    .agents
                    .iter()
                    .filter_map(|&i| {
                        let a = &self.agents[i];
                        let pid = a.pid?;
                        let runs = running.iter().any(|&(r, inc, p)| {
                            r as usize == i && inc == a.incarnation && p == pid
                        });
                        (!runs).then_some((i, pid))
                    })
                    .collect();
                let set_up_before = host.set_up;
                for (i, pid) in gone {
                    eprintln!(
                        "warning: agent {} (pid {pid}) on a remote host ended unseen",
                        i + 1
                    );
                    self.agent_exited(i, pid, ExitStatus::from_raw(9))?;
                }
                let r = self.remote.as_mut().expect("remote hosts");
                let host = &mut r.hosts[h];
                if set_up && !set_up_before {
                    host.set_up = true;
                    // Its relay listens now: the newest state, which its agents answer first.
                    r.bridge.resend(h);
                    self.send_pending_starts(h);
                } else if !set_up {
                    let instance = host.instance;
                    self.send_host(
                        h,
                        &Control::Setup {
                            instance,
                            setup: self.host_setup(h),
                        },
                    );
                }
            }
            Event::Started {
                agent,
                incarnation,
                pid,
                ..
            } => {
                if let Some(a) = self.agents.get_mut(agent as usize)
                    && a.incarnation == incarnation
                {
                    a.pid = Some(pid);
                    a.last_pid = pid;
                    // Carried out: a `join` adopted after this one does not start it again.
                    a.start_sent_to = 0;
                    a.liveness.started(now_ns());
                    if let Some(e) = a.open_event {
                        self.faults.replaced(e, pid);
                    }
                }
            }
            Event::StartFailed {
                agent,
                incarnation,
                error,
                ..
            } => {
                let i = agent as usize;
                if self
                    .agents
                    .get(i)
                    .is_some_and(|a| a.incarnation == incarnation)
                {
                    eprintln!(
                        "warning: host {}: cannot start agent {}: {error}",
                        host.name,
                        i + 1
                    );
                    self.agents[i].pid = Some(0);
                    self.agent_exited(i, 0, ExitStatus::from_raw(1 << 8))?;
                }
            }
            Event::Exited {
                agent,
                incarnation,
                pid,
                wait_status,
                ..
            } => {
                let i = agent as usize;
                if self
                    .agents
                    .get(i)
                    .is_some_and(|a| a.incarnation == incarnation)
                {
                    self.agent_exited(i, pid, ExitStatus::from_raw(wait_status))?;
                }
            }
        }
        Ok(())
    }

    /// Host `h` is unreachable: its agents are held.
    fn host_lost(&mut self, h: usize) {
        let r = self.remote.as_mut().expect("remote hosts");
        let host = &mut r.hosts[h];
        if !host.up {
            return;
        }
        host.up = false;
        host.losses += 1;
        eprintln!(
            "warning: host {} is lost (tick {}); its agents are held",
            host.name, self.watch.tick
        );
        let name = host.name.clone();
        self.recording.note(self.watch.tick, now_ns(), || {
            format!("host {name} is lost (partition or end); its agents are held")
        });
        let r = self.remote.as_mut().expect("remote hosts");
        let host = &mut r.hosts[h];
        for &i in &host.agents {
            let a = &mut self.agents[i];
            if a.status != RosterEntry::DOWN {
                a.status = RosterEntry::DOWN;
                a.held_by_host = true;
            }
            a.liveness.ended();
        }
        self.roster_dirty = true;
    }

    /// Host `h` is heard again, with the same `join`: its agents resume.
    fn host_back(&mut self, h: usize) {
        let r = self.remote.as_mut().expect("remote hosts");
        let host = &mut r.hosts[h];
        host.up = true;
        host.partitions += 1;
        eprintln!(
            "note: host {} is back (tick {})",
            host.name, self.watch.tick
        );
        let now = now_ns();
        let name = host.name.clone();
        self.recording.note(self.watch.tick, now, || {
            format!("host {name} is back; its agents resume")
        });
        let r = self.remote.as_mut().expect("remote hosts");
        let host = &mut r.hosts[h];
        for &i in &host.agents {
            let a = &mut self.agents[i];
            if a.held_by_host {
                a.held_by_host = false;
                if a.pid.is_some() {
                    a.status = RosterEntry::UP;
                    a.liveness.started(now);
                }
            }
        }
        self.roster_dirty = true;
        self.send_pending_starts(h);
    }

    /// Lockstep: the host faults whose tick has come, each done once its effect is seen.
    pub(super) fn inject_host_faults(&mut self) {
        let tick = self.watch.tick;
        let plant_there = self.plant.pid.is_some() && self.watch.epoch == Some(self.plant.epoch);
        loop {
            let Some(r) = &mut self.remote else { return };
            let Some(fault) = r.faults.first_mut() else {
                return;
            };
            if !plant_there || tick < fault.tick {
                return;
            }
            let first = fault.since.is_none();
            let since = *fault.since.get_or_insert_with(Instant::now);
            let (h, kind) = (fault.host, fault.kind);
            let host = &r.hosts[h];
            if kind == HostFaultKind::Kill && first && host.instance != 0 {
                let instance = host.instance;
                fault.killed = instance;
                eprintln!("note: killing host {} at tick {tick}", host.name);
                let name = host.name.clone();
                self.recording.note(tick, now_ns(), || {
                    format!("host {name} killed (SIGKILL of its join, injected)")
                });
                self.send_host(h, &Control::Die { instance });
                continue;
            }
            let killed = fault.killed;
            let done = match kind {
                HostFaultKind::Cut => !host.up,
                // Gone with no standby (its agents are held until a join comes), or replaced
                // by its standby and every agent's new incarnation connected through it.
                HostFaultKind::Kill => {
                    (!host.up && host.standby.is_empty())
                        || (host.instance != killed
                            && host.agents.iter().all(|&i| {
                                let a = &self.agents[i];
                                a.pid.is_some() && r.bridge.carried(i, a.incarnation)
                            }))
                }
                HostFaultKind::Heal => host.up,
            };
            if !(done || since.elapsed() > FAULT_PATIENCE) {
                return;
            }
            if !done {
                eprintln!(
                    "warning: host {}: the fault at tick {} did not take effect in {} s; going on",
                    host.name,
                    tick,
                    FAULT_PATIENCE.as_secs()
                );
            }
            let r = self.remote.as_mut().expect("remote hosts");
            r.faults.remove(0);
            self.roster_dirty = true;
        }
    }

    /// Tells every host the run is over and stops the bridge.
    pub(super) fn end_remote(&mut self) {
        let Some(r) = &self.remote else { return };
        for (h, host) in r.hosts.iter().enumerate() {
            if host.instance != 0 {
                self.send_host(
                    h,
                    &Control::End {
                        instance: host.instance,
                    },
                );
            }
        }
    }

    /// The report's `hosts`.
    pub(super) fn host_reports(&self) -> Vec<HostReport> {
        let Some(r) = &self.remote else {
            return Vec::new();
        };
        r.hosts
            .iter()
            .enumerate()
            .map(|(h, host)| {
                let stats = r.bridge.stats(h);
                HostReport {
                    name: host.name.clone(),
                    agents: host.agents.iter().map(|i| i + 1).collect(),
                    rtt_us: HostRtt {
                        p50: stats.rtt_us.p50,
                        p99: stats.rtt_us.p99,
                        max: stats.rtt_us.max,
                    },
                    messages_lost: stats.messages_lost,
                    partitions: host.partitions,
                    degraded_ticks: host.degraded_ticks,
                    losses: host.losses,
                    joins: host.joins,
                    states_sent: stats.states_sent,
                    commands_carried: stats.commands_carried,
                    refused: stats.refused.into(),
                }
            })
            .collect()
    }
}

/// The command that joins host `host` to the run of `plan`: over TLS with the CA and the
/// host's files, named as `supervisor certs` names them beside the plant's own.
fn join_command(plan: &scenario::hosts::HostPlan, host: &str) -> String {
    let listen = plan.listen.map(|l| l.to_string()).unwrap_or_default();
    let mut command = format!("supervisor join --connect {listen} --host {host}");
    if let Some(files) = &plan.tls {
        let dir = files
            .cert
            .parent()
            .filter(|d| !d.as_os_str().is_empty())
            .unwrap_or(std::path::Path::new("."));
        command.push_str(&format!(
            " --tls-ca {} --tls-cert {} --tls-key {}",
            files.ca.display(),
            dir.join(format!("{host}.pem")).display(),
            dir.join(format!("{host}.key")).display()
        ));
    }
    command
}

/// What a claim over TLS (host `asked`, on a link whose certificate names `certificate`) is.
#[derive(Debug, PartialEq, Eq)]
enum Claim {
    /// A host of the run, as its certificate says.
    Host,
    /// A host of the CA, as its certificate says, that the run does not know.
    Unknown(String),
    /// Another host than its certificate's.
    Refused(RefusedHost),
}

/// Judges a claim; `known`: `asked` is a host of the run.
fn judge_claim(known: bool, asked: String, certificate: String) -> Claim {
    if certificate != asked {
        return Claim::Refused(RefusedHost {
            reason: format!(
                "its certificate names host `{certificate}`, not `{asked}`: a host is the name on its certificate"
            ),
            host: asked,
            certificate,
        });
    }
    if known {
        Claim::Host
    } else {
        Claim::Unknown(asked)
    }
}

/// `host far`, `hosts far and near`, `hosts far, near and mid`.
fn hosts_phrase(names: &[String]) -> String {
    match names {
        [one] => format!("host {one}"),
        [rest @ .., last] => format!("hosts {} and {last}", rest.join(", ")),
        [] => "no host".into(),
    }
}

/// The bridge's TLS files of a scenario's `[tls]`.
pub fn tls_files(files: &scenario::hosts::TlsFiles) -> bridge::tls::TlsFiles {
    bridge::tls::TlsFiles {
        ca: files.ca.clone(),
        cert: files.cert.clone(),
        key: files.key.clone(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_claim_is_the_certificate_s_host_or_refused() {
        let s = String::from;
        assert_eq!(judge_claim(true, s("far"), s("far")), Claim::Host);
        assert_eq!(
            judge_claim(false, s("stranger"), s("stranger")),
            Claim::Unknown(s("stranger"))
        );
        // Whether or not the certificate's host is one of the run's, asking for another name
        // is refused, with both names.
        for known in [true, false] {
            let Claim::Refused(r) = judge_claim(known, s("far"), s("near")) else {
                panic!("a certificate of near asking for far is refused");
            };
            assert_eq!((r.host.as_str(), r.certificate.as_str()), ("far", "near"));
            assert!(r.reason.contains("`near`, not `far`"), "{}", r.reason);
        }
    }

    #[test]
    fn the_join_command_of_a_tls_run_names_the_host_s_files_beside_the_plant_s() {
        let plan = scenario::hosts::HostPlan {
            listen: Some("tls/10.0.0.1:7447".parse().unwrap()),
            tls: Some(scenario::hosts::TlsFiles {
                ca: "certs/ca.pem".into(),
                cert: "certs/plant.pem".into(),
                key: "certs/plant.key".into(),
            }),
            ..Default::default()
        };
        assert_eq!(
            join_command(&plan, "far"),
            "supervisor join --connect tls/10.0.0.1:7447 --host far --tls-ca certs/ca.pem \
             --tls-cert certs/far.pem --tls-key certs/far.key"
        );
        let plain = scenario::hosts::HostPlan {
            listen: Some("tcp/127.0.0.1:7447".parse().unwrap()),
            ..Default::default()
        };
        assert_eq!(
            join_command(&plain, "far"),
            "supervisor join --connect tcp/127.0.0.1:7447 --host far"
        );
    }
}
