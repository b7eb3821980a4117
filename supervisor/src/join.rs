//! `supervisor join --connect tcp/ADDR:PORT --host NAME`: a second host of a run.
//!
//! Over TLS (`--connect tls/ADDR:PORT --tls-ca --tls-cert --tls-key`) the host is the name on
//! its certificate: the run's host gives a link nothing but that host's traffic, so a `join`
//! whose certificate names another host waits in vain (and is listed as refused there).
//!
//! It connects to the run's host (waiting for it as long as it takes), holds the host's
//! liveliness token and waits for the run's setup. Then it relays the ticks between the run
//! and its own namespace (the bridge's relay writes the host's state board and rings its
//! doorbell, and sends its agents' commands back), and starts, signals and reaps the host's
//! agents as the run orders: the run's supervisor decides restarts (policy, backoff, hang and
//! startup timeouts, with the same state machines as for its own agents) and gives every
//! incarnation its token; this host carries them out and tells what became of each process.
//! It ends when the run ends (or its host is gone), a standby the run never needed too, and
//! removes what it left in shared memory.

use std::collections::BTreeMap;
use std::os::unix::process::ExitStatusExt as _;
use std::sync::Arc;
use std::time::{Duration, Instant};

use anyhow::{Context as _, Result};
use bridge::message::{AgentSignal, Control, Event, Setup};
use bridge::{AgentTable, HEARTBEAT, HostBridge, RelaySetup};
use clap::Args;
use scenario::Scenario;
use scenario::hosts::{Endpoint, TlsSpec, check_host_name};
use wire::{Namespace, signals};

use crate::run::BadInput;
use crate::run_children::{Binaries, Children, Role};
use crate::supervise::command_line::{CommandLines, agent_env};

#[derive(Debug, Args)]
pub struct JoinArgs {
    /// The run's host, as its `supervisor run --listen` says: `tcp/ADDR:PORT`, or
    /// `tls/ADDR:PORT` with `--tls-ca`, `--tls-cert`, `--tls-key` (this host's certificate,
    /// whose name must be `--host`).
    #[arg(long, value_name = "tcp/ADDR:PORT")]
    pub connect: String,
    /// This host's name, as the run's `--remote NAME:AGENTS` (or `[[hosts]]`) says.
    #[arg(long, value_name = "NAME")]
    pub host: String,
    /// Namespace of this host's agents (`[a-z0-9]`, at most 40); default: a fresh one.
    #[arg(long, value_name = "NS")]
    pub namespace: Option<Namespace>,
    #[command(flatten)]
    pub tls: TlsSpec,
}

/// How often the loop looks at its children and orders.
const LOOP_PERIOD: Duration = Duration::from_millis(2);
/// How long children may take to exit at the end, and again after SIGTERM.
const EXIT_GRACE: Duration = Duration::from_secs(2);

/// The run this host serves, once its setup came.
struct Joined {
    namespace: Namespace,
    scenario_text: String,
    poll_us: Option<u64>,
    agents: Vec<usize>,
    table: Arc<AgentTable>,
    /// The run's `cpu_latency_us`, asked of this host's CPUs too while it serves the run.
    _cpu_latency: Option<platform::power::CpuLatencyRequest>,
}

struct Join {
    bridge: HostBridge,
    binaries: Binaries,
    children: Children,
    joined: Option<Joined>,
    /// The process of each agent that runs: `(incarnation, pid)`.
    running: BTreeMap<usize, (u32, u32)>,
    given_namespace: Option<Namespace>,
}

