//! Real-time set-up of the process and the servo thread: the malloc
//! recipe, mlockall, a prefaulted stack, SCHED_FIFO and CPU affinity. Each step reports whether
//! it was permitted; the caller warns, or refuses to start when the config
//! says `require_rt = true`.

/// What could and could not be had.
#[derive(Debug, Clone, Default)]
pub struct RtReport {
    pub problems: Vec<String>,
}

impl RtReport {
    pub fn ok(&self) -> bool {
        self.problems.is_empty()
    }
}

/// Locks all current and future pages in RAM, so the servo loop never takes
/// a page fault to swap or lazily map memory ([`ndap_rt::heap::lock_all`]).
pub fn lock_memory(report: &mut RtReport) {
    report.problems.extend(ndap_rt::heap::lock_all());
}

/// Heap grown and touched at start-up by [`configure_malloc`], and kept:
/// the planner's and the recorder's buffers, and whatever the control
/// thread allocates later, are served from it instead of new mappings.
pub const HEAP_RESERVE: usize = 32 << 20;

/// The real-time malloc recipe ([`ndap_rt::heap::configure_malloc`]) with
/// [`HEAP_RESERVE`]; what could not be applied goes into `report`. Call it
/// first, before the models load and before any thread exists.
pub fn configure_malloc(report: &mut RtReport) {
    report
        .problems
        .extend(ndap_rt::heap::configure_malloc(HEAP_RESERVE));
}

pub use ndap_rt::heap::mapping_count;

pub use ndap_rt::heap::prefault_stack;

/// SCHED_FIFO at `priority` for the calling thread.
pub fn set_fifo(priority: u8, report: &mut RtReport) {
    let param = libc::sched_param {
        sched_priority: i32::from(priority),
    };
    // SAFETY: plain syscall on the calling thread.
    let rc = unsafe { libc::pthread_setschedparam(libc::pthread_self(), libc::SCHED_FIFO, &param) };
    if rc != 0 {
        report.problems.push(format!(
            "SCHED_FIFO priority {priority} not permitted ({}); grant CAP_SYS_NICE or LimitRTPRIO",
            std::io::Error::from_raw_os_error(rc)
        ));
    }
}

/// Pins the calling thread (`who`, as the warning names it) to `cpus`.
pub fn set_affinity(who: &str, cpus: &[u32], report: &mut RtReport) {
    if let Err(e) = ndap_rt::cpus::pin(who, cpus) {
        report.problems.push(e);
    }
}

/// Keeps the calling thread, and the threads it starts afterwards, off
/// `cpu` (the servo's): it may run on every other CPU it is allowed now.
/// On a kernel without full preemption (this VM's is `Dynamic Preempt:
/// none`), a non-real-time thread inside a long system call holds a
/// real-time thread on the same CPU off until it returns; a soak measured
/// 13.7 ms for ndapd's own control thread. Returns the CPUs now allowed, or
/// why nothing changed (no other CPU is allowed, or the kernel refused).
pub fn keep_off_cpu(cpu: u32) -> Result<Vec<u32>, String> {
    let allowed: Vec<u32> = ndap_rt::cpus::allowed()
        .map_err(|e| format!("cannot read the CPU mask ({e})"))?
        .into_iter()
        .filter(|&c| c != cpu)
        .collect();
    if allowed.is_empty() {
        return Err(format!(
            "no CPU but the servo's ({cpu}) is allowed; the non-real-time threads share it"
        ));
    }
    ndap_rt::cpus::pin_raw(&allowed).map_err(|e| format!("cannot keep off CPU {cpu} ({e})"))?;
    Ok(allowed)
}

/// Places the calling thread, ndapd's control thread, and so every thread
/// it starts afterwards (the planner unless `planner.cpu` places it, the
/// dump thread): on `loop.control_cpus` when set, else on every allowed
/// CPU but `loop.cpu`, else where it is. Returns the CPUs it may now run
/// on, or the problem.
pub fn place_control_thread(config: &ndap_config::Config) -> Result<Vec<u32>, String> {
    let l = &config.servo_loop;
    if !l.control_cpus.is_empty() {
        ndap_rt::cpus::pin("the control thread", &l.control_cpus)?;
        return Ok(l.control_cpus.clone());
    }
    match l.cpu {
        Some(cpu) => keep_off_cpu(cpu),
        None => ndap_rt::cpus::allowed(),
    }
}

/// The CPUs the calling thread may run on (none if the mask cannot be read).
pub fn allowed_cpus() -> Vec<u32> {
    ndap_rt::cpus::allowed().unwrap_or_default()
}

/// Minor and major page faults of the calling thread so far.
pub fn thread_page_faults() -> (u64, u64) {
    // SAFETY: getrusage writes into the zeroed struct.
    unsafe {
        let mut u: libc::rusage = core::mem::zeroed();
        libc::getrusage(libc::RUSAGE_THREAD, &mut u);
        (u.ru_minflt as u64, u.ru_majflt as u64)
    }
}

