//! `peg train` on a full disk: its run directory on a 30 MB tmpfs (mounted by the test, which
//! needs root, as the project's machines and CI give it), where the second checkpoint does not
//! fit. The run stops with an error naming the file; the checkpoint, state, metrics and replay log
//! it leaves are whole; once the filesystem has room, `--resume` finishes the run and every
//! completed episode is there.

use std::path::{Path, PathBuf};
use std::process::Command;

use learner::replay_log::ReplayLog;
use offboard::checkpoint;

/// A size-limited tmpfs, unmounted when dropped.
struct SmallDisk(PathBuf);

impl SmallDisk {
    fn mount(megabytes: u32) -> Self {
        let dir = std::env::temp_dir().join(format!("peg-disk-full-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let status = Command::new("mount")
            .args(["-t", "tmpfs", "-o", &format!("size={megabytes}m"), "tmpfs"])
            .arg(&dir)
            .status()
            .expect("mount(8) runs");
        assert!(status.success(), "mounting a tmpfs needs root: run this test as root (CI does)");
        Self(dir)
    }

    fn grow(&self, megabytes: u32) {
        let status =
            Command::new("mount").args(["-o", &format!("remount,size={megabytes}m")]).arg(&self.0).status().unwrap();
        assert!(status.success());
    }
}

impl Drop for SmallDisk {
    fn drop(&mut self) {
        let _ = Command::new("umount").arg(&self.0).status();
        let _ = std::fs::remove_dir(&self.0);
    }
}

fn train(out: &Path, episodes: u32, resume: bool) -> std::process::Output {
    let mut command = Command::new(env!("CARGO_BIN_EXE_peg"));
    command.args(["train", "--episode-ticks", "40", "--min-replay", "20", "--batch-segments", "4"]);
    command.args(["--updates-per-step", "0.05", "--checkpoint-every", "1", "--episodes", &episodes.to_string()]);
    if resume {
        command.arg("--resume");
    }
    command.arg("--out").arg(out).output().unwrap()
}

/// `metrics.csv`'s episode numbers, checking that every row is whole.
fn episodes_in_metrics(out: &Path) -> Vec<u32> {
    let text = std::fs::read_to_string(out.join("metrics.csv")).unwrap();
    let mut lines = text.lines();
    let columns = lines.next().unwrap().split(',').count();
    lines
        .map(|l| {
            assert_eq!(l.split(',').count(), columns, "a torn metrics row: {l:?}");
            l.split(',').next().unwrap().parse().unwrap()
        })
        .collect()
}

#[test]
fn a_full_disk_stops_training_with_a_clear_error_and_resume_loses_nothing() {
    let disk = SmallDisk::mount(30);
    let out = disk.0.join("run");
    let full = train(&out, 4, false);
    let stderr = String::from_utf8_lossy(&full.stderr);
    assert!(!full.status.success(), "the run did not stop on a full disk");
    assert!(stderr.contains("No space left on device"), "{stderr}");
    assert!(stderr.contains(out.to_str().unwrap()), "the error names no file of the run: {stderr}");
    assert!(!stderr.contains("panicked"), "{stderr}");

    // What the run left is whole: the last checkpoint loads, its state parses, no temporary
    // file holds the space, every metrics row is whole, and the replay log reads back.
    let agent = checkpoint::load(&out.join("agent.ckpt")).expect("the checkpoint survived");
    let state: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("state.json")).unwrap()).unwrap();
    let checkpointed = state["episodes_done"].as_u64().unwrap() as u32;
    assert!(checkpointed >= 1, "no checkpoint was written before the disk filled");
    let leftovers: Vec<_> = std::fs::read_dir(&out)
        .unwrap()
        .map(|e| e.unwrap().file_name().into_string().unwrap())
        .filter(|n| n.ends_with(".tmp"))
        .collect();
    assert!(leftovers.is_empty(), "temporary files left: {leftovers:?}");
    let before = episodes_in_metrics(&out);
    assert!(before.len() as u32 >= checkpointed);
    let logged = ReplayLog::read(&out.join("replay.log")).unwrap().transitions;
    assert!(!logged.is_empty());
    eprintln!(
        "disk full after {} episodes, {checkpointed} checkpointed ({} updates), {} transitions logged",
        before.len(),
        agent.updates(),
        logged.len()
    );

    // Room again: the run resumes and finishes, and nothing it had is lost.
    disk.grow(120);
    let resumed = train(&out, 4, true);
    assert!(resumed.status.success(), "{}", String::from_utf8_lossy(&resumed.stderr));
    assert_eq!(episodes_in_metrics(&out), vec![1, 2, 3, 4]);
    let after = ReplayLog::read(&out.join("replay.log")).unwrap().transitions;
    assert_eq!(&after[..logged.len()], &logged[..], "the resumed run lost logged transitions");
    assert!(checkpoint::load(&out.join("agent.ckpt")).unwrap().updates() > agent.updates());
}
