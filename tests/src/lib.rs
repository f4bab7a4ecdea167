//! ndap-e2e: end-to-end tests that start the real `ndap-sim`, `ndapd` and
//! `ndapctl` binaries (and the Python client) as processes and talk to them
//! over iceoryx2. The tests are in `tests/tests/`; the shared helpers in
//! `tests/tests/common/mod.rs` (processes, ports, watchers, `ndapctl`), the
//! simulator-and-daemon rig the daemon, fault and recorder tests share in
//! `tests/tests/common/rig.rs`, and the Python side in
//! `tests/tests/common/python.rs`. This library target is empty.
