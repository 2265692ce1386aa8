//! `hil-controller --config` and `hil-suite --config`: a bad controller configuration stops the
//! binary with an error naming the file before it opens a bus or starts a case; a good one runs.

use std::path::PathBuf;
use std::process::{Command, Output};

fn scratch(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("hil-config-test-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

fn refused(output: &Output, file: &str, what: &str) {
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(!output.status.success(), "{what}: accepted");
    assert!(stderr.contains(file), "{what}: the error does not name {file}: {stderr}");
    assert!(!stderr.contains("panicked"), "{what}: {stderr}");
}

#[test]
fn a_bad_configuration_stops_the_controller_and_the_suite_before_they_start() {
    let dir = scratch("bad");
    let file = dir.join("controller.toml");
    std::fs::write(&file, "[safety]\nforce_limit = -15.0\n").unwrap();
    let path = file.to_str().unwrap();
    // A UDP bus on loopback: nothing needs CAN, and a bad file must stop it before it binds.
    let controller = Command::new(env!("CARGO_BIN_EXE_hil-controller"))
        .args(["--udp-bind", "127.0.0.1:0", "--listen", "127.0.0.1:0", "--config", path])
        .output()
        .unwrap();
    refused(&controller, path, "hil-controller");
    assert!(!String::from_utf8_lossy(&controller.stdout).contains("listening"), "hil-controller listened");

    let out = dir.join("suite-out");
    let suite = Command::new(env!("CARGO_BIN_EXE_hil-suite"))
        .args(["--udp", "--config", path, "--out", out.to_str().unwrap()])
        .output()
        .unwrap();
    refused(&suite, path, "hil-suite");
    assert!(!out.exists(), "hil-suite started a case");
}

#[test]
fn the_window_flags_are_checked_with_the_files_period() {
    let dir = scratch("windows");
    let file = dir.join("controller.toml");
    // A 100 ms period: a 60 ms action deadline fits it, and does not fit the default 50 ms.
    std::fs::write(&file, "tick_period = 0.1\n").unwrap();
    let base = ["--udp-bind", "127.0.0.1:0", "--listen", "127.0.0.1:0", "--learners", "0"];
    let with =
        |extra: &[&str]| Command::new(env!("CARGO_BIN_EXE_hil-controller")).args(base).args(extra).output().unwrap();
    let late = with(&["--action-deadline-ms", "60"]);
    assert!(!late.status.success(), "a 60 ms deadline passed the default 50 ms period");
    let fits = with(&["--config", file.to_str().unwrap(), "--action-deadline-ms", "60"]);
    assert!(fits.status.success(), "{}", String::from_utf8_lossy(&fits.stderr));
}

#[test]
fn the_controller_will_not_serve_its_unencrypted_learner_link_off_the_machine() {
    let controller = Command::new(env!("CARGO_BIN_EXE_hil-controller"))
        .args(["--udp-bind", "127.0.0.1:0", "--listen", "0.0.0.0:0", "--learners", "0"])
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&controller.stderr);
    assert!(!controller.status.success());
    assert!(stderr.contains("--listen 0.0.0.0:0") && stderr.contains("loopback address only"), "{stderr}");
    assert!(!String::from_utf8_lossy(&controller.stdout).contains("listening"), "hil-controller listened");
}
