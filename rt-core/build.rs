//! Builds ndap's allocation-free ruckig shim.
//!
//! The `ruckig` crate ships ruckig's C++ sources, but its own build compiles
//! the dynamic-DoF wrapper with `WITH_CLOUD_CLIENT` (HTTP client, std::vector
//! trajectories). We only want the solver, so this script:
//!
//! 1. finds where cargo unpacked the `ruckig` crate (a build-dependency of
//!    ndap-rt, so cargo downloads it, but we never link its Rust code here)
//!    by asking `cargo metadata`;
//! 2. compiles the solver sources `src/ruckig/*.cpp` except
//!    `cloud_client.cpp`, without `WITH_CLOUD_CLIENT`, into one static library;
//! 3. compiles our C ABI `cpp/ruckig_shim.cpp` into another.
//!
//! Both are C++20 and optimised (-O2 at least, even in debug builds: the solver
//! is on the 1 kHz path, and an unoptimised build would distort every timing
//! measured in tests of the servo loop).

use std::env;
use std::ffi::OsStr;
use std::path::{Path, PathBuf};
use std::process::Command;

/// The ruckig release whose C++ layout this script knows.
const RUCKIG_VERSION: &str = "0.19.4";

fn main() {
    println!("cargo:rerun-if-changed=build.rs");
    println!("cargo:rerun-if-changed=cpp/ruckig_shim.cpp");
    println!("cargo:rerun-if-changed=cpp/ruckig_shim.h");
    println!("cargo:rerun-if-env-changed=NDAP_RUCKIG_DIR");

    let ruckig_dir = locate_ruckig().unwrap_or_else(|e| {
        panic!(
            "cannot find the sources of the `ruckig` crate {RUCKIG_VERSION}: {e}\n\
             (it is a build-dependency of ndap-rt; set NDAP_RUCKIG_DIR to an unpacked \
             ruckig-{RUCKIG_VERSION} crate to override)"
        )
    });
    let include_dir = ruckig_dir.join("include");
    let solver_dir = ruckig_dir.join("src").join("ruckig");
    // Registry sources do not change, but a path override (NDAP_RUCKIG_DIR)
    // might be a working copy.
    println!("cargo:rerun-if-changed={}", include_dir.display());
    println!("cargo:rerun-if-changed={}", solver_dir.display());

    let solver_sources = solver_sources(&solver_dir);
    if solver_sources.is_empty() {
        panic!("no ruckig solver sources in {}", solver_dir.display());
    }

    // Shim first: with a linker that resolves static archives in order, the
    // archive that uses symbols must come before the one defining them.
    let mut shim = base_build(&include_dir);
    shim.file("cpp/ruckig_shim.cpp")
        .include("cpp")
        .flag_if_supported("-Wall")
        .flag_if_supported("-Wextra");
    shim.compile("ndap_ruckig_shim");

    // Third-party code: its warnings are not ours to fix, so keep them out of
    // every `cargo build`.
    let mut solver = base_build(&include_dir);
    solver.files(&solver_sources).warnings(false);
    solver.compile("ndap_ruckig_solver");
}

/// Flags shared by the shim and the solver. They must agree, because the
/// shim's inline ruckig templates and the solver's out-of-line functions form
/// one program.
fn base_build(include_dir: &Path) -> cc::Build {
    let mut b = cc::Build::new();
    b.cpp(true).std("c++20").include(include_dir);
    // At least -O2 even when the profile asks for less; keep -O3 if asked.
    let opt = env::var("OPT_LEVEL").unwrap_or_default();
    b.opt_level(if opt == "3" { 3 } else { 2 });
    // No fused multiply-add contraction: results then do not depend on which
    // -march the compiler targets, so a recorded episode replays bit for bit
    // on another machine (Rust never contracts either).
    b.flag_if_supported("-ffp-contract=off");
    b
}

/// `src/ruckig/*.cpp` minus the cloud client, in a stable order.
fn solver_sources(dir: &Path) -> Vec<PathBuf> {
    let mut files: Vec<PathBuf> = std::fs::read_dir(dir)
        .unwrap_or_else(|e| panic!("cannot read {}: {e}", dir.display()))
        .filter_map(|entry| entry.ok().map(|e| e.path()))
        .filter(|p| p.extension() == Some(OsStr::new("cpp")))
        .filter(|p| p.file_name() != Some(OsStr::new("cloud_client.cpp")))
        .collect();
    files.sort();
    files
}

