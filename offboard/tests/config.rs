//! `peg config` and `--config FILE`: the defaults written out run as they are, a file's values
//! reach the controller, and a bad file is refused, naming it, before anything moves. The same
//! for the cell's `--cell-config FILE`. And `peg config`'s output into a pipe whose reader is gone.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

fn scratch(name: &str) -> PathBuf {
    let dir = Path::new(env!("CARGO_TARGET_TMPDIR")).join(format!("config-{name}"));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

fn peg(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_peg")).args(args).output().unwrap()
}

/// `peg run` of one scripted episode with `extra` arguments, into `out`.
fn run(out: &Path, extra: &[&str]) -> Output {
    let out = out.to_str().unwrap();
    peg(&[&["run", "--episodes", "1", "--full-episodes", "--out", out], extra].concat())
}

/// The episode's end tick from a `peg run` output directory.
fn end_tick(out: &Path) -> u64 {
    let line = std::fs::read_to_string(out.join("episodes.jsonl")).unwrap();
    let record: serde_json::Value = serde_json::from_str(line.lines().next().unwrap()).unwrap();
    record["end_tick"].as_u64().unwrap()
}

/// Writes each `(name, text)` case to `dir/NAME.toml`, and adds a path that does not exist.
fn case_files(dir: &Path, cases: &[(&str, &str)]) -> Vec<(String, PathBuf)> {
    let mut files: Vec<(String, PathBuf)> = cases
        .iter()
        .map(|(name, text)| {
            let file = dir.join(format!("{name}.toml"));
            std::fs::write(&file, text).unwrap();
            (name.to_string(), file)
        })
        .collect();
    files.push(("missing".into(), dir.join("no-such-file.toml")));
    files
}

/// `peg run` with `flag FILE` fails naming the file, without a panic and before any episode.
fn assert_refused(dir: &Path, name: &str, flag: &str, file: &Path) {
    let out = dir.join(format!("out-{name}"));
    let ran = run(&out, &[flag, file.to_str().unwrap()]);
    let stderr = String::from_utf8_lossy(&ran.stderr);
    assert!(!ran.status.success(), "{name}: accepted");
    assert!(stderr.contains(file.to_str().unwrap()), "{name}: the error does not name the file: {stderr}");
    assert!(!stderr.contains("panicked"), "{name}: {stderr}");
    assert!(!out.join("episodes.jsonl").exists(), "{name}: episodes ran");
}

#[test]
fn the_written_defaults_run_and_a_files_values_reach_the_controller() {
    let dir = scratch("defaults");
    let defaults = peg(&["config", "--default"]);
    assert!(defaults.status.success(), "{}", String::from_utf8_lossy(&defaults.stderr));
    let text = String::from_utf8(defaults.stdout).unwrap();
    for table in ["[action]", "[ik]", "[safety]", "[deadlines]"] {
        assert!(text.contains(table), "the defaults lack {table}:\n{text}");
    }
    let file = dir.join("controller.toml");
    std::fs::write(&file, text.replace("episode_ticks = 600", "episode_ticks = 25")).unwrap();
    let checked = peg(&["config", "--check", file.to_str().unwrap()]);
    assert!(checked.status.success() && String::from_utf8_lossy(&checked.stdout).contains("episode_ticks = 25"));

    let out = dir.join("from-file");
    let ran = run(&out, &["--config", file.to_str().unwrap()]);
    assert!(ran.status.success(), "{}", String::from_utf8_lossy(&ran.stderr));
    assert_eq!(end_tick(&out), 25, "the file's episode length");
    // The command line's episode length wins over the file's.
    let out = dir.join("overridden");
    let ran = run(&out, &["--config", file.to_str().unwrap(), "--episode-ticks", "12"]);
    assert!(ran.status.success(), "{}", String::from_utf8_lossy(&ran.stderr));
    assert_eq!(end_tick(&out), 12);
}

#[test]
fn a_reader_gone_from_standard_output_ends_peg_quietly() {
    let (reader, writer) = std::io::pipe().unwrap();
    drop(reader);
    let output = Command::new(env!("CARGO_BIN_EXE_peg")).args(["config", "--default"]).stdout(writer).output().unwrap();
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(output.status.success() && stderr.is_empty(), "{}: {stderr}", output.status);
}

#[test]
fn a_bad_configuration_is_refused_naming_the_file_before_anything_runs() {
    let dir = scratch("bad");
    let cases: &[(&str, &str)] = &[
        ("unknown-key", "episode_tick = 600\n"),
        ("nan", "[safety]\nforce_limit = nan\n"),
        ("huge", "[action]\nmax_linear_speed = 1e400\n"),
        ("wrong-type", "episode_ticks = \"six hundred\"\n"),
        ("deadlines-out-of-order", "[deadlines]\nstate_window = 0.045\naction_deadline = 0.040\n"),
        ("not-toml", "\u{0}\u{1}garbage ==\n"),
        ("empty-workspace", "[ik.workspace]\nmin = [0.5, 0.0, 0.1]\nmax = [0.5, 0.4, 0.5]\n"),
    ];
    let mut files = case_files(&dir, cases);
    files.push(("a-directory".into(), dir.clone()));
    for (name, file) in files {
        assert_refused(&dir, &name, "--config", &file);
        let checked = peg(&["config", "--check", file.to_str().unwrap()]);
        assert!(!checked.status.success(), "{name}: peg config --check accepted it");
    }
}

/// The cell configuration in the first recording's header, as JSON.
fn recorded_cell(out: &Path) -> serde_json::Value {
    let text = std::fs::read_to_string(out.join("recordings").join("episode-000001.jsonl")).unwrap();
    let header: serde_json::Value = serde_json::from_str(text.lines().next().unwrap()).unwrap();
    header["cell"].clone()
}

#[test]
fn a_cell_configuration_file_reaches_the_cell_and_its_recording_replays() {
    let dir = scratch("cell");
    let file = dir.join("cell.toml");
    std::fs::write(&file, "[arm.compliance]\nstiffness = [700, 800, 800, 800, 500, 500, 500]\n").unwrap();
    let (rigid, compliant) = (dir.join("rigid"), dir.join("compliant"));
    let short = ["--episode-ticks", "30", "--record"];
    let ran = run(&rigid, &short);
    assert!(ran.status.success(), "{}", String::from_utf8_lossy(&ran.stderr));
    let ran = run(&compliant, &[&short[..], &["--cell-config", file.to_str().unwrap()]].concat());
    assert!(ran.status.success(), "{}", String::from_utf8_lossy(&ran.stderr));
    assert!(recorded_cell(&rigid)["arm"]["compliance"].is_null());
    let compliance = &recorded_cell(&compliant)["arm"]["compliance"];
    assert_eq!(compliance["stiffness"][0], 700.0, "{compliance}");
    assert_eq!(compliance["damping"][0], 80.0, "the file's missing keys take their defaults: {compliance}");
    // The replay rebuilds the compliant cell from the header and reproduces every observation.
    let recording = compliant.join("recordings").join("episode-000001.jsonl");
    let replayed = peg(&["replay", recording.to_str().unwrap()]);
    assert!(replayed.status.success(), "{}", String::from_utf8_lossy(&replayed.stderr));
}

#[test]
fn a_bad_cell_configuration_is_refused_naming_the_file_before_anything_runs() {
    let dir = scratch("bad-cell");
    let cases: &[(&str, &str)] = &[
        ("unknown-key", "[arm.complience]\n"),
        ("negative-stiffness", "[arm.compliance]\nstiffness = [800, 800, 800, 800, 500, 500, -500]\n"),
        ("short-array", "[arm.compliance]\ninertia = [1, 1]\n"),
        ("tick-mismatch", "[physics]\ndt = 0.002\n"),
    ];
    for (name, file) in case_files(&dir, cases) {
        assert_refused(&dir, &name, "--cell-config", &file);
    }
}
