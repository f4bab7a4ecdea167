//! The flight recorder on a recorded NDAP episode: the lockstep rig runs
//! the simulator core and the daemon's controller with the shipped NDAP
//! planner; the recorder ring is dumped to a file, read back, and replayed
//! through a fresh controller, which must reproduce every command bit for
//! bit. A corrupted record must make the replay report a mismatch.

use ndap_config::{Config, PlannerMethod};
use ndap_daemon::lockstep::LockstepRig;
use ndap_daemon::planning::load_planner;
use ndap_daemon::recording::{self, ReplayError};
use ndap_rt::recorder::{
    self, CycleRecord, Dump, FlightRecorder, flags, outcome, read_dump, write_dump,
};
use ndap_sim::episode::sample_initial_state;
use std::sync::Arc;

fn ndap_config() -> Config {
    let mut c = Config::shipped_default();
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
    let path = std::env::temp_dir().join(format!("ndap-fr-test-{}.ndaprec", std::process::id()));
    let header = recording::header_for(config, rec.capacity(), recorder::reason::TEST);
    write_dump(&path, &header, &w.values).unwrap();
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
fn a_window_that_starts_mid_run_is_refused_not_replayed_wrongly() {
    let mut config = ndap_config();
    config.task.max_seconds = 1.0;
    let rec = record_episodes(&config, 500);
    let dump = dump_of(&config, &rec);
    assert_eq!(dump.records.len(), 500);
    match recording::replay(&dump, "test") {
        Err(ReplayError::NotFromStart(first)) => assert!(first > 0),
        other => panic!("expected NotFromStart, got {other:?}"),
    }
}
