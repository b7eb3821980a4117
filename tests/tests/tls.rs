//! Hosts that prove who they are: `supervisor run --listen tls/...` and `supervisor join
//! --connect tls/...` with certificates of one CA (`supervisor certs`), across two network
//! namespaces (as root) or on loopback. A run over TLS ends at forward Euler bit for bit, as
//! over TCP; the `join`s that cannot prove the host they ask for (a certificate of another CA,
//! one that names another host, plain TCP) get nothing, and the run's result is the same with
//! them as without.

use std::path::Path;
use std::process::{Child, Command, Output, Stdio};

use e2e::free_port;
use e2e::netns::{NetPair, skipped_without_root};
use e2e::{CleanOnDrop, Namespace, Reaper, TempDir, bin_dir, leftovers, parse_report};
use serde_json::Value;

/// `supervisor certs --out DIR --hosts HOSTS`.
fn certs(dir: &Path, hosts: &str) {
    let out = Command::new(bin_dir().join("supervisor"))
        .args(["certs", "--out"])
        .arg(dir)
        .args(["--hosts", hosts])
        .output()
        .expect("supervisor certs starts");
    assert!(
        out.status.success(),
        "supervisor certs failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
}

/// The TLS flags of host `host` with the files of `dir` (and the CA of `ca_dir`).
fn tls_flags(ca_dir: &Path, dir: &Path, host: &str) -> Vec<String> {
    vec![
        "--tls-ca".into(),
        ca_dir.join("ca.pem").display().to_string(),
        "--tls-cert".into(),
        dir.join(format!("{host}.pem")).display().to_string(),
        "--tls-key".into(),
        dir.join(format!("{host}.key")).display().to_string(),
    ]
}

/// `cmd`, inside network namespace `netns` if one is given.
fn within(netns: Option<&str>, cmd: Command) -> Command {
    match netns {
        Some(ns) => NetPair::inside(ns, &cmd),
        None => cmd,
    }
}

/// One `join` a test starts: the host it asks for, its endpoint and its TLS flags.
struct JoinSpec {
    host: &'static str,
    endpoint: String,
    tls: Vec<String>,
    /// It serves the run (and ends with it); the others get nothing and are killed.
    serves: bool,
}

/// Starts the `join` of `spec`; one that does not serve the run writes its stderr to `log`.
fn join(spec: &JoinSpec, ns: &Namespace, netns: Option<&str>, log: &Path) -> Child {
    let mut cmd = Command::new(bin_dir().join("supervisor"));
    cmd.args(["join", "--connect", &spec.endpoint, "--host", spec.host])
        .args(["--namespace", ns.name()])
        .args(&spec.tls);
    let stderr = if spec.serves {
        Stdio::inherit()
    } else {
        Stdio::from(std::fs::File::create(log).expect("the join's log is created"))
    };
    within(netns, cmd)
        .stdout(Stdio::null())
        .stderr(stderr)
        .spawn()
        .expect("supervisor join starts")
}

/// A run of n = 6 with agents 4-6 on host `far` over TLS, the `joins` started first (in that
/// order), and `extra` flags. Every join's namespace is checked empty at the end.
struct TlsRun {
    report: Value,
    stderr: String,
    args: Vec<String>,
}

fn tls_run(
    net: Option<&NetPair>,
    endpoint: &str,
    plant_tls: &[String],
    joins: &[JoinSpec],
    steps: u64,
    extra: &[&str],
) -> TlsRun {
    let (run_net, join_net) = match net {
        Some(n) => (Some(n.run_ns.as_str()), Some(n.join_ns.as_str())),
        None => (None, None),
    };
    let ns = Namespace::unique();
    let _clean = CleanOnDrop(ns.clone());
    let far: Vec<Namespace> = joins.iter().map(|_| Namespace::unique()).collect();
    let _clean_far: Vec<CleanOnDrop> = far.iter().cloned().map(CleanOnDrop).collect();
    let logs = TempDir::new("tls-joins");
    let log_of = |k: usize| logs.path().join(format!("join{k}.log"));
    let mut children = Reaper::default();
    for (k, (spec, ns)) in joins.iter().zip(&far).enumerate() {
        children.0.push(join(spec, ns, join_net, &log_of(k)));
    }
    let steps = steps.to_string();
    let mut args: Vec<String> = [
        "--n", "6", "--steps", &steps, "--remote", "far:4-6", "--listen", endpoint,
    ]
    .iter()
    .map(|s| s.to_string())
    .collect();
    args.extend(plant_tls.iter().cloned());
    args.extend(extra.iter().map(|s| s.to_string()));
    let arg_refs: Vec<&str> = args.iter().map(String::as_str).collect();
    let output = within(
        run_net,
        e2e::run_command_at(&bin_dir().join("supervisor"), Some(&ns), &arg_refs),
    )
    .stdin(Stdio::null())
    .output()
    .expect("the supervisor starts");
    let finished = parse_report(output);
    let stderr = finished.stderr();
    let kills = extra.iter().filter(|a| **a == "--kill-host").count();
    let mut killed = 0;
    for (k, ((spec, child), ns)) in joins
        .iter()
        .zip(children.0.iter_mut())
        .zip(&far)
        .enumerate()
    {
        if !spec.serves {
            // It waited for the run all along (a bad flag would have ended it at once).
            assert!(
                matches!(child.try_wait(), Ok(None)),
                "the join of {} with {:?} ended by itself",
                spec.host,
                spec.tls
            );
            child.kill().ok();
            child.wait().expect("a join is reaped");
            ns.cleanup().ok();
            // Nothing of the run reached it: no setup, so no agents, not even as a standby.
            let log = std::fs::read_to_string(log_of(k)).unwrap_or_default();
            assert!(log.contains("waits for the run"), "{log}");
            assert!(
                !log.contains("joined the run"),
                "the join of {} with {:?} was given the run: {log}",
                spec.host,
                spec.tls
            );
            continue;
        }
        let status = child.wait().expect("a join is reaped");
        if std::os::unix::process::ExitStatusExt::signal(&status) == Some(9) {
            killed += 1;
            ns.cleanup().expect("the killed join's files are removed");
        } else {
            assert!(
                status.success(),
                "join of {} ended with {status}",
                spec.host
            );
        }
    }
    assert_eq!(killed, kills, "joins killed: {stderr}");
    for ns in std::iter::once(&ns).chain(&far) {
        assert_eq!(leftovers(ns), Vec::<std::path::PathBuf>::new(), "{ns}");
    }
    TlsRun {
        report: finished.report,
        stderr,
        args,
    }
}

fn assert_euler_with_held(run: &TlsRun) {
    // The one flag without a value, which the recomputation's flag reader does not take (and
    // which changes nothing of the law).
    let arg_refs: Vec<&str> = run
        .args
        .iter()
        .map(String::as_str)
        .filter(|a| *a != "--allow-missing-hosts")
        .collect();
    let ticks = run.report["ticks"].as_u64().expect("ticks");
    e2e::assert_euler_with_held(&run.report, &arg_refs, ticks);
}

fn far(report: &Value) -> &Value {
    let hosts = report["hosts"]
        .as_array()
        .expect("the report lists the hosts");
    assert_eq!(hosts.len(), 1, "{hosts:?}");
    &hosts[0]
}

fn held_ticks(report: &Value, id: usize) -> u64 {
    report["agents"][id - 1]["held_ticks"]
        .as_u64()
        .expect("held_ticks")
}

/// The certificates of a test: `ok` (plant, far, near of one CA) and `other` (far of another).
struct Certs {
    dir: TempDir,
}

impl Certs {
    fn new() -> Self {
        let dir = TempDir::new("tls");
        certs(&dir.path().join("ok"), "plant,far,near,stranger");
        certs(&dir.path().join("other"), "far");
        Self { dir }
    }

    fn ok(&self) -> std::path::PathBuf {
        self.dir.path().join("ok")
    }

    fn other(&self) -> std::path::PathBuf {
        self.dir.path().join("other")
    }

    fn plant(&self) -> Vec<String> {
        tls_flags(&self.ok(), &self.ok(), "plant")
    }

    /// `join --host far` with the right certificate.
    fn far(&self, endpoint: &str) -> JoinSpec {
        JoinSpec {
            host: "far",
            endpoint: endpoint.into(),
            tls: tls_flags(&self.ok(), &self.ok(), "far"),
            serves: true,
        }
    }

    /// The three that cannot prove they are `far`: a certificate of another CA, a valid one
    /// that names `near`, and plain TCP to the TLS listener.
    fn impostors(&self, endpoint: &str) -> Vec<JoinSpec> {
        let tcp = endpoint.replacen("tls/", "tcp/", 1);
        vec![
            JoinSpec {
                host: "far",
                endpoint: endpoint.into(),
                // Its CA is not the run's: neither side trusts the other's certificate.
                tls: tls_flags(&self.other(), &self.other(), "far"),
                serves: false,
            },
            JoinSpec {
                host: "far",
                endpoint: endpoint.into(),
                tls: tls_flags(&self.ok(), &self.ok(), "near"),
                serves: false,
            },
            JoinSpec {
                host: "far",
                endpoint: tcp,
                tls: Vec::new(),
                serves: false,
            },
        ]
    }
}

/// Only the `join` whose certificate names `near` is listed (the other CA's and the plain TCP
/// one never got past the handshake); `unknown` are the hosts of the CA the run does not know.
fn assert_near_refused(r: &Value, unknown: &[&str]) {
    let refused = r["refused_hosts"].as_array().expect("refused_hosts");
    assert_eq!(refused.len(), 1, "{refused:?}");
    assert_eq!(refused[0]["host"], "far");
    assert_eq!(refused[0]["certificate"], "near");
    assert!(
        refused[0]["reason"]
            .as_str()
            .unwrap()
            .contains("names host `near`"),
        "{refused:?}"
    );
    assert_eq!(r["unknown_hosts"], serde_json::json!(unknown));
}

#[test]
fn a_run_over_tls_across_network_namespaces_is_forward_euler_bit_for_bit_impostors_or_not() {
    if skipped_without_root("a_run_over_tls_across_network_namespaces") {
        return;
    }
    let certs = Certs::new();
    let net = NetPair::create();
    let endpoint = format!("tls/{}:7447", NetPair::RUN_ADDR);
    // The impostors connect first: a run that let any of them in would adopt it, or keep it
    // as the standby.
    let mut joins = certs.impostors(&endpoint);
    // A host of the CA that the run does not know, as itself: unknown, not refused.
    joins.push(JoinSpec {
        host: "stranger",
        endpoint: endpoint.clone(),
        tls: tls_flags(&certs.ok(), &certs.ok(), "stranger"),
        serves: false,
    });
    joins.push(certs.far(&endpoint));
    let run = tls_run(
        Some(&net),
        &endpoint,
        &certs.plant(),
        &joins,
        3000,
        &[
            "--agent-timeout-ms",
            "60000",
            "--startup-timeout-ms",
            "60000",
        ],
    );
    let r = &run.report;
    assert_euler_with_held(&run);
    for id in 1..=6 {
        assert_eq!(held_ticks(r, id), 0, "agent {id} was held");
        assert_eq!(r["agents"][id - 1]["commands"], 3000, "agent {id}");
    }
    let far = far(r);
    assert_eq!(far["joins"], 1, "{far}");
    assert_eq!(far["losses"], 0, "{far}");
    assert_eq!(far["messages_lost"], 0, "{far}");
    assert!(
        far["commands_carried"].as_u64().unwrap() >= 3 * 3000,
        "{far}"
    );
    assert_near_refused(r, &["stranger"]);
    assert!(
        !run.stderr.contains("a second join of host far"),
        "an impostor waited as the standby: {}",
        run.stderr
    );
    assert!(!run.stderr.contains("without TLS"), "{}", run.stderr);
}

#[test]
fn joins_that_cannot_prove_they_are_far_get_nothing_not_even_a_standby() {
    if skipped_without_root("joins_that_cannot_prove_they_are_far") {
        return;
    }
    let certs = Certs::new();
    let net = NetPair::create();
    let endpoint = format!("tls/{}:7447", NetPair::RUN_ADDR);
    let joins = certs.impostors(&endpoint);
    let run = tls_run(
        Some(&net),
        &endpoint,
        &certs.plant(),
        &joins,
        1000,
        &[
            "--allow-missing-hosts",
            "--startup-timeout-ms",
            "3000",
            "--agent-timeout-ms",
            "60000",
        ],
    );
    let r = &run.report;
    // Nobody was adopted: far's agents held for every tick, the others never.
    assert_eq!(far(r)["joins"], 0, "{}", far(r));
    for id in 1..=3 {
        assert_eq!(held_ticks(r, id), 0, "agent {id}");
    }
    for id in 4..=6 {
        assert_eq!(held_ticks(r, id), 1000, "agent {id}");
    }
    assert_euler_with_held(&run);
    assert_near_refused(r, &[]);
    assert!(
        run.stderr.contains("host far did not join"),
        "{}",
        run.stderr
    );
}

#[test]
fn a_partition_a_killed_host_and_its_standby_work_over_tls() {
    let certs = Certs::new();
    let endpoint = format!("tls/127.0.0.1:{}", free_port());
    let joins = [certs.far(&endpoint), certs.far(&endpoint)];
    let run = tls_run(
        None,
        &endpoint,
        &certs.plant(),
        &joins,
        3000,
        &[
            "--partition",
            "far@500..799",
            "--kill-host",
            "far@2000",
            "--standby",
            "far",
            "--agent-timeout-ms",
            "60000",
            "--startup-timeout-ms",
            "60000",
        ],
    );
    let r = &run.report;
    assert_euler_with_held(&run);
    let far = far(r);
    assert_eq!(far["partitions"], 1, "{far}");
    assert_eq!(far["joins"], 2, "{far}");
    assert_eq!(far["losses"], 2, "{far}");
    for id in 4..=6 {
        let held = &e2e::held(r)[id - 1];
        // Held over the partition, and at most at the kill's tick and the next.
        assert!(
            held.iter().any(|h| h[0] <= 500 && h[1] >= 799),
            "agent {id}: {held:?}"
        );
        assert!(
            held.iter()
                .all(|h| (h[0] >= 500 && h[1] <= 800) || (h[0] >= 2000 && h[1] <= 2001)),
            "agent {id}: {held:?}"
        );
        assert_eq!(r["agents"][id - 1]["restarts"], 1, "agent {id}");
    }
    for id in 1..=3 {
        assert_eq!(held_ticks(r, id), 0, "agent {id}");
    }
    assert_eq!(r["refused_hosts"], serde_json::json!([]));
}

fn run_output(args: &[&str]) -> Output {
    e2e::run_command_at(&bin_dir().join("supervisor"), None, args)
        .stdin(Stdio::null())
        .output()
        .expect("the supervisor starts")
}

/// Bad certificate files exit 2 naming the file, before any process starts; so do TLS flags
/// that do not fit the endpoint.
#[test]
fn bad_certificates_are_refused_before_anything_starts() {
    let certs = Certs::new();
    let ok = certs.ok();
    let other = certs.other();
    let path = |dir: &Path, f: &str| dir.join(f).display().to_string();
    let missing = path(&ok, "missing.pem");
    let endpoint = format!("tls/127.0.0.1:{}", free_port());
    let cases: Vec<(Vec<String>, String)> = vec![
        (
            vec![
                "--tls-ca".into(),
                missing.clone(),
                "--tls-cert".into(),
                path(&ok, "plant.pem"),
                "--tls-key".into(),
                path(&ok, "plant.key"),
            ],
            missing.clone(),
        ),
        (
            // A key where the certificate should be.
            vec![
                "--tls-ca".into(),
                path(&ok, "ca.pem"),
                "--tls-cert".into(),
                path(&ok, "plant.key"),
                "--tls-key".into(),
                path(&ok, "plant.key"),
            ],
            path(&ok, "plant.key"),
        ),
        (
            vec![
                "--tls-ca".into(),
                path(&ok, "ca.pem"),
                "--tls-cert".into(),
                path(&ok, "plant.pem"),
                "--tls-key".into(),
                path(&ok, "far.key"),
            ],
            path(&ok, "far.key"),
        ),
        (
            vec![
                "--tls-ca".into(),
                path(&ok, "ca.pem"),
                "--tls-cert".into(),
                path(&other, "far.pem"),
                "--tls-key".into(),
                path(&other, "far.key"),
            ],
            path(&other, "far.pem"),
        ),
        (
            vec![
                "--tls-ca".into(),
                path(&ok, "ca.pem"),
                "--tls-cert".into(),
                path(&ok, "plant.pem"),
            ],
            "--tls-key".into(),
        ),
    ];
    for (tls, why) in &cases {
        let ns = Namespace::unique();
        let mut args = vec![
            "--namespace",
            ns.name(),
            "--n",
            "6",
            "--remote",
            "far:4-6",
            "--listen",
            &endpoint,
        ];
        args.extend(tls.iter().map(String::as_str));
        let output = run_output(&args);
        let stderr = String::from_utf8_lossy(&output.stderr);
        assert_eq!(output.status.code(), Some(2), "{tls:?}: {stderr}");
        assert!(
            stderr.contains("error:") && stderr.contains(why.as_str()),
            "{tls:?}: {stderr}"
        );
        assert!(!stderr.contains("waiting for host"), "it started: {stderr}");
        assert_eq!(leftovers(&ns), Vec::<std::path::PathBuf>::new());
        // The same files on a join's side.
        let output = Command::new(bin_dir().join("supervisor"))
            .args(["join", "--connect", &endpoint, "--host", "far"])
            .args(tls)
            .output()
            .unwrap();
        let stderr = String::from_utf8_lossy(&output.stderr);
        assert_eq!(output.status.code(), Some(2), "join {tls:?}: {stderr}");
        assert!(stderr.contains(why.as_str()), "join {tls:?}: {stderr}");
    }
    // Certificates for a plain TCP endpoint would secure nothing.
    let tcp = endpoint.replacen("tls/", "tcp/", 1);
    let plant = certs.plant();
    let mut args = vec!["--n", "6", "--remote", "far:4-6", "--listen", &tcp];
    args.extend(plant.iter().map(String::as_str));
    let output = run_output(&args);
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert_eq!(output.status.code(), Some(2), "{stderr}");
    assert!(stderr.contains("plain TCP"), "{stderr}");
}

/// Plain TCP on an address other than loopback says what anyone on that network can do, and
/// how to add TLS; on loopback it says nothing.
#[test]
fn plain_tcp_beyond_loopback_warns_what_it_exposes() {
    if skipped_without_root("plain_tcp_beyond_loopback_warns") {
        return;
    }
    let net = NetPair::create();
    let ns = Namespace::unique();
    let _clean = CleanOnDrop(ns.clone());
    let endpoint = format!("tcp/{}:7447", NetPair::RUN_ADDR);
    let args = [
        "--n",
        "6",
        "--steps",
        "10",
        "--remote",
        "far:4-6",
        "--listen",
        &endpoint,
        "--startup-timeout-ms",
        "300",
    ];
    let output = within(
        Some(&net.run_ns),
        e2e::run_command_at(&bin_dir().join("supervisor"), Some(&ns), &args),
    )
    .stdin(Stdio::null())
    .output()
    .unwrap();
    let stderr = String::from_utf8_lossy(&output.stderr);
    // No join came: the run ends 1 at the startup timeout.
    assert_eq!(output.status.code(), Some(1), "{stderr}");
    for says in [
        "warning: listening on tcp/10.213.0.1:7447 without TLS",
        "join as one of this run's hosts",
        "standby",
        "tokens",
        "supervisor certs --out certs --hosts plant,far",
        "--listen tls/10.213.0.1:7447 --tls-ca certs/ca.pem",
    ] {
        assert!(stderr.contains(says), "`{says}` missing: {stderr}");
    }
    e2e::assert_nothing_left(&ns);
    let loopback = format!("tcp/127.0.0.1:{}", free_port());
    let ns = Namespace::unique();
    let output = run_output(&[
        "--namespace",
        ns.name(),
        "--n",
        "6",
        "--steps",
        "10",
        "--remote",
        "far:4-6",
        "--listen",
        &loopback,
        "--startup-timeout-ms",
        "300",
    ]);
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(!stderr.contains("without TLS"), "{stderr}");
    e2e::assert_nothing_left(&ns);
}
