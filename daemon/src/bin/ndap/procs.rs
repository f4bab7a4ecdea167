//! Child processes the tool starts: found next to the ndap binary, and
//! never left behind.

use anyhow::{Context, Result, bail};
use std::path::PathBuf;
use std::process::{Child, Command};
use std::time::{Duration, Instant};

/// Kills the child on drop, so the demo never leaves processes behind.
pub struct Proc {
    pub name: &'static str,
    pub child: Child,
}

impl Proc {
    pub fn terminate(&mut self) -> Result<std::process::ExitStatus> {
        // SIGTERM first: both processes stop cleanly on it.
        unsafe { libc::kill(self.child.id() as i32, libc::SIGTERM) };
        let deadline = Instant::now() + Duration::from_secs(5);
        while Instant::now() < deadline {
            if let Some(status) = self.child.try_wait()? {
                return Ok(status);
            }
            std::thread::sleep(Duration::from_millis(20));
        }
        self.child.kill()?;
        bail!("{} did not stop within 5 s of SIGTERM; killed", self.name)
    }
}

impl Drop for Proc {
    fn drop(&mut self) {
        if let Ok(None) = self.child.try_wait() {
            let _ = self.child.kill();
            let _ = self.child.wait();
        }
    }
}

pub fn sibling_binary(name: &str) -> Result<PathBuf> {
    let exe = std::env::current_exe()?;
    let dir = exe.parent().context("the ndap binary has no directory")?;
    // Under `cargo run`, make sure the sibling binaries are built and current.
    if let Ok(cargo) = std::env::var("CARGO") {
        let profile = if dir.ends_with("release") {
            vec!["--release"]
        } else {
            vec![]
        };
        let status = Command::new(cargo)
            .args([
                "build",
                "--quiet",
                "-p",
                "ndap-sim",
                "-p",
                "ndap-daemon",
                "--bins",
            ])
            .args(profile)
            .status()
            .context("cannot run cargo to build ndap-sim and ndapd")?;
        if !status.success() {
            bail!("building ndap-sim and ndapd failed");
        }
    }
    let path = dir.join(name);
    if !path.exists() {
        bail!(
            "{} not found next to ndap; build it with `cargo build --release --workspace`",
            path.display()
        );
    }
    Ok(path)
}
