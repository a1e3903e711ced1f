"""SBX's TD3 (stable-baselines3 on JAX) on the package's optimality environment, filter `linear`:
the peer of `xtask train --method shielded` (the same algorithm with the same filter in the
loop). Its settings come from the scenario itself (`env.scenario["training"]`), as far as SBX
has them; it trains a number of episodes, then evaluates the deterministic policy on the
scenario's first evaluation episodes.

  python tests/peer/sbx_td3.py --seed 0 --episodes 220 --out sbx_s0.json

Needs the clients' requirements (crates/python/requirements-clients.txt) and the package. The
JSON holds the settings, `env_steps`, `train_wall_s` (training alone: the final evaluation is
outside it) and the evaluation's rates and mean discounted return.

What SBX's TD3 does differently from `shielded` (it cannot be switched off): it updates the
targets every step and trains the actor on min(Q1, Q2); it clips both critics' gradients jointly.
"""

import argparse
import json
import time

import gymnasium as gym
import numpy as np
import optax

import amcbf.envs as E


class Scaled(gym.Wrapper):
    """The training env: reward x `training.reward_scale` (the project scales inside its learner)."""

    def __init__(self, env, scale):
        super().__init__(env)
        self.scale = scale

    def step(self, action):
        obs, r, term, trunc, info = self.env.step(action)
        return obs, r * self.scale, term, trunc, info


def episode_budget(episodes):
    """An SB3 callback that stops after `episodes` training episodes and counts their ends."""
    from stable_baselines3.common.callbacks import BaseCallback

    class Budget(BaseCallback):
        def __init__(self):
            super().__init__()
            self.done, self.ends = 0, {}

        def _on_step(self):
            if self.locals["dones"][0]:
                end = self.locals["infos"][0]["outcome"]
                self.ends[end] = self.ends.get(end, 0) + 1
                self.done += 1
            return self.done < episodes

    return Budget()


def evaluate(model, scenario, episodes):
    env = E.make(scenario, filter="linear")
    ends, returns, min_barrier = [], [], np.inf
    for seed in env.evaluation_seeds[:episodes]:
        obs, _ = env.reset(seed=seed)
        while True:
            action, _ = model.predict(obs, deterministic=True)
            obs, _, term, trunc, info = env.step(action)
            if term or trunc:
                break
        ends.append(info["outcome"])
        returns.append(info["episode_discounted_return"])
        min_barrier = min(min_barrier, info["episode_min_barrier"])
    rate = {f"{o}_rate": ends.count(o) / len(ends) for o in E.OUTCOMES}
    return dict(success_rate=rate.pop("goal_rate"), **rate, mean_return=float(np.mean(returns)),
                min_barrier=float(min_barrier), episodes=len(ends))


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default="optimality")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--episodes", type=int, default=220)
    ap.add_argument("--eval-episodes", type=int, default=20)
    ap.add_argument("--noise", type=float, default=None,
                    help="exploration sigma per half-range (default: the scenario's)")
    ap.add_argument("--out", required=True)
    a = ap.parse_args()

    import sbx
    from sbx import TD3
    from stable_baselines3.common.noise import NormalActionNoise

    env = E.make(a.scenario, filter="linear")
    t = env.scenario["training"]
    half = (env.action_space.high - env.action_space.low) / 2
    noise = t["noise"]["sigma"] if a.noise is None else a.noise
    sigma = noise * half

    def adam(learning_rate):
        return optax.chain(optax.clip_by_global_norm(t["grad_clip"]), optax.adam(learning_rate))

    model = TD3(
        "MlpPolicy", Scaled(env, t["reward_scale"]), learning_rate=t["actor_lr"],
        qf_learning_rate=t["critic_lr"], buffer_size=t["buffer_capacity"],
        learning_starts=t["warmup_steps"], batch_size=t["batch_size"], tau=t["tau"],
        gamma=t["gamma"], train_freq=t["update_every"], gradient_steps=1,
        policy_delay=t["policy_delay"], target_policy_noise=t["target_noise"] or 0.0,
        target_noise_clip=t["target_noise_clip"] or 0.0,
        action_noise=NormalActionNoise(np.zeros_like(sigma), sigma),
        policy_kwargs=dict(net_arch=t["hidden"], optimizer_class=adam), seed=a.seed, verbose=0)
    budget = episode_budget(a.episodes)
    t0 = time.perf_counter()
    model.learn(total_timesteps=a.episodes * env.spec_info["max_steps"] + 1, callback=budget)
    wall = time.perf_counter() - t0
    result = dict(
        scenario=a.scenario, seed=a.seed, episodes=budget.done, env_steps=int(model.num_timesteps),
        train_wall_s=wall, steps_per_s=model.num_timesteps / wall, train_ends=budget.ends,
        sbx=sbx.__version__, settings={k: t[k] for k in (
            "warmup_steps", "batch_size", "buffer_capacity", "gamma", "tau", "actor_lr",
            "critic_lr", "hidden", "update_every", "grad_clip", "reward_scale", "target_noise",
            "target_noise_clip", "policy_delay")} | {"noise_sigma": noise},
        eval=evaluate(model, a.scenario, a.eval_episodes))
    with open(a.out, "w") as f:
        json.dump(result, f, indent=1)
    print(json.dumps({k: result[k] for k in ("seed", "episodes", "env_steps", "train_wall_s")}
                     | {"success": result["eval"]["success_rate"]}), flush=True)


if __name__ == "__main__":
    main()
