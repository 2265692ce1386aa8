//! The HIL crate builds the cell side of `offboard` only: no network library. (`cargo tree`
//! lists what `cargo build -p hil` compiles.)

use std::process::Command;

#[test]
fn hil_builds_no_network_library() {
    let output = Command::new(env!("CARGO"))
        .args(["tree", "--offline", "-p", "hil", "-e", "normal,build", "--prefix", "none", "--format", "{p}"])
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .output()
        .expect("cargo runs");
    assert!(output.status.success(), "cargo tree failed: {}", String::from_utf8_lossy(&output.stderr));
    let tree = String::from_utf8_lossy(&output.stdout);
    assert!(tree.lines().any(|l| l.starts_with("offboard ")), "the tree lacks offboard:\n{tree}");
    let learning: Vec<&str> =
        tree.lines().filter(|l| ["burn", "learner ", "plotters"].iter().any(|p| l.starts_with(p))).collect();
    assert!(learning.is_empty(), "hil builds {learning:?}");
}
