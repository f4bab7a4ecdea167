//! CPU placement of the calling thread: which CPUs it may run on, pinning
//! it to a set, and the machine's online CPUs. ndapd's threads, ndap-sim
//! and the tools that start them all place themselves through these, so a
//! CPU partition (docs/operations.md, "CPU partitioning") means the same
//! in every process.
//!
//! Only start-up code calls these (they are system calls, and `online`
//! reads a file); nothing here runs on the real-time path.

/// The CPUs set in `set`, ascending.
fn cpus_in(set: &libc::cpu_set_t) -> Vec<u32> {
    (0..libc::CPU_SETSIZE as usize)
        // SAFETY: every index is below CPU_SETSIZE.
        .filter(|&c| unsafe { libc::CPU_ISSET(c, set) })
        .map(|c| c as u32)
        .collect()
}

fn errno_text() -> String {
    std::io::Error::last_os_error().to_string()
}

/// The CPUs the calling thread may run on now, or the OS error text.
pub fn allowed() -> Result<Vec<u32>, String> {
    // SAFETY: cpu_set_t is plain data, written by the kernel.
    unsafe {
        let mut set: libc::cpu_set_t = core::mem::zeroed();
        if libc::sched_getaffinity(0, core::mem::size_of::<libc::cpu_set_t>(), &mut set) != 0 {
            return Err(errno_text());
        }
        Ok(cpus_in(&set))
    }
}

/// Restricts the calling thread (and the threads it starts afterwards) to
/// `cpus`. Allocates nothing and only makes the one system call, so it is
/// also safe between `fork` and `exec`; the error is the raw OS error.
pub fn pin_raw(cpus: &[u32]) -> std::io::Result<()> {
    // SAFETY: cpu_set_t is plain data; CPU_SET is only called with an
    // index below CPU_SETSIZE.
    unsafe {
        let mut set: libc::cpu_set_t = core::mem::zeroed();
        for &c in cpus {
            if (c as usize) < libc::CPU_SETSIZE as usize {
                libc::CPU_SET(c as usize, &mut set);
            }
        }
        if libc::sched_setaffinity(0, core::mem::size_of::<libc::cpu_set_t>(), &set) != 0 {
            return Err(std::io::Error::last_os_error());
        }
    }
    Ok(())
}

/// [`pin_raw`], with the error as the text an operator sees ("cannot pin
/// WHO to CPUs [0, 1] (Invalid argument)").
pub fn pin(who: &str, cpus: &[u32]) -> Result<(), String> {
    pin_raw(cpus).map_err(|e| format!("cannot pin {who} to {} ({e})", list_text(cpus)))
}

/// "CPU 3" or "CPUs [0, 1]".
pub fn list_text(cpus: &[u32]) -> String {
    match cpus {
        [one] => format!("CPU {one}"),
        _ => format!("CPUs {cpus:?}"),
    }
}

/// The machine's online CPUs (`/sys/devices/system/cpu/online`), which a
/// thread may be pinned to even when its current mask leaves them out
/// (cores taken from the scheduler with `isolcpus` are online but in no
/// process's default mask). Falls back to the calling thread's mask when
/// the file cannot be read.
pub fn online() -> Vec<u32> {
    std::fs::read_to_string("/sys/devices/system/cpu/online")
        .ok()
        .and_then(|s| parse_list(&s))
        .or_else(|| allowed().ok())
        .unwrap_or_default()
}

/// A kernel CPU list ("0-3,6,8-9\n") as CPUs, ascending; `None` if it is
/// not one.
pub fn parse_list(text: &str) -> Option<Vec<u32>> {
    let text = text.trim();
    if text.is_empty() {
        return Some(Vec::new());
    }
    let mut cpus = Vec::new();
    for part in text.split(',') {
        let (a, b) = part.split_once('-').unwrap_or((part, part));
        let (a, b): (u32, u32) = (a.trim().parse().ok()?, b.trim().parse().ok()?);
        if a > b {
            return None;
        }
        cpus.extend(a..=b);
    }
    cpus.sort_unstable();
    cpus.dedup();
    Some(cpus)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn kernel_cpu_lists_parse() {
        assert_eq!(parse_list("0-1\n"), Some(vec![0, 1]));
        assert_eq!(parse_list("0,2-4,7"), Some(vec![0, 2, 3, 4, 7]));
        assert_eq!(parse_list("5"), Some(vec![5]));
        assert_eq!(parse_list(""), Some(vec![]));
        assert_eq!(parse_list("3-1"), None);
        assert_eq!(parse_list("a-b"), None);
    }

    #[test]
    fn a_pinned_thread_reports_its_new_mask_and_a_bad_cpu_is_refused() {
        std::thread::spawn(|| {
            let before = allowed().expect("the mask can be read");
            let one = *before.first().expect("some CPU");
            pin("the test thread", &[one]).unwrap();
            assert_eq!(allowed().unwrap(), vec![one]);
            // Threads started afterwards inherit it.
            assert_eq!(
                std::thread::spawn(allowed).join().unwrap().unwrap(),
                vec![one]
            );
            // Beyond the kernel's CPU set: an empty mask, refused.
            let err = pin("the test thread", &[100_000]).unwrap_err();
            assert!(err.contains("CPU 100000"), "{err}");
            assert_eq!(allowed().unwrap(), vec![one], "a refusal changes nothing");
        })
        .join()
        .unwrap();
    }

    #[test]
    fn the_online_cpus_include_the_allowed_ones() {
        let online = online();
        for c in allowed().unwrap() {
            assert!(online.contains(&c), "{c} allowed, not online: {online:?}");
        }
    }
}
