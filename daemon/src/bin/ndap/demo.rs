//! `ndap demo`: ndap-sim and ndapd as separate processes over iceoryx2.

use anyhow::{Context, Result, bail};
use ndap_config::Config;
use ndap_daemon::client::ControlClient;
use ndap_daemon::control::state_name;
use ndap_daemon::status_text;
use ndap_rt::wire::{ControlRequest, control_op, control_result};
use std::path::PathBuf;
use std::process::Command;
use std::time::{Duration, Instant};

use crate::procs::{Proc, sibling_binary};

pub fn demo(config_path: Option<PathBuf>) -> Result<()> {
    let mut config = match &config_path {
        Some(p) => Config::load(p)?,
        None => Config::shipped_default(),
    };
    let instance = format!("demo-{}", std::process::id());
    config.ipc.instance = instance.clone();
    let file = std::env::temp_dir().join(format!("ndap-{instance}.toml"));
    std::fs::write(&file, config.to_toml_string())?;
    let sim_bin = sibling_binary("ndap-sim")?;
    let daemon_bin = sibling_binary("ndapd")?;
    println!(
        "ndap demo: {} on instance '{instance}'",
        config.robot.profile.name()
    );

    let mut sim = Proc {
        name: "ndap-sim",
        child: Command::new(&sim_bin)
            .args(["--config", file.to_str().unwrap(), "--realtime"])
            .spawn()
            .context("cannot start ndap-sim")?,
    };
    std::thread::sleep(Duration::from_millis(300));
    let mut daemon = Proc {
        name: "ndapd",
        child: Command::new(&daemon_bin)
            .args(["--config", file.to_str().unwrap()])
            .env(
                "NDAP_LOG",
                std::env::var("NDAP_LOG").unwrap_or_else(|_| "warn".into()),
            )
            .spawn()
            .context("cannot start ndapd")?,
    };

    // Wait for the daemon to go IDLE.
    let deadline = Instant::now() + Duration::from_secs(10);
    let mut client = loop {
        if let Ok(c) = ControlClient::connect(&instance) {
            break c;
        }
        if Instant::now() > deadline {
            bail!("ndapd did not come up within 10 s");
        }
        std::thread::sleep(Duration::from_millis(50));
    };
    let timeout = Duration::from_secs(2);
    loop {
        let s = client
            .call(&ControlRequest::new(control_op::STATUS), timeout)?
            .status;
        if state_name(s.supervisor_state) == "IDLE" {
            break;
        }
        if Instant::now() > deadline {
            bail!(
                "ndapd did not reach IDLE within 10 s (state {})",
                state_name(s.supervisor_state)
            );
        }
        std::thread::sleep(Duration::from_millis(50));
    }

    let targets_mm = [
        [100.0, 100.0],
        [412.0, 100.0],
        [412.0, 412.0],
        [100.0, 412.0],
        [256.0, 256.0],
    ];
    let mut worst_mm: f64 = 0.0;
    for [x, y] in targets_mm {
        let mut r = ControlRequest::new(control_op::GOTO);
        r.x = x * 1e-3;
        r.y = y * 1e-3;
        let resp = client.call(&r, timeout)?;
        if resp.result != control_result::OK {
            bail!("goto ({x}, {y}) refused: {}", resp.message.as_str());
        }
        let started = Instant::now();
        if state_name(resp.status.supervisor_state) != "GOTO" {
            bail!(
                "goto ({x}, {y}) accepted but the daemon is in {}",
                state_name(resp.status.supervisor_state)
            );
        }
        let s = loop {
            std::thread::sleep(Duration::from_millis(20));
            let s = client
                .call(&ControlRequest::new(control_op::STATUS), timeout)?
                .status;
            let name = state_name(s.supervisor_state);
            if name == "HOLD" || name == "FAULT" || started.elapsed() > Duration::from_secs(10) {
                break s;
            }
        };
        let err = ((s.ee_xy[0] * 1e3 - x).powi(2) + (s.ee_xy[1] * 1e3 - y).powi(2)).sqrt();
        worst_mm = worst_mm.max(err);
        println!(
            "goto ({x:>5.1}, {y:>5.1}) mm -> pusher at ({:>6.1}, {:>6.1}) mm, error {err:.2} mm, {:.2} s, state {}",
            s.ee_xy[0] * 1e3,
            s.ee_xy[1] * 1e3,
            started.elapsed().as_secs_f64(),
            state_name(s.supervisor_state)
        );
        if state_name(s.supervisor_state) == "FAULT" {
            bail!(
                "the daemon faulted: {} (robot: {})",
                s.last_fault_reason.as_str(),
                ndap_rt::wire::fault::name(s.robot_fault_code)
            );
        }
    }
    let status = client
        .call(&ControlRequest::new(control_op::STATUS), timeout)?
        .status;
    println!("\n{}\n", status_text::to_text(&instance, &status));
    println!(
        "summary: {} gotos, worst final error {worst_mm:.2} mm",
        targets_mm.len()
    );
    drop(client);
    let d = daemon.terminate()?;
    let s = sim.terminate()?;
    let _ = std::fs::remove_file(&file);
    println!("stopped: ndapd {d}, ndap-sim {s}");
    if !d.success() {
        bail!("ndapd exited with {d}");
    }
    Ok(())
}
