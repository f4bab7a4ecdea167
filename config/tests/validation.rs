//! Config errors, each kind, with the messages an operator sees.

use ndap_config::{Config, ConfigError, RobotProfile, SHIPPED_GANTRY2_TOML, Trigger};

fn invalid(text: &str) -> Vec<String> {
    match Config::from_toml_str(text, "test.toml") {
        Err(ConfigError::Invalid { problems, .. }) => {
            problems.iter().map(|p| p.to_string()).collect()
        }
        other => panic!("expected an Invalid error, got {other:?}"),
    }
}

#[test]
fn shipped_configs_are_valid() {
    let c = Config::shipped_default();
    assert_eq!(c.robot.profile, RobotProfile::Panda7);
    assert_eq!(c.servo_loop.rate_hz, 1000);
    assert_eq!(c.servo_loop.trigger, Trigger::Clock);
    let g = Config::from_toml_str(SHIPPED_GANTRY2_TOML, "gantry2.toml").unwrap();
    assert_eq!(g.robot.profile, RobotProfile::Gantry2);
    // The files on disk are the ones compiled in.
    let mut on_disk = Config::load(concat!(env!("CARGO_MANIFEST_DIR"), "/ndap.toml")).unwrap();
    on_disk.base_dir = c.base_dir.clone();
    assert_eq!(on_disk, c);
}

#[test]
fn empty_file_takes_the_defaults() {
    let c = Config::from_toml_str("", "empty.toml").unwrap();
    assert_eq!(c, Config::from_toml_str(&c.to_toml_string(), "x").unwrap());
    assert_eq!(c.ipc.instance, "default");
}

#[test]
fn out_of_range_names_field_value_and_range() {
    let msgs = invalid("[loop]\nrate_hz = 0\n");
    assert_eq!(msgs, vec!["loop.rate_hz = 0: must be in 10..=10000"]);
    let msgs = invalid("[planner]\npolicy_candidates = 0\n");
    assert_eq!(
        msgs,
        vec!["planner.policy_candidates = 0: must be in 1..=64"]
    );
    let msgs = invalid("[planner]\nselect_dynamics_weights = \"\"\n");
    assert_eq!(
        msgs,
        vec!["planner.select_dynamics_weights = \"\": must name a weights file"]
    );
    let msgs = invalid("[planner]\nfallback_ticks = 0\n");
    assert_eq!(msgs, vec!["planner.fallback_ticks = 0: must be in 1..=600"]);
}

#[test]
fn every_problem_is_reported_at_once() {
    let msgs = invalid(
        "[loop]\nrate_hz = 20000\npriority = 0\n[robot]\nlimit_scale = 2.0\n\
         [safety]\nstale_cycles = 0\n[task.region]\nhalf_width_theta_deg = -1.0\n",
    );
    assert_eq!(msgs.len(), 5, "{msgs:#?}");
    assert!(msgs.contains(&"loop.priority = 0: must be in 1..=99".to_string()));
    assert!(msgs.contains(&"robot.limit_scale = 2: must be in 0.05..=1".to_string()));
    assert!(msgs.contains(&"safety.stale_cycles = 0: must be in 1..=10000".to_string()));
    assert!(
        msgs.iter()
            .any(|m| m.starts_with("task.region.half_width_theta_deg"))
    );
}

#[test]
fn nan_is_out_of_range() {
    let msgs = invalid("[robot]\nlimit_scale = nan\n");
    assert_eq!(msgs, vec!["robot.limit_scale = NaN: must be in 0.05..=1"]);
}

#[test]
fn cross_field_rule_names_both_fields() {
    let msgs = invalid("[sim]\nrate_hz = 100\nservo_bandwidth_hz = 20.0\n");
    assert_eq!(msgs.len(), 1);
    assert!(msgs[0].contains("sim.servo_bandwidth_hz") && msgs[0].contains("sim.rate_hz"));
    // A replan that committed its whole horizon would plan nothing.
    let msgs = invalid("[mppi]\nhorizon_steps = 3\ncommitted_steps = 3\n");
    assert_eq!(msgs.len(), 1, "{msgs:#?}");
    assert!(msgs[0].contains("mppi.committed_steps") && msgs[0].contains("mppi.horizon_steps"));
    assert_eq!(
        invalid("[mppi]\ncommitted_steps = 5\n"),
        vec!["mppi.committed_steps = 5: must be in 0..=4"]
    );
}

#[test]
fn bad_instance_name() {
    let msgs = invalid("[ipc]\ninstance = \"a/b\"\n");
    assert_eq!(
        msgs,
        vec!["ipc.instance = \"a/b\": must be 1..=32 characters of [A-Za-z0-9_-]"]
    );
}

