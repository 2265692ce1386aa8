//! `protocol` builds for a bare-metal target against `core` alone: nothing in it, or in its
//! dependencies, can reach `std` or `alloc`.

use std::path::Path;
use std::process::Command;

#[test]
fn protocol_builds_with_core_only() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).parent().unwrap();
    let target_dir = Path::new(env!("CARGO_TARGET_TMPDIR")).join("protocol-core-only");
    let out = Command::new("cargo")
        .current_dir(root)
        .env_remove("RUSTUP_TOOLCHAIN")
        .env_remove("RUSTFLAGS")
        .args(["+nightly", "build", "-Zbuild-std=core", "-p", "protocol", "--target", "thumbv7em-none-eabihf"])
        .arg("--target-dir")
        .arg(&target_dir)
        .output()
        .expect("cargo runs");
    assert!(
        out.status.success(),
        "protocol does not build with core only (run scripts/install-test-deps for the nightly rust-src \
         and thumbv7em targets):\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
}