pub fn join(args: &JoinArgs) -> Result<()> {
    let endpoint = args
        .connect
        .parse::<Endpoint>()
        .map_err(|e| BadInput(format!("--connect: {e}").into()))?;
    check_host_name(&args.host).map_err(|e| BadInput(format!("--host: {e}").into()))?;
    let tls = args
        .tls
        .files_for(&endpoint, "--connect")
        .map_err(|e| BadInput(e.into()))?
        .map(|files| crate::supervise::tls_files(&files));
    if let Some(files) = &tls {
        let identity = bridge::tls::check(files, bridge::config::Side::Connect)
            .map_err(|e| BadInput(e.into()))?;
        if identity.link_name() != Some(args.host.as_str()) {
            eprintln!(
                "warning: the certificate {} names host `{}`, not `{}`: the run's host knows a \
                 host by its certificate's common name, and gives this one nothing",
                files.cert.display(),
                identity.link_name().unwrap_or("(none)"),
                args.host
            );
        }
    }
    signals::install_stop_handler()?;
    wire::init_logging();
    // The run's size is not known yet: the limit is raised, and the run's side warns.
    if let Err(e) = platform::process::raise_open_files_limit() {
        eprintln!("warning: {e}");
    }
    // Before the bridge's sockets and the run's ports exist (see `run_children`).
    let children = Children::default();
    let instance = crate::faults::token();
    let bridge = HostBridge::connect(&args.connect, tls.as_ref(), &args.host, instance)?;
    eprintln!(
        "note: host {} waits for the run at {} (instance {instance:016x})",
        args.host, args.connect
    );
    let mut join = Join {
        bridge,
        binaries: Binaries::own()?,
        children,
        joined: None,
        running: BTreeMap::new(),
        given_namespace: args.namespace.clone(),
    };
    let outcome = join.run();
    join.children.shutdown(EXIT_GRACE);
    let Join { bridge, joined, .. } = join;
    let relay = bridge.shutdown();
    if let Some(j) = joined
        && let Err(e) = j.namespace.cleanup()
    {
        eprintln!("warning: cannot remove the host's files from shared memory: {e}");
    }
    outcome?;
    relay?;
    Ok(())
}

impl Join {
    /// Tells the run; a message that cannot be sent is lost as on a bad link (the heartbeats
    /// say again what runs).
    fn tell(&self, event: &Event) {
        if let Err(e) = self.bridge.send(event) {
            eprintln!("warning: {e}");
        }
    }

    fn run(&mut self) -> Result<()> {
        let mut last_heartbeat: Option<Instant> = None;
        loop {
            if signals::stop_requested() {
                return Ok(());
            }
            // Set up or still a standby: once the run it saw is gone, there is nothing to wait
            // for (a standby the run never needed would otherwise wait for ever).
            if self.bridge.run_gone() {
                eprintln!("note: the run is over");
                return Ok(());
            }
            if last_heartbeat.is_none_or(|t| t.elapsed() >= HEARTBEAT) {
                last_heartbeat = Some(Instant::now());
                self.tell(&Event::Heartbeat {
                    instance: self.bridge.instance(),
                    set_up: self.joined.is_some(),
                    running: self
                        .running
                        .iter()
                        .map(|(&i, &(incarnation, pid))| (i as u32, incarnation, pid))
                        .collect(),
                });
            }
            if let Some(control) = self.bridge.next_control(LOOP_PERIOD) {
                match control {
                    Control::Setup { setup, .. } => self.set_up(&setup)?,
                    Control::Start {
                        agent,
                        incarnation,
                        token,
                        ..
                    } => self.start(agent as usize, incarnation, token)?,
                    Control::Signal {
                        agent,
                        incarnation,
                        signal,
                        ..
                    } => self.signal(agent as usize, incarnation, signal),
                    Control::Die { .. } => {
                        eprintln!("note: killed by the run (--kill-host)");
                        // Its agents die with it (they are tied to it).
                        platform::signal::send(std::process::id(), platform::Signal::Kill).ok();
                    }
                    Control::End { .. } => return Ok(()),
                }
            }
            self.reap()?;
            if let Some(ended) = self.bridge.relay_ended() {
                ended.context("the relay between the run and this host stopped")?;
            }
        }
    }

