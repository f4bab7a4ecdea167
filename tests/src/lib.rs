//! ndap-e2e: end-to-end tests that start the real `ndap-sim`, `ndapd` and
//! `ndapctl` binaries (and the Python client) as processes and talk to them
//! over iceoryx2. The tests are in `tests/tests/`; the shared helpers in
//! `tests/tests/common/mod.rs`. This library target is empty.
