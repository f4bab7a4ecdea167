//! Defaults that depend on the task a file names.
//!
//! serde fills a missing field from its type's `Default`, which is push-t's:
//! a file that says only `[task] name = "insert-t"` would otherwise get
//! push-t's few-shot region (which overlaps insert-t's fixture) and push-t's
//! policy, and the daemon would refuse the policy at start-up or, worse,
//! reset blocks into the fixture. So after parsing, every task field the
//! file leaves out is taken from [`TaskConfig::defaults_for`] of the named
//! task, field by field (a file that sets only `task.region.x_mm` keeps
//! insert-t's other region values), and a missing `planner.policy_weights`
//! names the task's shipped policy ([`TaskName::shipped_policy`]), and a
//! missing `planner.policy_candidates` its shipped count
//! ([`TaskName::shipped_policy_candidates`]), the way
//! [`Config::select_task`] does for `--task`.

use crate::schema::{Config, PlannerConfig, TaskConfig, TaskName};

/// Fills `config`'s task-dependent fields that `given` (the file's own
/// table) leaves out. Push-t's defaults are serde's already.
pub(crate) fn fill(config: &mut Config, given: &toml::Table) -> Result<(), String> {
    let task = config.task.name;
    if task == TaskName::PushT {
        // The types' `Default`s are push-t's settings.
        return Ok(());
    }
    let mut merged = toml::Table::try_from(TaskConfig::defaults_for(task))
        .map_err(|e| format!("task defaults of {}: {e}", task.name()))?;
    if let Some(toml::Value::Table(own)) = given.get("task") {
        overlay(&mut merged, own);
    }
    config.task = merged
        .try_into()
        .map_err(|e| format!("[task] over {}'s defaults: {e}", task.name()))?;
    let policy_given = matches!(
        given.get("planner"),
        Some(toml::Value::Table(p)) if p.contains_key("policy_weights")
    );
    if !policy_given {
        config.planner.policy_weights = PlannerConfig::shipped_policy_path(task);
    }
    let candidates_given = matches!(
        given.get("planner"),
        Some(toml::Value::Table(p)) if p.contains_key("policy_candidates")
    );
    if !candidates_given {
        config.planner.policy_candidates = task.shipped_policy_candidates();
    }
    Ok(())
}

/// `own` over `base`, recursively for tables: the file's values win.
fn overlay(base: &mut toml::Table, own: &toml::Table) {
    for (key, value) in own {
        match (base.get_mut(key), value) {
            (Some(toml::Value::Table(b)), toml::Value::Table(o)) => overlay(b, o),
            _ => {
                base.insert(key.clone(), value.clone());
            }
        }
    }
}
