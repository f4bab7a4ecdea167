//! CPU partitioning: which CPU each of ndap's threads runs on.
//!
//! `loop.cpu` (the servo thread), `planner.cpu`, `loop.control_cpus`
//! (ndapd's non-real-time threads) and `sim.cpu` (`ndap-sim --realtime`)
//! together say where the real-time work goes and where the rest may run.
//! The rules come from the soaks (docs/reliability.md): on a kernel that
//! does not preempt kernel code, a lower-priority thread inside a long
//! system call holds a real-time thread on its CPU off until it returns,
//! so neither the planner nor the control thread may share the servo's
//! CPU. The robot driver (ndap-sim) may: it and the servo each use a few
//! percent of a CPU, and at SCHED_FIFO each preempts the other only for a
//! cycle.

use crate::{Config, FieldProblem};

/// Where the two-CPU partition puts each thread (see
/// [`Config::partition_cpus`]).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Partition {
    /// The servo thread and the simulator.
    pub real_time: u32,
    pub planner: u32,
    /// ndapd's control and dump threads, and whatever else is not real
    /// time (the tool that drives a soak).
    pub control: Vec<u32>,
}

/// A CPU list as the kernel writes one: "0-3,6".
pub fn list_text(cpus: &[u32]) -> String {
    let mut sorted = cpus.to_vec();
    sorted.sort_unstable();
    sorted.dedup();
    let mut parts: Vec<String> = Vec::new();
    let mut i = 0;
    while i < sorted.len() {
        let mut j = i;
        while j + 1 < sorted.len() && sorted[j + 1] == sorted[j] + 1 {
            j += 1;
        }
        parts.push(if i == j {
            sorted[i].to_string()
        } else {
            format!("{}-{}", sorted[i], sorted[j])
        });
        i = j + 1;
    }
    parts.join(",")
}

impl Config {
    /// Every CPU field with the CPU it names, as `(field path, cpu)`.
    fn cpu_fields(&self) -> Vec<(String, u32)> {
        let mut fields = Vec::new();
        if let Some(c) = self.servo_loop.cpu {
            fields.push(("loop.cpu".to_string(), c));
        }
        for (i, &c) in self.servo_loop.control_cpus.iter().enumerate() {
            fields.push((format!("loop.control_cpus[{i}]"), c));
        }
        if let Some(c) = self.planner.cpu {
            fields.push(("planner.cpu".to_string(), c));
        }
        if let Some(c) = self.sim.cpu {
            fields.push(("sim.cpu".to_string(), c));
        }
        fields
    }

    /// Whether any CPU field is set.
    pub fn places_cpus(&self) -> bool {
        !self.cpu_fields().is_empty()
    }

    /// The partition rules that hold on any machine (part of
    /// [`Config::validate`]): each CPU listed once in `loop.control_cpus`,
    /// and neither the planner nor the control threads on `loop.cpu`.
    pub(crate) fn partition_problems(&self) -> Vec<FieldProblem> {
        let mut problems = Vec::new();
        let control = &self.servo_loop.control_cpus;
        let shown = || format!("{control:?}");
        let mut sorted = control.clone();
        sorted.sort_unstable();
        sorted.dedup();
        if sorted.len() != control.len() {
            problems.push(FieldProblem {
                path: "loop.control_cpus".into(),
                value: shown(),
                rule: "must list each CPU once".into(),
            });
        }
        if let Some(servo) = self.servo_loop.cpu {
            let why = "the servo's CPU is its own: a thread below it in a long system call holds it off on this kind of kernel (docs/operations.md, \"CPU partitioning\")";
            if control.contains(&servo) {
                problems.push(FieldProblem {
                    path: "loop.control_cpus".into(),
                    value: shown(),
                    rule: format!("must not hold loop.cpu ({servo}): {why}"),
                });
            }
            if self.planner.cpu == Some(servo) {
                problems.push(FieldProblem {
                    path: "planner.cpu".into(),
                    value: servo.to_string(),
                    rule: format!("must differ from loop.cpu ({servo}): {why}"),
                });
            }
        }
        problems
    }

