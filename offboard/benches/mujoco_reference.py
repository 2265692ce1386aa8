"""A yardstick for the episodes benchmark: what this machine gives the usual alternative.

robosuite's Sawyer with a Robotiq 2F-85 (the Lift task) on MuJoCo at 20 Hz control, one core,
timed two ways:

1. through robosuite's Python loop (`env.step`, its operational-space controller included), and
2. MuJoCo's own physics step of that same model, the control held over each 50 ms tick
   (`mujoco.mj_step(..., nstep=...)`: the physics steps run in C, not in a Python loop).

Both as real-time factors (simulated time over wall time), the process pinned to the lowest
core it may run on, as `cargo bench -p offboard --bench episodes` pins its one actor. The
machine's speed differs between draws by more than two times, so compare the episodes
benchmark against this yardstick run on the same machine in the same sitting.

    python3 -m venv /tmp/mj && /tmp/mj/bin/pip install "mujoco==3.9.*" "robosuite==1.5.2"
    /tmp/mj/bin/python offboard/benches/mujoco_reference.py [TICKS] [ROUNDS]

TICKS control ticks per round (default 2000), ROUNDS rounds (default 3); the medians are printed.
"""

import argparse
import os
import statistics
import sys
import time

# Control ticks run before timing.
WARM_UP_TICKS = 50


def whole_number(text):
    """A command-line count: a whole number of at least 1."""
    try:
        value = int(text)
    except ValueError:
        value = 0
    if value < 1:
        raise argparse.ArgumentTypeError(f"{text!r} is not a whole number of at least 1")
    return value


def parse_args():
    """TICKS and ROUNDS from the command line."""
    parser = argparse.ArgumentParser(prog="mujoco_reference.py")
    parser.add_argument("ticks", nargs="?", type=whole_number, default=2000, help="control ticks per round")
    parser.add_argument("rounds", nargs="?", type=whole_number, default=3, help="rounds")
    args = parser.parse_args()
    return args.ticks, args.rounds


def pin_to_one_core():
    """Pins this process to the lowest core it may run on; returns that core."""
    core = min(os.sched_getaffinity(0))
    os.sched_setaffinity(0, {core})
    return core


def cpu_model():
    """The processor's name as the kernel gives it."""
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return "unknown"


def main():
    ticks, rounds = parse_args()
    try:
        import mujoco
        import numpy as np
        import robosuite
    except ImportError as e:
        sys.exit(f"mujoco_reference: {e}; install mujoco and robosuite first (see this file's doc)")

    core = pin_to_one_core()
    env = robosuite.make(
        "Lift",
        robots="Sawyer",
        gripper_types="Robotiq85Gripper",
        has_renderer=False,
        has_offscreen_renderer=False,
        use_camera_obs=False,
        control_freq=20,
        horizon=ticks + 1,
        ignore_done=True,
    )
    model, data = env.sim.model._model, env.sim.data._data
    tick = env.control_timestep
    physics_steps = round(tick / model.opt.timestep)
    low, high = env.action_spec
    rng = np.random.default_rng(0)
    actions = rng.uniform(low, high, size=(ticks, len(low)))

    # The first steps compile robosuite's numba kernels; they are not the loop's speed.
    env.reset()
    for action in actions[:WARM_UP_TICKS]:
        env.step(action)

    loop, own = [], []
    for _ in range(rounds):
        env.reset()
        start = time.perf_counter()
        for action in actions:
            env.step(action)
        loop.append(ticks * tick / (time.perf_counter() - start))

        env.reset()
        start = time.perf_counter()
        for _ in range(ticks):
            mujoco.mj_step(model, data, nstep=physics_steps)
        own.append(ticks * tick / (time.perf_counter() - start))

    print(f"{cpu_model()}, pinned to core {core}; MuJoCo {mujoco.__version__}, robosuite {robosuite.__version__}")
    print(f"Sawyer + Robotiq 2F-85 (Lift), 20 Hz control, {physics_steps} physics steps of "
          f"{model.opt.timestep * 1e3:g} ms a tick, {ticks} ticks a round, {rounds} rounds:")
    print(f"  robosuite's Python loop      {statistics.median(loop):6.1f}× real time "
          f"({', '.join(f'{x:.1f}' for x in loop)})")
    print(f"  MuJoCo's own step            {statistics.median(own):6.1f}× real time "
          f"({', '.join(f'{x:.1f}' for x in own)})")


if __name__ == "__main__":
    main()
