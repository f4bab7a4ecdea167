//! Shared helpers for the end-to-end tests: build and start the workspace's
//! binaries as real processes, talk to them over iceoryx2 through the
//! canonical `ndap_rt::ipc` openers, and wait for things with a bound.
//!
//! Rules every helper keeps, so a broken process fails a test instead of
//! hanging it:
//! - every wait has a timeout and reports what it saw when it runs out;
//! - every child is killed when its [`Proc`] guard drops (SIGTERM, then
//!   SIGKILL after a grace period), and also if the test process dies
//!   (`PR_SET_PDEATHSIG`), so no simulator or daemon outlives its test:
//!   the guard is the one the `ndap` tool uses for its own children
//!   (`tools/src/child_process.rs`), with the output captured on top;
//! - every test uses its own iceoryx2 instance ([`unique_instance`]), so
//!   tests run in parallel without seeing each other's services.
//!
//! [`rig::Rig`] is the simulator-and-daemon rig the daemon, fault-matrix
//! and flight-recorder tests share.
//!
//! Binaries are built once per test process with the same `cargo` that runs
//! the tests (`cargo build --release -p PKG --bin NAME`), and their paths
//! are taken from cargo's JSON output, so `CARGO_TARGET_DIR` and any other
//! cargo configuration are honoured.

// Each test crate (tests/tests/*.rs) includes this module and uses a subset.
#![allow(dead_code)]

pub mod python;
pub mod rig;

use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;
use ndap_rt::ipc::{self, Ipc};
use ndap_rt::rpc::{self, Rpc};
use ndap_rt::wire::{
    self, ControlRequest, ControlResponse, JointCommand, RobotState, SimRequest, SimResponse,
    sim_op,
};
use ndap_tools::child_process::{self, ChildSetup, Proc as ChildGuard};
use std::collections::HashMap;
use std::ffi::OsStr;
use std::io::Read;
use std::os::unix::process::ExitStatusExt;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::sync::atomic::{AtomicBool, AtomicU32, Ordering};
use std::sync::{Arc, Mutex, OnceLock};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

/// Default bound for waits that should take milliseconds when things work.
pub const WAIT: Duration = Duration::from_secs(30);

/// Bound for building a binary (a cold release build of the workspace).
pub const BUILD_TIMEOUT: Duration = Duration::from_secs(40 * 60);

// ------------------------------------------------------------------ paths

/// The workspace root (the parent of this crate's directory).
pub fn workspace_root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .expect("tests/ lives inside the workspace")
        .to_path_buf()
}

/// A file of the workspace by its path from the root, e.g. `config/gantry2.toml`.
pub fn workspace_file(relative: &str) -> PathBuf {
    workspace_root().join(relative)
}

/// `test-<pid>-<n>`: an iceoryx2 instance name no other test (or test run) uses.
pub fn unique_instance() -> String {
    static NEXT: AtomicU32 = AtomicU32::new(0);
    format!(
        "test-{}-{}",
        std::process::id(),
        NEXT.fetch_add(1, Ordering::Relaxed)
    )
}

/// A scratch directory, removed on drop.
pub struct TempDir(PathBuf);

impl TempDir {
    pub fn new() -> Self {
        let dir = std::env::temp_dir().join(format!("ndap-e2e-{}", unique_instance()));
        std::fs::create_dir_all(&dir).expect("create a scratch directory");
        Self(dir)
    }

    pub fn path(&self) -> &Path {
        &self.0
    }

    /// Writes `text` to `name` inside the directory and returns its path.
    pub fn write(&self, name: &str, text: &str) -> PathBuf {
        let path = self.0.join(name);
        std::fs::write(&path, text).expect("write a scratch file");
        path
    }
}

impl Default for TempDir {
    fn default() -> Self {
        Self::new()
    }
}

impl Drop for TempDir {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

// --------------------------------------------------------------- binaries

/// A binary target of the workspace: the package that owns it and its name.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct Bin {
    pub package: &'static str,
    pub name: &'static str,
}

pub const NDAP_SIM: Bin = Bin {
    package: "ndap-sim",
    name: "ndap-sim",
};
pub const NDAPD: Bin = Bin {
    package: "ndap-daemon",
    name: "ndapd",
};
pub const NDAPCTL: Bin = Bin {
    package: "ndap-daemon",
    name: "ndapctl",
};
pub const NDAP: Bin = Bin {
    package: "ndap-tools",
    name: "ndap",
};

