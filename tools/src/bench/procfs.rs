//! What the kernel says about a process and its threads: page faults and
//! resident memory, read from /proc, so they can be measured for a process
//! the benchmark did not build (ndapd as it runs in production).

use ndap_daemon::rt_setup::page_faults_in_stat as faults_in;

/// Minor and major page faults of one thread (`/proc/<pid>/task/<tid>/stat`).
pub use ndap_daemon::rt_setup::thread_page_faults_of as thread_faults;

/// Minor and major page faults of a whole process (`/proc/<pid>/stat`).
pub fn process_faults(pid: u32) -> Option<(u64, u64)> {
    faults_in(&std::fs::read_to_string(format!("/proc/{pid}/stat")).ok()?)
}

/// The thread of `pid` named `name` (`/proc/<pid>/task/*/comm`).
pub fn thread_named(pid: u32, name: &str) -> Option<u32> {
    let dir = std::fs::read_dir(format!("/proc/{pid}/task")).ok()?;
    dir.flatten().find_map(|e| {
        let tid: u32 = e.file_name().to_str()?.parse().ok()?;
        let comm = std::fs::read_to_string(e.path().join("comm")).ok()?;
        (comm.trim() == name).then_some(tid)
    })
}

/// Resident set size, KiB (`VmRSS` in /proc/<pid>/status).
pub use crate::child_process::rss_kib;

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_faults_past_a_name_with_spaces_and_parentheses() {
        let line = "1234 (a b) c) S 1 1234 1234 0 -1 4194560 17 0 3 0 5 6";
        assert_eq!(faults_in(line), Some((17, 3)));
    }

    #[test]
    fn reads_this_process() {
        let pid = std::process::id();
        assert!(process_faults(pid).is_some());
        assert!(rss_kib(pid).unwrap() > 0);
        // The main thread's tid is the pid.
        assert!(thread_faults(pid, pid).is_some());
    }
}
