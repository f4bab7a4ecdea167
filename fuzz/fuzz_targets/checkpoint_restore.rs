//! Restoring a controller from an arbitrary checkpoint payload (what
//! `ndap replay` does with the first checkpoint of a mid-run dump).
//!
//! Properties: `Controller::from_checkpoint` never panics, on either
//! profile; what it accepts saves again without error, and restoring that
//! save and saving once more gives the same bytes (save ∘ restore is a
//! projection onto the canonical encoding). Input: the checkpoint's cycle
//! (4 bytes, kept below 2^20 so that ruckig's cache, whose call count it
//! bounds, rebuilds in well under a second), the profile (1 byte), then
//! the payload. Seed with real checkpoints (docs/fuzzing.md).

#![no_main]

use libfuzzer_sys::fuzz_target;
use ndap_config::{Config, RobotProfile};
use ndap_daemon::controller::Controller;
use ndap_rt::recorder::{CHECKPOINT_BYTES, Checkpoint};
use std::sync::OnceLock;

fn configs() -> &'static [Config; 2] {
    static CONFIGS: OnceLock<[Config; 2]> = OnceLock::new();
    CONFIGS.get_or_init(|| {
        let panda = Config::shipped_default();
        let mut gantry = panda.clone();
        gantry.robot.profile = RobotProfile::Gantry2;
        [panda, gantry]
    })
}

fuzz_target!(|data: &[u8]| {
    if data.len() < 5 {
        return;
    }
    let cycle = u32::from_le_bytes([data[0], data[1], data[2], data[3]]) & 0xF_FFFF;
    let config = &configs()[usize::from(data[4] & 1)];
    let rest = &data[5..];
    let mut cp = Box::new(Checkpoint::zeroed());
    cp.cycle = u64::from(cycle);
    let n = rest.len().min(CHECKPOINT_BYTES);
    cp.bytes[..n].copy_from_slice(&rest[..n]);
    cp.len = n as u32;
    let Ok(controller) = Controller::from_checkpoint(config, &cp) else {
        return;
    };
    let mut saved = Box::new(Checkpoint::zeroed());
    controller
        .save_checkpoint(&mut saved)
        .expect("a restored controller fits a checkpoint");
    let again = Controller::from_checkpoint(config, &saved)
        .unwrap_or_else(|e| panic!("its own save does not restore: {e}"));
    let mut twice = Box::new(Checkpoint::zeroed());
    again.save_checkpoint(&mut twice).expect("fits");
    assert!(twice.payload() == saved.payload(), "save ∘ restore is not idempotent");
});
