"""The peg-insertion cell as a Gymnasium environment.

A simulated Sawyer arm with a two-finger gripper, driven by the project's real-time controller in
lockstep, must grasp a star-tipped peg, turn it the right way up and insert it into a star hole.
Importing this package registers ``peg_cell/PegInsertion-v0``::

    import gymnasium
    import peg_cell

    env = gymnasium.make("peg_cell/PegInsertion-v0", task="insert")

See :class:`peg_cell.env.PegInsertionEnv` for the observation, action, rewards and options.
"""

from gymnasium.envs.registration import register

from ._core import ACTION_WIDTH, FEATURES, STACKED, TASKS, PegCellError
from .env import PegInsertionEnv

__all__ = ["ACTION_WIDTH", "FEATURES", "STACKED", "TASKS", "PegCellError", "PegInsertionEnv"]

register(id="peg_cell/PegInsertion-v0", entry_point="peg_cell.env:PegInsertionEnv")
