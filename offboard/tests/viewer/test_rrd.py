"""`peg run --rerun` and `peg eval --rerun` files, read back through Rerun's own reader (the
`rerun-sdk` package of the viewer's version): one recording per episode, the cell's entities, and
one frame per tick.

The `peg` binary is $PEG (scripts/test points it at the debug build); a checkpoint for
`peg eval` is $PEG_POLICY when set, else the committed reloaded-run policy.
"""

import os
import subprocess
import sys
from pathlib import Path

import pytest
from rerun.experimental import RrdReader

ROOT = Path(__file__).resolve().parents[3]
PEG = Path(os.environ.get("PEG", ROOT / "target" / "debug" / "peg"))
POLICY = Path(os.environ.get("PEG_POLICY", ROOT / "docs" / "learning" / "reloaded" / "policy.pol"))

MOVING = {
    "/world/arm/right_arm_base_link",
    "/world/arm/right_l0",
    "/world/arm/right_l6",
    "/world/gripper/palm",
    "/world/gripper/finger_left",
    "/world/gripper/finger_right",
    "/world/peg",
    "/world/wrist_force",
}
STATIC = {"/world/table", "/world/basket", "/world/socket"}
SERIES = {f"/reward/{t}" for t in ["reach", "open", "grasp", "lift", "push", "align", "insert"]} | {
    f"/action/{a}" for a in ["vx", "vy", "vz", "yaw_rate", "fingers"]
}


def peg(*args):
    assert PEG.is_file(), f"no peg binary at {PEG}: build it (cargo build -p offboard) or set PEG"
    return subprocess.run([str(PEG), *map(str, args)], capture_output=True, text=True, timeout=600)


def ticks_by_entity(reader, entry):
    """{entity path: sorted tick values} over the temporal chunks, and the static entity paths."""
    ticks, static = {}, set()
    for chunk in reader.stream(store=entry):
        if chunk.is_static:
            static.add(chunk.entity_path)
            continue
        assert "tick" in chunk.timeline_names, f"{chunk.entity_path} is not on the tick timeline"
        values = chunk.to_record_batch().column("tick").to_pylist()
        ticks.setdefault(chunk.entity_path, []).extend(values)
    return {k: sorted(v) for k, v in ticks.items()}, static


def test_peg_run_writes_one_recording_per_episode_with_a_frame_per_tick(tmp_path):
    rrd = tmp_path / "run.rrd"
    out = peg("run", "--episodes", 2, "--episode-ticks", 40, "--out", tmp_path / "run", "--rerun", rrd)
    assert out.returncode == 0, out.stderr
    # The viewer's own check that it can load the file.
    verify = subprocess.run([sys.executable, "-m", "rerun_cli", "rrd", "verify", str(rrd)], capture_output=True, text=True)
    assert verify.returncode == 0, verify.stdout + verify.stderr
    reader = RrdReader(rrd)
    recordings = reader.recordings()
    assert [r.recording_id for r in recordings] == ["episode-000001", "episode-000002"]
    assert {r.application_id for r in recordings} == {"peg_cell"}
    for entry in recordings:
        # The file ends with its footer: the recording opens by its manifest.
        assert len(reader.store(store=entry)) > 0
        ticks, static = ticks_by_entity(reader, entry)
        assert STATIC <= static and "/world" in static, static
        assert MOVING | SERIES <= set(ticks), sorted(set(ticks))
        # A 40-tick episode: observations 0..=40, each a frame of every moving part, every reward
        # and the action that answered it; the episode's log has its start and its end.
        for entity in MOVING | SERIES:
            assert ticks[entity] == list(range(41)), (entity, ticks[entity][:5], len(ticks[entity]))
        assert ticks["/episode/log"] == [0, 40]


def test_peg_eval_records_its_episodes(tmp_path):
    rrd = tmp_path / "eval.rrd"
    out = peg("eval", "--checkpoint", POLICY, "--episodes", 1, "--episode-ticks", 25, "--out", tmp_path / "eval",
              "--rerun", rrd)
    assert out.returncode == 0, out.stderr
    reader = RrdReader(rrd)
    (entry,) = reader.recordings()
    ticks, _ = ticks_by_entity(reader, entry)
    assert ticks["/world/peg"] == list(range(26))


def test_a_directory_for_the_recording_is_refused_naming_it(tmp_path):
    out = peg("run", "--episodes", 1, "--episode-ticks", 5, "--out", tmp_path / "run", "--rerun", tmp_path)
    assert out.returncode == 1
    assert str(tmp_path) in out.stderr and "directory" in out.stderr, out.stderr
    assert "panicked" not in out.stderr
