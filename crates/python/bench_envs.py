"""amcbf.envs' step through Python against the hand-written mirror (shared peers/rl/cbfenv.py),
side by side in one sitting: the optimality scenario, filter `linear`, a random action a step.

  python crates/python/bench_envs.py --mirror PEER_DIR [--steps 20000] [--rounds 5]

Rows (median over rounds, the rounds interleaved so that both sides see the same machine):
  mirror step         cbfenv.CbfDubinsEnv("optimality").step (numpy + its shield), one env
  amcbf step          amcbf.envs.make("optimality", filter="linear").step, one env
  amcbf vector, /env  amcbf.envs.make_vec("optimality", num_envs=64).step, per environment step
Actions are drawn before timing; an episode that ends is reset (the reset is timed with it, on
both sides). Run it on an idle machine (it prints `uptime`).
"""

import argparse
import os
import statistics
import subprocess
import sys
import time

import numpy as np

import amcbf.envs as E


def run_single(env, actions):
    """Seconds for len(actions) steps of one env, resetting at episode ends."""
    env.reset(seed=1000)
    seed = 1001
    t0 = time.perf_counter()
    for a in actions:
        _, _, term, trunc, _ = env.step(a)
        if term or trunc:
            env.reset(seed=seed)
            seed += 1
    return time.perf_counter() - t0


def run_vector(vec, actions):
    vec.reset(seed=1000)
    t0 = time.perf_counter()
    for a in actions:
        vec.step(a)
    return time.perf_counter() - t0


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--mirror", required=True, help="the folder of cbfenv.py")
    p.add_argument("--steps", type=int, default=20000)
    p.add_argument("--rounds", type=int, default=5)
    p.add_argument("--num-envs", type=int, default=64)
    args = p.parse_args()
    sys.path.insert(0, os.path.abspath(args.mirror))
    import cbfenv  # noqa: E402 (the mirror, only for this measurement)

    print(subprocess.run(["uptime"], capture_output=True, text=True).stdout.strip())
    rng = np.random.default_rng(0)
    single = rng.uniform(-1, 1, size=(args.steps, 3))
    batches = args.steps // args.num_envs
    vector = rng.uniform(-1, 1, size=(max(batches, 1) * 4, args.num_envs, 3))
    mirror = cbfenv.CbfDubinsEnv("optimality")
    ours = E.make("optimality", filter="linear")
    vec = E.make_vec("optimality", num_envs=args.num_envs, filter="linear")
    rows = {"mirror step": [], "amcbf step": [], f"amcbf vector of {args.num_envs}, /env": []}
    for _ in range(args.rounds):
        rows["mirror step"].append(run_single(mirror, single) / len(single))
        rows["amcbf step"].append(run_single(ours, single) / len(single))
        rows[f"amcbf vector of {args.num_envs}, /env"].append(
            run_vector(vec, vector) / (len(vector) * args.num_envs))
    med = {k: statistics.median(v) * 1e6 for k, v in rows.items()}
    base = med["mirror step"]
    print(f"{'row':<28} {'median us':>10} {'mirror / row':>13}")
    for k, v in med.items():
        print(f"{k:<28} {v:>10.3f} {base / v:>12.1f}x")
    print(subprocess.run(["uptime"], capture_output=True, text=True).stdout.strip())


if __name__ == "__main__":
    main()
