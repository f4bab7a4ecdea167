//! The flight recorder on a recorded NDAP episode: the lockstep rig runs
//! the simulator core and the daemon's controller with the shipped NDAP
//! planner; the recorder ring is dumped to a file, read back, and replayed
//! through a fresh controller, which must reproduce every command bit for
//! bit. A corrupted record must make the replay report a mismatch. A
//! window that starts mid-run replays from its first controller
//! checkpoint, and so does every checkpoint of a recorded run.

use ndap_config::{Config, PlannerMethod};
use ndap_daemon::planning::load_planner;
use ndap_daemon::recording::{self, ReplayError};
use ndap_rt::recorder::{
    self, CycleRecord, Dump, FlightRecorder, checkpoints_in_window, flags, outcome, read_dump,
    write_dump,
};
use ndap_sim::episode::sample_initial_state;
use ndap_tools::lockstep::LockstepRig;
use std::sync::Arc;

fn ndap_config() -> Config {
    // The file, so its relative weights paths resolve from config/.
    let mut c = Config::load(concat!(env!("CARGO_MANIFEST_DIR"), "/../config/ndap.toml"))
        .expect("the shipped config");
    c.planner.method = PlannerMethod::Ndap;
    c.task.max_seconds = 6.0;
    c
}

/// Two NDAP episodes back to back on one rig (the second starts with the
/// first's STOP and the simulator's reset), all recorded from cycle 0.
fn record_episodes(config: &Config, capacity: usize) -> Arc<FlightRecorder> {
    let mut rig = LockstepRig::new(config).unwrap();
    let rec = FlightRecorder::new(capacity);
    rig.controller_mut()
        .attach_recorder(rec.writer().expect("one writer"));
    let mut planner = load_planner(config).expect("the shipped NDAP weights load");
    for seed in [3, 4] {
        let init = sample_initial_state(&config.task, seed);
        let r = rig
            .run_episode(seed, init, planner.as_mut(), false, None)
            .unwrap();
        assert!(!r.reflex_stop, "seed {seed}: the arm reflex-stopped");
        assert!(r.completed_in_run, "seed {seed}: did not end in RUN");
    }
    rec
}

fn dump_of(config: &Config, rec: &FlightRecorder) -> Dump {
    let w = rec.snapshot();
    assert_eq!(w.dropped, 0);
    let mut checkpoints = Vec::new();
    rec.checkpoints_into(&mut checkpoints);
    checkpoints_in_window(&mut checkpoints, &w.values);
    let path = std::env::temp_dir().join(format!(
        "ndap-fr-test-{}-{}.ndaprec",
        std::process::id(),
        rec.capacity()
    ));
    let header = recording::header_for(config, rec.capacity(), recorder::reason::TEST);
    write_dump(&path, &header, &w.values, &checkpoints).unwrap();
    let dump = read_dump(&path).unwrap();
    std::fs::remove_file(&path).unwrap();
    dump
}

fn count(records: &[CycleRecord], f: impl Fn(&CycleRecord) -> bool) -> usize {
    records.iter().filter(|r| f(r)).count()
}

