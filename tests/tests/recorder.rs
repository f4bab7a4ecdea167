//! The flight recorder end to end, with real processes: `ndap-sim
//! --realtime` and `ndapd` on their own instance. `ndapctl dump` writes a
//! dump; killing the simulator (stale state → FAULT) writes one by itself;
//! `ndap replay` reproduces every command of both bit for bit, and reports a
//! mismatch (nonzero exit) on a dump with one corrupted command. With a
//! ring shorter than the run, the dumps start mid-run and replay from
//! their first controller checkpoint. The processes run on the shared
//! [`Rig`] (`common/rig.rs`).

mod common;

use common::rig::Rig;
use common::{NDAP, Proc, WAIT};
use ndap_config::Config;
use ndap_rt::recorder::{self, flags};
use ndap_rt::wire;
use std::path::{Path, PathBuf};
use std::time::Duration;

/// Runs `ndap replay PATH`; returns its exit code and stdout + stderr.
fn replay(path: &Path) -> (i32, String) {
    let p = path.display().to_string();
    let mut proc = Proc::spawn(NDAP, &["replay", &p]);
    let status = proc.expect_exit(Duration::from_secs(120));
    let text = format!("{}{}", proc.stdout(), proc.stderr());
    (status.code().unwrap_or(-1), text)
}

/// `VmRSS` of a running process, KiB.
fn rss_kib(pid: u32) -> u64 {
    common::rss_kib(pid).expect("a VmRSS line in /proc/PID/status")
}

fn status(instance: &str) -> serde_json::Value {
    common::ndapctl_status(instance).expect("ndapd answers `ndapctl status`")
}

/// The shared [`Rig`] (shipped profile) with ndap-sim and ndapd running,
/// the daemon recording `seconds` of cycles into `dumps/` and running
/// NDAP, IDLE. The rig's tolerant stale window (1 s at 1 kHz) keeps a
/// scheduling hiccup on the loaded test machine from faulting the daemon
/// before the test kills the simulator.
fn start(seconds: f64) -> Rig {
    common::bin_path(NDAP);
    let mut rig = Rig::new(Config::shipped_default().robot.profile, |c| {
        c.recorder.seconds = seconds;
        c.planner.method = ndap_config::PlannerMethod::Ndap;
    });
    rig.start_sim();
    rig.start_daemon_idle();
    rig
}

impl Rig {
    /// A GOTO to its end, then RUN until the planner has planned `chunks`.
    fn goto_then_run(&self, chunks: u64) {
        let instance = &self.instance;
        let out = common::ndapctl(instance, &["goto", "200", "230"]);
        assert_eq!(out.code, 0, "{}", out.text());
        common::wait_until(WAIT, "the goto to finish", || {
            (status(instance)["state"] == "HOLD").then_some(())
        });
        let out = common::ndapctl(instance, &["start", "push-t"]);
        assert_eq!(out.code, 0, "{}", out.text());
        common::wait_until(Duration::from_secs(60), "chunks planned in RUN", || {
            let s = status(instance);
            assert_eq!(s["state"], "RUN", "{s}");
            s["planner_latency"]["count"]
                .as_u64()
                .is_some_and(|n| n >= chunks)
                .then_some(())
        });
    }

    /// `ndapctl dump`: the path, and the line it printed.
    fn dump(&self) -> (PathBuf, String) {
        let out = common::ndapctl(&self.instance, &["dump"]);
        assert_eq!(out.code, 0, "{}", out.text());
        let line = out.stdout.trim().to_string();
        let shown = line
            .strip_prefix("dumped: ")
            .and_then(|l| l.split(" (").next())
            .unwrap_or_else(|| panic!("no path in {line:?}"));
        // A long path is shown as its name in the dump directory.
        let path = match shown.strip_suffix(" in recorder.dump_dir") {
            Some(name) => self.dump_dir.join(name),
            None => PathBuf::from(shown),
        };
        (path, line)
    }

