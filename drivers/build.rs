//! Only does anything for the `realsense` feature: links libpython (see below) and embeds the run-time search path of the
//! librealsense2 found by pkg-config into the crate's tests and binaries, so they run without
//! LD_LIBRARY_PATH (the scripts/realsense-sdk library lives under target/, not on the loader path).
fn main() {
    println!("cargo:rerun-if-env-changed=PKG_CONFIG_PATH");
    if std::env::var_os("CARGO_FEATURE_REALSENSE").is_none() {
        return;
    }
    let out = std::process::Command::new("pkg-config")
        .args(["--variable=libdir", "realsense2"])
        .output();
    if let Ok(out) = out {
        let dir = String::from_utf8_lossy(&out.stdout).trim().to_string();
        if out.status.success() && !dir.is_empty() {
            println!("cargo:rustc-link-arg=-Wl,-rpath,{dir}");
        }
    }
    // The wheel's library leaves its Python-binding symbols (Py*) to the interpreter that
    // imports it; here libpython provides them. Nothing in Rust calls into libpython, so the
    // linker's --as-needed would drop it and loading fails ("undefined symbol: PyExc_ValueError").
    let python = std::process::Command::new("pkg-config")
        .args(["--variable=python_lib", "realsense2"])
        .output();
    if let Ok(out) = python {
        let lib = String::from_utf8_lossy(&out.stdout).trim().to_string();
        if out.status.success() && !lib.is_empty() {
            // (`-l dylib:-as-needed=` is nightly-only, so this is a link argument, which cargo
            // applies to this crate's tests, examples and binaries only.)
            println!("cargo:rustc-link-arg=-Wl,--push-state,--no-as-needed,-l{lib},--pop-state");
        }
    }
}