    /// The CPU fields that name a CPU this machine does not have online
    /// (`online`, e.g. `ndap_rt::cpus::online()`), each with the CPUs that
    /// would be valid. Not part of [`Config::validate`]: a file is valid
    /// or not whatever machine reads it; ndapd and ndap-sim check this at
    /// start-up, where a miss means the placement cannot be had.
    pub fn check_cpus(&self, online: &[u32]) -> Vec<FieldProblem> {
        self.cpu_fields()
            .into_iter()
            .filter(|(_, c)| !online.contains(c))
            .map(|(path, c)| FieldProblem {
                path,
                value: c.to_string(),
                rule: format!(
                    "CPU {c} is not online here; must be one of {}",
                    list_text(online)
                ),
            })
            .collect()
    }

    /// The two-CPU partition on `cpus` (the CPUs one may use, ascending):
    /// the servo thread and the simulator on the last, the planner on the
    /// one before it, ndapd's other threads on the rest (on two CPUs, with
    /// the planner). Sets `loop.cpu`, `sim.cpu`, `planner.cpu` and
    /// `loop.control_cpus` and returns where it put them; changes nothing
    /// and returns `None` when the config already places a thread (its
    /// placement stands) or there are fewer than two CPUs.
    pub fn partition_cpus(&mut self, cpus: &[u32]) -> Option<Partition> {
        let mut cpus = cpus.to_vec();
        cpus.sort_unstable();
        cpus.dedup();
        if self.places_cpus() || cpus.len() < 2 {
            return None;
        }
        let n = cpus.len();
        let partition = Partition {
            real_time: cpus[n - 1],
            planner: cpus[n - 2],
            control: if n == 2 {
                vec![cpus[0]]
            } else {
                cpus[..n - 2].to_vec()
            },
        };
        self.servo_loop.cpu = Some(partition.real_time);
        self.sim.cpu = Some(partition.real_time);
        self.planner.cpu = Some(partition.planner);
        self.servo_loop.control_cpus = partition.control.clone();
        Some(partition)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cpu_lists_are_written_as_the_kernel_writes_them() {
        assert_eq!(list_text(&[0, 1]), "0-1");
        assert_eq!(list_text(&[6, 0, 1, 2, 3]), "0-3,6");
        assert_eq!(list_text(&[5]), "5");
        assert_eq!(list_text(&[]), "");
    }

    #[test]
    fn two_cpus_put_the_servo_and_the_simulator_together_and_the_rest_on_the_other() {
        let mut c = Config::shipped_default();
        let p = c.partition_cpus(&[1, 0]).unwrap();
        assert_eq!(
            p,
            Partition {
                real_time: 1,
                planner: 0,
                control: vec![0]
            }
        );
        assert_eq!(
            (c.servo_loop.cpu, c.sim.cpu, c.planner.cpu),
            (Some(1), Some(1), Some(0))
        );
        assert_eq!(c.servo_loop.control_cpus, vec![0]);
        assert!(c.validate().is_ok(), "{:?}", c.validate());
        // A second call finds the placement made and leaves it.
        assert_eq!(c.partition_cpus(&[0, 1, 2, 3]), None);
        assert_eq!(c.servo_loop.cpu, Some(1));
    }

    #[test]
    fn more_cpus_give_the_planner_its_own() {
        let mut c = Config::shipped_default();
        let p = c.partition_cpus(&[0, 1, 2, 3]).unwrap();
        assert_eq!((p.real_time, p.planner, p.control), (3, 2, vec![0, 1]));
        assert!(c.validate().is_ok());
    }

    #[test]
    fn one_cpu_or_a_placed_thread_leaves_the_config_alone() {
        let mut c = Config::shipped_default();
        assert_eq!(c.partition_cpus(&[0]), None);
        assert!(!c.places_cpus());
        c.sim.cpu = Some(0);
        let before = c.clone();
        assert_eq!(c.partition_cpus(&[0, 1]), None);
        assert_eq!(c, before);
    }

    #[test]
    fn a_cpu_the_machine_lacks_is_named_with_the_valid_ones() {
        let mut c = Config::shipped_default();
        c.servo_loop.cpu = Some(7);
        c.servo_loop.control_cpus = vec![0, 9];
        c.sim.cpu = Some(1);
        let msgs: Vec<String> = c
            .check_cpus(&[0, 1])
            .iter()
            .map(|p| p.to_string())
            .collect();
        assert_eq!(
            msgs,
            vec![
                "loop.cpu = 7: CPU 7 is not online here; must be one of 0-1",
                "loop.control_cpus[1] = 9: CPU 9 is not online here; must be one of 0-1",
            ]
        );
        assert!(c.check_cpus(&[0, 1, 7, 9]).is_empty());
    }
}
