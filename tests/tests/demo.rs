//! End-to-end tests of `ndap demo` and `ndap soak`: the tool starts
//! `ndap-sim --realtime` and `ndapd` as its own children, runs live
//! episodes over iceoryx2, and must leave no process and no service behind.
//!
//! The episodes are short (`--seconds`), so each test is bounded (about
//! 10 s for the demo, 70 s for the soak). Configs are the shipped one with
//! a tolerant `safety.stale_cycles` (1 s): the tests run next to builds on a
//! 2-core machine, and a scheduling hiccup of the unprioritised simulator
//! would fault the daemon for a reason these tests do not test; any fault
//! still fails them.

mod common;

use common::{NDAP, NDAP_SIM, NDAPD, Proc, SIM_SERVICES, TempDir, describe};
use iceoryx2::prelude::MessagingPattern;
use ndap_config::SHIPPED_NDAP_TOML;
use ndap_rt::wire;
use serde_json::Value;
use std::path::{Path, PathBuf};
use std::time::Duration;

/// Start-up, episodes of `--seconds`, shutdown, on a loaded machine.
const DEMO_BOUND: Duration = Duration::from_secs(120);
const SOAK_BOUND: Duration = Duration::from_secs(180);

/// The shipped config with the two stall limits at their widest: these
/// tests check what the tools do and report, not this machine's timing (a
/// fresh-clone CI run saw a one-minute soak fail on one 20 ms stall of
/// ndapd, which the arm's default missed-command limit turns into a stop).
fn tolerant_config(dir: &TempDir) -> PathBuf {
    common::write_config(dir, "ndap.toml", SHIPPED_NDAP_TOML, |c| {
        c.safety.stale_cycles = 1000;
        c.sim.missed_command_limit = 1000;
    })
}

/// Builds the tool and the binaries it starts (it finds them next to itself).
fn build_all() {
    for bin in [NDAP, NDAP_SIM, NDAPD] {
        common::bin_path(bin);
    }
}

fn read_json(path: &Path, out: &Proc) -> Value {
    let text = std::fs::read_to_string(path).unwrap_or_else(|e| {
        panic!(
            "no JSON at {}: {e}\nstdout:\n{}\nstderr:\n{}",
            path.display(),
            out.stdout(),
            out.stderr()
        )
    });
    serde_json::from_str(&text).expect("valid JSON")
}

/// The instance and the two child pids from "started ndap-sim (pid S) and
/// ndapd (pid D) on instance 'I'".
fn started_line(stdout: &str) -> (String, u32, u32) {
    let line = stdout
        .lines()
        .find(|l| l.starts_with("started ndap-sim"))
        .unwrap_or_else(|| panic!("no 'started' line in:\n{stdout}"));
    let nums: Vec<u32> = line
        .split(|c: char| !c.is_ascii_digit())
        .filter_map(|t| t.parse().ok())
        .collect();
    let instance = line
        .split('\'')
        .nth(1)
        .expect("instance in quotes")
        .to_string();
    (instance, nums[0], nums[1])
}

/// Neither child runs any more, and no service of the instance is left.
fn assert_nothing_left(instance: &str, pids: [u32; 2], out: &Proc) {
    for pid in pids {
        // SAFETY: signal 0 only checks existence.
        let alive = unsafe { libc::kill(pid as libc::pid_t, 0) } == 0;
        out.check(!alive, &format!("process {pid} outlived the tool"));
    }
    let mut services: Vec<(&str, MessagingPattern)> = SIM_SERVICES.to_vec();
    services.push((wire::service::CONTROL, MessagingPattern::RequestResponse));
    let left = common::existing_services(instance, &services);
    out.check(
        left.is_empty(),
        &format!("iceoryx2 services of '{instance}' left behind: {left:?}"),
    );
}

#[test]
fn demo_runs_an_episode_and_stops_both_processes() {
    build_all();
    let dir = TempDir::new();
    let config = tolerant_config(&dir);
    let json = dir.path().join("demo.json");
    let mut demo = Proc::spawn(
        NDAP,
        &[
            "demo",
            "--episodes",
            "1",
            "--seconds",
            "3",
            "--seed",
            "7",
            "--config",
            config.to_str().unwrap(),
            "--json",
            json.to_str().unwrap(),
        ],
    );
    let status = demo.expect_exit(DEMO_BOUND);
    let stdout = demo.stdout();
    demo.check(
        status.success(),
        &format!("ndap demo failed ({})\nstdout:\n{stdout}", describe(status)),
    );
    let (instance, sim_pid, daemon_pid) = started_line(&stdout);
    assert_nothing_left(&instance, [sim_pid, daemon_pid], &demo);

    let doc = read_json(&json, &demo);
    assert_eq!(doc["summary"]["episodes"], 1, "{doc:#}");
    assert_eq!(doc["faults"].as_array().map(Vec::len), Some(0), "{doc:#}");
    assert_eq!(doc["clean_shutdown"], true, "{doc:#}");
    let ep = &doc["episodes"][0];
    assert_eq!(ep["seed"], 7);
    let end = ep["end"].as_str().unwrap();
    let seconds = ep["seconds"].as_f64().unwrap();
    // The episode ran in RUN on simulated time: to the limit, or to success.
    match end {
        "time_up" => assert!((2.9..3.5).contains(&seconds), "{ep}"),
        "success" => assert!(ep["time_to_success_s"].as_f64().unwrap() <= seconds),
        other => panic!("episode ended with {other}: {ep}"),
    }
    // The daemon planned during it (10 Hz for ~3 s) and reported its timing.
    let planned = doc["timing"]["planner_latency"]["count"].as_u64().unwrap();
    assert!(planned >= 20, "planner ran {planned} times: {doc:#}");
    assert!(
        stdout.contains("summary: success ") && stdout.contains("wake-up latency"),
        "{stdout}"
    );
}