/// The path of `bin`'s release executable, built first (once per test
/// process; concurrent callers wait for the one build). Panics with cargo's
/// diagnostics if the build fails.
pub fn bin_path(bin: Bin) -> PathBuf {
    static BUILT: OnceLock<Mutex<HashMap<Bin, PathBuf>>> = OnceLock::new();
    let mut built = BUILT
        .get_or_init(Default::default)
        .lock()
        .unwrap_or_else(|poisoned| poisoned.into_inner());
    if let Some(path) = built.get(&bin) {
        return path.clone();
    }
    let path = build(bin);
    built.insert(bin, path.clone());
    path
}

fn build(bin: Bin) -> PathBuf {
    let cargo = std::env::var_os("CARGO").unwrap_or_else(|| env!("CARGO").into());
    let mut child = Command::new(cargo)
        .args([
            "build",
            "--release",
            "--message-format=json-render-diagnostics",
        ])
        // The whole workspace's features, as `cargo test --workspace` and
        // `cargo build --workspace` resolve them: building one package alone
        // (ndapd without the offline tools) resolves some shared dependencies
        // with other features, and the two builds would keep rebuilding
        // candle and ndap-rt over each other in one target directory.
        .args(["--workspace", "--bin", bin.name])
        .current_dir(workspace_root())
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("run cargo to build the binaries under test");
    let stdout = collect(child.stdout.take());
    let stderr = collect(child.stderr.take());
    let status = wait_child(&mut child, BUILD_TIMEOUT);
    let (stdout, stderr) = (stdout.join(), stderr.join());
    let Some(status) = status else {
        panic!(
            "building {} did not finish within {BUILD_TIMEOUT:?}\n{stderr}",
            bin.name
        );
    };
    assert!(
        status.success(),
        "cargo build --workspace --bin {} (package {}) failed ({status}):\n{stderr}",
        bin.name,
        bin.package
    );
    stdout
        .lines()
        .filter_map(|line| serde_json::from_str::<serde_json::Value>(line).ok())
        .filter(|m| m["reason"] == "compiler-artifact" && m["target"]["name"] == bin.name)
        .filter(|m| {
            m["target"]["kind"]
                .as_array()
                .is_some_and(|k| k.iter().any(|k| k == "bin"))
        })
        .find_map(|m| m["executable"].as_str().map(PathBuf::from))
        .unwrap_or_else(|| panic!("cargo built {} but reported no executable", bin.name))
}

/// Text read from a child's pipe on a background thread.
struct Collector {
    text: Arc<Mutex<String>>,
    /// Set when the pipe reached end of file.
    done: Arc<AtomicBool>,
    thread: Option<JoinHandle<()>>,
}

impl Collector {
    fn snapshot(&self) -> String {
        self.text.lock().map(|t| t.clone()).unwrap_or_default()
    }

    /// Waits (bounded: a grandchild may hold the pipe open) until the pipe
    /// is drained, then returns the text. For a child that has exited.
    fn settled(&self) -> String {
        let deadline = Instant::now() + Duration::from_secs(5);
        while !self.done.load(Ordering::Acquire) && Instant::now() < deadline {
            std::thread::sleep(Duration::from_millis(1));
        }
        self.snapshot()
    }

    /// Waits for the pipe to close (the child exited) and returns the text.
    fn join(mut self) -> String {
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
        self.snapshot()
    }
}

fn collect(pipe: Option<impl Read + Send + 'static>) -> Collector {
    let text = Arc::new(Mutex::new(String::new()));
    let done = Arc::new(AtomicBool::new(pipe.is_none()));
    let thread = pipe.map(|mut pipe| {
        let text = Arc::clone(&text);
        let done = Arc::clone(&done);
        std::thread::spawn(move || {
            let mut buf = [0u8; 4096];
            while let Ok(n) = pipe.read(&mut buf) {
                if n == 0 {
                    break;
                }
                if let Ok(mut t) = text.lock() {
                    t.push_str(&String::from_utf8_lossy(&buf[..n]));
                }
            }
            done.store(true, Ordering::Release);
        })
    });
    Collector { text, done, thread }
}

