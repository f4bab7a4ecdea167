//! Python processes for the end-to-end tests: the interpreter, the
//! example driver (`daemon/examples/python_driver.py`), the iceoryx2
//! package check, and running a program that is not a workspace binary
//! under [`Proc`]'s guards.

use super::Proc;
use serde_json::Value;
use std::path::{Path, PathBuf};
use std::process::ExitStatus;
use std::time::Duration;

/// The example driver, relative to the workspace root.
pub const DRIVER: &str = "daemon/examples/python_driver.py";

/// Bound for a short helper command (python -c, ndapctl).
pub const SHORT: Duration = Duration::from_secs(20);

/// The Python interpreter: `NDAP_PYTHON` if set (e.g. a venv), else `python3`.
pub fn python() -> String {
    std::env::var("NDAP_PYTHON").unwrap_or_else(|_| "python3".to_string())
}

pub fn driver_path() -> PathBuf {
    super::workspace_file(DRIVER)
}

// ------------------------------------------------------------- processes

/// Starts a program that is not a workspace binary (python), with
/// `common::Proc`'s guards.
pub fn start_program(program: &str, args: &[String]) -> Proc {
    Proc::spawn_program(Path::new(program), program, args, &[])
}

/// Stops `p` (SIGTERM, SIGKILL after `grace`); returns (status, stdout, stderr).
pub fn stop(p: &mut Proc, grace: Duration) -> (ExitStatus, String, String) {
    let status = p.terminate(grace);
    (status, p.stdout(), p.stderr())
}

/// Panics with the output so far if the process is no longer running.
pub fn assert_running(p: &mut Proc) {
    if let Some(status) = p.try_status() {
        panic!(
            "`{}` exited early ({})\nstdout:\n{}\nstderr:\n{}",
            p.name(),
            super::describe(status),
            p.stdout(),
            p.stderr()
        );
    }
}

/// Runs `program args` to completion, killed after `timeout`.
pub fn run(program: &str, args: &[String], timeout: Duration) -> (ExitStatus, String, String) {
    let mut p = start_program(program, args);
    if p.wait_exit(timeout).is_none() {
        let (_, out, err) = stop(&mut p, Duration::ZERO);
        panic!(
            "`{}` did not finish within {timeout:?}\nstdout:\n{out}\nstderr:\n{err}",
            p.name()
        );
    }
    stop(&mut p, Duration::ZERO)
}

pub fn strings(args: &[&str]) -> Vec<String> {
    args.iter().map(|s| s.to_string()).collect()
}

// ---------------------------------------------------------- prerequisites

/// The iceoryx2 version in Cargo.lock (the Rust side's).
pub fn rust_iceoryx2_version() -> String {
    let lock = std::fs::read_to_string(super::workspace_file("Cargo.lock")).expect("Cargo.lock");
    let mut lines = lock.lines();
    while let Some(line) = lines.next() {
        if line.trim() == r#"name = "iceoryx2""# {
            let version = lines.next().unwrap_or_default().trim();
            if let Some(v) = version.strip_prefix("version = \"") {
                return v.trim_end_matches('"').to_string();
            }
        }
    }
    panic!("Cargo.lock lists no iceoryx2 package");
}

/// Fails the test (never skips) unless `python3` can import iceoryx2 of the
/// same release as the Rust crate: the shared-memory layout of iceoryx2
/// itself is not stable across releases.
pub fn require_python_iceoryx2() {
    let rust = rust_iceoryx2_version();
    let probe = "import importlib.metadata as m, iceoryx2; print(m.version('iceoryx2'))";
    let (status, out, err) = run(&python(), &strings(&["-c", probe]), SHORT);
    assert!(
        status.success(),
        "the Python client test needs the iceoryx2 Python package: \
         run `pip install iceoryx2=={rust}` (the Rust crate's version; CI installs it)\n\
         `{} -c \"import iceoryx2\"` failed: {err}",
        python()
    );
    let python_version = out.trim();
    let release = |v: &str| v.split('.').take(2).collect::<Vec<_>>().join(".");
    assert_eq!(
        release(python_version),
        release(&rust),
        "the iceoryx2 Python package is {python_version} but the Rust crate is {rust}; \
         the two must be the same release: run `pip install iceoryx2=={rust}`"
    );
}

/// The driver's JSON summary: the last line of its stdout.
pub fn summary(stdout: &str, stderr: &str) -> Value {
    let line = stdout
        .lines()
        .rev()
        .find(|l| l.starts_with('{'))
        .unwrap_or_else(|| {
            panic!("the driver printed no JSON summary\nstdout:\n{stdout}\nstderr:\n{stderr}")
        });
    serde_json::from_str(line).unwrap_or_else(|e| panic!("bad summary {line:?}: {e}"))
}

/// Stops a driver (SIGTERM, SIGKILL after 10 s), asserts it exited
/// cleanly, and returns its JSON summary.
pub fn stop_driver(driver: &mut Proc) -> Value {
    let (exit, out, err) = stop(driver, Duration::from_secs(10));
    assert!(
        exit.success(),
        "the driver failed ({})\n{err}",
        super::describe(exit)
    );
    summary(&out, &err)
}