#[test]
fn unknown_field_is_refused_with_its_name() {
    let err = Config::from_toml_str("[loop]\nrate = 5\n", "t.toml").unwrap_err();
    let msg = err.to_string();
    assert!(matches!(err, ConfigError::Parse { .. }));
    assert!(msg.contains("t.toml") && msg.contains("rate"), "{msg}");
    assert!(
        msg.contains("rate_hz"),
        "should list the valid fields: {msg}"
    );
}

#[test]
fn unknown_enum_value_lists_valid_ones() {
    let msg = Config::from_toml_str("[robot]\nprofile = \"ur5\"\n", "t.toml")
        .unwrap_err()
        .to_string();
    assert!(
        msg.contains("ur5") && msg.contains("panda7") && msg.contains("gantry2"),
        "{msg}"
    );
}

#[test]
fn wrong_type_names_the_field() {
    let msg = Config::from_toml_str("[loop]\nrate_hz = \"fast\"\n", "t.toml")
        .unwrap_err()
        .to_string();
    assert!(msg.contains("rate_hz"), "{msg}");
}

#[test]
fn missing_file_names_the_file() {
    let msg = Config::load("/nonexistent/ndap.toml")
        .unwrap_err()
        .to_string();
    assert!(msg.contains("/nonexistent/ndap.toml"), "{msg}");
}

#[test]
fn physics_knobs_default_to_the_gym_pusht_match() {
    let p = Config::shipped_default().sim.physics;
    assert_eq!((p.pusher_friction, p.wall_friction), (0.0, 0.0));
    assert_eq!((p.com_offset_x_mm, p.com_offset_y_mm), (0.0, 0.0));
    assert_eq!((p.inertia_scale, p.pusher_radius_mm), (1.0, 15.0));
    assert!(p.wipe_velocity);
    assert_eq!(p.damping_per_s, 0.0);
    assert_eq!(p, ndap_config::PhysicsConfig::default());
}

#[test]
fn physics_knobs_out_of_range_name_the_field_and_range() {
    let msgs = invalid(
        "[sim.physics]\npusher_friction = 3.0\ncom_offset_y_mm = -25.0\n\
         inertia_scale = 0.0\npusher_radius_mm = 21.0\n",
    );
    assert_eq!(
        msgs,
        vec![
            "sim.physics.pusher_friction = 3: must be in 0..=2",
            "sim.physics.com_offset_y_mm = -25: must be in -20..=20",
            "sim.physics.inertia_scale = 0: must be in 0.25..=4",
            "sim.physics.pusher_radius_mm = 21: must be in 5..=20",
        ]
    );
}

#[test]
fn damping_without_turning_the_wipe_off_is_refused() {
    let msgs = invalid("[sim.physics]\ndamping_per_s = 10.0\n");
    assert_eq!(msgs.len(), 1);
    assert!(
        msgs[0].starts_with(
            "sim.physics.damping_per_s = 10: applies only with sim.physics.wipe_velocity = false"
        ),
        "{msgs:?}"
    );
    let ok = Config::from_toml_str(
        "[sim.physics]\nwipe_velocity = false\ndamping_per_s = 10.0\n",
        "t.toml",
    );
    assert!(ok.is_ok());
}

#[test]
fn cpu_partition_rules_name_the_field_and_what_is_valid() {
    // The planner and the control threads keep off the servo's CPU.
    let msgs = invalid("[loop]\ncpu = 1\ncontrol_cpus = [0, 1]\n[planner]\ncpu = 1\n");
    assert_eq!(msgs.len(), 2, "{msgs:#?}");
    assert!(
        msgs[0].starts_with("loop.control_cpus = [0, 1]: must not hold loop.cpu (1)"),
        "{msgs:#?}"
    );
    assert!(
        msgs[1].starts_with("planner.cpu = 1: must differ from loop.cpu (1)"),
        "{msgs:#?}"
    );
    let msgs = invalid("[loop]\ncontrol_cpus = [0, 0]\n");
    assert_eq!(
        msgs,
        vec!["loop.control_cpus = [0, 0]: must list each CPU once"]
    );
    let msgs = invalid("[loop]\ncontrol_cpus = [2000]\n[sim]\ncpu = 4096\n");
    assert_eq!(
        msgs,
        vec![
            "loop.control_cpus[0] = 2000: must be in 0..=1023",
            "sim.cpu = 4096: must be in 0..=1023"
        ]
    );
    // The simulator may share the servo's CPU: that is the partition.
    let c = Config::from_toml_str(
        "[loop]\ncpu = 1\ncontrol_cpus = [0]\n[planner]\ncpu = 0\n[sim]\ncpu = 1\n",
        "ok.toml",
    )
    .unwrap();
    assert_eq!((c.servo_loop.cpu, c.sim.cpu), (Some(1), Some(1)));
    assert_eq!(c, Config::from_toml_str(&c.to_toml_string(), "x").unwrap());
}