/// Polls `child` until it exits or `timeout` passes (None: still running).
fn wait_child(child: &mut Child, timeout: Duration) -> Option<ExitStatus> {
    let deadline = Instant::now() + timeout;
    loop {
        match child.try_wait() {
            Ok(Some(status)) => return Some(status),
            Ok(None) if Instant::now() < deadline => std::thread::sleep(Duration::from_millis(5)),
            Ok(None) => return None,
            Err(e) => panic!("cannot wait for child {}: {e}", child.id()),
        }
    }
}

// -------------------------------------------------------------- processes

/// A running workspace binary with its output captured: the tools' own
/// child guard ([`ChildGuard`]: pdeathsig, own process group, SIGTERM then
/// SIGKILL on drop) plus the test-side needs, captured stdout and stderr
/// and panics that carry them.
pub struct Proc {
    inner: ChildGuard,
    /// The exit status once seen, so `&self` readers know the pipes are
    /// complete.
    status: Option<ExitStatus>,
    stdout: Collector,
    stderr: Collector,
}

impl Proc {
    /// How long a process gets to exit after SIGTERM before SIGKILL (what
    /// the tools give their children, and what dropping a guard waits).
    pub const GRACE: Duration = child_process::STOP_TIMEOUT;

    /// Builds (once) and starts `bin` with `args`; stdout and stderr are
    /// captured (see [`Proc::stderr`]).
    pub fn spawn<S: AsRef<OsStr>>(bin: Bin, args: &[S]) -> Proc {
        Proc::spawn_env(bin, args, &[])
    }

    pub fn pid(&self) -> u32 {
        self.inner.pid()
    }

    /// The command line, for messages.
    pub fn name(&self) -> &str {
        &self.inner.name
    }

    /// Everything the process wrote to stderr so far (all of it, once the
    /// process is known to have exited).
    pub fn stderr(&self) -> String {
        match self.status {
            Some(_) => self.stderr.settled(),
            None => self.stderr.snapshot(),
        }
    }

    /// Everything the process wrote to stdout so far (all of it, once the
    /// process is known to have exited).
    pub fn stdout(&self) -> String {
        match self.status {
            Some(_) => self.stdout.settled(),
            None => self.stdout.snapshot(),
        }
    }

    /// The exit status, if the process has exited.
    pub fn try_status(&mut self) -> Option<ExitStatus> {
        if self.status.is_none() {
            self.status = self.inner.exited();
        }
        self.status
    }

    pub fn is_running(&mut self) -> bool {
        self.try_status().is_none()
    }

    /// Waits up to `timeout` for the process to exit by itself.
    pub fn wait_exit(&mut self, timeout: Duration) -> Option<ExitStatus> {
        if self.status.is_none() {
            self.status = self.inner.wait_for_exit(timeout);
        }
        self.status
    }

    /// Waits for the exit and panics (with stderr) if it takes longer than `timeout`.
    pub fn expect_exit(&mut self, timeout: Duration) -> ExitStatus {
        match self.wait_exit(timeout) {
            Some(status) => status,
            None => panic!(
                "`{}` still runs after {timeout:?}\nstderr:\n{}",
                self.name(),
                self.stderr()
            ),
        }
    }

    /// Sends `signal` (e.g. `libc::SIGTERM`) unless the process has exited.
    pub fn signal(&mut self, signal: libc::c_int) {
        self.inner.signal(signal);
    }

    /// SIGTERM, then SIGKILL after `grace`; returns the exit status.
    pub fn terminate(&mut self, grace: Duration) -> ExitStatus {
        let stopped = self.inner.stop_within(libc::SIGTERM, grace);
        // A killed child has been reaped, so `exited` reports the signal.
        self.status = stopped.status().or_else(|| self.inner.exited());
        self.status
            .unwrap_or_else(|| panic!("`{}` survives SIGKILL", self.name()))
    }

    /// Panics with the process's stderr attached if `ok` is false.
    pub fn check(&self, ok: bool, what: &str) {
        assert!(ok, "{what}\n`{}` stderr:\n{}", self.name(), self.stderr());
    }
}

/// Describes how a process ended ("exit code 2", "signal 9").
pub fn describe(status: ExitStatus) -> String {
    match (status.code(), status.signal()) {
        (Some(code), _) => format!("exit code {code}"),
        (None, Some(sig)) => format!("signal {sig}"),
        _ => format!("{status}"),
    }
}

/// Strips ANSI colour escapes from a log (tracing colours its output).
pub fn plain(log: &str) -> String {
    let mut out = String::with_capacity(log.len());
    let mut chars = log.chars();
    while let Some(c) = chars.next() {
        if c == '\u{1b}' {
            for c in chars.by_ref() {
                if c.is_ascii_alphabetic() {
                    break;
                }
            }
        } else {
            out.push(c);
        }
    }
    out
}