/// Each refusal happens before any process starts, and says what to do.
#[test]
fn demo_refuses_bad_input_with_what_to_run() {
    build_all();
    let dir = TempDir::new();
    let shipped = common::workspace_file("models/weights/pusht_fewshot.safetensors");
    let other_task = dir.path().join("other_task.safetensors");
    let no_region = dir.path().join("no_region.safetensors");
    edit_policy_meta(&shipped, &other_task, |m| {
        m["task"] = Value::String("stack-cups".into())
    });
    edit_policy_meta(&shipped, &no_region, |m| {
        m.as_object_mut().unwrap().remove("support_region");
    });
    let cases: [(&[&str], &[&str]); 5] = [
        (
            &["--method", "rrt"],
            &["--method \"rrt\"", "dp, mppi, ndap"],
        ),
        (
            &["--task", "fold-shirt"],
            &["--task \"fold-shirt\"", "push-t"],
        ),
        (
            &["--policy", other_task.to_str().unwrap()],
            &["planner.policy_weights", "stack-cups", "ndap train dp"],
        ),
        (
            &["--policy", no_region.to_str().unwrap()],
            &["planner.policy_weights", "support region", "ndap train dp"],
        ),
        (
            &["--policy", "/nonexistent/policy.safetensors"],
            &[
                "planner.policy_weights",
                "/nonexistent/policy.safetensors",
                "ndap train dp",
            ],
        ),
    ];
    for (args, expected) in cases {
        let mut all = vec!["demo", "--episodes", "1"];
        all.extend_from_slice(args);
        let mut demo = Proc::spawn(NDAP, &all);
        let status = demo.expect_exit(DEMO_BOUND);
        let stderr = demo.stderr();
        assert_eq!(
            status.code(),
            Some(1),
            "{args:?}: {}\n{stderr}",
            describe(status)
        );
        for e in expected {
            assert!(
                stderr.contains(e),
                "{args:?}: stderr lacks {e:?}:\n{stderr}"
            );
        }
        assert!(
            !demo.stdout().contains("started ndap-sim"),
            "{args:?} started processes:\n{}",
            demo.stdout()
        );
    }
}

/// Copies a safetensors file with its `ndap_policy` metadata edited: the
/// header is an 8-byte little-endian length and JSON; tensor offsets are
/// relative to the data after it, so the header may change length.
fn edit_policy_meta(from: &Path, to: &Path, edit: impl FnOnce(&mut Value)) {
    let bytes = std::fs::read(from).expect("the shipped policy");
    let n = u64::from_le_bytes(bytes[..8].try_into().unwrap()) as usize;
    let mut header: Value = serde_json::from_slice(&bytes[8..8 + n]).expect("header JSON");
    let meta_text = header["__metadata__"]["ndap_policy"]
        .as_str()
        .expect("ndap_policy metadata");
    let mut meta: Value = serde_json::from_str(meta_text).unwrap();
    edit(&mut meta);
    header["__metadata__"]["ndap_policy"] = Value::String(meta.to_string());
    let mut text = header.to_string();
    while !text.len().is_multiple_of(8) {
        text.push(' ');
    }
    let mut out = (text.len() as u64).to_le_bytes().to_vec();
    out.extend_from_slice(text.as_bytes());
    out.extend_from_slice(&bytes[8 + n..]);
    std::fs::write(to, out).unwrap();
}

#[test]
fn a_one_minute_soak_reports_episodes_faults_and_memory() {
    build_all();
    let dir = TempDir::new();
    let config = tolerant_config(&dir);
    let json = dir.path().join("soak.json");
    let mut soak = Proc::spawn(
        NDAP,
        &[
            "soak",
            "--minutes",
            "1",
            "--warmup-minutes",
            "0.25",
            "--sample-seconds",
            "2",
            "--seconds",
            "5",
            "--seed",
            "11",
            "--config",
            config.to_str().unwrap(),
            "--json",
            json.to_str().unwrap(),
        ],
    );
    let status = soak.expect_exit(SOAK_BOUND);
    let stdout = soak.stdout();
    let (instance, sim_pid, daemon_pid) = started_line(&stdout);
    assert_nothing_left(&instance, [sim_pid, daemon_pid], &soak);
    let doc = read_json(&json, &soak);
    // The exit status is the verdict in the report.
    assert_eq!(status.success(), doc["pass"] == true, "{doc:#}\n{stdout}");
    assert!(doc["error"].is_null(), "{doc:#}");
    assert_eq!(doc["faults"].as_array().map(Vec::len), Some(0), "{doc:#}");
    // ~55 s of 5 s episodes, with a settle between them.
    let n = doc["episodes"]["episodes"].as_u64().unwrap();
    assert!(n >= 5, "only {n} episodes in a minute: {doc:#}");
    // Samples every 2 s over a minute, both processes, plausible sizes.
    let samples = doc["samples"].as_array().unwrap();
    assert!(samples.len() >= 20, "{} samples", samples.len());
    for who in ["daemon", "sim"] {
        let g = &doc["rss"][who];
        assert!(g["first_kib"].as_u64().unwrap() > 1000, "{who}: {g}");
        assert!(g["samples"].as_u64().unwrap() >= 15, "{who}: {g}");
    }
    assert!(doc["overruns"].is_u64(), "{doc:#}");
}
