//! The wire layout documented in docs/wire.md is the layout in the code.
//!
//! The test parses every `### <Type>` table in the document and compares
//! each row's field name and byte offset with `core::mem::offset_of!`, and
//! the documented size with `size_of`. Changing a struct without updating the
//! document (or the reverse) fails here.

use iceoryx2::prelude::ZeroCopySend;
use ndap_rt::wire::*;
use std::mem::{offset_of, size_of, size_of_val};

macro_rules! layout {
    ($ty:ty { $($field:ident),* $(,)? }) => {{
        // SAFETY: every wire type is plain old data; all-zero is a valid value.
        let v: $ty = unsafe { core::mem::zeroed() };
        (
            stringify!($ty),
            size_of::<$ty>(),
            vec![$((stringify!($field), offset_of!($ty, $field), size_of_val(&v.$field))),*],
        )
    }};
}

type Layout = (&'static str, usize, Vec<(&'static str, usize, usize)>);

fn code_layouts() -> Vec<Layout> {
    vec![
        layout!(RobotState {
            abi_version,
            n_joints,
            seq,
            stamp_ns,
            sim_time_ns,
            q,
            dq,
            tau,
            gripper_width,
            gripper_force,
            ee_xy,
            object_pose,
            coverage,
            last_command_seq,
            rejected_commands,
            missed_commands,
            total_missed_commands,
            object_valid,
            status_flags,
            fault_code,
            episode,
            reserved
        }),
        layout!(JointCommand {
            abi_version,
            n_joints,
            seq,
            stamp_ns,
            state_seq,
            q,
            dq,
            gripper_width,
            gripper_speed,
            mode_flags,
            reserved
        }),
        layout!(ControlRequest {
            abi_version,
            op,
            seq,
            stamp_ns,
            x,
            y,
            text
        }),
        layout!(LatencySummary {
            count,
            p50_ns,
            p99_ns,
            p999_ns,
            max_ns
        }),
        layout!(StatusSnapshot {
            supervisor_state,
            mode,
            uptime_ns,
            cycles,
            achieved_rate_hz,
            configured_rate_hz,
            wakeup_latency,
            cycle_time,
            planner_latency,
            overruns,
            missed_cycles,
            rejected_states,
            stale_events,
            state_age_ns,
            commands_published,
            last_fault,
            robot_fault_code,
            ee_xy,
            target_xy,
            mode_switches,
            handoffs,
            fallbacks,
            last_fault_reason,
            run_blockers,
            object_valid,
            episode,
            reserved,
            object_invalid_states,
            episode_changes,
            rejected_by_reason,
            servo_system_allocations,
            servo_pool_allocations,
            servo_minor_faults,
            servo_major_faults,
            stats_resets,
            stats_window_ns,
            planner_cpu_time,
            after_publish_time,
            ruckig_recalculations,
            staged_trajectories,
            staged_hits,
            staged_misses
        }),
        layout!(ControlResponse {
            abi_version,
            result,
            seq,
            stamp_ns,
            status,
            message,
            refusal,
            reserved
        }),
        layout!(SimRequest {
            abi_version,
            op,
            seq,
            stamp_ns,
            seed,
            pose,
            pusher_xy,
            use_pose,
            fault,
            fault_count
        }),
        layout!(SimResponse {
            abi_version,
            result,
            seq,
            stamp_ns,
            tick,
            sim_time_ns,
            object_pose,
            coverage,
            max_coverage,
            episode,
            success,
            message
        }),
    ]
}

/// Parses `### Name (N bytes)` headings followed by `| offset | field | …` rows.
/// A documented struct: name, size, and (field, offset) rows.
type DocLayout = (String, usize, Vec<(String, usize)>);

fn doc_layouts(doc: &str) -> Vec<DocLayout> {
    let mut out: Vec<DocLayout> = Vec::new();
    for line in doc.lines() {
        if let Some(h) = line.strip_prefix("### ")
            && let Some((name, rest)) = h.split_once(" (")
            && let Some(size) = rest.strip_suffix(" bytes)")
        {
            out.push((name.trim().to_string(), size.parse().unwrap(), Vec::new()));
            continue;
        }
        let cells: Vec<&str> = line.split('|').map(str::trim).collect();
        if cells.len() > 3
            && cells[0].is_empty()
            && let (Ok(offset), Some(last)) = (cells[1].parse::<usize>(), out.last_mut())
        {
            last.2
                .push((cells[2].trim_matches('`').to_string(), offset));
        }
    }
    out
}

#[test]
fn docs_match_the_code() {
    let doc = std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/../docs/wire.md"))
        .expect("docs/wire.md exists");
    let documented = doc_layouts(&doc);
    let code = code_layouts();
    if std::env::var_os("NDAP_PRINT_WIRE").is_some() {
        for (name, size, fields) in &code {
            println!("### {name} ({size} bytes)");
            for (f, o, _) in fields {
                println!("| {o} | `{f}` |");
            }
        }
    }
    for (name, size, fields) in &code {
        let Some((_, dsize, dfields)) = documented.iter().find(|d| d.0 == *name) else {
            panic!("docs/wire.md has no `### {name} (N bytes)` table");
        };
        assert_eq!(dsize, size, "{name}: documented size");
        let dfields: Vec<(&str, usize)> = dfields.iter().map(|(f, o)| (f.as_str(), *o)).collect();
        let fields: Vec<(&str, usize)> = fields.iter().map(|(f, o, _)| (*f, *o)).collect();
        assert_eq!(dfields, fields, "{name}: documented fields and offsets");
    }
}

#[test]
fn no_implicit_padding() {
    // Explicit `reserved` fields keep every byte defined, so a C or Python
    // peer built from the document sees exactly our layout.
    for (name, size, fields) in code_layouts() {
        let mut end = 0;
        for (field, offset, field_size) in fields {
            assert_eq!(offset, end, "{name}.{field}: padding before it");
            end = offset + field_size;
        }
        assert_eq!(end, size, "{name}: padding at the end");
    }
}

#[test]
fn type_names_are_stable() {
    // Peers in other languages find the services by these names.
    unsafe {
        assert_eq!(RobotState::type_name(), "ndap::RobotState");
        assert_eq!(JointCommand::type_name(), "ndap::JointCommand");
        assert_eq!(ControlRequest::type_name(), "ndap::ControlRequest");
        assert_eq!(ControlResponse::type_name(), "ndap::ControlResponse");
        assert_eq!(SimRequest::type_name(), "ndap::SimRequest");
        assert_eq!(SimResponse::type_name(), "ndap::SimResponse");
    }
}

#[test]
fn the_documented_refusal_codes_are_the_codes() {
    use ndap_rt::supervisor::Refusal;
    let doc = std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/../docs/wire.md"))
        .expect("docs/wire.md exists");
    let table = doc
        .split_once("| name | code | refused when |")
        .expect("docs/wire.md has the refusal-code table")
        .1;
    let documented: Vec<(String, u32)> = table
        .lines()
        .skip(2)
        .take_while(|l| l.starts_with('|'))
        .map(|l| {
            let cells: Vec<&str> = l.split('|').map(str::trim).collect();
            (
                cells[1].trim_matches('`').to_string(),
                cells[2].parse().unwrap(),
            )
        })
        .collect();
    let code: Vec<(String, u32)> = Refusal::ALL
        .iter()
        .map(|r| (r.name().to_string(), r.code()))
        .collect();
    assert_eq!(documented, code);
}
