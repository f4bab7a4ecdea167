//! A file that names insert-t gets insert-t's settings for what it leaves
//! out, not push-t's (config/src/task_defaults.rs).

use ndap_config::{Config, PlannerConfig, TaskConfig, TaskName};

fn parse(text: &str) -> Config {
    Config::from_toml_str(text, "test.toml").unwrap()
}

#[test]
fn naming_insert_t_alone_gives_its_region_and_its_shipped_policy() {
    let c = parse("[task]\nname = \"insert-t\"\n");
    let shipped = TaskConfig::defaults_for(TaskName::InsertT);
    assert_eq!(c.task, shipped);
    assert_ne!(
        c.task.region,
        TaskConfig::default().region,
        "insert-t's region is not push-t's"
    );
    assert_eq!(
        c.planner.policy_weights,
        PlannerConfig::shipped_policy_path(TaskName::InsertT)
    );
    assert_eq!(
        c.planner.policy_candidates, 1,
        "insert-t's policy runs alone"
    );
    // A count the file gives is kept.
    let own = parse("[task]\nname = \"insert-t\"\n[planner]\npolicy_candidates = 3\n");
    assert_eq!(own.planner.policy_candidates, 3);
}

#[test]
fn the_file_s_own_task_values_win_field_by_field() {
    let c = parse(
        "[task]\nname = \"insert-t\"\nmax_seconds = 45.0\n[task.region]\nx_mm = 330.0\n\
         [planner]\npolicy_weights = \"mine.safetensors\"\n",
    );
    let shipped = TaskConfig::defaults_for(TaskName::InsertT);
    assert_eq!(c.task.max_seconds, 45.0);
    assert_eq!(c.task.region.x_mm, 330.0);
    // The values the file left out are insert-t's, not push-t's.
    assert_eq!(c.task.region.y_mm, shipped.region.y_mm);
    assert_eq!(c.task.region.theta_deg, shipped.region.theta_deg);
    assert_eq!(
        c.task.region.half_width_theta_deg,
        shipped.region.half_width_theta_deg
    );
    assert_eq!(c.planner.policy_weights, "mine.safetensors");
}

#[test]
fn push_t_files_are_unchanged() {
    assert_eq!(parse(""), parse("[task]\nname = \"push-t\"\n"));
    assert_eq!(parse("").task, TaskConfig::default());
    let shipped = Config::shipped_default();
    let mut reparsed = parse(&shipped.to_toml_string());
    reparsed.base_dir = shipped.base_dir.clone();
    assert_eq!(reparsed, shipped);
}

#[test]
fn a_written_insert_t_config_reads_back_the_same() {
    // Tools write derived configs for their child processes; the filled
    // values must survive the round trip.
    let c = parse("[task]\nname = \"insert-t\"\n");
    assert_eq!(parse(&c.to_toml_string()), c);
}

#[test]
fn bad_values_in_an_insert_t_file_are_still_named() {
    let e = Config::from_toml_str(
        "[task]\nname = \"insert-t\"\n[task.region]\nx_mm = \"far\"\n",
        "it.toml",
    )
    .unwrap_err()
    .to_string();
    assert!(e.contains("it.toml") && e.contains("x_mm"), "{e}");
}
