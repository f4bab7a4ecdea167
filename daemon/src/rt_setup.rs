//! Real-time set-up of the process and the servo thread: mlockall, a
//! prefaulted stack, SCHED_FIFO and CPU affinity. Each step reports whether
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

fn errno_text() -> String {
    std::io::Error::last_os_error().to_string()
}

/// Locks all current and future pages in RAM, so the servo loop never takes
/// a page fault to swap or lazily map memory.
pub fn lock_memory(report: &mut RtReport) {
    // SAFETY: plain syscall.
    if unsafe { libc::mlockall(libc::MCL_CURRENT | libc::MCL_FUTURE) } != 0 {
        report.problems.push(format!(
            "mlockall failed ({}); raise LimitMEMLOCK (systemd) or `ulimit -l`",
            errno_text()
        ));
    }
}

/// Touches `bytes` of stack so its pages are mapped (and locked) before the
/// loop starts.
#[inline(never)]
pub fn prefault_stack(bytes: usize) {
    const CHUNK: usize = 16 * 1024;
    fn touch(remaining: usize) {
        let mut buf = [0u8; CHUNK];
        // Keep the write from being optimised away.
        unsafe { core::ptr::write_volatile(buf.as_mut_ptr(), 1) };
        std::hint::black_box(&mut buf);
        if remaining > CHUNK {
            touch(remaining - CHUNK);
        }
    }
    touch(bytes);
}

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

/// Pins the calling thread to `cpu`.
pub fn set_affinity(cpu: u32, report: &mut RtReport) {
    // SAFETY: cpu_set_t is plain data; CPU_SET writes inside it.
    unsafe {
        let mut set: libc::cpu_set_t = core::mem::zeroed();
        libc::CPU_SET(cpu as usize, &mut set);
        if libc::sched_setaffinity(0, core::mem::size_of::<libc::cpu_set_t>(), &set) != 0 {
            report.problems.push(format!(
                "cannot pin the servo thread to CPU {cpu} ({})",
                errno_text()
            ));
        }
    }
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

/// Back to SCHED_OTHER for the calling thread. systemd's
/// `CPUSchedulingPolicy=fifo` makes every thread real-time; the
/// non-real-time thread demotes itself so it cannot compete with the servo
/// loop.
pub fn set_normal_scheduling() {
    let param = libc::sched_param { sched_priority: 0 };
    // SAFETY: plain syscall on the calling thread.
    unsafe { libc::pthread_setschedparam(libc::pthread_self(), libc::SCHED_OTHER, &param) };
}
