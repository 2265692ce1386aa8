"""How fast the wrist force rises when the closed fingers press down on the peg.

Closes the fingers, centres the pinch point over the resting peg, then lowers it at a constant
speed until the controller stops the arm at its 15 N wrench limit. Prints, for each speed, the
tick before the force crossed the limit and the tick it did: the pads' height above the peg's
top and the largest wrist force component.

    pip install target/wheels/peg_cell-*.whl   # see the README's Python section
    python3 docs/learning/wrench-limit/press.py
"""

import gymnasium
import numpy as np

import peg_cell  # noqa: F401  (registers the environment)

SPEED_LIMIT = 0.05  # m/s, the controller's Cartesian speed at an action of 1
PAD_BELOW_PINCH = 0.01875  # m, the pads' lower edge below the pinch point
PEG_HALF_HEIGHT = 0.010  # m, the handle's half height, lying flat


def press(speed: float) -> None:
    env = gymnasium.make("peg_cell/PegInsertion-v0", task="reach", stack=False)
    obs, _ = env.reset(seed=3, options={"orientation": "right"})
    rows = []
    for tick in range(600):
        pinch, peg = obs[27:30] * 0.1, obs[39:42] * 0.1  # relative to the hole, m
        lateral = peg[:2] - pinch[:2]
        action = np.zeros(5, dtype=np.float32)
        action[:2] = np.clip(lateral / SPEED_LIMIT / 0.05, -1.0, 1.0)  # close the gap in a tick
        action[2] = -speed / SPEED_LIMIT if np.linalg.norm(lateral) < 0.0005 or rows else 0.0
        action[4] = 1.0  # close the fingers
        obs, _, terminated, truncated, info = env.step(action)
        gap = obs[29] * 0.1 - PAD_BELOW_PINCH - (obs[41] * 0.1 + PEG_HALF_HEIGHT)
        if action[2] != 0.0:
            rows.append((tick, gap, np.abs(obs[21:24] * 50.0).max()))
        if terminated or truncated:
            break
    print(f"{speed * 1000:.0f} mm/s: ended by {info['end']} at tick {tick}")
    # The stopping step's observation repeats the one before it, so it is left out.
    for tick, gap, force in rows[-3:-1]:
        print(f"  tick {tick}: pads {gap * 1000:+.2f} mm above the peg, largest force {force:.2f} N")


for speed in (0.005, 0.015, 0.05):
    press(speed)
