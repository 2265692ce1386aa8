"""Environment steps per second through Python against the Rust lockstep rig, on the same episodes.

    python3 python/bench/speed.py [--episodes 4] [--rounds 3]

Each round runs the Rust benchmark (``cargo bench -p offboard --bench env``: the threaded rig and
the environment driven from Rust) and then the same episodes through
``gymnasium.make("peg_cell/PegInsertion-v0")``: seeds from 100000, random orientation, and the
action schedule below, which the Rust side plays too (the total ticks must agree, or the episodes
were not the same). It prints each round and the medians, and the ratio of Python's median to the
rig's. Build the package first in release (``maturin build --release``; the README says how),
since that is what the Rust benchmark is built as.
"""

import argparse
import re
import statistics
import subprocess
import sys
import time
from pathlib import Path

import gymnasium
import numpy as np

import peg_cell  # noqa: F401  (registers the environment)

# Each held for 10 ticks in turn; equal to PATTERN in offboard/benches/env.rs.
PATTERN = np.array(
    [
        [0.0, 0.0, -0.5, 0.0, 0.0],
        [0.25, 0.0, -0.25, 0.0, 0.5],
        [0.0, -0.25, 0.5, 0.5, 0.0],
        [-0.5, 0.25, 0.0, -0.5, 0.0],
        [0.0, 0.5, -0.25, 0.0, -0.5],
        [0.25, -0.5, 0.25, 0.25, 0.0],
    ],
    dtype=np.float32,
)
FIRST_SEED = 100_000
REPOSITORY = Path(__file__).resolve().parents[2]


def through_python(episodes):
    """Ticks of the episodes through Gymnasium, and the seconds they took."""
    env = gymnasium.make("peg_cell/PegInsertion-v0").unwrapped
    ticks = 0
    started = time.perf_counter()
    for i in range(episodes):
        # The cell's own seed, as the Rust side gives it: the package's reset draws one from
        # np_random, so the native reset is called directly here.
        transition = env._cell.reset(FIRST_SEED + i, "random")
        tick, done = transition["tick"], False
        while not done:
            _, _, terminated, truncated, info = env.step(PATTERN[(tick // 10) % len(PATTERN)])
            tick, done = info["tick"], terminated or truncated
        ticks += tick
    return ticks, time.perf_counter() - started


def through_rust(episodes):
    """(ticks, rig ticks/s, environment ticks/s) from one round of the Rust benchmark."""
    out = subprocess.run(
        ["cargo", "bench", "-q", "-p", "offboard", "--bench", "env", "--", str(episodes), "1"],
        cwd=REPOSITORY,
        check=True,
        capture_output=True,
        text=True,
    ).stdout
    found = re.search(r"round 1: (\d+) ticks; rig (\d+) ticks/s, environment (\d+) ticks/s", out)
    if not found:
        sys.exit(f"speed.py: unexpected output from the Rust benchmark:\n{out}")
    return tuple(int(g) for g in found.groups())


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=4)
    parser.add_argument("--rounds", type=int, default=3)
    args = parser.parse_args()
    if args.episodes < 1 or args.rounds < 1:
        parser.error("--episodes and --rounds must be at least 1")
    rig, rust_env, python = [], [], []
    for round_ in range(1, args.rounds + 1):
        rust_ticks, rig_rate, env_rate = through_rust(args.episodes)
        ticks, seconds = through_python(args.episodes)
        if ticks != rust_ticks:
            sys.exit(f"speed.py: Python ran {ticks} ticks and Rust {rust_ticks}: not the same episodes")
        rig.append(rig_rate)
        rust_env.append(env_rate)
        python.append(ticks / seconds)
        print(
            f"round {round_}: {ticks} ticks; rig {rig_rate} ticks/s, Rust environment {env_rate}, "
            f"Python {ticks / seconds:.0f}",
            flush=True,
        )
    medians = [statistics.median(v) for v in (rig, rust_env, python)]
    print(f"medians: rig {medians[0]:.0f}, Rust environment {medians[1]:.0f}, Python {medians[2]:.0f} ticks/s")
    print(f"Python / rig: {medians[2] / medians[0]:.3f}; Python / Rust environment: {medians[2] / medians[1]:.3f}")


if __name__ == "__main__":
    main()
