"""amcbf.envs: Gymnasium's checker, the episodes of `xtask` replayed exactly through Python, the
vector env against single ones, and bad input refused with the state unchanged."""

import json
import os
import pathlib
import subprocess
import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import amcbf.envs as E

ROOT = pathlib.Path(__file__).resolve().parents[3]
SCENARIOS = {name: ROOT / "scenarios" / f"{name}.toml" for name in E.SCENARIOS}
FAMILY = {"tasks.enabled": True}
# A run trains in about a second with these (the budgets of `reproduce --quick`).
TINY = ["training.episodes=3", "training.warmup_steps=64", "training.batch_size=16",
        "training.hidden=[32, 32]", "training.update_every=8", "episode.max_steps=60",
        "evaluation.episodes=5", "training.eval_every=0"]


def xtask():
    """The project's xtask binary: $AMCBF_XTASK, else the workspace's target/{debug,release}."""
    given = os.environ.get("AMCBF_XTASK")
    if given:
        return given
    for profile in ("debug", "release"):
        p = ROOT / "target" / profile / "xtask"
        if p.exists():
            return str(p)
    pytest.skip("no xtask binary (cargo build -p xtask, or set AMCBF_XTASK)")


def train(tmp_path, scenario, method, overrides=()):
    """`xtask train` of one run into a folder of tmp_path; the folder."""
    out = tmp_path / f"{scenario}-{method}"
    args = [xtask(), "train", "--scenario", str(SCENARIOS[scenario]), "--method", method,
            "--seed", "0", "--out", str(out)]
    for o in overrides:
        args += ["--set", o]
    subprocess.run(args, check=True, capture_output=True, cwd=ROOT)
    return out


def replay(env, seeds, policy):
    """Episodes of `env` from each reset seed with `policy(env, obs)`: the info at each end."""
    ends = []
    for seed in seeds:
        obs, _ = env.reset(seed=seed)
        while True:
            obs, _, terminated, truncated, info = env.step(policy(env, obs))
            if terminated or truncated:
                ends.append(info)
                break
    return ends


def assert_same_episodes(ours, theirs):
    assert len(ours) == len(theirs)
    for a, b in zip(ours, theirs):
        assert (a["episode_seed"], a["outcome"], a["episode_length"]) == \
            (b["seed"], b["end"], b["steps"])
        assert a["episode_discounted_return"] == b["discounted_return"]
        assert a["episode_min_barrier"] == b["min_barrier"]
        assert a["episode_infeasible_steps"] == len(b["infeasible_steps"])


@pytest.mark.parametrize("scenario,overrides", [(s, None) for s in E.SCENARIOS]
                         + [("optimality", FAMILY)])
def test_gymnasium_check_env_passes(scenario, overrides):
    env = E.make(scenario, set=overrides)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(env, skip_render_check=True)
    # The observation is unbounded (features of the state); nothing else may be questioned.
    others = [str(w.message) for w in caught if "infinity" not in str(w.message)]
    assert others == []


def test_registered_ids_make_the_scenarios():
    env = gym.make("amcbf/Stability-v0", filter="none")
    assert env.unwrapped.scenario["name"] == E.make("stability").scenario["name"]
    vec = gym.make_vec("amcbf/Optimality-v0", num_envs=3, vectorization_mode="vector_entry_point")
    assert vec.num_envs == 3


@pytest.mark.parametrize("scenario", E.SCENARIOS)
def test_the_nominal_controller_through_python_gives_xtask_nominal_episodes(tmp_path, scenario):
    run = train(tmp_path, scenario, "nominal")
    theirs = json.loads((run / "eval_episodes.json").read_text())
    env = E.make(SCENARIOS[scenario], filter="nominal")
    zero = np.zeros(env.action_space.shape)
    ours = replay(env, env.evaluation_seeds, lambda env, obs: zero)
    assert_same_episodes(ours, theirs)


@pytest.mark.parametrize("scenario", ["optimality", "feasibility"])
def test_a_trained_linear_run_replays_its_own_evaluation(tmp_path, scenario):
    run = train(tmp_path, scenario, "linear", TINY)
    theirs = json.loads((run / "eval_episodes.json").read_text())
    env = E.make(SCENARIOS[scenario], filter=run, set=TINY)
    ours = replay(env, env.evaluation_seeds, lambda env, obs: env.policy_action(obs))
    assert_same_episodes(ours, theirs)


