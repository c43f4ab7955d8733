//! Build-script helpers shared by the crates that link a native library.
//!
//! `s2s-hil-sim` links MuJoCo 3.17.0 (through `mujoco-rs`), `s2s-learner` links
//! libtorch 2.15.0 (through `tch`/`torch-sys`), and `s2s-tests` links both.
//! Both libraries are installed by `scripts/setup-native.sh` (run by `./dev
//! setup`) into `.native/`, and `.cargo/config.toml` points the build at them.
//!
//! Each helper does two things from a `build.rs`:
//! 1. checks that the library is there, at the right version, and fails the
//!    build with a message that names the library and the command that
//!    installs it (instead of a raw linker or loader error later);
//! 2. bakes an rpath to the library folder into every binary, test and
//!    doctest of the calling package, so nothing needs `LD_LIBRARY_PATH`.
//!
//! # Example
//! A `build.rs` whose `main` calls one helper:
//! ```no_run
//! s2s_native_build::link_mujoco();
//! ```
#![warn(missing_docs)]

use std::env;
use std::path::{Path, PathBuf};

/// The MuJoCo version `mujoco-rs 7.0` is built against.
pub const MUJOCO_VERSION: &str = "3.17.0";
/// The libtorch version `tch 0.27` is built against.
pub const LIBTORCH_VERSION: &str = "2.15.0";

const INSTALL_HINT: &str =
    "run `./dev setup` (or `scripts/setup-native.sh`) in the repository root";

fn fail(msg: String) -> ! {
    // A build script reports through cargo: an `error=` line, then a non-zero exit.
    for line in msg.lines() {
        println!("cargo::error={line}");
    }
    eprintln!("{msg}");
    std::process::exit(1);
}

fn rpath(dir: &Path) {
    println!("cargo::rustc-link-arg=-Wl,-rpath,{}", dir.display());
}

/// Checks the MuJoCo folder named by `MUJOCO_DYNAMIC_LINK_DIR` and bakes its rpath.
pub fn link_mujoco() {
    println!("cargo::rerun-if-env-changed=MUJOCO_DYNAMIC_LINK_DIR");
    let Some(dir) = env::var_os("MUJOCO_DYNAMIC_LINK_DIR").map(PathBuf::from) else {
        fail(format!(
            "MuJoCo {MUJOCO_VERSION}: MUJOCO_DYNAMIC_LINK_DIR is not set (.cargo/config.toml sets it); {INSTALL_HINT}"
        ));
    };
    let lib = dir.join(format!("libmujoco.so.{MUJOCO_VERSION}"));
    println!("cargo::rerun-if-changed={}", lib.display());
    if !lib.is_file() {
        let found: Vec<String> = std::fs::read_dir(&dir)
            .map(|rd| {
                rd.filter_map(|e| e.ok())
                    .map(|e| e.file_name().to_string_lossy().into_owned())
                    .filter(|n| n.starts_with("libmujoco"))
                    .collect()
            })
            .unwrap_or_default();
        fail(format!(
            "MuJoCo {MUJOCO_VERSION} not found: expected {} (found: {}). mujoco-rs 7.0 needs exactly {MUJOCO_VERSION}; {INSTALL_HINT}",
            lib.display(),
            if found.is_empty() {
                "nothing".to_string()
            } else {
                found.join(", ")
            }
        ));
    }
    if !dir.join("libmujoco.so").exists() {
        fail(format!(
            "MuJoCo {MUJOCO_VERSION}: {} lacks the libmujoco.so link the linker needs; {INSTALL_HINT}",
            dir.display()
        ));
    }
    rpath(&dir);
}

/// Checks the libtorch folder that `torch-sys` used and bakes its rpath.
///
/// The calling crate must depend on `torch-sys` directly, so that cargo hands
/// its build script `DEP_TCH_LIBTORCH_LIB`.
pub fn link_libtorch() {
    println!("cargo::rerun-if-env-changed=LIBTORCH");
    println!("cargo::rerun-if-env-changed=DEP_TCH_LIBTORCH_LIB");
    let lib = match env::var_os("DEP_TCH_LIBTORCH_LIB") {
        Some(l) => PathBuf::from(l),
        None => match env::var_os("LIBTORCH") {
            Some(root) => PathBuf::from(root).join("lib"),
            None => fail(format!(
                "libtorch {LIBTORCH_VERSION}: neither DEP_TCH_LIBTORCH_LIB nor LIBTORCH is set; {INSTALL_HINT}"
            )),
        },
    };
    for needed in ["libtorch_cpu.so", "libc10.so"] {
        if !lib.join(needed).is_file() {
            fail(format!(
                "libtorch {LIBTORCH_VERSION}: {} is missing {needed}; {INSTALL_HINT} \
                 (for CUDA, see README.md 'Using a CUDA libtorch')",
                lib.display()
            ));
        }
    }
    if let Some(root) = lib.parent()
        && let Ok(v) = std::fs::read_to_string(root.join("build-version"))
        && !v.trim().starts_with(LIBTORCH_VERSION)
    {
        fail(format!(
            "libtorch: {} holds version {}, tch 0.27 needs {LIBTORCH_VERSION}; {INSTALL_HINT}",
            root.display(),
            v.trim()
        ));
    }
    rpath(&lib);
}
