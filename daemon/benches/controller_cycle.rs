//! What one controller cycle costs, and what the flight recorder adds to
//! it: the panda7 controller on a state that follows every command
//! exactly, in HOLD (ruckig samples its cached trajectory) and in GOTO
//! towards a target that moves every 100 cycles (IK and a ruckig
//! recalculation then), each without and with the recorder attached (a
//! record per cycle and a checkpoint every 1000 cycles, amortised in the
//! numbers). Also the checkpoint's encoding on its own, and a GOTO cycle
//! that catches up on 19 or 100 missed periods every time (what the cycle
//! after a stall costs: ruckig sampled once per missed period).
//!
//! `cargo bench -p ndap-daemon --bench controller_cycle`

use criterion::{Criterion, criterion_group, criterion_main};
use ndap_config::Config;
use ndap_daemon::controller::Controller;
use ndap_rt::profile::{kinematics_for, settle_ik};
use ndap_rt::recorder::{Checkpoint, FlightRecorder};
use ndap_rt::supervisor::{Request, SupervisorState};
use ndap_rt::wire::{ABI_VERSION, RobotState};
use std::hint::black_box;

/// A controller and an arm that is wherever it was last commanded.
struct Rig {
    controller: Controller,
    state: RobotState,
    cycles: u64,
    goto: bool,
    /// Periods each cycle stands for (1 on time).
    periods: u64,
}

impl Rig {
    fn new(recorder: bool, goto: bool, periods: u64) -> Self {
        let config = Config::shipped_default();
        let mut kin = kinematics_for(&config.robot);
        let mut state = RobotState::zeroed();
        state.abi_version = ABI_VERSION;
        state.n_joints = 7;
        state.q = settle_ik(&mut kin, [0.25, 0.25]).expect("IK settles at the table centre");
        state.ee_xy = [0.25, 0.25];
        state.object_valid = 1;
        state.object_pose = [0.3, 0.3, 0.5];
        let mut controller = Controller::new(&config);
        if recorder {
            // A 10 s ring as ndapd's default: a checkpoint every 1000 cycles.
            // The writer holds the ring.
            let rec = FlightRecorder::new(10_000);
            controller.attach_recorder(rec.writer().expect("one writer"));
        }
        let mut rig = Self {
            controller,
            state,
            cycles: 0,
            goto,
            periods: 1,
        };
        for _ in 0..100 {
            rig.cycle();
        }
        rig.periods = periods;
        assert_eq!(rig.controller.supervisor().state(), SupervisorState::Idle);
        rig
    }

    fn cycle(&mut self) {
        if self.goto && self.cycles.is_multiple_of(100) && self.cycles > 0 {
            let k = (self.cycles / 100) % 4;
            let target = [0.2 + 0.03 * k as f64, 0.25 + 0.02 * (k % 2) as f64];
            let _ = self.controller.request(Request::Goto(target), &mut |_| {});
        }
        self.cycles += 1;
        self.state.seq += 1;
        self.controller.note_periods(self.periods);
        if let Some(c) = self.controller.cycle(Some(&self.state), &mut |_| {}) {
            self.state.q = c.q;
            self.state.dq = c.dq;
        }
    }
}

fn controller(c: &mut Criterion) {
    for (name, goto) in [("hold", false), ("goto_every_100_cycles", true)] {
        for (rec_name, recorder) in [("no_recorder", false), ("recorder", true)] {
            let mut rig = Rig::new(recorder, goto, 1);
            c.bench_function(&format!("controller/cycle/{name}/{rec_name}"), |b| {
                b.iter(|| rig.cycle())
            });
        }
    }
    for missed in [19u64, 100] {
        let mut rig = Rig::new(false, true, missed + 1);
        c.bench_function(
            &format!("controller/cycle/goto_every_100_cycles/catching_up_{missed}_periods"),
            |b| b.iter(|| rig.cycle()),
        );
    }
    let rig = Rig::new(false, true, 1);
    let mut checkpoint = Box::new(Checkpoint::zeroed());
    c.bench_function("controller/checkpoint_encode", |b| {
        b.iter(|| {
            rig.controller
                .save_checkpoint(black_box(&mut checkpoint))
                .expect("fits")
        })
    });
}

criterion_group!(benches, controller);
criterion_main!(benches);