    /// Kills the simulator and waits for the daemon's FAULT dump. The
    /// daemon's memory does not grow by it: its first FAULT once stepped
    /// ndapd's RSS up by 2048 KiB for good (a dump thread spawned per
    /// FAULT, whose stack `mlockall` faulted in), which a soak measures.
    fn fault_dump(&mut self) -> PathBuf {
        let before = rss_kib(self.daemon().pid());
        self.sim().signal(libc::SIGKILL);
        self.sim().expect_exit(WAIT);
        let fault = common::wait_until(WAIT, "a FAULT dump", || self.dumps("-fault.ndaprec").pop());
        let s = status(&self.instance);
        assert_eq!(s["state"], "FAULT", "{s}");
        // The dump's log line follows the file's rename.
        std::thread::sleep(Duration::from_millis(200));
        let after = rss_kib(self.daemon().pid());
        println!("ndapd RSS around its first FAULT dump: {before} -> {after} KiB");
        assert!(
            after <= before + 512,
            "ndapd's RSS grew from {before} to {after} KiB with its first FAULT dump"
        );
        fault
    }
}

#[test]
fn a_ring_shorter_than_the_run_gives_dumps_that_replay_from_a_checkpoint() {
    // One second of cycles; the daemon runs for several.
    let mut rig = start(1.0);
    rig.goto_then_run(15);
    let (manual, line) = rig.dump();
    assert!(line.contains("replayable from cycle"), "{line}");
    let fault = rig.fault_dump();
    for (name, path) in [("manual", &manual), ("fault", &fault)] {
        let dump = recorder::read_dump(path).unwrap();
        let first = dump.first_cycle().unwrap();
        assert!(first > 0, "{name}: the run outlasted the 1 s ring");
        assert!(!dump.checkpoints.is_empty(), "{name}: no checkpoint");
        let (code, text) = replay(path);
        assert_eq!(code, 0, "ndap replay of the {name} dump:\n{text}");
        assert!(
            text.contains(&format!(
                "starting from the checkpoint at cycle {}",
                dump.checkpoints[0].cycle
            )) && text.contains("identical bit for bit"),
            "{text}"
        );
        println!("{name} dump (1 s ring): {text}");
    }
    // The FAULT dump holds the RUN that was interrupted: chunks, then the
    // braking and the FAULT, all replayed from a checkpoint taken in RUN
    // or after it.
    let dump = recorder::read_dump(&fault).unwrap();
    assert_eq!(
        dump.records.last().unwrap().supervisor_state,
        ndap_rt::supervisor::SupervisorState::Fault.code()
    );
    rig.daemon().terminate(Proc::GRACE);
}

#[test]
fn an_arm_that_stops_by_itself_gets_a_dump_without_a_fault() {
    let mut rig = start(10.0);
    let instance = rig.instance.clone();
    let out = common::ndapctl(&instance, &["goto", "200", "230"]);
    assert_eq!(out.code, 0, "{}", out.text());
    common::wait_until(WAIT, "the goto to finish", || {
        (status(&instance)["state"] == "HOLD").then_some(())
    });
    // ndapd held off the CPU for 60 ms: the arm misses more than its 20
    // commands and stops; the daemon, back, sees fresh states (fewer than
    // safety.stale_cycles missed) and stays in HOLD.
    let pid = rig.daemon().pid() as libc::pid_t;
    // SAFETY: plain signals to our own child.
    unsafe { libc::kill(pid, libc::SIGSTOP) };
    std::thread::sleep(Duration::from_millis(60));
    unsafe { libc::kill(pid, libc::SIGCONT) };
    let dump = common::wait_until(WAIT, "a robot-stop dump", || {
        rig.dumps("-robot-stop.ndaprec").pop()
    });
    let s = status(&instance);
    assert_eq!(
        s["state"], "HOLD",
        "no FAULT for a communication stop in HOLD: {s}"
    );
    assert_ne!(s["robot_fault"], "none", "{s}");
    assert!(rig.dumps("-fault.ndaprec").is_empty());
    let d = recorder::read_dump(&dump).unwrap();
    assert_eq!(d.header.reason, recorder::reason::ROBOT_STOP);
    let (code, text) = replay(&dump);
    assert_eq!(code, 0, "ndap replay of the robot-stop dump:\n{text}");
    assert!(text.contains("robot-stop dump"), "{text}");
    println!("robot-stop dump: {text}");
    rig.daemon().terminate(Proc::GRACE);
}