    fn set_up(&mut self, setup: &Setup) -> Result<()> {
        if self.joined.is_some() {
            return Ok(());
        }
        let scenario = Scenario::from_toml(&setup.scenario).context("the run's scenario")?;
        let built = scenario.build().context("the run's scenario")?;
        let n = built.formation.n();
        let agents: Vec<usize> = setup.agents.iter().map(|&a| a as usize).collect();
        let namespace = self
            .given_namespace
            .clone()
            .unwrap_or_else(Namespace::unique);
        crate::sweep::sweep(&namespace);
        let table = Arc::new(AgentTable::new(n));
        self.bridge.start_relay(
            RelaySetup {
                namespace: namespace.clone(),
                n,
                agents: agents.clone(),
                agent_timeout: Duration::from_millis(setup.agent_timeout_ms),
            },
            Arc::clone(&table),
        )?;
        let labels: Vec<String> = agents.iter().map(|a| (a + 1).to_string()).collect();
        eprintln!(
            "note: joined the run: agents {} of {n}, namespace {namespace}",
            labels.join(",")
        );
        // The run was refused on its own host where the request is not permitted; here the
        // run is under way, so a host that does not permit it serves without.
        let cpu_latency = scenario.run.cpu_latency_us.and_then(|us| {
            platform::power::CpuLatencyRequest::new(us)
                .map_err(|e| {
                    eprintln!("warning: cpu_latency_us: {e}; this host's CPUs sleep as they like")
                })
                .ok()
        });
        self.joined = Some(Joined {
            namespace,
            scenario_text: setup.scenario.clone(),
            poll_us: setup.poll_us,
            agents,
            table,
            _cpu_latency: cpu_latency,
        });
        Ok(())
    }

    /// Starts agent `i` as `incarnation`, after its older process is gone.
    fn start(&mut self, i: usize, incarnation: u32, token: u64) -> Result<()> {
        let Some(joined) = &self.joined else {
            return Ok(());
        };
        if !joined.agents.contains(&i) {
            return Ok(());
        }
        if let Some(&(old, pid)) = self.running.get(&i) {
            if old >= incarnation {
                return Ok(());
            }
            self.children.signal_pid(pid, platform::Signal::Kill);
            self.children.signal_pid(pid, platform::Signal::Cont);
            while self.running.contains_key(&i) {
                std::thread::sleep(Duration::from_millis(1));
                self.reap()?;
            }
        }
        let Some(joined) = &self.joined else {
            return Ok(());
        };
        let lines = CommandLines {
            namespace: joined.namespace.name(),
            poll_us: joined.poll_us,
            cycle_log: None,
            period_log: None,
            record_every: None,
            record_steps: false,
        };
        joined.table.set(i, Some(incarnation));
        let started = self.children.start(
            Role::Agent(i),
            &self.binaries.agent,
            &lines.agent(i),
            &agent_env(token, incarnation),
            &joined.scenario_text,
            None,
        );
        let instance = self.bridge.instance();
        match started {
            Ok(pid) => {
                self.running.insert(i, (incarnation, pid));
                self.bridge.agent_started(i, incarnation)?;
                self.tell(&Event::Started {
                    instance,
                    agent: i as u32,
                    incarnation,
                    pid,
                });
            }
            Err(e) => {
                joined.table.set(i, None);
                eprintln!("warning: cannot start agent {}: {e:#}", i + 1);
                self.tell(&Event::StartFailed {
                    instance,
                    agent: i as u32,
                    incarnation,
                    error: format!("{e:#}"),
                });
            }
        }
        Ok(())
    }

    fn signal(&mut self, i: usize, incarnation: u32, signal: AgentSignal) {
        if let Some(&(inc, pid)) = self.running.get(&i)
            && inc == incarnation
        {
            let sig = match signal {
                AgentSignal::Kill => platform::Signal::Kill,
                AgentSignal::Stop => platform::Signal::Stop,
            };
            self.children.signal_pid(pid, sig);
        }
    }

    /// Reaps the agents that exited and tells the run.
    fn reap(&mut self) -> Result<()> {
        for (role, pid, status) in self.children.poll() {
            let Role::Agent(i) = role else { continue };
            let Some(&(incarnation, running_pid)) = self.running.get(&i) else {
                continue;
            };
            if running_pid != pid {
                continue;
            }
            self.running.remove(&i);
            if let Some(j) = &self.joined {
                j.table.set(i, None);
            }
            self.bridge.agent_ended(i, incarnation);
            self.tell(&Event::Exited {
                instance: self.bridge.instance(),
                agent: i as u32,
                incarnation,
                pid,
                wait_status: status.into_raw(),
            });
        }
        Ok(())
    }
}
