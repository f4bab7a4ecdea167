//! Where episodes start: the `--region` option of `collect` and `eval`, the
//! reset distribution's description stored with a data set, and the seeded
//! initial states, from the task's reset distribution or uniform in a
//! policy's support region R.

use anyhow::{Context, Result, bail};
use ndap_config::{Config, RegionConfig, ResetDistribution, TaskConfig};
use ndap_models::region::SupportRegion;
use ndap_sim::episode::{InitialState, initial_state_with_block, sample_initial_state};

/// Where initial block poses come from: `config` ([task.region] of the
/// config), `reference` (the full Push-T reset distribution), or an
/// explicit box `X,Y,THETA,HX,HY,HTHETA` (mm, mm, deg, half widths).
pub fn parse_region(spec: &str, config: &Config) -> Result<TaskConfig> {
    let mut task = config.task.clone();
    match spec {
        "config" => task.reset = ResetDistribution::Region,
        "reference" | "full" => task.reset = ResetDistribution::Reference,
        box_spec => {
            let v: Vec<f64> = box_spec
                .split(',')
                .map(|x| x.trim().parse::<f64>())
                .collect::<Result<_, _>>()
                .ok()
                .filter(|v: &Vec<f64>| v.len() == 6)
                .with_context(|| {
                    format!(
                        "--region {box_spec:?}: expected `config`, `reference`, or six numbers \
                         X_MM,Y_MM,THETA_DEG,HALF_X_MM,HALF_Y_MM,HALF_THETA_DEG"
                    )
                })?;
            task.reset = ResetDistribution::Region;
            task.region = RegionConfig {
                x_mm: v[0],
                y_mm: v[1],
                theta_deg: v[2],
                half_width_x_mm: v[3],
                half_width_y_mm: v[4],
                half_width_theta_deg: v[5],
            };
            let mut check = config.clone();
            check.task = task.clone();
            if let Err(problems) = check.validate() {
                let list: Vec<String> = problems.iter().map(|p| p.to_string()).collect();
                bail!("--region {box_spec:?}: {}", list.join("; "));
            }
        }
    }
    Ok(task)
}

/// A short description of a reset distribution, stored in the set's metadata.
pub fn describe_reset(task: &TaskConfig) -> String {
    match task.reset {
        ResetDistribution::Reference => "reference".into(),
        ResetDistribution::Region => {
            let r = &task.region;
            format!(
                "region {},{},{},{},{},{}",
                r.x_mm,
                r.y_mm,
                r.theta_deg,
                r.half_width_x_mm,
                r.half_width_y_mm,
                r.half_width_theta_deg
            )
        }
    }
}

/// Initial states for seeds `seed..seed+n`.
pub fn initial_states(task: &TaskConfig, seed: u64, n: usize) -> Vec<(u64, InitialState)> {
    (0..n as u64)
        .map(|i| (seed + i, sample_initial_state(task, seed + i)))
        .collect()
}

/// Rejections allowed per start before R is called unsampleable.
const MAX_SUPPORT_DRAWS: usize = 100_000;

/// Initial states for seeds `seed..seed+n` with the block uniform in `r`
/// (the policy's R, hull + margin) and the pusher from the task's reset
/// distribution; also the total number of rejected block draws.
pub fn support_initial_states(
    task: &TaskConfig,
    r: &SupportRegion,
    seed: u64,
    n: usize,
) -> Result<(Vec<(u64, InitialState)>, usize)> {
    let mut rejected = 0;
    let mut out = Vec::with_capacity(n);
    for s in seed..seed + n as u64 {
        let (block, rej) = r.sample_seeded(s, MAX_SUPPORT_DRAWS).with_context(|| {
            format!("seed {s}: no draw of {MAX_SUPPORT_DRAWS} landed in the support region")
        })?;
        rejected += rej;
        out.push((s, initial_state_with_block(task, block, s)));
    }
    Ok((out, rejected))
}