#[test]
fn ndapctl_dump_and_a_fault_write_dumps_that_replay_bit_for_bit() {
    // The ring covers the whole test run from the daemon's first cycle:
    // the dumps replay from a controller built from the config.
    let mut rig = start(60.0);

    // A move, so the dump holds a request and real motion; then RUN, so
    // it holds the planner thread's chunks too.
    rig.goto_then_run(10);

    // 1. `ndapctl dump`.
    let (manual, line) = rig.dump();
    assert!(line.contains("replayable)"), "{line}");
    let dump = recorder::read_dump(&manual).unwrap();
    assert_eq!(dump.first_cycle(), Some(0));
    assert!(
        dump.records
            .iter()
            .any(|r| r.n_requests == 1 && r.requests[0].op == wire::control_op::GOTO),
        "the goto request is in the dump"
    );
    let chunks = dump
        .records
        .iter()
        .filter(|r| r.has(flags::CHUNK_OFFERED) && r.chunk_result == recorder::outcome::OK)
        .count();
    assert!(chunks >= 5, "{chunks} chunks taken in the dump");
    let (code, text) = replay(&manual);
    assert_eq!(code, 0, "ndap replay of the manual dump:\n{text}");
    assert!(text.contains("identical bit for bit"), "{text}");
    println!("manual dump: {text}");

    // 2. A FAULT: the simulator dies, the state goes stale.
    let fault = rig.fault_dump();
    let dump = recorder::read_dump(&fault).unwrap();
    let last = dump.records.last().unwrap();
    assert_eq!(
        last.supervisor_state,
        ndap_rt::supervisor::SupervisorState::Fault.code(),
        "the FAULT dump ends in FAULT"
    );
    let (code, text) = replay(&fault);
    assert_eq!(code, 0, "ndap replay of the FAULT dump:\n{text}");
    assert!(text.contains("identical bit for bit"), "{text}");
    println!("fault dump: {text}");

    // 3. One corrupted command bit: replay must fail and name the cycle.
    let mut bytes = std::fs::read(&fault).unwrap();
    let header = recorder::HEADER_FIXED_BYTES + dump.header.config_toml.len();
    let k = dump
        .records
        .iter()
        .rposition(|r| r.has(flags::COMMAND))
        .unwrap();
    // command.q[0] is at byte 744 of a record (docs/flight-recorder.md).
    let at = header + k * recorder::RECORD_BYTES + 744;
    bytes[at] ^= 1;
    let bad = rig.dir.path().join("corrupted.ndaprec");
    std::fs::write(&bad, &bytes).unwrap();
    let (code, text) = replay(&bad);
    assert_ne!(code, 0, "a corrupted dump replayed clean:\n{text}");
    assert!(
        text.contains(&format!("MISMATCH at cycle {k}: command.q[0]")),
        "{text}"
    );

    // 4. A truncated file: a clear error naming the file.
    let cut = rig.dir.path().join("truncated.ndaprec");
    std::fs::write(&cut, &bytes[..bytes.len() - 10]).unwrap();
    let (code, text) = replay(&cut);
    assert_ne!(code, 0);
    assert!(
        text.contains("truncated.ndaprec") && text.contains("truncated"),
        "{text}"
    );

    rig.daemon().terminate(Proc::GRACE);
}
