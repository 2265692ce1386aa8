"""The Gymnasium environment: Gymnasium's own checker, seeding, vector environments, refusals,
rewards, episode ends, rendering, and a short Stable-Baselines3 SAC run."""

from pathlib import Path

import gymnasium
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import peg_cell
from peg_cell import ACTION_WIDTH, FEATURES, STACKED, TASKS, PegCellError

ENV_ID = "peg_cell/PegInsertion-v0"


def rollout(env, seed, steps, action_seed=0):
    """Observations and rewards of `steps` seeded random actions from reset(seed=seed)."""
    rng = np.random.default_rng(action_seed)
    obs, _ = env.reset(seed=seed)
    observations, rewards = [obs], []
    for _ in range(steps):
        obs, reward, terminated, truncated, _ = env.step(rng.uniform(-1, 1, ACTION_WIDTH).astype(np.float32))
        observations.append(obs)
        rewards.append(reward)
        if terminated or truncated:
            break
    return np.array(observations), np.array(rewards)


def test_gymnasium_env_checker_passes():
    env = gymnasium.make(ENV_ID, render_mode="rgb_array")
    check_env(env.unwrapped)
    env.close()


def test_spaces_follow_the_stack_option():
    env = gymnasium.make(ENV_ID)
    assert env.observation_space.shape == (STACKED,)
    assert env.action_space.shape == (ACTION_WIDTH,)
    assert env.action_space.low.tolist() == [-1.0] * 5 and env.action_space.high.tolist() == [1.0] * 5
    single = gymnasium.make(ENV_ID, stack=False)
    obs, _ = single.reset(seed=1)
    assert obs.shape == (FEATURES,) and obs.dtype == np.float32
    stacked_obs, _ = env.reset(seed=1)
    # The first observation fills all three slots with the first tick.
    assert np.array_equal(stacked_obs, np.tile(obs, 3))


def test_the_same_seed_gives_the_same_trajectory():
    a, b = gymnasium.make(ENV_ID), gymnasium.make(ENV_ID)
    obs_a, rewards_a = rollout(a, seed=123, steps=40)
    obs_b, rewards_b = rollout(b, seed=123, steps=40)
    assert np.array_equal(obs_a, obs_b) and np.array_equal(rewards_a, rewards_b)
    obs_c, _ = rollout(a, seed=124, steps=40)
    assert not np.array_equal(obs_a[0], obs_c[0])


def test_orientation_option_and_cell_seed():
    env = gymnasium.make(ENV_ID)
    _, info = env.reset(seed=5, options={"orientation": "wrong"})
    assert isinstance(info["cell_seed"], int)
    with pytest.raises(ValueError, match="orientation"):
        env.reset(options={"orientation": "upside-down"})
    with pytest.raises(ValueError, match="unknown reset options"):
        env.reset(options={"colour": "red"})


def test_rewards_task_choice_and_info():
    env = gymnasium.make(ENV_ID, task="shaped")
    env.reset(seed=9)
    _, reward, _, _, info = env.step(np.zeros(ACTION_WIDTH, np.float32))
    assert sorted(info["rewards"]) == sorted(TASKS) and len(TASKS) == 7
    assert reward == pytest.approx(np.mean(list(info["rewards"].values())))
    assert all(0.0 <= r <= 1.0 for r in info["rewards"].values())
    reach = gymnasium.make(ENV_ID, task="reach")
    reach.reset(seed=9)
    _, reward, _, _, info = reach.step(np.zeros(ACTION_WIDTH, np.float32))
    assert reward == info["rewards"]["reach"]
    with pytest.raises(ValueError, match="task must be one of"):
        gymnasium.make(ENV_ID, task="dance")


def test_an_episode_is_truncated_after_its_600_ticks():
    env = gymnasium.make(ENV_ID).unwrapped
    env.reset(seed=2)
    hold = np.zeros(ACTION_WIDTH, np.float32)
    for step in range(1, 601):
        obs, _, terminated, truncated, info = env.step(hold)
        assert not terminated
        assert truncated == (step == 600), step
    assert info["end"] == "steps"
    with pytest.raises(PegCellError, match="reset"):
        env.step(hold)


