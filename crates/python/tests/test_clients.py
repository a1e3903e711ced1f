"""Real RL clients on amcbf.envs: stable-baselines3's TD3 (PyTorch) and SBX's TD3 (JAX) train a
few thousand steps on the optimality environment, and SB3's `evaluate_policy` and env checker run
on it. Skipped without them (crates/python/requirements-clients.txt: PyTorch is 3 GB, so CI
does not install them; crates/python/README.md gives the command)."""

import numpy as np
import pytest

import amcbf.envs as E

sb3 = pytest.importorskip("stable_baselines3")
from stable_baselines3.common.env_checker import check_env  # noqa: E402
from stable_baselines3.common.evaluation import evaluate_policy  # noqa: E402
from stable_baselines3.common.noise import NormalActionNoise  # noqa: E402

STEPS = 3000


def td3_settings():
    return dict(learning_starts=500, batch_size=64, train_freq=1, gradient_steps=1,
                policy_kwargs=dict(net_arch=[64, 64]), seed=0, verbose=0,
                action_noise=NormalActionNoise(np.zeros(3), 0.2 * np.ones(3)))


def trains_and_evaluates(TD3):
    env = E.make("optimality", filter="linear")
    model = TD3("MlpPolicy", env, **td3_settings())
    model.learn(total_timesteps=STEPS)
    assert model.num_timesteps >= STEPS
    eval_env = E.make("optimality", filter="linear")
    mean, std = evaluate_policy(model, eval_env, n_eval_episodes=3, deterministic=True)
    assert np.isfinite(mean) and np.isfinite(std)
    # The filter held during training and evaluation: the policy's episodes cost nothing.
    obs, _ = eval_env.reset(seed=1000)
    while True:
        obs, _, term, trunc, info = eval_env.step(model.predict(obs, deterministic=True)[0])
        assert info["cost"] == 0.0
        if term or trunc:
            break


def test_sb3_env_checker_passes():
    for scenario in E.SCENARIOS:
        check_env(E.make(scenario), warn=False)


def test_stable_baselines3_td3_trains_on_the_environment():
    from stable_baselines3 import TD3
    trains_and_evaluates(TD3)


def test_sbx_td3_trains_on_the_environment():
    sbx = pytest.importorskip("sbx")
    trains_and_evaluates(sbx.TD3)


def test_sb3_trains_on_several_environments_in_its_dummy_vec_env():
    from stable_baselines3 import TD3
    from stable_baselines3.common.vec_env import DummyVecEnv
    venv = DummyVecEnv([lambda: E.make("stability", filter="linear") for _ in range(2)])
    model = TD3("MlpPolicy", venv, **td3_settings())
    model.learn(total_timesteps=1000)
    assert model.num_timesteps >= 1000