fn locate_ruckig() -> Result<PathBuf, String> {
    if let Some(dir) = env::var_os("NDAP_RUCKIG_DIR") {
        return check_layout(PathBuf::from(dir));
    }
    match from_cargo_metadata() {
        Ok(dir) => check_layout(dir),
        Err(metadata_err) => {
            // Fall back to the registry cache, so that a broken `cargo
            // metadata` (for example no network for an unrelated platform
            // dependency) still builds when the crate is already unpacked.
            let dir = from_registry_cache().ok_or(metadata_err.clone())?;
            println!(
                "cargo:warning=cargo metadata failed ({metadata_err}); using {}",
                dir.display()
            );
            check_layout(dir)
        }
    }
}

fn check_layout(dir: PathBuf) -> Result<PathBuf, String> {
    let header = dir.join("include").join("ruckig").join("ruckig.hpp");
    if header.is_file() {
        Ok(dir)
    } else {
        Err(format!(
            "{} has no include/ruckig/ruckig.hpp",
            dir.display()
        ))
    }
}

/// Runs `cargo metadata` on our own manifest and returns the directory of the
/// `ruckig` package that ndap-rt depends on.
///
/// No `--offline`: cargo metadata resolves the dependencies of every
/// platform, and offline it fails on the ones that were never downloaded
/// (which, inside a build, is most of them).
fn from_cargo_metadata() -> Result<PathBuf, String> {
    let cargo = env::var_os("CARGO").unwrap_or_else(|| "cargo".into());
    let manifest_dir =
        PathBuf::from(env::var_os("CARGO_MANIFEST_DIR").ok_or("no CARGO_MANIFEST_DIR")?);
    let output = Command::new(cargo)
        .arg("metadata")
        .arg("--format-version")
        .arg("1")
        .arg("--manifest-path")
        .arg(manifest_dir.join("Cargo.toml"))
        .output()
        .map_err(|e| format!("cannot run cargo metadata: {e}"))?;
    if !output.status.success() {
        return Err(format!(
            "cargo metadata failed: {}",
            String::from_utf8_lossy(&output.stderr).trim()
        ));
    }
    let meta: serde_json::Value = serde_json::from_slice(&output.stdout)
        .map_err(|e| format!("cargo metadata printed invalid JSON: {e}"))?;
    let packages = meta["packages"]
        .as_array()
        .ok_or("cargo metadata: no packages")?;

    // Prefer the exact package our resolve node depends on; otherwise any
    // ruckig of the expected version.
    let self_name = env::var("CARGO_PKG_NAME").unwrap_or_default();
    let self_id = packages
        .iter()
        .find(|p| {
            p["name"] == self_name.as_str()
                && p["manifest_path"].as_str().map(Path::new)
                    == Some(manifest_dir.join("Cargo.toml").as_path())
        })
        .and_then(|p| p["id"].as_str());
    let dep_id = self_id.and_then(|id| {
        meta["resolve"]["nodes"]
            .as_array()?
            .iter()
            .find(|n| n["id"] == id)?["deps"]
            .as_array()?
            .iter()
            .find(|d| d["name"] == "ruckig")?["pkg"]
            .as_str()
    });
    let package = packages
        .iter()
        .find(|p| dep_id.is_some() && p["id"].as_str() == dep_id)
        .or_else(|| {
            packages
                .iter()
                .find(|p| p["name"] == "ruckig" && p["version"] == RUCKIG_VERSION)
        })
        .ok_or("cargo metadata lists no ruckig package")?;
    let manifest = package["manifest_path"]
        .as_str()
        .ok_or("ruckig package has no manifest_path")?;
    Path::new(manifest)
        .parent()
        .map(Path::to_path_buf)
        .ok_or_else(|| format!("bad manifest path {manifest}"))
}

/// `$CARGO_HOME/registry/src/*/ruckig-<version>`.
fn from_registry_cache() -> Option<PathBuf> {
    let cargo_home = env::var_os("CARGO_HOME")
        .map(PathBuf::from)
        .or_else(|| env::var_os("HOME").map(|h| PathBuf::from(h).join(".cargo")))?;
    let src = cargo_home.join("registry").join("src");
    std::fs::read_dir(src)
        .ok()?
        .filter_map(|e| e.ok())
        .map(|e| e.path().join(format!("ruckig-{RUCKIG_VERSION}")))
        .find(|p| p.is_dir())
}
