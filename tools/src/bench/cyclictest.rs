//! cyclictest (rt-tests), the machine's timing floor, run as a child
//! process at the same rate, priority and CPU as the loop it is compared
//! with, and read back as a histogram.

use super::children::{self, installed};
use crate::child_process::Proc;
use anyhow::{Context, Result, bail};
use ndap_rt::stats::Histogram;
use std::path::{Path, PathBuf};
use std::time::Duration;

/// Histogram range of cyclictest, µs; later wake-ups only count in its max.
const HISTOGRAM_US: u32 = 5000;

pub const INSTALL_HINT: &str =
    "cyclictest is not installed (Debian/Ubuntu: apt-get install rt-tests); its column is skipped";

pub struct Cyclictest {
    child: Proc,
    output: PathBuf,
    period_us: u32,
}

pub struct CyclictestResult {
    pub latency: Histogram,
    /// Wake-ups at least one period late (the next deadline was missed).
    pub over_period: u64,
}

impl Cyclictest {
    /// Starts cyclictest for `seconds`, or returns None if it is not installed.
    pub fn start(
        rate_hz: u32,
        priority: u8,
        cpu: Option<u32>,
        seconds: f64,
        output: &Path,
    ) -> Result<Option<Self>> {
        if !installed("cyclictest") {
            return Ok(None);
        }
        let period_us = 1_000_000 / rate_hz;
        let loops = (seconds * f64::from(rate_hz)).ceil() as u64;
        let mut args = vec![
            "-m".to_string(),
            "-q".into(),
            format!("-h{HISTOGRAM_US}"),
            format!("-p{priority}"),
            format!("-i{period_us}"),
            format!("-l{loops}"),
        ];
        if let Some(c) = cpu {
            args.push(format!("-a{c}"));
        }
        // The histogram goes to a file: it is larger than a pipe's buffer,
        // and cyclictest writes it only at the end.
        let out = std::fs::File::create(output)
            .with_context(|| format!("cannot create {}", output.display()))?;
        let child = children::spawn(
            "cyclictest",
            Path::new("cyclictest"),
            &args,
            (out.try_clone()?.into(), out.into()),
            None,
        )?;
        Ok(Some(Self {
            child,
            output: output.to_path_buf(),
            period_us,
        }))
    }

    /// Waits (up to `timeout`) for the run to end, stopping it with SIGINT
    /// (cyclictest then prints what it has) if it is still going.
    pub fn finish(mut self, timeout: Duration) -> Result<CyclictestResult> {
        let status = match self.child.wait_for_exit(timeout) {
            Some(s) => Some(s),
            None => self.child.stop_with(libc::SIGINT).status(),
        };
        match status {
            Some(s) if s.success() || s.code() == Some(0) => {}
            Some(s) => bail!("cyclictest exited with {s} (it needs root or CAP_SYS_NICE for -p)"),
            None => bail!("cyclictest did not stop within 5 s of SIGINT; killed"),
        }
        let text = std::fs::read_to_string(&self.output)
            .with_context(|| format!("cannot read {}", self.output.display()))?;
        Ok(parse(&text, self.period_us))
    }
}

/// cyclictest's histogram lines (`<µs> <count>` per bucket) and its
/// `# Max Latencies:` line, for samples beyond the histogram's range.
fn parse(text: &str, period_us: u32) -> CyclictestResult {
    let mut h = Histogram::new();
    let mut over_period = 0;
    let mut max_us = 0u64;
    for line in text.lines() {
        if let Some(rest) = line.strip_prefix("# Max Latencies:") {
            max_us = rest.trim().parse().unwrap_or(0);
            continue;
        }
        if let Some(rest) = line.strip_prefix("# Histogram Overflows:") {
            over_period += rest.trim().parse::<u64>().unwrap_or(0);
            continue;
        }
        let mut cols = line.split_whitespace();
        if let (Some(b), Some(c)) = (cols.next(), cols.next())
            && let (Ok(us), Ok(n)) = (b.parse::<u64>(), c.parse::<u64>())
        {
            h.record_n(us * 1000, n);
            if us >= u64::from(period_us) {
                over_period += n;
            }
        }
    }
    // Overflowed samples only show up in the maximum: record that one.
    if max_us * 1000 > h.max() {
        h.record(max_us * 1000);
    }
    CyclictestResult {
        latency: h,
        over_period,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_the_histogram_and_the_overflow_maximum() {
        let text = "000010 000005\n000020 000003\n001200 000002\n# Total: 000000010\n# Max Latencies: 07000\n# Histogram Overflows: 00001\n";
        let r = parse(text, 1000);
        // 5 + 3 + 2 samples in range, plus the overflowed maximum.
        assert_eq!(r.latency.count(), 11);
        assert_eq!(r.latency.max(), 7_000_000);
        assert_eq!(r.over_period, 3);
    }
}
