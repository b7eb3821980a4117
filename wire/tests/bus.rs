//! The wire contract end to end inside one process, and the namespace cleanup after a clean
//! exit and after a crash.

use std::time::{Duration, Instant};

use iceoryx2::prelude::{CallbackProgression, ipc};
use iceoryx2::service::Service as _;
use iceoryx2::service::static_config::messaging_pattern::MessagingPattern;
use wire::names::{COMMAND_READY, STATE, STATE_READY};
use wire::{Bus, Command, Limits, Namespace, StateHeader, Wait, WaitPolicy};

/// Cleans the namespace also when a test fails half-way (declare it before the ports).
struct CleanOnDrop(Namespace);

impl Drop for CleanOnDrop {
    fn drop(&mut self) {
        self.0.cleanup().ok();
    }
}

#[test]
fn state_and_commands_go_through_and_nothing_is_left() {
    let ns = Namespace::unique();
    let _clean = CleanOnDrop(ns.clone());
    let n = 4;
    {
        let bus = Bus::open(&ns, "test", Limits::for_n(n)).unwrap();
        let services = bus.create_all().unwrap();
        let publisher = bus.state_publisher(&services.state).unwrap();
        let subscriber = bus.state_subscriber(&services.state).unwrap();
        let bell = bus.doorbell(&services.state_ready).unwrap();
        let waiter = bus
            .waiter(&services.state_ready, WaitPolicy::with_poll_us(50))
            .unwrap();

        let mut sample = publisher.loan_slice_uninit(2 * n).unwrap();
        *sample.user_header_mut() = StateHeader {
            tick: 7,
            t: 0.35,
            n: n as u32,
            ..StateHeader::default()
        };
        let sample = sample.write_from_fn(|i| i as f64 * 0.5);
        sample.send().unwrap();
        bell.ring().unwrap();

        let got = waiter
            .wait(Some(Instant::now() + Duration::from_secs(5)), || {
                subscriber
                    .receive()
                    .map_err(|e| wire::ReceiveError::new("state", e))
                    .map(|s| s.map(|s| (s.user_header().tick, s.payload().to_vec())))
            })
            .unwrap();
        let Wait::Ready((tick, payload)) = got else {
            panic!("no state: {got:?}")
        };
        assert_eq!(tick, 7);
        assert_eq!(payload, vec![0.0, 0.5, 1.0, 1.5, 2.0, 2.5, 3.0, 3.5]);

        // Nothing more: the wait times out after a last check.
        let none = waiter
            .wait(Some(Instant::now() + Duration::from_millis(20)), || {
                subscriber
                    .receive()
                    .map_err(|e| wire::ReceiveError::new("state", e))
                    .map(|s| s.map(|_| ()))
            })
            .unwrap();
        assert_eq!(none, Wait::TimedOut);

        // Agent 4's board: one writer, read by copy; the newest message only.
        let writer = bus
            .command_writer(&bus.command_board(3, 0).unwrap())
            .unwrap();
        let reader = bus
            .command_reader(&bus.command_board(3, 0).unwrap())
            .unwrap();
        assert_eq!(reader.read().seq, 0, "never written");
        let c = Command {
            tick: 7,
            u: [1.0, -2.0],
            agent: 3,
            seq: 1,
            ..Command::default()
        };
        writer.write(Command { seq: 1, ..c });
        writer.write(Command { seq: 2, ..c });
        assert_eq!(reader.read(), Command { seq: 2, ..c });
        assert!(matches!(
            bus.command_writer(&bus.command_board(3, 0).unwrap()),
            Err(wire::boards::BoardWriterError::Taken(_))
        ));
        assert!(!ns.leftovers().is_empty());
    }
    let report = ns.cleanup().unwrap();
    assert!(report.files_removed >= 1, "{report:?}");
    assert_eq!(ns.leftovers(), Vec::<std::path::PathBuf>::new());
}

const CRASH_ENV: &str = "WIRE_TEST_CRASH_NAMESPACE";

