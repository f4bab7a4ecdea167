//! Process signals as flags. Handlers only store to atomics (async-signal
//! safe); loops poll the flags at a point of their choosing, so a signal
//! never interrupts a cycle halfway.

use std::sync::atomic::{AtomicBool, Ordering};

static TERMINATE: AtomicBool = AtomicBool::new(false);
static RELOAD: AtomicBool = AtomicBool::new(false);

extern "C" fn on_terminate(_: libc::c_int) {
    TERMINATE.store(true, Ordering::SeqCst);
}

extern "C" fn on_reload(_: libc::c_int) {
    RELOAD.store(true, Ordering::SeqCst);
}

fn install(signal: libc::c_int, handler: extern "C" fn(libc::c_int)) {
    // SAFETY: the sigaction struct is zero-initialised and then filled in;
    // the handler only touches an atomic.
    unsafe {
        let mut action: libc::sigaction = core::mem::zeroed();
        action.sa_sigaction = handler as usize;
        libc::sigemptyset(&mut action.sa_mask);
        action.sa_flags = libc::SA_RESTART;
        libc::sigaction(signal, &action, core::ptr::null_mut());
    }
}

/// SIGTERM and SIGINT set the terminate flag.
pub fn install_termination_handlers() {
    install(libc::SIGTERM, on_terminate);
    install(libc::SIGINT, on_terminate);
}

/// SIGHUP sets the reload flag.
pub fn install_reload_handler() {
    install(libc::SIGHUP, on_reload);
}

pub fn terminate_requested() -> bool {
    TERMINATE.load(Ordering::Relaxed)
}

/// Requests termination from inside the process (tests, fatal errors).
pub fn request_termination() {
    TERMINATE.store(true, Ordering::SeqCst);
}

/// True once per SIGHUP.
pub fn take_reload_request() -> bool {
    RELOAD.swap(false, Ordering::Relaxed)
}
