#!/usr/bin/env python3
"""Draws docs/rerun/episode.png: one scripted episode recorded by `peg run --rerun`, as Rerun's
viewer shows it, rendered headless.

    python3 docs/rerun/picture.py [--peg target/release/peg] [--seed 7] [--orientation wrong]

It needs the viewer of the SDK's version (`pip install rerun-sdk==0.36.3`, which has the `rerun`
command) and, on a machine without a GPU, a software Vulkan driver (Debian: mesa-vulkan-drivers).
The layout is the recording's own, with the camera placed and the viewer following the episode
to its end. The selection panel on the right is cut off the picture (the headless
viewer's start-up notices cover it).
"""

import argparse
import subprocess
import tempfile
from pathlib import Path

import rerun.blueprint as rrb
from rerun.experimental import RrdReader
from PIL import Image

HERE = Path(__file__).resolve().parent
ROOT = HERE.parents[1]


def layout():
    """The layout `peg` writes (offboard::viewer), with the camera in front of the cell."""
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Spatial3DView(
                name="cell",
                origin="/world",
                contents=["+ /world/**", "- /world/table"],
                eye_controls=rrb.EyeControls3D(position=[1.2, -0.45, 0.5], look_target=[0.6, 0.15, 0.17]),
            ),
            rrb.Vertical(
                rrb.TimeSeriesView(name="rewards", origin="/reward"),
                rrb.TimeSeriesView(name="action", origin="/action"),
                rrb.TextLogView(name="episode", origin="/episode"),
            ),
            column_shares=[2.0, 1.0],
        ),
        rrb.TimePanel(timeline="tick", play_state="following"),
    )


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--peg", type=Path, default=ROOT / "target" / "release" / "peg")
    parser.add_argument("--seed", type=int, default=7)
    parser.add_argument("--orientation", default="wrong")
    parser.add_argument("--out", type=Path, default=HERE / "episode.png")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        run = [args.peg, "run", "--episodes", "1", "--seed", str(args.seed), "--orientation", args.orientation]
        subprocess.run([*map(str, run), "--out", str(tmp / "run"), "--rerun", str(tmp / "episode.rrd")], check=True)
        # The recording alone (its own layout would win over ours), then our layout beside it.
        reader = RrdReader(tmp / "episode.rrd")
        (recording,) = reader.recordings()
        reader.stream(store=recording).write_rrd(
            tmp / "recording.rrd", application_id=recording.application_id, recording_id=recording.recording_id
        )
        layout().save("peg_cell", tmp / "layout.rbl")
        shot = tmp / "shot.png"
        subprocess.run(
            ["rerun", "--headless", "--window-size", "1600x900", "--screenshot-to", str(shot),
             str(tmp / "recording.rrd"), str(tmp / "layout.rbl")],
            check=True,
            timeout=300,
        )
        image = Image.open(shot)
        # Cut the selection panel (the rightmost 300 of the 1600 logical points) and render at one
        # pixel per point.
        image = image.crop((0, 0, image.width * 1300 // 1600, image.height))
        image.resize((1300, 900), Image.LANCZOS).save(args.out, optimize=True)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
