//! Flight-recorder dumps and lockstep episodes as MCAP (issue 20): the
//! lockstep rig records scripted episodes through the real controller and
//! simulator; the dump is exported with `ndap export --mcap` and read back
//! with the Rust `mcap` reader (every message, count and time against the
//! dump's records) and with the PyPI `mcap` package, an independent reader
//! (tools/tests/python/mcap_check.py). A truncated or corrupted dump is
//! refused with the byte offset named. `ndap eval --record-mcap` writes one
//! bounded file per episode with the planner's steps.

mod common;

use common::Square;
use ndap_config::{Config, RobotProfile};
use ndap_rt::recorder::{
    self, CycleRecord, Dump, FlightRecorder, RECORD_BYTES, checkpoints_in_window, flags, outcome,
    write_dump,
};
use ndap_sim::episode::sample_initial_state;
use ndap_tools::lockstep::{EpisodeBatch, LockstepRig, McapEpisodes, run_parallel};
use ndap_tools::mcap_export::{self, topic};
use serde_json::Value;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::atomic::AtomicBool;

fn config(seconds: f64) -> Config {
    let mut c = Config::shipped_default();
    c.robot.profile = RobotProfile::Panda7;
    c.task.max_seconds = seconds;
    c
}

fn tmp_dir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("ndap-mcap-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// Episodes of `seconds` each on one rig with a ring of `capacity`, as a
/// dump. Wake-up times, latencies and compute times are filled in as the
/// servo loop notes them (the rig has no clock), with jitter and one
/// stalled cycle, so the export's clock and timing series are checked
/// against values that differ from cycle to cycle.
fn record_dump(config: &Config, episodes: &[u64], capacity: usize) -> Dump {
    let mut rig = LockstepRig::new(config).unwrap();
    let rec = FlightRecorder::new(capacity);
    rig.controller_mut().attach_recorder(rec.writer().unwrap());
    let mut planner = Square { chunks: 0 };
    for &seed in episodes {
        let init = sample_initial_state(&config.task, seed);
        let r = rig
            .run_episode(seed, init, &mut planner, false, None)
            .unwrap();
        assert!(!r.reflex_stop && r.completed_in_run, "seed {seed}: {r:?}");
    }
    let w = rec.snapshot();
    let mut checkpoints = Vec::new();
    rec.checkpoints_into(&mut checkpoints);
    checkpoints_in_window(&mut checkpoints, &w.values);
    let mut records = w.values;
    let mut wake = 7_000_000_000_000u64;
    for r in &mut records {
        let jitter = (r.cycle * 7919) % 23_000;
        wake += 1_000_000 + jitter;
        r.wake_ns = wake;
        r.latency_ns = 2_000 + jitter;
        r.prev_compute_ns = 9_000 + (r.cycle * 104_729) % 41_000;
    }
    let mid = records.len() / 2;
    records[mid].periods = 3;
    records[mid].wake_ns += 2_000_000;
    for r in &mut records[mid + 1..] {
        r.wake_ns += 2_000_000;
    }
    Dump {
        header: ndap_daemon::recording::header_for(config, capacity, recorder::reason::TEST),
        records,
        checkpoints,
    }
}

fn write(dump: &Dump, path: &Path) {
    write_dump(path, &dump.header, &dump.records, &dump.checkpoints).unwrap();
}

/// One message as the Rust reader sees it.
struct Msg {
    sequence: u32,
    log_time: u64,
    publish_time: u64,
    schema: String,
    text: String,
    json: Value,
}

fn read_mcap(path: &Path) -> BTreeMap<String, Vec<Msg>> {
    let bytes = std::fs::read(path).unwrap();
    let mut by_topic: BTreeMap<String, Vec<Msg>> = BTreeMap::new();
    for m in mcap::MessageStream::new(&bytes).unwrap() {
        let m = m.unwrap();
        assert_eq!(m.channel.message_encoding, "json");
        let schema = m
            .channel
            .schema
            .as_ref()
            .expect("every channel has a schema");
        assert_eq!(schema.encoding, "jsonschema");
        let text = String::from_utf8(m.data.to_vec()).unwrap();
        by_topic
            .entry(m.channel.topic.clone())
            .or_default()
            .push(Msg {
                sequence: m.sequence,
                log_time: m.log_time,
                publish_time: m.publish_time,
                schema: schema.name.clone(),
                json: serde_json::from_str(&text).unwrap(),
                text,
            });
    }
    by_topic
}

/// Each channel's schema (name, JSON Schema), from the file's summary.
fn schemas_of(path: &Path) -> BTreeMap<String, (String, Value)> {
    let bytes = std::fs::read(path).unwrap();
    let summary = mcap::Summary::read(&bytes).unwrap().expect("a summary");
    summary
        .channels
        .values()
        .map(|c| {
            let s = c.schema.as_ref().expect("a schema");
            (
                c.topic.clone(),
                (s.name.clone(), serde_json::from_slice(&s.data).unwrap()),
            )
        })
        .collect()
}

/// The JSON Schema subset Foxglove's reader takes (`parseJsonSchema` in
/// its mcap-support package): each `type` one of six strings, objects with
/// `properties`, arrays with typed `items`. A schema outside it makes
/// Foxglove refuse the whole channel.
fn foxglove_subset(schema: &Value, path: &str) -> Result<(), String> {
    let ty = schema["type"]
        .as_str()
        .ok_or_else(|| format!("{path}: type {} is not one string", schema["type"]))?;
    match ty {
        "boolean" | "string" | "number" | "integer" => Ok(()),
        "object" => {
            let props = schema["properties"]
                .as_object()
                .ok_or_else(|| format!("{path}: an object without properties"))?;
            props
                .iter()
                .try_for_each(|(k, v)| foxglove_subset(v, &format!("{path}.{k}")))
        }
        "array" => foxglove_subset(&schema["items"], &format!("{path}[]")),
        other => Err(format!("{path}: type {other:?}")),
    }
}

/// The numbers of the array `"key":[…]` in a message's text, parsed with
/// Rust's exact float parser (serde_json's default one may be 1 ULP off),
/// so values are compared bit for bit.
fn exact_array(text: &str, key: &str) -> Vec<f64> {
    let start = text
        .find(&format!("\"{key}\":["))
        .unwrap_or_else(|| panic!("{key} in {text}"))
        + key.len()
        + 4;
    let end = start + text[start..].find(']').unwrap();
    text[start..end]
        .split(',')
        .filter(|s| !s.is_empty())
        .map(|s| s.parse().unwrap())
        .collect()
}

/// `a` equals `b` to serde_json's parsing (its default float parser may be
/// one ULP off; the arrays are compared exactly with [`exact_array`]).
fn close(a: &Value, b: f64) -> bool {
    let a = a.as_f64().unwrap_or(f64::NAN);
    (a - b).abs() <= f64::EPSILON * b.abs()
}

fn bits(v: &[f64]) -> Vec<u64> {
    v.iter().map(|x| x.to_bits()).collect()
}

fn count(records: &[CycleRecord], f: impl Fn(&CycleRecord) -> bool) -> usize {
    records.iter().filter(|r| f(r)).count()
}

/// Runs tools/tests/python/mcap_check.py on `files`: one report per file.
fn python_check(files: &[PathBuf]) -> Vec<Value> {
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/python/mcap_check.py");
    let out = Command::new("python3")
        .arg(&script)
        .args(files)
        .output()
        .expect("python3 runs");
    assert!(
        out.status.success(),
        "{} failed: {}\nThe check needs the PyPI mcap package, which .ci/run installs: \
         python3 -m pip install mcap==1.6.0",
        script.display(),
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8(out.stdout)
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect()
}

fn ndap(args: &[&str]) -> (bool, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_ndap"))
        .args(args)
        // From the repository's root, as a user runs it: the built-in
        // config's weights paths resolve from ./config/.
        .current_dir(concat!(env!("CARGO_MANIFEST_DIR"), "/.."))
        .env("RAYON_NUM_THREADS", "1")
        .output()
        .unwrap();
    let text = format!(
        "{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    (out.status.success(), text)
}

#[test]
fn a_dump_round_trips_through_the_mcap_reader_and_an_independent_one_accepts_it() {
    let config = config(4.0);
    let dump = record_dump(&config, &[3, 4], 20_000);
    let records = &dump.records;
    assert_eq!(records[0].cycle, 0, "the ring holds the whole run");
    let dir = tmp_dir("roundtrip");
    let path = dir.join("two-episodes.ndaprec");
    write(&dump, &path);
    let out = dir.join("two-episodes.mcap");
    let (ok, text) = ndap(&[
        "export",
        "--mcap",
        out.to_str().unwrap(),
        path.to_str().unwrap(),
    ]);
    assert!(ok, "{text}");
    println!("{text}");
    assert!(text.contains(&format!("{} cycles from cycle 0", records.len())));

    let msgs = read_mcap(&out);
    let topics: Vec<&str> = msgs.keys().map(String::as_str).collect();
    let mut want: Vec<&str> = topic::DUMP.to_vec();
    want.sort();
    assert_eq!(topics, want, "one channel per topic");
    for (t, (name, schema)) in schemas_of(&out) {
        assert_eq!(schema["title"], name.as_str(), "{t}");
        foxglove_subset(&schema, &name).unwrap_or_else(|e| panic!("{t}: {e}"));
    }
    // The subset check itself refuses what Foxglove would.
    assert!(foxglove_subset(&serde_json::json!({"type": ["number", "null"]}), "x").is_err());
    assert!(foxglove_subset(&serde_json::json!({"type": "object"}), "x").is_err());

    // Counts: one message per record, per received state, per command,
    // per offered chunk, as the dump has them.
    let n = |t: &str| msgs[t].len();
    let states = count(records, |r| r.has(flags::STATE_RECEIVED));
    let commands = count(records, |r| r.has(flags::COMMAND));
    let offered = count(records, |r| r.has(flags::CHUNK_OFFERED));
    let taken = count(records, |r| {
        r.has(flags::CHUNK_OFFERED) && r.chunk_result == outcome::OK
    });
    assert!(
        states > 7000 && commands > 7000 && taken >= 10,
        "{states} {commands} {taken}"
    );
    for t in [topic::TIMING, topic::SUPERVISOR, topic::PUSHER] {
        assert_eq!(n(t), records.len(), "{t}");
    }
    for t in [topic::JOINT_STATES, topic::TASK, topic::TF] {
        assert_eq!(n(t), states, "{t}");
    }
    assert_eq!(n(topic::COMMAND), commands);
    assert_eq!(n(topic::CHUNKS), offered);
    assert_eq!(n(topic::CHUNK_PATH), taken);
    assert_eq!(n(topic::SCENE), records.len().div_ceil(1000));

    // Times: each message's log and publish time is its record's wake_ns;
    // sequences count up per channel.
    for (t, list) in &msgs {
        for (i, m) in list.iter().enumerate() {
            assert_eq!(m.sequence as usize, i, "{t}");
            assert_eq!(m.publish_time, m.log_time, "{t}");
        }
    }
    for (r, m) in records.iter().zip(&msgs[topic::TIMING]) {
        assert_eq!(m.log_time, r.wake_ns);
        assert_eq!(m.json["cycle"], r.cycle);
        assert_eq!(m.json["wake_ns"], r.wake_ns);
        assert_eq!(m.json["periods"], r.periods);
        assert_eq!(
            m.json["timestamp"]["sec"].as_u64().unwrap() * 1_000_000_000
                + m.json["timestamp"]["nsec"].as_u64().unwrap(),
            r.wake_ns
        );
        assert!(close(&m.json["latency_us"], r.latency_ns as f64 * 1e-3));
    }
    for (r, m) in records.iter().zip(&msgs[topic::SUPERVISOR]) {
        assert_eq!(
            (m.log_time, &m.json["state"]),
            (r.wake_ns, &r.supervisor_state.into())
        );
    }
    // Joint states and commands, bit for bit.
    let with_state: Vec<&CycleRecord> = records
        .iter()
        .filter(|r| r.has(flags::STATE_RECEIVED))
        .collect();
    for (r, m) in with_state.iter().zip(&msgs[topic::JOINT_STATES]) {
        assert_eq!(m.schema, "ndap.JointState");
        assert_eq!(m.log_time, r.wake_ns);
        assert_eq!(m.json["seq"], r.state.seq);
        assert_eq!(bits(&exact_array(&m.text, "position")), bits(&r.state.q));
        assert_eq!(bits(&exact_array(&m.text, "velocity")), bits(&r.state.dq));
        assert_eq!(bits(&exact_array(&m.text, "effort")), bits(&r.state.tau));
    }
    for (r, m) in with_state.iter().zip(&msgs[topic::TF]) {
        assert_eq!(m.schema, "foxglove.FrameTransforms");
        let tf = m.json["transforms"].as_array().unwrap();
        let pusher = tf.iter().find(|t| t["child_frame_id"] == "pusher").unwrap();
        assert_eq!(pusher["parent_frame_id"], "table");
        assert!(close(&pusher["translation"]["x"], r.state.ee_xy[0]));
        let block = tf.iter().find(|t| t["child_frame_id"] == "block").unwrap();
        assert!(close(&block["translation"]["y"], r.state.object_pose[1]));
    }
    for (r, m) in with_state.iter().zip(&msgs[topic::TASK]) {
        assert!(close(&m.json["coverage"], r.state.coverage));
        assert_eq!(m.json["episode"], r.state.episode);
    }
    let with_command: Vec<&CycleRecord> =
        records.iter().filter(|r| r.has(flags::COMMAND)).collect();
    for (r, m) in with_command.iter().zip(&msgs[topic::COMMAND]) {
        assert_eq!(m.log_time, r.wake_ns);
        assert_eq!(m.json["seq"], r.command.seq);
        assert_eq!(bits(&exact_array(&m.text, "position")), bits(&r.command.q));
        assert_eq!(bits(&exact_array(&m.text, "velocity")), bits(&r.command.dq));
    }
    // Chunks: the targets offered, and in RUN the commanded target is the
    // step of the taken chunk the controller was on.
    let with_chunk: Vec<&CycleRecord> = records
        .iter()
        .filter(|r| r.has(flags::CHUNK_OFFERED))
        .collect();
    for (r, m) in with_chunk.iter().zip(&msgs[topic::CHUNKS]) {
        assert_eq!(m.json["len"], r.chunk_len);
        let t = m.json["targets"].as_array().unwrap();
        assert_eq!(t.len(), r.chunk_len as usize);
        assert!(close(&t[0]["x"], r.chunk_targets_m[0][0]));
    }
    let pusher = &msgs[topic::PUSHER];
    for (k, r) in records.iter().enumerate() {
        if r.has(flags::CHUNK_OFFERED) && r.chunk_result == outcome::OK {
            let p = &pusher[k].json;
            assert_eq!(p["commanded_source"], "chunk", "cycle {}", r.cycle);
            assert!(close(&p["commanded"]["x"], r.chunk_targets_m[0][0]));
            // 100 cycles later (one planner step at 1 kHz / 10 Hz), the
            // second step, unless a new chunk came in between.
            if let Some(later) = records.get(k + 100)
                && records[k + 1..=k + 100]
                    .iter()
                    .all(|x| !x.has(flags::CHUNK_OFFERED) && x.supervisor_state == 4)
                && records[k + 1..k + 100].iter().all(|x| x.periods == 1)
            {
                assert!(
                    close(
                        &pusher[k + 100].json["commanded"]["y"],
                        r.chunk_targets_m[1][1]
                    ),
                    "cycle {}",
                    later.cycle
                );
            }
        }
    }
    // The log: every supervisor transition and every request.
    let log: Vec<&str> = msgs[topic::LOG]
        .iter()
        .map(|m| m.json["message"].as_str().unwrap())
        .collect();
    let transitions = records
        .windows(2)
        .filter(|w| w[0].supervisor_state != w[1].supervisor_state)
        .count();
    assert_eq!(
        log.iter().filter(|l| l.contains(" → ")).count(),
        transitions
    );
    let requests: usize = records.iter().map(|r| r.n_requests as usize).sum();
    assert!(requests >= 3, "START, STOP, START");
    assert_eq!(
        log.iter().filter(|l| l.contains(": request ")).count(),
        requests
    );
    assert!(log.iter().any(|l| l.contains("IDLE → RUN")), "{log:?}");
    assert_eq!(
        log.iter()
            .filter(|l| l.contains("the loop was held up: 3 control periods"))
            .count(),
        1
    );
    assert_eq!(msgs[topic::LOG][0].schema, "foxglove.Log");
    let scene = &msgs[topic::SCENE][0].json;
    let ids: Vec<&str> = scene["entities"]
        .as_array()
        .unwrap()
        .iter()
        .map(|e| e["id"].as_str().unwrap())
        .collect();
    assert_eq!(ids, ["table", "goal", "block", "pusher"]);

    // The PyPI reader: the same topics and counts, the summary consistent
    // with the messages, every message a JSON object, the metadata there.
    let report = &python_check(std::slice::from_ref(&out))[0];
    assert_eq!(report["problem"], Value::Null, "{report}");
    for (t, list) in &msgs {
        assert_eq!(report["topics"][t], list.len() as u64, "{t}: {report}");
    }
    assert_eq!(report["start_ns"], records[0].wake_ns);
    assert_eq!(report["end_ns"], records.last().unwrap().wake_ns);
    assert_eq!(report["compression"][0], "lz4");
    let meta = &report["metadata"]["ndap.recording"];
    assert_eq!(meta["records"], records.len().to_string());
    assert_eq!(meta["profile"], "panda7");
    assert_eq!(meta["clock"], "monotonic (wake_ns)");
    assert!(
        report["metadata"]["ndap.config"]["toml"]
            .as_str()
            .unwrap()
            .contains("[robot]")
    );
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn a_gantry2_dump_exports_its_two_axes_and_their_forward_kinematics() {
    let mut config = config(2.0);
    config.robot.profile = RobotProfile::Gantry2;
    let dump = record_dump(&config, &[7], 4_000);
    assert_eq!(dump.header.n_joints, 2);
    let dir = tmp_dir("gantry2");
    let path = dir.join("gantry2.ndaprec");
    write(&dump, &path);
    let out = dir.join("gantry2.mcap");
    mcap_export::export_dump_file(&path, &out).unwrap();
    let msgs = read_mcap(&out);
    let kin = ndap_rt::profile::kinematics_for(&config.robot);
    let with_state: Vec<&CycleRecord> = dump
        .records
        .iter()
        .filter(|r| r.has(flags::STATE_RECEIVED))
        .collect();
    assert_eq!(msgs[topic::JOINT_STATES].len(), with_state.len());
    for (r, m) in with_state.iter().zip(&msgs[topic::JOINT_STATES]) {
        assert_eq!(m.json["name"], serde_json::json!(["x", "y"]));
        assert_eq!(
            bits(&exact_array(&m.text, "position")),
            bits(&r.state.q[..2])
        );
    }
    let mut smoothed = 0;
    for (r, m) in dump.records.iter().zip(&msgs[topic::PUSHER]) {
        if r.has(flags::COMMAND) {
            let [x, y] = kin.ee_xy_table(&r.command.q);
            assert!(close(&m.json["smoothed"]["x"], x) && close(&m.json["smoothed"]["y"], y));
            smoothed += 1;
        } else {
            assert!(m.json["smoothed"].is_null());
        }
    }
    assert!(smoothed > 1500, "{smoothed}");
    let report = &python_check(std::slice::from_ref(&out))[0];
    assert_eq!(report["problem"], Value::Null, "{report}");
    assert_eq!(report["metadata"]["ndap.recording"]["profile"], "gantry2");
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn a_10_s_1_khz_dump_exports_to_at_most_twice_its_size() {
    // recorder.seconds = 10 at 1 kHz: a ring of 10 000 cycles, full (the
    // episode runs longer), as ndapd dumps it.
    let config = config(11.0);
    let dump = record_dump(&config, &[5], 10_000);
    assert_eq!(dump.records.len(), 10_000);
    assert!(dump.records[0].cycle > 0, "a mid-run window");
    let dir = tmp_dir("10s");
    let path = dir.join("ten-seconds.ndaprec");
    write(&dump, &path);
    let out = dir.join("ten-seconds.mcap");
    // Best of three, for the printed time: the export's own, not the
    // machine's other load.
    let mut best = f64::INFINITY;
    let mut report = None;
    for _ in 0..3 {
        let r = mcap_export::export_dump_file(&path, &out).unwrap();
        best = best.min(r.seconds);
        report = Some(r);
    }
    let r = report.unwrap();
    println!(
        "10 s dump: {} records, dump {} bytes, MCAP {} bytes ({:.2}×), export {:.0} ms (best of 3)",
        r.records,
        r.dump_bytes,
        r.mcap_bytes,
        r.size_ratio(),
        best * 1e3
    );
    assert_eq!(r.records, 10_000);
    assert!(
        r.size_ratio() <= 2.0,
        "MCAP {:.2}× the dump",
        r.size_ratio()
    );
    // The time is printed, not asserted: tests run on shared, noisy
    // machines (timing targets are read from `ndap export`'s own report).
    // The CLI prints the same measurement.
    let (ok, text) = ndap(&[
        "export",
        "--mcap",
        out.to_str().unwrap(),
        path.to_str().unwrap(),
    ]);
    assert!(ok, "{text}");
    println!("{text}");
    assert!(
        text.contains("exported in ") && text.contains("× the dump)"),
        "{text}"
    );
    let report = &python_check(std::slice::from_ref(&out))[0];
    assert_eq!(report["problem"], Value::Null, "{report}");
    assert_eq!(report["topics"][topic::TIMING], 10_000);
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn a_truncated_or_corrupt_dump_is_refused_with_the_byte_offset_named() {
    let config = config(1.0);
    let dump = record_dump(&config, &[1], 2_000);
    let dir = tmp_dir("corrupt");
    let path = dir.join("good.ndaprec");
    write(&dump, &path);
    let good = std::fs::read(&path).unwrap();
    let header_len = recorder::HEADER_FIXED_BYTES + dump.header.config_toml.len();
    let at = |k: usize, field: usize| header_len + k * RECORD_BYTES + field;
    let out = dir.join("out.mcap");
    let refuse = |bytes: &[u8], want: &str| {
        let bad = dir.join("bad.ndaprec");
        std::fs::write(&bad, bytes).unwrap();
        let (ok, text) = ndap(&[
            "export",
            "--mcap",
            out.to_str().unwrap(),
            bad.to_str().unwrap(),
        ]);
        assert!(!ok, "exported a bad dump: {text}");
        println!("{text}");
        assert!(text.contains(bad.to_str().unwrap()), "{text}");
        assert!(text.contains(want), "{text:?} lacks {want:?}");
        assert!(!out.exists(), "no MCAP is left behind for a bad dump");
        let mut partial = out.clone().into_os_string();
        partial.push(".partial");
        assert!(!Path::new(&partial).exists());
    };
    // Cut inside record 700.
    let cut = at(700, 300);
    refuse(
        &good[..cut],
        &format!(
            "truncated at byte {cut}, inside record 700 of {} (bytes {}..{})",
            dump.records.len(),
            at(700, 0),
            at(701, 0)
        ),
    );
    // Cut inside the config text, and inside the fixed header.
    refuse(
        &good[..200],
        "truncated at byte 200, inside the config text",
    );
    refuse(&good[..60], "the file ends at byte 60");
    // A record out of sequence (its cycle changed).
    let mut b = good.clone();
    b[at(12, 0)] ^= 0x40;
    refuse(&b, &format!("(the record at byte {})", at(12, 0)));
    // A supervisor state, a flag, a request code and a chunk length that
    // no controller writes: the field, its byte and the valid values.
    let mut b = good.clone();
    b[at(40, 36)..at(40, 40)].copy_from_slice(&9u32.to_le_bytes());
    refuse(
        &b,
        &format!(
            "record 40 (cycle {}): supervisor_state = 9 at byte {}: valid values are 0..=6",
            dump.records[40].cycle,
            at(40, 36)
        ),
    );
    let mut b = good.clone();
    b[at(41, 32) + 1] |= 0x80;
    refuse(
        &b,
        &format!(
            "flags = {:#x} at byte {}: valid values are bits of 0x3f",
            dump.records[41].flags | 0x8000,
            at(41, 32)
        ),
    );
    let k = dump
        .records
        .iter()
        .position(|r| r.n_requests > 0)
        .expect("a cycle with a request (START)");
    let mut b = good.clone();
    b[at(k, 56)..at(k, 60)].copy_from_slice(&42u32.to_le_bytes());
    refuse(
        &b,
        &format!(
            "requests[0].op = 42 at byte {}: valid values are 3 goto",
            at(k, 56)
        ),
    );
    let k = dump
        .records
        .iter()
        .position(|r| r.has(flags::CHUNK_OFFERED) && r.chunk_result == outcome::OK)
        .expect("a taken chunk");
    let mut b = good.clone();
    b[at(k, 52)..at(k, 56)].copy_from_slice(&17u32.to_le_bytes());
    refuse(&b, &format!("chunk_len = 17 at byte {}", at(k, 52)));
    // The intact file exports.
    let (ok, text) = ndap(&[
        "export",
        "--mcap",
        out.to_str().unwrap(),
        path.to_str().unwrap(),
    ]);
    assert!(ok, "{text}");
    // Only .mcap output names are taken.
    let (ok, text) = ndap(&["export", "--mcap", "x.json", path.to_str().unwrap()]);
    assert!(!ok && text.contains("must end in .mcap"), "{text}");
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn eval_episodes_are_recorded_one_bounded_mcap_each_with_the_planner_steps() {
    let config = config(3.0);
    let dir = tmp_dir("eval");
    let episodes: Vec<_> = [11u64, 12]
        .iter()
        .map(|&s| (s, sample_initial_state(&config.task, s)))
        .collect();
    let results = run_parallel(
        &EpisodeBatch {
            config: &config,
            episodes: &episodes,
            threads: 2,
            record: false,
            region: None,
            stop_in_region: false,
            perturb: None,
            mcap: Some(McapEpisodes {
                dir: &dir,
                prefix: "square-",
            }),
            chunk_delay: ndap_tools::lockstep::ChunkDelay::default(),
        },
        || Box::new(Square { chunks: 0 }),
        &|_, _| {},
        &AtomicBool::new(false),
    )
    .unwrap();
    let mut files = Vec::new();
    for r in results.iter().flatten() {
        let path = dir.join(format!("square-seed{}.mcap", r.seed));
        assert_eq!(r.mcap.as_deref(), Some(path.to_str().unwrap()));
        let msgs = read_mcap(&path);
        let schemas = schemas_of(&path);
        assert_eq!(schemas[topic::PLANNER].0, "ndap.PlannerStep");
        for (t, (name, schema)) in &schemas {
            foxglove_subset(schema, name).unwrap_or_else(|e| panic!("{t}: {e}"));
        }
        // Every planner step (10 Hz over the episode), with its mode.
        let steps = &msgs[topic::PLANNER];
        assert!(
            (29..=32).contains(&steps.len()),
            "{} planner steps in a 3 s episode",
            steps.len()
        );
        assert!(steps.iter().all(|m| m.json["mode"] == "scripted"));
        let new_chunks = steps
            .iter()
            .filter(|m| m.json["outcome"] == "new_chunk")
            .count();
        assert_eq!(new_chunks, msgs[topic::CHUNK_PATH].len());
        assert_eq!(
            steps.iter().filter(|m| m.json["outcome"] == "keep").count(),
            steps.len() - new_chunks
        );
        // The episode from the simulator's reset to its end: coverage in
        // every state, times from the period clock, 1 ms apart.
        let timing = &msgs[topic::TIMING];
        assert!((3000..=3100).contains(&timing.len()), "{}", timing.len());
        assert!(
            timing
                .windows(2)
                .all(|w| w[1].log_time - w[0].log_time == 1_000_000)
        );
        assert!(
            msgs[topic::TASK]
                .iter()
                .all(|m| m.json["coverage"].is_number())
        );
        // Bounded: the ring holds one episode of cycles (3 s + start-up),
        // and the file is within twice the dump's 888 bytes a cycle.
        let size = std::fs::metadata(&path).unwrap().len();
        assert!(
            size <= 2 * RECORD_BYTES as u64 * timing.len() as u64,
            "{size} bytes for {} cycles",
            timing.len()
        );
        files.push(path);
    }
    assert_eq!(files.len(), 2);
    for report in python_check(&files) {
        assert_eq!(report["problem"], Value::Null, "{report}");
        assert!(report["topics"][topic::PLANNER].as_u64().unwrap() >= 29);
        let ep = &report["metadata"]["ndap.episode"];
        assert!(ep["seed"] == "11" || ep["seed"] == "12", "{report}");
        assert!(ep["max_coverage"].as_str().unwrap().parse::<f64>().is_ok());
        assert_eq!(
            report["metadata"]["ndap.recording"]["clock"],
            "controller periods (the records have no clock)"
        );
    }
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn ndap_eval_record_mcap_writes_one_file_per_episode() {
    let dir = tmp_dir("eval-cli");
    let rec = dir.join("episodes");
    let (ok, text) = ndap(&[
        "eval",
        "--method",
        "ndap",
        "--episodes",
        "2",
        "--seconds",
        "2",
        "--threads",
        "2",
        "--record-mcap",
        rec.to_str().unwrap(),
        "--json",
        dir.join("eval.json").to_str().unwrap(),
    ]);
    assert!(ok, "{text}");
    assert!(text.contains("--record-mcap: 2 MCAP files in"), "{text}");
    let files: Vec<PathBuf> = [1000, 1001]
        .iter()
        .map(|s| rec.join(format!("ndap-seed{s}.mcap")))
        .collect();
    let json: Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("eval.json")).unwrap()).unwrap();
    for (f, ep) in files.iter().zip(json["episodes"].as_array().unwrap()) {
        assert_eq!(ep["mcap"], f.to_str().unwrap());
    }
    for report in python_check(&files) {
        assert_eq!(report["problem"], Value::Null, "{report}");
        // NDAP's planner reports its mode per step: the policy or MPPI.
        assert!(
            report["topics"][topic::PLANNER].as_u64().unwrap() >= 19,
            "{report}"
        );
        assert!(
            report["schemas"]
                .as_array()
                .unwrap()
                .contains(&"ndap.PlannerStep".into())
        );
    }
    let msgs = read_mcap(&files[0]);
    assert!(
        msgs[topic::PLANNER]
            .iter()
            .all(|m| m.json["mode"] == "dp" || m.json["mode"] == "mppi")
    );
    std::fs::remove_dir_all(&dir).unwrap();
}