/// `VmRSS` of a process, KiB (None once it is gone).
pub fn rss_kib(pid: u32) -> Option<u64> {
    ndap_rt::heap::rss_kib(pid)
}

// ------------------------------------------------- status JSON, positions

/// A status field that must be a non-negative integer.
pub fn u64_field(s: &serde_json::Value, key: &str) -> u64 {
    s[key]
        .as_u64()
        .unwrap_or_else(|| panic!("status field {key} is not a non-negative integer: {s}"))
}

/// A status field that must be a number.
pub fn f64_field(s: &serde_json::Value, key: &str) -> f64 {
    s[key]
        .as_f64()
        .unwrap_or_else(|| panic!("status field {key} is not a number: {s}"))
}

/// An `[x, y]` of `ndapctl status --json` (mm).
pub fn xy(v: &serde_json::Value) -> [f64; 2] {
    let c = |i: usize| {
        v[i].as_f64()
            .unwrap_or_else(|| panic!("expected [x, y] in mm, got {v}"))
    };
    [c(0), c(1)]
}

pub fn distance_mm(a: [f64; 2], b: [f64; 2]) -> f64 {
    (a[0] - b[0]).hypot(a[1] - b[1])
}

/// A RobotState's pusher position, mm.
pub fn ee_mm(s: &RobotState) -> [f64; 2] {
    [s.ee_xy[0] * 1e3, s.ee_xy[1] * 1e3]
}

// ---------------------------------------------------------------- waiting

/// Calls `f` until it returns `Some`, at most until `timeout`; `what` names
/// the condition in the panic message.
pub fn wait_until<T>(timeout: Duration, what: &str, mut f: impl FnMut() -> Option<T>) -> T {
    let deadline = Instant::now() + timeout;
    loop {
        if let Some(v) = f() {
            return v;
        }
        assert!(
            Instant::now() < deadline,
            "timed out after {timeout:?} waiting for {what}"
        );
        std::thread::sleep(Duration::from_millis(1));
    }
}

// ----------------------------------------------------------------- iceoryx2

/// Whether the service `ndap/<instance>/<leaf>` exists, without opening
/// (and so without creating) it.
pub fn service_exists(instance: &str, leaf: &str, pattern: MessagingPattern) -> bool {
    let name = wire::service::name(instance, leaf);
    let name = ServiceName::new(&name).expect("valid service name");
    Ipc::does_exist(&name, Config::global_config(), pattern)
        .unwrap_or_else(|e| panic!("cannot query iceoryx2 for {name}: {e:?}"))
}

/// Every service an ndap simulator creates, with its messaging pattern.
pub const SIM_SERVICES: [(&str, MessagingPattern); 5] = [
    (wire::service::STATE, MessagingPattern::PublishSubscribe),
    (wire::service::COMMAND, MessagingPattern::PublishSubscribe),
    (wire::service::SIM, MessagingPattern::RequestResponse),
    (wire::service::STATE_EVENT, MessagingPattern::Event),
    (wire::service::COMMAND_EVENT, MessagingPattern::Event),
];