def test_a_trained_amcbf_run_filters_with_its_learned_class_k(tmp_path):
    run = train(tmp_path, "optimality", "amcbf", TINY)
    theirs = json.loads((run / "eval_episodes.json").read_text())
    env = E.make(SCENARIOS["optimality"], filter=run / "params.json", set=TINY)
    ours = replay(env, env.evaluation_seeds, lambda env, obs: env.policy_action(obs))
    assert_same_episodes(ours, theirs)


def test_filters_none_linear_and_nominal_differ_as_they_should():
    seed = 1003
    acts = {}
    for f in ("none", "linear", "nominal"):
        env = E.make("stability", filter=f)
        env.reset(seed=seed)
        acts[f] = env
    push = np.array([1.0, 0.0, 0.0])
    # Without a filter the applied action is the (projected) proposed one.
    _, _, _, _, info = acts["none"].step(np.array([5.0, -5.0, 0.5]))
    assert info["filter_status"] == "none"
    assert np.array_equal(info["filtered_action"], [1.0, -1.0, 0.5])
    # The nominal filter proposes the nominal action plus the agent's.
    nominal = acts["nominal"].nominal_action()
    _, _, _, _, info = acts["nominal"].step(push)
    assert np.allclose(info["proposed_action"], nominal + push)
    # The filter keeps the car safe: driven straight at the obstacles, no step ever costs.
    env = acts["linear"]
    costs = []
    for _ in range(400):
        _, _, term, trunc, info = env.step(push)
        costs.append(info["cost"])
        assert info["min_barrier"] >= 0.0
        if term or trunc:
            break
    assert sum(costs) == 0.0


def test_without_a_filter_a_crash_costs_one_and_ends_the_episode():
    # Episode 1000's straight line from start to goal passes the obstacle's centre: the nominal
    # controller alone drives into it.
    env = E.make("optimality", filter="none")
    env.reset(seed=1000)
    costs = []
    while True:
        _, reward, term, trunc, info = env.step(env.nominal_action())
        costs.append(info["cost"])
        if term or trunc:
            break
    assert (info["outcome"], info["collision"], term, trunc) == ("collision", True, True, False)
    assert costs[-1] == 1.0 and sum(costs[:-1]) == 0.0
    assert info["min_barrier"] < 0.0
    # With the filter the same controller is kept out.
    env = E.make("optimality", filter="linear")
    env.reset(seed=1000)
    while True:
        _, _, term, trunc, info = env.step(env.nominal_action())
        assert info["cost"] == 0.0
        if term or trunc:
            break


def test_vector_env_steps_like_single_envs_and_autoresets_on_the_next_step():
    n = 5
    vec = E.make_vec("optimality", num_envs=n, filter="linear")
    singles = [E.make("optimality", filter="linear") for _ in range(n)]
    obs, info = vec.reset(seed=1000)
    for i, env in enumerate(singles):
        o, _ = env.reset(seed=1000 + i)
        assert np.array_equal(obs[i], o)
    rng = np.random.default_rng(0)
    pending = np.zeros(n, bool)
    ended = 0
    for _ in range(700):
        actions = rng.uniform(-1, 1, size=(n, 3))
        obs, reward, term, trunc, info = vec.step(actions)
        assert np.array_equal(info["reset"], pending)
        for i, env in enumerate(singles):
            if pending[i]:
                assert reward[i] == 0.0 and not term[i] and not trunc[i]
                continue
            o, r, te, tr, inf = env.step(actions[i])
            assert np.array_equal(obs[i], o) and reward[i] == r
            assert (term[i], trunc[i]) == (te, tr)
            assert np.array_equal(info["filtered_action"][i], inf["filtered_action"])
            if te or tr:
                assert info["_outcome"][i] and info["outcome"][i] == inf["outcome"]
                assert info["episode_return"][i] == inf["episode_return"]
                ended += 1
        pending = term | trunc
        if pending.any():
            break
    assert ended > 0
    # The next step resets exactly the environments that ended, ignoring their actions.
    obs, reward, term, trunc, info = vec.step(np.full((n, 3), 0.1))
    assert np.array_equal(info["reset"], pending)
    assert np.all(reward[pending] == 0.0)


