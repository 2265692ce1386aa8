"""The Gymnasium environment around the native cell (``peg_cell._core.Cell``)."""

from __future__ import annotations

from typing import Any

import gymnasium
import numpy as np
from gymnasium import spaces

from . import _core

ORIENTATIONS = ("random", "right", "wrong")
"""The tip orientations a reset can ask for: whatever the drop gives, right, or wrong (rolled 30°)."""


class PegInsertionEnv(gymnasium.Env):
    """Peg insertion with the paper's observation features and Cartesian velocity actions.

    One step is one 50 ms control tick of the real controller (its safety chain, watchdog and
    episode length apply); the physics runs 50 steps of 1 ms in it.

    Observation (``float32``): with ``stack=True`` (the default, what the project's own learner
    sees) the last three ticks' features, oldest first, ``STACKED`` = 186 values; with
    ``stack=False`` this tick's ``FEATURES`` = 62. Per tick, scaled to roughly unit size:
    joint positions (7, rad), joint velocities (7, rad/s), joint torques (7, ÷ the URDF effort
    limits), wrist force (3, ÷ 50 N) and torque (3, ÷ 5 N·m), the pinch point's position relative
    to the hole (3, ÷ 10 cm) and orientation (6: the first two columns of its rotation matrix),
    the finger angle (rad), velocity (rad/s) and grasp flag (0 or 1), the peg's position relative
    to the hole and orientation (3 + 6, as the pinch's), the peg in the pinch frame (3 + 6), and
    the last action in the box (5). An episode's first observation fills all three slots.

    Action (``float32``, 5 values in [−1, 1], clipped): the pinch point's linear velocity
    x, y, z (±1 is the controller's speed limit), its yaw rate, and the finger velocity
    (positive closes).

    Reward: ``task`` is one of ``TASKS`` (reach, open, grasp, lift, push, align, insert; the
    paper's seven, each in [0, 1]) or ``"shaped"``, their mean (the MPO baseline's). ``info``
    holds all seven every step, as ``info["rewards"]``.

    Episodes: ``terminated`` when the insert reward has held for 20 ticks (success) or the
    controller stopped the arm itself (wrench limit, watchdog, fault); ``truncated`` when it has
    run its full 600 ticks. The controller ends an episode right after its last action, so that
    step's observation repeats the one before. ``reset(seed=...)`` seeds the environment
    (Gymnasium's ``np_random``), from which every episode's cell seed is drawn;
    ``options={"orientation": "right"}`` (or ``"wrong"``, ``"random"``) picks the tip's start.

    ``controller_config`` and ``cell_config`` name TOML files with the controller's limits and
    thresholds (``peg config --default`` writes one) and the simulated cell's physics, layout,
    arm, gripper, sensor and peg (missing keys take their defaults); a bad file raises
    ``ValueError`` naming it.

    ``render_mode="rgb_array"``: :meth:`render` returns the project's 2-D drawing of the cell
    (top and side views), 520 × 1000 × 3 ``uint8``.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 20}

    def __init__(
        self,
        task: str = "insert",
        stack: bool = True,
        render_mode: str | None = None,
        controller_config: str | None = None,
        cell_config: str | None = None,
    ) -> None:
        if task != "shaped" and task not in _core.TASKS:
            raise ValueError(f"task must be one of {list(_core.TASKS) + ['shaped']}, not {task!r}")
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be None or 'rgb_array', not {render_mode!r}")
        self.task = task
        self.stack = bool(stack)
        self.render_mode = render_mode
        self._reward_index = None if task == "shaped" else _core.TASKS.index(task)
        self._cell = _core.Cell(controller_config, cell_config)
        width = _core.STACKED if self.stack else _core.FEATURES
        self.observation_space = spaces.Box(-np.inf, np.inf, shape=(width,), dtype=np.float32)
        self.action_space = spaces.Box(-1.0, 1.0, shape=(_core.ACTION_WIDTH,), dtype=np.float32)

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        super().reset(seed=seed)
        options = dict(options or {})
        orientation = options.pop("orientation", "random")
        if options:
            raise ValueError(f"unknown reset options {sorted(options)}: the only one is 'orientation'")
        if orientation not in ORIENTATIONS:
            raise ValueError(f"orientation must be one of {ORIENTATIONS}, not {orientation!r}")
        cell_seed = int(self.np_random.integers(0, 2**32))
        transition = self._cell.reset(cell_seed, orientation)
        info = self._info(transition)
        info["cell_seed"] = cell_seed
        return self._observation(transition), info

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        try:
            values = np.asarray(action, dtype=np.float32)
        except (TypeError, ValueError) as e:
            raise ValueError(f"the action must be {_core.ACTION_WIDTH} numbers: {e}") from None
        if values.shape != (_core.ACTION_WIDTH,):
            raise ValueError(f"the action must have shape ({_core.ACTION_WIDTH},), not {values.shape}")
        transition = self._cell.step(values.tolist())
        if self._reward_index is None:
            reward = transition["shaped"]
        else:
            reward = transition["rewards"][self._reward_index]
        return (
            self._observation(transition),
            float(reward),
            bool(transition["terminated"]),
            bool(transition["truncated"]),
            self._info(transition),
        )

    def render(self) -> np.ndarray | None:
        if self.render_mode is None:
            gymnasium.logger.warn("render() called without a render_mode; make the env with render_mode='rgb_array'")
            return None
        height, width, rgb = self._cell.render()
        return np.frombuffer(rgb, dtype=np.uint8).reshape(height, width, 3)

    def _observation(self, transition: dict[str, Any]) -> np.ndarray:
        return np.asarray(transition["stacked" if self.stack else "features"], dtype=np.float32)

    @staticmethod
    def _info(transition: dict[str, Any]) -> dict[str, Any]:
        return {
            "tick": transition["tick"],
            "rewards": dict(zip(_core.TASKS, transition["rewards"])),
            "shaped": transition["shaped"],
            "success": transition["success"],
            "end": transition["end"],
        }