#[test]
fn a_recorded_ndap_episode_replays_bit_for_bit_and_a_corrupted_one_does_not() {
    let config = ndap_config();
    let rec = record_episodes(&config, 20_000);
    let dump = dump_of(&config, &rec);
    let records = &dump.records;
    assert_eq!(dump.first_cycle(), Some(0), "the ring covers the whole run");
    assert_eq!(records.len() as u64, rec.written());

    // The recording holds what replay needs: chunks taken in RUN, the
    // START/STOP requests, and the commands.
    let chunks_taken = count(records, |r| {
        r.has(flags::CHUNK_OFFERED) && r.chunk_result == outcome::OK
    });
    let requests = count(records, |r| r.n_requests > 0);
    let commands = count(records, |r| r.has(flags::COMMAND));
    println!(
        "{} cycles recorded: {commands} commands, {chunks_taken} chunks taken, {requests} cycles with requests",
        records.len()
    );
    assert!(chunks_taken >= 20, "{chunks_taken} chunks");
    assert!(requests >= 3, "START, STOP, START");
    assert!(commands > 10_000);

    let report = recording::replay(&dump, "test").unwrap();
    assert_eq!(report.mismatch, None, "the replay diverged");
    assert_eq!(report.cycles as usize, records.len());
    assert_eq!(report.commands as usize, commands);
    // Passing every recorded checkpoint, the replayed controller's own
    // state equals it byte for byte.
    assert_eq!(report.from_cycle, 0);
    assert!(dump.checkpoints.len() >= 5, "{}", dump.checkpoints.len());
    assert_eq!(report.checkpoints_matched as usize, dump.checkpoints.len());

    // Any checkpoint is a starting point: cut the window a few cycles
    // before each one, and the replay starts there and matches to the end.
    for (i, cp) in dump.checkpoints.iter().enumerate() {
        let mut cut = dump.clone();
        let first = cp.cycle as usize - 7;
        cut.records.drain(..first);
        cut.checkpoints.drain(..i);
        let r = recording::replay(&cut, "test").unwrap();
        assert_eq!(
            r.mismatch, None,
            "from the checkpoint at cycle {}",
            cp.cycle
        );
        assert_eq!((r.from_cycle, r.skipped), (cp.cycle, 7));
        assert_eq!(r.cycles as usize, records.len() - cp.cycle as usize);
        let states = count(&records[cp.cycle as usize..cp.cycle as usize + 1], |r| {
            r.supervisor_state == 4
        });
        println!(
            "from checkpoint {}: {} cycles identical (in RUN: {})",
            cp.cycle,
            r.cycles,
            states == 1
        );
    }
    // A checkpoint that does not match what the run had is a mismatch at
    // that checkpoint (here: one byte of one changed).
    let mut bad = dump.clone();
    let k = bad.checkpoints.len() / 2;
    bad.checkpoints[k].bytes[100] ^= 0x10;
    let m = recording::replay(&bad, "test")
        .unwrap()
        .mismatch
        .expect("a changed checkpoint is a mismatch");
    assert_eq!(
        (m.cycle, m.field.as_str()),
        (bad.checkpoints[k].cycle, "checkpoint")
    );

    // One bit of one command, halfway through: replay must name it.
    let k = records.len() / 2;
    let k = k + records[k..]
        .iter()
        .position(|r| r.has(flags::COMMAND) && r.command.q[2] != 0.0)
        .unwrap();
    let mut bad = dump.clone();
    bad.records[k].command.q[2] = f64::from_bits(bad.records[k].command.q[2].to_bits() ^ 1);
    let report = recording::replay(&bad, "test").unwrap();
    let m = report.mismatch.expect("a flipped bit is a mismatch");
    assert_eq!((m.cycle, m.field.as_str()), (k as u64, "command.q[2]"));
    assert_eq!(report.cycles as usize, k + 1);
    println!("corrupted command: {m}");

    // A corrupted input (one recorded chunk target moved by 1 mm) must
    // change the replayed commands.
    let c = records
        .iter()
        .position(|r| {
            r.has(flags::CHUNK_OFFERED) && r.chunk_result == outcome::OK && r.cycle > 3000
        })
        .unwrap();
    let mut bad = dump.clone();
    bad.records[c].chunk_targets_m[0][0] += 0.001;
    let m = recording::replay(&bad, "test")
        .unwrap()
        .mismatch
        .expect("a changed chunk changes the commands");
    assert!(m.cycle >= c as u64, "{m}");
    println!("corrupted chunk at cycle {c}: {m}");
}

#[test]
fn a_window_that_starts_mid_run_replays_from_its_first_checkpoint() {
    let mut config = ndap_config();
    config.task.max_seconds = 1.0;
    let rec = record_episodes(&config, 500);
    let dump = dump_of(&config, &rec);
    assert_eq!(dump.records.len(), 500);
    let first = dump.first_cycle().unwrap();
    assert!(first > 0, "the run outlasted the ring");
    // One checkpoint every 50 cycles: the window holds 9 or 10.
    assert!(dump.checkpoints.len() >= 9, "{}", dump.checkpoints.len());
    let report = recording::replay(&dump, "test").unwrap();
    assert_eq!(report.mismatch, None);
    assert_eq!(report.from_cycle, dump.checkpoints[0].cycle);
    assert_eq!(report.skipped, report.from_cycle - first);
    assert!(report.skipped < 50);
    assert_eq!(report.cycles + report.skipped, 500);
    assert_eq!(
        report.checkpoints_matched as usize,
        dump.checkpoints.len() - 1
    );

    // Without a checkpoint (a window shorter than the spacing) it is
    // refused, not replayed wrongly.
    let mut short = dump.clone();
    let from = report.from_cycle - first;
    short.records.drain(..from as usize + 1);
    short.records.truncate(40);
    short.checkpoints.clear();
    match recording::replay(&short, "test") {
        Err(ReplayError::NoCheckpoint(c)) => assert_eq!(c, report.from_cycle + 1),
        other => panic!("expected NoCheckpoint, got {other:?}"),
    }
}