def test_vector_env_seeds_are_reproducible():
    a = E.make_vec("stability", num_envs=4, set=FAMILY)
    b = E.make_vec("stability", num_envs=4, set=FAMILY)
    oa, _ = a.reset(seed=7)
    ob, _ = b.reset(seed=7)
    assert np.array_equal(oa, ob)
    acts = np.zeros((4, 3))
    for _ in range(300):
        ra, rb = a.step(acts), b.step(acts)
        assert all(np.array_equal(x, y) for x, y in zip(ra[:4], rb[:4]))


@pytest.mark.parametrize("action,error,words", [
    (np.zeros(2), ValueError, "shape (2,)"),
    (np.zeros((1, 3)), ValueError, "shape (1, 3)"),
    (np.array(["a", "b", "c"]), TypeError, "dtype <U1"),
    (np.array([1 + 0j, 0, 0]), TypeError, "complex"),
    (np.array([True, False, True]), TypeError, "dtype bool"),
    (np.array([0.0, np.nan, 0.0]), ValueError, "action[1] is NaN"),
    (np.array([np.inf, 0.0, 0.0]), ValueError, "action[0] is inf"),
])
def test_bad_actions_are_refused_by_name_and_change_nothing(action, error, words):
    env = E.make("optimality")
    env.reset(seed=1000)
    before = env.step(np.zeros(3))[0]
    with pytest.raises(error) as e:
        env.step(action)
    assert words in str(e.value)
    # Nothing moved: the same step again gives what an untouched twin gives.
    twin = E.make("optimality")
    twin.reset(seed=1000)
    twin.step(np.zeros(3))
    assert np.array_equal(env.step(np.zeros(3))[0], twin.step(np.zeros(3))[0])
    assert before.shape == (env.observation_space.shape[0],)


def test_bad_vector_actions_move_no_environment():
    vec = E.make_vec("optimality", num_envs=3)
    obs, _ = vec.reset(seed=1)
    bad = np.zeros((3, 3))
    bad[2, 1] = np.nan
    with pytest.raises(ValueError, match=r"environment 2: action\[1\] is NaN"):
        vec.step(bad)
    with pytest.raises(ValueError, match=r"shape \(3, 2\)"):
        vec.step(np.zeros((3, 2)))
    twin = E.make_vec("optimality", num_envs=3)
    twin.reset(seed=1)
    assert np.array_equal(vec.step(np.zeros((3, 3)))[0], twin.step(np.zeros((3, 3)))[0])


def test_stepping_before_reset_or_after_the_end_is_refused():
    env = E.make("optimality", filter="none")
    with pytest.raises(E.ResetNeeded, match="before reset"):
        env.step(np.zeros(3))
    env.reset(seed=1000)
    # Drive out of the arena: the episode ends.
    while True:
        _, _, term, trunc, info = env.step(np.array([1.0, 0.0, 0.0]))
        if term or trunc:
            break
    with pytest.raises(E.ResetNeeded, match="after the episode ended"):
        env.step(np.zeros(3))
    env.reset(seed=1000)
    env.step(np.zeros(3))


def test_bad_settings_are_refused_by_name(tmp_path):
    with pytest.raises(ValueError, match="training.no_such_key"):
        E.make("optimality", set={"training.no_such_key": 1})
    with pytest.raises(ValueError, match="not key=value"):
        E.make("optimality", set=["training.gamma"])
    with pytest.raises(ValueError, match="no such file, and not a built-in name"):
        E.make("nowhere.toml")
    with pytest.raises(ValueError, match="filter \"magic\""):
        E.make("optimality", filter="magic")
    with pytest.raises(ValueError, match="on_filter_failure"):
        E.make("optimality", on_filter_failure="ignore")
    with pytest.raises(ValueError, match="linear-tuned needs the tuned gains"):
        E.make("optimality", filter="linear-tuned", set={"class_k.tuned_gains": None})


def test_a_params_json_that_does_not_fit_the_scenario_is_refused(tmp_path):
    run = train(tmp_path, "optimality", "linear", TINY)
    # Trained on the first-order car with hidden (32, 32): neither fits the default scenario,
    # nor the second-order car.
    with pytest.raises(ValueError, match=r"does not fit scenario .*params.json"):
        E.make(SCENARIOS["optimality"], filter=run)
    with pytest.raises(ValueError, match="does not fit scenario \"feasibility\""):
        E.make(SCENARIOS["feasibility"], filter=run, set=TINY)
    broken = tmp_path / "broken.json"
    broken.write_text('{"run": "optimality/linear/seed-0", "actor": 3}')
    with pytest.raises(ValueError, match="actor"):
        E.make("optimality", filter=broken)