/// The services of `instance` that exist right now.
pub fn existing_services(
    instance: &str,
    services: &[(&'static str, MessagingPattern)],
) -> Vec<&'static str> {
    services
        .iter()
        .filter(|(leaf, pattern)| service_exists(instance, leaf, *pattern))
        .map(|(leaf, _)| *leaf)
        .collect()
}

/// A test's iceoryx2 node on one instance; opens ports through the
/// canonical `ndap_rt::ipc` openers, so settings match the processes'.
pub struct Bus {
    pub node: Node<Ipc>,
    pub instance: String,
}

impl Bus {
    pub fn new(instance: &str) -> Bus {
        Bus {
            node: ipc::node("ndap-e2e").expect("create an iceoryx2 node"),
            instance: instance.to_string(),
        }
    }

    /// Subscribes to `ndap/<instance>/state` (and its event, to wait without spinning).
    pub fn states(&self) -> StateReader {
        let service = ipc::state_service(&self.node, &self.instance).expect("state service");
        let event = ipc::state_event_service(&self.node, &self.instance).expect("state event");
        StateReader {
            sub: service
                .subscriber_builder()
                .buffer_size(1)
                .create()
                .expect("state subscriber"),
            event: event.listener_builder().create().expect("state listener"),
        }
    }

    /// The command publisher, as a daemon holds it. The service allows one
    /// publisher, so this fails while a daemon runs on the instance.
    pub fn commands(&self) -> CommandWriter {
        let service = ipc::command_service(&self.node, &self.instance).expect("command service");
        let event = ipc::command_event_service(&self.node, &self.instance).expect("command event");
        CommandWriter {
            publisher: service
                .publisher_builder()
                .create()
                .expect("command publisher (is a daemon running on this instance?)"),
            event: event.notifier_builder().create().expect("command notifier"),
        }
    }

    /// A client of the simulator's `ndap/<instance>/sim` service.
    pub fn sim(&self) -> SimClient {
        SimClient {
            inner: rpc::SimClient::open(&self.node, &self.instance).expect("sim client"),
        }
    }

    /// A client of the simulator `sim` just started, once it answers a
    /// QUERY (bounded by [`WAIT`]); panics with its stderr otherwise.
    pub fn sim_answering(&self, sim: &Proc) -> SimClient {
        let mut client = self.sim();
        if let Err(e) = client.inner.call(SimRequest::new(sim_op::QUERY), WAIT) {
            panic!("the simulator does not answer: {e}\n{}", sim.stderr());
        }
        client
    }

    /// A client of the daemon's `ndap/<instance>/control` service.
    pub fn control(&self) -> Rpc<ControlRequest, ControlResponse> {
        rpc::control(&self.node, &self.instance).expect("control client")
    }
}

/// The newest RobotState on an instance.
pub struct StateReader {
    sub: Subscriber<Ipc, RobotState, ()>,
    event: Listener<Ipc>,
}

impl StateReader {
    /// The newest state received since the last call, if any.
    pub fn try_next(&self) -> Option<RobotState> {
        let mut newest = None;
        while let Ok(Some(sample)) = self.sub.receive() {
            newest = Some(*sample.payload());
        }
        newest
    }

    /// The next state to arrive within `timeout`.
    pub fn next(&self, timeout: Duration) -> Option<RobotState> {
        let deadline = Instant::now() + timeout;
        loop {
            if let Some(s) = self.try_next() {
                return Some(s);
            }
            let left = deadline.saturating_duration_since(Instant::now());
            if left.is_zero() {
                return None;
            }
            let _ = self
                .event
                .timed_wait(|_| {}, left.min(Duration::from_millis(5)));
        }
    }

    /// The first state, within `timeout`, for which `accept` is true; panics
    /// with the last state seen otherwise.
    pub fn wait_for(
        &self,
        timeout: Duration,
        what: &str,
        mut accept: impl FnMut(&RobotState) -> bool,
    ) -> RobotState {
        let deadline = Instant::now() + timeout;
        let mut last = None;
        loop {
            let left = deadline.saturating_duration_since(Instant::now());
            match self.next(left) {
                Some(s) if accept(&s) => return s,
                Some(s) => last = Some(s),
                None => {
                    panic!("timed out after {timeout:?} waiting for {what}; last state: {last:?}")
                }
            }
        }
    }
}

/// Publishes JointCommands and wakes a lockstep simulator after each.
pub struct CommandWriter {
    publisher: Publisher<Ipc, JointCommand, ()>,
    event: Notifier<Ipc>,
}

impl CommandWriter {
    pub fn publish(&self, command: &JointCommand) {
        self.publisher
            .send_copy(*command)
            .expect("publish a command");
        let _ = self.event.notify();
    }
}

/// The simulator's request-response service (`ndap_rt::rpc::SimClient`,
/// as the `ndap` tool uses it), one method per operation; every call waits
/// up to [`WAIT`] and panics unless it is answered with OK.
pub struct SimClient {
    pub inner: rpc::SimClient,
}

impl SimClient {
    /// Sends `request`; panics unless it is answered with OK.
    pub fn call_ok(&mut self, request: SimRequest) -> SimResponse {
        let op = request.op;
        self.inner
            .call_ok(request, WAIT)
            .unwrap_or_else(|e| panic!("sim op {op}: {e}"))
    }

    /// Waits (bounded by [`WAIT`]) until the simulator answers a QUERY.
    pub fn query(&mut self) -> SimResponse {
        self.call_ok(SimRequest::new(sim_op::QUERY))
    }

    /// New episode with the block at `pose` (x m, y m, θ rad) and the pusher at `pusher_xy`.
    pub fn reset_to(&mut self, pose: [f64; 3], pusher_xy: [f64; 2]) -> SimResponse {
        self.inner
            .reset_to(pose, pusher_xy, WAIT)
            .unwrap_or_else(|e| panic!("sim reset to {pose:?}: {e}"))
    }

    /// New episode drawn from the task's reset distribution with `seed`.
    pub fn reset_seeded(&mut self, seed: u64) -> SimResponse {
        self.inner
            .reset_seeded(seed, WAIT)
            .unwrap_or_else(|e| panic!("sim reset with seed {seed}: {e}"))
    }

    pub fn recover(&mut self) -> SimResponse {
        self.inner
            .recover(WAIT)
            .unwrap_or_else(|e| panic!("sim recover: {e}"))
    }

    /// Arms a [`wire::sim_fault`] kind with its count (or µs for DELAY).
    pub fn inject_fault(&mut self, kind: u32, count: u64) -> SimResponse {
        self.inner
            .inject_fault(kind, count, WAIT)
            .unwrap_or_else(|e| panic!("sim fault {kind}: {e}"))
    }
}

/// A derived config file: the shipped `base` TOML text, edited by `edit`,
/// written to `dir/name`. Its weights paths are pinned to the shipped files
/// first (the base's relative paths are relative to `config/`, the copy
/// lives elsewhere); a path `edit` sets is written as given.
pub fn write_config(
    dir: &TempDir,
    name: &str,
    base: &str,
    edit: impl FnOnce(&mut ndap_config::Config),
) -> PathBuf {
    let mut config = ndap_config::Config::from_toml_str(base, name).expect("a shipped config");
    config.base_dir = workspace_file("config");
    config.pin_weights_paths();
    // Flight-recorder dumps (on FAULT) stay in the test's temp dir.
    config.recorder.dump_dir = dir.path().join("dumps").display().to_string();
    edit(&mut config);
    config
        .validate()
        .unwrap_or_else(|p| panic!("test config {name} is invalid: {p:?}"));
    dir.write(name, &config.to_toml_string())
}

// ------------------------------------------------- ndapctl, env, watchers
//
// Added for tests/tests/daemon.rs (and any other test that drives ndapd).

/// What a finished `ndapctl` run printed and how it ended.
#[derive(Debug, Clone)]
pub struct CtlOutput {
    /// The exit code (-1 if killed by a signal).
    pub code: i32,
    pub stdout: String,
    pub stderr: String,
}

impl CtlOutput {
    /// Both streams, for assertion messages.
    pub fn text(&self) -> String {
        format!(
            "exit code {}\nstdout:\n{}\nstderr:\n{}",
            self.code, self.stdout, self.stderr
        )
    }
}

/// Runs `ndapctl --instance INSTANCE ARGS…` to completion (bounded by
/// [`WAIT`]; killed and reported if it hangs).
pub fn ndapctl(instance: &str, args: &[&str]) -> CtlOutput {
    let path = bin_path(NDAPCTL);
    let mut child = Command::new(&path)
        .args(["--instance", instance])
        .args(args)
        .current_dir(workspace_root())
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap_or_else(|e| panic!("cannot start {}: {e}", path.display()));
    let stdout = collect(child.stdout.take());
    let stderr = collect(child.stderr.take());
    let Some(status) = wait_child(&mut child, WAIT) else {
        let _ = child.kill();
        let _ = child.wait();
        panic!(
            "`ndapctl --instance {instance} {}` hung for {WAIT:?}\nstderr:\n{}",
            args.join(" "),
            stderr.snapshot()
        );
    };
    CtlOutput {
        code: status.code().unwrap_or(-1),
        stdout: stdout.join(),
        stderr: stderr.join(),
    }
}

/// `ndapctl status --json`, parsed; `None` while no daemon answers (exit 3:
/// no daemon, 4: timeout). Panics on any other failure.
pub fn ndapctl_status(instance: &str) -> Option<serde_json::Value> {
    let out = ndapctl(instance, &["status", "--json"]);
    match out.code {
        0 => Some(serde_json::from_str(out.stdout.trim()).unwrap_or_else(|e| {
            panic!(
                "`ndapctl status --json` printed no JSON ({e}):\n{}",
                out.text()
            )
        })),
        3 | 4 => None,
        _ => panic!("`ndapctl status --json` failed:\n{}", out.text()),
    }
}

impl Proc {
    /// [`Proc::spawn`] with extra environment variables (e.g. systemd's
    /// `NOTIFY_SOCKET`).
    pub fn spawn_env<S: AsRef<OsStr>>(bin: Bin, args: &[S], env: &[(&str, &str)]) -> Proc {
        Proc::spawn_program(&bin_path(bin), bin.name, args, env)
    }

    /// Starts any program (e.g. `python3`) with the same guards: captured
    /// output, SIGKILL if the test process dies, SIGTERM/SIGKILL on drop.
    /// `label` names it in messages.
    pub fn spawn_program<S: AsRef<OsStr>>(
        path: &Path,
        label: &str,
        args: &[S],
        env: &[(&str, &str)],
    ) -> Proc {
        let mut cmd = Command::new(path);
        cmd.args(args)
            .envs(env.iter().copied())
            .current_dir(workspace_root())
            .stdout(Stdio::piped())
            .stderr(Stdio::piped());
        let shown: Vec<_> = env
            .iter()
            .map(|(k, v)| format!("{k}={v}"))
            .chain(
                args.iter()
                    .map(|a| a.as_ref().to_string_lossy().into_owned()),
            )
            .collect();
        // SIGKILL, not SIGTERM, when the test process dies: nobody is left
        // to wait for a graceful stop.
        let setup = ChildSetup {
            death_signal: libc::SIGKILL,
            ..ChildSetup::default()
        };
        let mut inner = ChildGuard::start(format!("{label} {}", shown.join(" ")), cmd, setup)
            .unwrap_or_else(|e| panic!("{e:#}"));
        let stdout = collect(inner.child.stdout.take());
        let stderr = collect(inner.child.stderr.take());
        Proc {
            inner,
            status: None,
            stdout,
            stderr,
        }
    }
}

/// What a [`StateWatch`] has seen of an instance's RobotState stream.
#[derive(Debug, Clone, Copy, Default)]
pub struct StateLog {
    /// States received (the newest of each poll; the stream keeps one).
    pub received: u64,
    pub first: Option<RobotState>,
    pub last: Option<RobotState>,
    /// The first state with `status::REFLEX_STOP` set.
    pub first_reflex: Option<RobotState>,
    /// The first state with a non-zero `fault_code`.
    pub first_fault: Option<RobotState>,
}

/// A background thread subscribed to `ndap/<instance>/state` that keeps a
/// [`StateLog`]. The arm's stops are latched (until a simulator reset or
/// recover), so the newest-sample stream is enough to see every stop.
pub struct StateWatch {
    log: Arc<Mutex<StateLog>>,
    stop: Arc<AtomicBool>,
    thread: Option<JoinHandle<()>>,
}

impl StateWatch {
    /// Subscribes (on its own thread and node) and returns once subscribed.
    pub fn start(instance: &str) -> StateWatch {
        let log = Arc::new(Mutex::new(StateLog::default()));
        let stop = Arc::new(AtomicBool::new(false));
        let (ready_tx, ready_rx) = std::sync::mpsc::channel();
        let thread = {
            let (log, stop, instance) = (log.clone(), stop.clone(), instance.to_string());
            std::thread::spawn(move || {
                let bus = Bus::new(&instance);
                let reader = bus.states();
                let _ = ready_tx.send(());
                while !stop.load(Ordering::Relaxed) {
                    let Some(s) = reader.next(Duration::from_millis(5)) else {
                        continue;
                    };
                    let mut l = log.lock().unwrap_or_else(|p| p.into_inner());
                    l.received += 1;
                    l.first.get_or_insert(s);
                    l.last = Some(s);
                    if s.has(wire::status::REFLEX_STOP) && l.first_reflex.is_none() {
                        l.first_reflex = Some(s);
                    }
                    if s.fault_code != 0 && l.first_fault.is_none() {
                        l.first_fault = Some(s);
                    }
                }
            })
        };
        ready_rx
            .recv_timeout(WAIT)
            .expect("the state watcher subscribes");
        StateWatch {
            log,
            stop,
            thread: Some(thread),
        }
    }

    pub fn log(&self) -> StateLog {
        *self.log.lock().unwrap_or_else(|p| p.into_inner())
    }

    /// The newest state seen, if any.
    pub fn last(&self) -> Option<RobotState> {
        self.log().last
    }

    /// Waits (bounded) for a state newer than any seen before the call for
    /// which `accept` holds; panics with the newest state seen otherwise.
    pub fn wait_for(
        &self,
        timeout: Duration,
        what: &str,
        mut accept: impl FnMut(&RobotState) -> bool,
    ) -> RobotState {
        let after = self.log().received;
        let deadline = Instant::now() + timeout;
        loop {
            let l = self.log();
            if let Some(s) = l.last.filter(|s| l.received > after && accept(s)) {
                return s;
            }
            assert!(
                Instant::now() < deadline,
                "timed out after {timeout:?} waiting for {what}; newest state: {:?}",
                l.last
            );
            std::thread::sleep(Duration::from_millis(1));
        }
    }
}

impl Drop for StateWatch {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

/// What a [`CommandWatch`] has seen of an instance's JointCommand stream.
#[derive(Debug, Clone, Copy, Default)]
pub struct CommandLog {
    /// Command samples received (the newest of each poll).
    pub received: u64,
    pub last: Option<JointCommand>,
    /// When the newest sample was taken off the stream.
    pub last_at: Option<Instant>,
    /// Samples with `mode::BRAKING` set.
    pub braking: u64,
}

/// A background thread on its own iceoryx2 node, subscribed to
/// `ndap/<instance>/command` (as a logger or a second robot driver would
/// listen): each poll drains the samples that arrived and hands them to
/// `on_commands`, oldest first; a poll that found none waits up to `idle`
/// on the command event. Returns once subscribed; stops when dropped.
pub struct CommandListener {
    stop: Arc<AtomicBool>,
    thread: Option<JoinHandle<()>>,
}

impl CommandListener {
    pub fn start(
        instance: &str,
        node_name: &'static str,
        idle: Duration,
        mut on_commands: impl FnMut(&[JointCommand]) + Send + 'static,
    ) -> CommandListener {
        let stop = Arc::new(AtomicBool::new(false));
        let (ready_tx, ready_rx) = std::sync::mpsc::channel();
        let thread = {
            let (stop, instance) = (stop.clone(), instance.to_string());
            std::thread::spawn(move || {
                let node = ipc::node(node_name).expect("create an iceoryx2 node");
                let sub = ipc::command_service(&node, &instance)
                    .expect("command service")
                    .subscriber_builder()
                    .buffer_size(1)
                    .create()
                    .expect("command subscriber");
                let event = ipc::command_event_service(&node, &instance)
                    .expect("command event")
                    .listener_builder()
                    .create()
                    .expect("command listener");
                let _ = ready_tx.send(());
                let mut batch = Vec::new();
                while !stop.load(Ordering::Relaxed) {
                    batch.clear();
                    while let Ok(Some(sample)) = sub.receive() {
                        batch.push(*sample.payload());
                    }
                    if batch.is_empty() {
                        let _ = event.timed_wait(|_| {}, idle);
                    } else {
                        on_commands(&batch);
                    }
                }
            })
        };
        ready_rx
            .recv_timeout(WAIT)
            .unwrap_or_else(|_| panic!("{node_name}: the command listener subscribes"));
        CommandListener {
            stop,
            thread: Some(thread),
        }
    }
}

impl Drop for CommandListener {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

/// A [`CommandListener`] that keeps a [`CommandLog`] of the newest sample
/// of each poll.
pub struct CommandWatch {
    log: Arc<Mutex<CommandLog>>,
    _listener: CommandListener,
}

impl CommandWatch {
    /// Subscribes (on its own thread and node) and returns once subscribed.
    pub fn start(instance: &str) -> CommandWatch {
        let log = Arc::new(Mutex::new(CommandLog::default()));
        let shared = log.clone();
        let listener = CommandListener::start(
            instance,
            "ndap-e2e-commands",
            Duration::from_millis(5),
            move |batch| {
                let Some(&c) = batch.last() else { return };
                let mut l = shared.lock().unwrap_or_else(|p| p.into_inner());
                l.received += 1;
                l.last = Some(c);
                l.last_at = Some(Instant::now());
                if c.mode_flags & wire::mode::BRAKING != 0 {
                    l.braking += 1;
                }
            },
        );
        CommandWatch {
            log,
            _listener: listener,
        }
    }

    pub fn log(&self) -> CommandLog {
        *self.log.lock().unwrap_or_else(|p| p.into_inner())
    }
}