def test_bad_input_raises_clear_exceptions():
    env = gymnasium.make(ENV_ID).unwrapped
    with pytest.raises(PegCellError, match="reset"):
        env.step(np.zeros(ACTION_WIDTH, np.float32))
    env.reset(seed=3)
    with pytest.raises(ValueError, match="finite"):
        env.step(np.array([0, 0, np.nan, 0, 0], np.float32))
    with pytest.raises(ValueError, match="finite"):
        env.step([np.inf, 0, 0, 0, 0])
    with pytest.raises(ValueError, match="shape"):
        env.step(np.zeros(4, np.float32))
    with pytest.raises(ValueError, match="shape"):
        env.step(np.zeros((5, 1), np.float32))
    with pytest.raises(ValueError, match="numbers"):
        env.step(["a", "b", "c", "d", "e"])
    # None of that moved the episode: the next good step is tick 1.
    _, _, _, _, info = env.step(np.zeros(ACTION_WIDTH, np.float32))
    assert info["tick"] == 1
    with pytest.raises(ValueError, match="render_mode"):
        peg_cell.PegInsertionEnv(render_mode="human")
    with pytest.raises(ValueError):
        peg_cell.PegInsertionEnv(controller_config="/nonexistent/controller.toml")
    with pytest.raises(OverflowError):
        env._cell.reset(-1, "random")


def test_cell_config_reaches_the_cell(tmp_path):
    rigid = peg_cell.PegInsertionEnv(stack=False)
    first, _ = rigid.reset(seed=7)
    # A start posture with the last wrist joint turned 0.05 rad: the first observation's joint
    # positions (features 0-6, rad) must show it, and only it.
    posture = first[:7].astype(np.float64)
    posture[6] += 0.05
    turned = tmp_path / "turned.toml"
    turned.write_text("[arm]\nstart_posture = [" + ", ".join(repr(float(q)) for q in posture) + "]\n")
    obs, _ = peg_cell.PegInsertionEnv(stack=False, cell_config=str(turned)).reset(seed=7)
    assert abs(obs[6] - first[6] - 0.05) < 1e-4
    assert np.allclose(obs[:6], first[:6], atol=1e-5)
    # The project's compliant arm: the same seeded actions move it almost, but not exactly, as the
    # rigid arm (its joints yield to the wrist's load).
    compliant_toml = Path(__file__).parents[2] / "docs/learning/compliance/compliant-arm.toml"
    compliant = peg_cell.PegInsertionEnv(stack=False, cell_config=str(compliant_toml))
    obs_rigid, _ = rollout(rigid, seed=8, steps=30)
    obs_compliant, _ = rollout(compliant, seed=8, steps=30)
    assert obs_rigid.shape == obs_compliant.shape
    assert not np.array_equal(obs_rigid[:, :7], obs_compliant[:, :7])
    assert np.allclose(obs_rigid[:, :7], obs_compliant[:, :7], atol=0.01)
    # Bad files are refused, named.
    with pytest.raises(ValueError, match="nonexistent"):
        peg_cell.PegInsertionEnv(cell_config="/nonexistent/cell.toml")
    unknown = tmp_path / "unknown.toml"
    unknown.write_text("[arm]\nstiffness = 3\n")
    with pytest.raises(ValueError, match="unknown.toml"):
        peg_cell.PegInsertionEnv(cell_config=str(unknown))
    negative = tmp_path / "negative.toml"
    negative.write_text("[peg]\ndensity = -1.0\n")
    with pytest.raises(ValueError, match="density"):
        peg_cell.PegInsertionEnv(cell_config=str(negative))


def test_render_returns_the_drawing():
    env = gymnasium.make(ENV_ID, render_mode="rgb_array")
    env.reset(seed=4)
    frame = env.render()
    assert frame.shape == (520, 1000, 3) and frame.dtype == np.uint8
    assert len(np.unique(frame.reshape(-1, 3), axis=0)) > 5, "more than a blank canvas"


def test_async_vector_env_with_two_environments():
    envs = gymnasium.vector.AsyncVectorEnv([lambda: gymnasium.make(ENV_ID)] * 2)
    try:
        obs, _ = envs.reset(seed=[10, 11])
        assert obs.shape == (2, STACKED)
        assert not np.array_equal(obs[0], obs[1])
        for _ in range(20):
            obs, rewards, terminated, truncated, _ = envs.step(envs.action_space.sample())
        assert obs.shape == (2, STACKED) and rewards.shape == (2,)
        assert not terminated.any() and not truncated.any()
    finally:
        envs.close()


def test_stable_baselines3_sac_trains_briefly():
    import torch
    from stable_baselines3 import SAC

    # One thread: the networks are small, and OpenMP's threads spin against anything else on a
    # two-core machine (the run took 5 minutes beside a busy core, against seconds alone).
    torch.set_num_threads(1)

    env = gymnasium.make(ENV_ID, task="reach")
    model = SAC("MlpPolicy", env, learning_starts=200, batch_size=64, buffer_size=5000, seed=0, verbose=0)
    model.learn(total_timesteps=2000)
    action, _ = model.predict(env.reset(seed=0)[0], deterministic=True)
    assert action.shape == (ACTION_WIDTH,) and np.all(np.abs(action) <= 1.0)