/// Run as a child process by `cleanup_removes_what_a_crashed_run_left`: opens everything, then
/// aborts without cleaning up.
#[test]
fn crashing_child() {
    let Ok(name) = std::env::var(CRASH_ENV) else {
        return;
    };
    let ns = Namespace::new(&name).unwrap();
    let bus = Bus::open(&ns, "crasher", Limits::for_n(3)).unwrap();
    let services = bus.create_all().unwrap();
    let _p = bus.state_publisher(&services.state).unwrap();
    let _s = bus.state_subscriber(&services.state).unwrap();
    let _c = bus
        .command_writer(&bus.command_board(0, 0).unwrap())
        .unwrap();
    let _w = bus
        .waiter(&services.command_ready, WaitPolicy::default())
        .unwrap();
    std::process::abort();
}

#[test]
fn cleanup_removes_what_a_crashed_run_left() {
    let ns = Namespace::unique();
    let _clean = CleanOnDrop(ns.clone());
    let status = std::process::Command::new(std::env::current_exe().unwrap())
        .args([
            "--exact",
            "crashing_child",
            "--nocapture",
            "--test-threads=1",
        ])
        .env(CRASH_ENV, ns.name())
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .status()
        .unwrap();
    assert!(!status.success(), "the child should have aborted");
    assert!(!ns.leftovers().is_empty(), "the crash should leave files");
    {
        // The dead writer's slot is taken until its node is cleaned; then it is free.
        let bus = Bus::open(&ns, "heir", Limits::for_n(3)).unwrap();
        let (_, removed) = ns.clean_dead_nodes().unwrap();
        assert!(removed >= 1, "the crashed node is removed");
        let board = bus.command_board(0, 0).unwrap();
        bus.command_writer(&board).unwrap();
    }
    ns.cleanup().unwrap();
    assert_eq!(ns.leftovers(), Vec::<std::path::PathBuf>::new());
}

#[test]
fn cleanup_refuses_a_namespace_in_use() {
    let ns = Namespace::unique();
    let _clean = CleanOnDrop(ns.clone());
    let bus = Bus::open(&ns, "alive", Limits::for_n(3)).unwrap();
    assert!(matches!(
        ns.cleanup(),
        Err(wire::CleanupError::StillInUse { alive: 1, .. })
    ));
    drop(bus);
    ns.cleanup().unwrap();
    assert_eq!(ns.leftovers(), Vec::<std::path::PathBuf>::new());
}

/// The services of `ns` that iceoryx2 lists: name, and whether it is an event service.
fn listed_services(ns: &Namespace) -> Vec<(String, bool)> {
    let mut found = Vec::new();
    ipc::Service::list(&ns.config(), |service| {
        let details = &service.static_details;
        let event = matches!(details.messaging_pattern(), MessagingPattern::Event(_));
        found.push((details.name().to_string(), event));
        CallbackProgression::Continue
    })
    .unwrap();
    found
}

#[test]
fn the_doorbells_are_files_not_iceoryx2_services() {
    let ns = Namespace::unique();
    let _clean = CleanOnDrop(ns.clone());
    {
        let bus = Bus::open(&ns, "test", Limits::for_n(3)).unwrap();
        let services = bus.create_all().unwrap();
        // Both ends of both doorbells, opened as the plant, the agents and the supervisor do.
        let state_bell = bus.doorbell(&bus.state_ready_service().unwrap()).unwrap();
        let _state_waiter = bus
            .waiter(&services.state_ready, WaitPolicy::default())
            .unwrap();
        let command_bell = bus.doorbell(&services.command_ready).unwrap();
        let _command_waiter = bus
            .waiter(&bus.command_ready_service().unwrap(), WaitPolicy::default())
            .unwrap();
        state_bell.ring().unwrap();
        command_bell.ring_as(2).unwrap();

        let listed = listed_services(&ns);
        assert!(
            listed.iter().any(|(name, _)| name == STATE),
            "the run's services are listed: {listed:?}"
        );
        for (name, event) in &listed {
            assert!(!event, "{name} is an event service");
            assert!(
                name != STATE_READY.as_str() && name != COMMAND_READY.as_str(),
                "{name} is an iceoryx2 service"
            );
        }
        let leftovers = ns.leftovers();
        for doorbell in [STATE_READY, COMMAND_READY] {
            let file = wire::wake::doorbell_path(&ns, doorbell.as_str());
            assert!(leftovers.contains(&file), "{file:?} in {leftovers:?}");
        }
    }
    ns.cleanup().unwrap();
    assert_eq!(ns.leftovers(), Vec::<std::path::PathBuf>::new());
}