/// The calling thread's kernel thread id.
pub fn thread_id() -> u32 {
    // SAFETY: gettid has no arguments and cannot fail.
    unsafe { libc::gettid() as u32 }
}

/// Minor and major page faults of thread `tid` of process `pid` so far,
/// from `/proc/PID/task/TID/stat` (a file read: not for the servo thread;
/// None if the thread is gone or the file unreadable).
pub fn thread_page_faults_of(pid: u32, tid: u32) -> Option<(u64, u64)> {
    page_faults_in_stat(&std::fs::read_to_string(format!("/proc/{pid}/task/{tid}/stat")).ok()?)
}

/// Fields 10 (minflt) and 12 (majflt) of a `/proc/…/stat` line. The
/// command name (field 2) is in parentheses and may hold spaces, so
/// counting starts after its closing parenthesis, at field 3.
pub fn page_faults_in_stat(stat: &str) -> Option<(u64, u64)> {
    let rest = &stat[stat.rfind(')')? + 1..];
    let f: Vec<&str> = rest.split_whitespace().collect();
    Some((f.get(7)?.parse().ok()?, f.get(9)?.parse().ok()?))
}

/// Back to SCHED_OTHER for the calling thread. systemd's
/// `CPUSchedulingPolicy=fifo` makes every thread real-time; the
/// non-real-time thread demotes itself so it cannot compete with the servo
/// loop.
pub fn set_normal_scheduling() {
    let param = libc::sched_param { sched_priority: 0 };
    // SAFETY: plain syscall on the calling thread.
    unsafe { libc::pthread_setschedparam(libc::pthread_self(), libc::SCHED_OTHER, &param) };
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn another_threads_page_faults_read_from_proc_agree_with_its_own_count() {
        let (tx, rx) = std::sync::mpsc::channel();
        let (done_tx, done_rx) = std::sync::mpsc::channel::<()>();
        let t = std::thread::spawn(move || {
            tx.send((thread_id(), thread_page_faults())).unwrap();
            done_rx.recv().unwrap();
        });
        let (tid, own) = rx.recv().unwrap();
        let read = thread_page_faults_of(std::process::id(), tid).expect("/proc readable");
        assert!(read.0 >= own.0 && read.1 >= own.1, "{read:?} < {own:?}");
        done_tx.send(()).unwrap();
        t.join().unwrap();
        assert_eq!(thread_page_faults_of(std::process::id(), u32::MAX), None);
    }

    #[test]
    fn a_thread_kept_off_a_cpu_and_its_children_run_elsewhere() {
        std::thread::spawn(|| {
            let before = allowed_cpus();
            let servo = *before.last().expect("some CPU");
            match keep_off_cpu(servo) {
                Ok(now) => {
                    assert!(before.len() >= 2);
                    assert_eq!(allowed_cpus(), now);
                    assert!(!now.contains(&servo));
                    assert_eq!(now.len(), before.len() - 1);
                    // Threads started afterwards inherit the mask.
                    let child = std::thread::spawn(allowed_cpus).join().unwrap();
                    assert_eq!(child, now);
                }
                Err(why) => {
                    // A one-CPU mask: nothing to move to, and nothing moved.
                    assert_eq!(before.len(), 1, "{why}");
                    assert!(why.contains("no CPU but the servo's"), "{why}");
                    assert_eq!(allowed_cpus(), before);
                }
            }
        })
        .join()
        .unwrap();
    }

    #[test]
    fn the_control_thread_goes_to_loop_control_cpus_and_else_keeps_off_loop_cpu() {
        std::thread::spawn(|| {
            let machine = allowed_cpus();
            let mut config = ndap_config::Config::shipped_default();
            // Nothing configured: nothing moves.
            assert_eq!(place_control_thread(&config).unwrap(), machine);
            assert_eq!(allowed_cpus(), machine);
            let (first, last) = (machine[0], *machine.last().unwrap());
            if first == last {
                return; // one CPU: no partition to test.
            }
            // loop.cpu alone: every CPU but the servo's.
            config.servo_loop.cpu = Some(last);
            let rest: Vec<u32> = machine.iter().copied().filter(|&c| c != last).collect();
            assert_eq!(place_control_thread(&config).unwrap(), rest);
            assert_eq!(allowed_cpus(), rest);
            // loop.control_cpus wins, whatever the mask was.
            config.servo_loop.cpu = Some(first);
            config.servo_loop.control_cpus = vec![last];
            assert_eq!(place_control_thread(&config).unwrap(), vec![last]);
            assert_eq!(allowed_cpus(), vec![last]);
        })
        .join()
        .unwrap();
    }
}
