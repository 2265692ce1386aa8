//! Every file `peg` reads, damaged every way a user's file can be, under the command that reads
//! it: the command fails with an error that names the file, nothing panics, and the file (and the
//! run it belongs to) is left exactly as it was. Run with `--nocapture` to see each row's error,
//! as the README's table quotes them.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::Command;

fn scratch(name: &str) -> PathBuf {
    let dir = Path::new(env!("CARGO_TARGET_TMPDIR")).join(format!("bad-files-{name}"));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

fn peg(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_peg")).args(args).output().unwrap()
}

fn succeed(args: &[&str]) {
    let out = peg(args);
    assert!(out.status.success(), "peg {args:?}: {}", String::from_utf8_lossy(&out.stderr));
}

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

/// A way to damage a file: a name and what it does to the file's bytes (`None`: remove it
/// and put a directory in its place; a missing file is its own case).
type Damage = (&'static str, fn(&[u8]) -> Option<Vec<u8>>);

const EMPTY: Damage = ("empty", |_| Some(Vec::new()));
const TRUNCATED: Damage = ("truncated", |b| Some(b[..b.len() / 2].to_vec()));
const WRONG_MAGIC: Damage = ("wrong magic", |b| {
    let mut b = b.to_vec();
    b[0] ^= 0x20;
    Some(b)
});
const NEWER_VERSION: Damage = ("newer version", |b| {
    let mut b = b.to_vec();
    b[7] = b'9';
    Some(b)
});
const FLIPPED_BIT: Damage = ("one bit flipped", |b| {
    let mut b = b.to_vec();
    let middle = b.len() / 2;
    b[middle] ^= 0x04;
    Some(b)
});
const GARBAGE: Damage = ("garbage", |_| Some(b"\x00\xffnot this file at all\n{[".to_vec()));
const DIRECTORY: Damage = ("a directory", |_| None);

/// Every file under `dir`, with its bytes (directories by name).
fn snapshot(dir: &Path) -> BTreeMap<PathBuf, Option<Vec<u8>>> {
    let mut files = BTreeMap::new();
    for entry in std::fs::read_dir(dir).unwrap() {
        let path = entry.unwrap().path();
        if path.is_dir() {
            files.extend(snapshot(&path));
            files.insert(path, None);
        } else {
            files.insert(path.clone(), Some(std::fs::read(&path).unwrap()));
        }
    }
    files
}

/// The rows a test ran, printed as the README's table has them.
struct Catalogue(Vec<String>);

impl Catalogue {
    /// Damages `file` (a copy inside `run`) as `damage` says, runs `args`, and checks the
    /// refusal: an error naming `file`, no panic, every file of `run` untouched.
    fn refuses(&mut self, what: &str, args: &[&str], run: &Path, file: &Path, damage: Option<Damage>) {
        let original = std::fs::read(file).ok();
        let label = match damage {
            Some((name, make)) => {
                match make(original.as_deref().unwrap_or_default()) {
                    Some(bytes) => std::fs::write(file, bytes).unwrap(),
                    None => {
                        let _ = std::fs::remove_file(file);
                        std::fs::create_dir_all(file).unwrap();
                    }
                }
                name
            }
            None => {
                let _ = std::fs::remove_file(file);
                "missing"
            }
        };
        let before = snapshot(run);
        let out = peg(args);
        let stderr = String::from_utf8_lossy(&out.stderr).trim().to_string();
        let row = format!("{what} | {label} | {stderr}");
        assert!(!out.status.success(), "accepted: {row}");
        assert!(stderr.contains(s(file)), "the error does not name {}: {row}", file.display());
        assert!(!stderr.contains("panicked"), "{row}");
        assert_eq!(snapshot(run), before, "files changed: {row}");
        // Put the file back for the next row.
        if file.is_dir() {
            std::fs::remove_dir_all(file).unwrap();
        }
        if let Some(bytes) = original {
            std::fs::write(file, bytes).unwrap();
        }
        self.0.push(row);
    }
}

impl Drop for Catalogue {
    fn drop(&mut self) {
        for row in &self.0 {
            eprintln!("{row}");
        }
    }
}

#[test]
fn every_file_peg_reads_is_refused_when_damaged_naming_it_and_left_as_it_was() {
    let dir = scratch("fixtures");
    // A small training run, its policy exported, and one recorded episode.
    let run = dir.join("run");
    succeed(&[
        "train",
        "--episodes",
        "1",
        "--episode-ticks",
        "40",
        "--min-replay",
        "20",
        "--updates-per-step",
        "0.05",
        "--batch-segments",
        "4",
        "--update-metrics-every",
        "1",
        "--out",
        s(&run),
    ]);
    let policy = dir.join("policy.pol");
    succeed(&["export", "--checkpoint", s(&run.join("agent.ckpt")), "--out", s(&policy)]);
    let recorded = dir.join("recorded");
    succeed(&["run", "--episodes", "1", "--episode-ticks", "30", "--record", "--out", s(&recorded)]);
    let recording = std::fs::read_dir(recorded.join("recordings")).unwrap().next().unwrap().unwrap().path();
    let mut rows = Catalogue(Vec::new());
    let eval_out = dir.join("eval-out");

    let binary = [None, Some(DIRECTORY), Some(EMPTY), Some(TRUNCATED), Some(WRONG_MAGIC), Some(NEWER_VERSION)];
    for (what, file) in [
        ("peg eval --checkpoint (agent checkpoint)", run.join("agent.ckpt")),
        ("peg eval --checkpoint (policy file)", policy.clone()),
    ] {
        let copy = dir.join("copy").join(file.file_name().unwrap());
        std::fs::create_dir_all(copy.parent().unwrap()).unwrap();
        for damage in binary.into_iter().chain([Some(FLIPPED_BIT)]) {
            std::fs::copy(&file, &copy).unwrap();
            let args = ["eval", "--episodes", "1", "--checkpoint", s(&copy), "--out", s(&eval_out)];
            rows.refuses(what, &args, copy.parent().unwrap(), &copy, damage);
        }
    }
    for damage in [None, Some(DIRECTORY), Some(EMPTY), Some(TRUNCATED), Some(GARBAGE)] {
        rows.refuses("peg replay (recording)", &["replay", s(&recording)], &recorded, &recording, damage);
    }
    // Another run's replay log, reloaded into a fresh run.
    for damage in [None, Some(DIRECTORY), Some(EMPTY), Some(WRONG_MAGIC)] {
        let fresh = dir.join("fresh");
        let _ = std::fs::remove_dir_all(&fresh);
        let args = ["train", "--episodes", "1", "--reload-replay", s(&run), "--out", s(&fresh)];
        rows.refuses("peg train --reload-replay (replay log)", &args, &run, &run.join("replay.log"), damage);
    }
    // A run's checkpoint and replay log, valued.
    let (agent, log, csv) = (run.join("agent.ckpt"), run.join("replay.log"), dir.join("values.csv"));
    let values = ["values", "--checkpoint", s(&agent), "--replay", s(&log), "--out", s(&csv)];
    for damage in [None, Some(DIRECTORY), Some(EMPTY), Some(WRONG_MAGIC)] {
        rows.refuses("peg values --replay (replay log)", &values, &run, &log, damage);
    }
    for damage in [None, Some(EMPTY), Some(WRONG_MAGIC)] {
        rows.refuses("peg values --checkpoint (agent checkpoint)", &values, &run, &agent, damage);
    }
    // The run's own files, resumed.
    let resume = ["train", "--resume", "--episodes", "2", "--episode-ticks", "40", "--out", s(&run)];
    for damage in [None, Some(EMPTY), Some(TRUNCATED), Some(WRONG_MAGIC), Some(FLIPPED_BIT)] {
        rows.refuses("peg train --resume (agent.ckpt)", &resume, &run, &run.join("agent.ckpt"), damage);
    }
    for damage in [Some(DIRECTORY), Some(EMPTY), Some(GARBAGE)] {
        rows.refuses("peg train --resume (state.json)", &resume, &run, &run.join("state.json"), damage);
    }
    for damage in [Some(DIRECTORY), Some(WRONG_MAGIC)] {
        rows.refuses("peg train --resume (replay.log)", &resume, &run, &run.join("replay.log"), damage);
    }
    // A file of remote cells' addresses.
    let cells_dir = dir.join("cells");
    std::fs::create_dir_all(&cells_dir).unwrap();
    let cells = cells_dir.join("cells.txt");
    std::fs::write(&cells, "# the fleet\n127.0.0.1:7000\n").unwrap();
    let not_an_address: Damage = ("a line that is no address", |_| Some(b"127.0.0.1:7000\nthe-cell\n".to_vec()));
    let port_too_big: Damage = ("a port over 65535", |_| Some(b"127.0.0.1:99999\n".to_vec()));
    let comments_only: Damage = ("comments only", |_| Some(b"# nothing yet\n\n".to_vec()));
    let cells_out = dir.join("cells-run");
    for damage in [
        None,
        Some(DIRECTORY),
        Some(EMPTY),
        Some(comments_only),
        Some(GARBAGE),
        Some(not_an_address),
        Some(port_too_big),
    ] {
        let args = ["train", "--episodes", "1", "--cells-file", s(&cells), "--out", s(&cells_out)];
        rows.refuses("peg train --cells-file (address list)", &args, &cells_dir, &cells, damage);
        assert!(!cells_out.exists(), "a refused address list started a run");
    }
    // The learner link's pre-shared key, under both commands that read it.
    let keys = dir.join("keys");
    std::fs::create_dir_all(&keys).unwrap();
    let key = keys.join("link.key");
    succeed(&["keygen", "--out", s(&key)]);
    let not_hex: Damage = ("64 characters, not hexadecimal", |_| Some(vec![b'g'; 64]));
    for damage in [None, Some(DIRECTORY), Some(EMPTY), Some(TRUNCATED), Some(GARBAGE), Some(not_hex)] {
        let cell = ["cell", "--listen", "127.0.0.1:0", "--key", s(&key)];
        rows.refuses("peg cell --key (link key)", &cell, &keys, &key, damage);
        let train = ["train", "--cells", "127.0.0.1:7000", "--key", s(&key), "--out", s(&cells_out)];
        rows.refuses("peg train --key (link key)", &train, &keys, &key, damage);
        assert!(!cells_out.exists(), "a refused key started a run");
    }
    for damage in [None, Some(DIRECTORY), Some(GARBAGE)] {
        rows.refuses(
            "peg plot --run (metrics.csv)",
            &["plot", "--run", s(&run)],
            &run,
            &run.join("metrics.csv"),
            damage,
        );
    }
}

/// Whether the tests run as root, who may read and write anything.
fn running_as_root() -> bool {
    std::fs::read_to_string("/proc/self/status")
        .unwrap()
        .lines()
        .any(|l| l.starts_with("Uid:") && l.split_whitespace().nth(1) == Some("0"))
}

/// `peg` at `binary` (a copy the other user may run), run as a user without rights to other
/// users' files: as `nobody` (through `setpriv`) when the tests run as root, and as the user
/// itself otherwise.
fn peg_without_rights(binary: &Path, args: &[&str]) -> std::process::Output {
    if !running_as_root() {
        return peg(args);
    }
    Command::new("setpriv")
        .args(["--reuid=65534", "--regid=65534", "--clear-groups", "--"])
        .arg(binary)
        .args(args)
        .output()
        .expect("setpriv (util-linux) runs commands as another user")
}

#[test]
fn a_file_or_directory_without_permission_is_refused_naming_it() {
    use std::os::unix::fs::PermissionsExt;
    let dir = scratch("permissions");
    let mode = |p: &Path, m: u32| std::fs::set_permissions(p, std::fs::Permissions::from_mode(m)).unwrap();
    mode(&dir, 0o755);
    let run = dir.join("run");
    succeed(&["train", "--episodes", "1", "--episode-ticks", "20", "--min-replay", "100000", "--out", s(&run)]);
    mode(&run, 0o755);
    let checkpoint = run.join("agent.ckpt");
    mode(&checkpoint, 0o000);
    let locked = dir.join("locked");
    std::fs::create_dir_all(&locked).unwrap();
    mode(&locked, 0o555);
    let config = dir.join("controller.toml");
    std::fs::write(&config, "").unwrap();
    mode(&config, 0o000);
    let cells = dir.join("cells.txt");
    std::fs::write(&cells, "127.0.0.1:7000\n").unwrap();
    mode(&cells, 0o000);
    let (eval_out, inside_locked) = (dir.join("eval-out"), locked.join("c"));
    let binary = dir.join("peg");
    std::fs::copy(env!("CARGO_BIN_EXE_peg"), &binary).unwrap();
    let cells_out = dir.join("cells-run");
    let rows: [(&str, Vec<&str>, &Path); 5] = [
        (
            "eval --checkpoint, unreadable",
            vec!["eval", "--checkpoint", s(&checkpoint), "--out", s(&eval_out)],
            &checkpoint,
        ),
        (
            "train --out, a directory without write permission",
            vec!["train", "--episodes", "1", "--out", s(&locked)],
            &locked,
        ),
        ("collect --out, inside it", vec!["collect", "--episodes", "1", "--out", s(&inside_locked)], &locked),
        ("--config, unreadable", vec!["run", "--episodes", "1", "--config", s(&config)], &config),
        (
            "train --cells-file, unreadable",
            vec!["train", "--episodes", "1", "--cells-file", s(&cells), "--out", s(&cells_out)],
            &cells,
        ),
    ];
    for (what, args, named) in rows {
        let before = snapshot(&dir);
        let out = peg_without_rights(&binary, &args);
        let stderr = String::from_utf8_lossy(&out.stderr).trim().to_string();
        eprintln!("{what} | {stderr}");
        assert!(!out.status.success(), "{what}: accepted");
        assert!(stderr.contains(s(named)) && stderr.contains("Permission denied"), "{what}: {stderr}");
        assert!(!stderr.contains("panicked"), "{what}: {stderr}");
        assert_eq!(snapshot(&dir).len(), before.len(), "{what}: files appeared or went");
    }
    mode(&checkpoint, 0o644);
    mode(&locked, 0o755);
    std::fs::remove_dir_all(&dir).unwrap();
}
