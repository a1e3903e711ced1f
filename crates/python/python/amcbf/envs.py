"""AM-CBF's scenarios as Gymnasium environments, stepped in Rust (the ``amcbf-envs`` crate).

Every scenario file of the project is an environment: the first- or second-order Dubins car
among circular obstacles, its reward and observation, its episode ends, and, inside ``step``,
the CBF/HOCBF safety filter (a small QP) between the agent's action and the car::

    import amcbf.envs
    env = amcbf.envs.make("optimality", filter="linear")      # or a path to a scenario file
    obs, info = env.reset(seed=1000)
    obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
    info["cost"], info["filtered_action"], info["barriers"]

``filter`` is ``"none"``, ``"linear"`` (the scenario's class-K gains; ``"linear-max"`` and
``"linear-tuned"`` take the slope bound and the tuned gains), ``"nominal"`` (the goal-seeking
controller proposes the action and the agent's action adds to it, filtered as ``linear``; a zero
action is the project's ``nominal`` method), or a trained run's folder or ``params.json``
(its class-K functions; its actor is then ``env.policy_action(obs)``). ``set`` takes the
overrides of ``xtask --set`` (a dict or ``"key=value"`` strings), task families included.

:class:`AmcbfVectorEnv` steps ``num_envs`` environments in one call with the GIL released
(Gymnasium's next-step autoreset).
"""

from __future__ import annotations

import json

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from . import _core
from ._core import FilterFailure, ResetNeeded

__all__ = ["make", "make_vec", "AmcbfEnv", "AmcbfVectorEnv", "FilterFailure", "ResetNeeded",
           "SCENARIOS", "OUTCOMES"]

#: The scenarios built into the package (``make("optimality")``).
SCENARIOS = tuple(_core.SCENARIOS)
#: The episode outcomes, in the order of the vector env's ``info["end"]`` codes.
OUTCOMES = tuple(_core.OUTCOMES)

_SEED_MAX = 2**64


def _toml(value):
    """A Python value as the TOML text of an override."""
    if value is None:
        return "none"
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, (int, float, np.integer, np.floating)):
        return repr(float(value)) if isinstance(value, (float, np.floating)) else str(int(value))
    if isinstance(value, str):
        return json.dumps(value)
    if isinstance(value, (list, tuple, np.ndarray)):
        return "[" + ", ".join(_toml(v) for v in value) + "]"
    raise TypeError(f"set: cannot write {value!r} ({type(value).__name__}) as a scenario value")


def _overrides(set):
    """``set=`` as the core takes it: a list of ``key=value`` strings."""
    if set is None:
        return []
    if isinstance(set, dict):
        for key in set:
            if not isinstance(key, str):
                raise TypeError(f"set: keys are dotted scenario keys, got {key!r}")
        return [f"{k}={_toml(v)}" for k, v in set.items()]
    if isinstance(set, str):
        set = [set]
    out = []
    for o in set:
        if not isinstance(o, str) or "=" not in o:
            raise ValueError(f"set: {o!r} is not key=value")
        out.append(o)
    return out


def _seed(seed):
    if isinstance(seed, (bool, np.bool_)) or not isinstance(seed, (int, np.integer)):
        raise TypeError(f"seed must be an integer, got {seed!r}")
    if not 0 <= int(seed) < _SEED_MAX:
        raise ValueError(f"seed must be in [0, 2**64), got {seed}")
    return int(seed)


def _actions(a, shape):
    """``a`` as a C-contiguous float64 array of ``shape``, refused by name if it is not."""
    if type(a) is np.ndarray and a.dtype == np.float64 and a.shape == shape \
            and a.flags.c_contiguous:
        return a
    try:
        arr = np.asarray(a)
    except Exception as e:
        raise ValueError(f"action is not an array: {e}") from None
    if arr.dtype.kind not in "fiu":
        raise TypeError(f"action must hold real numbers, got dtype {arr.dtype}")
    if arr.shape != shape:
        raise ValueError(f"action has shape {arr.shape}, the action space has shape {shape}")
    return np.ascontiguousarray(arr, dtype=np.float64)


def _spaces(d):
    obs = spaces.Box(-np.inf, np.inf, shape=(d["obs_dim"],), dtype=np.float64)
    act = spaces.Box(np.array(d["action_low"]), np.array(d["action_high"]), dtype=np.float64)
    return obs, act


class AmcbfEnv(gym.Env):
    """One scenario environment with its safety filter (see the module's documentation).

    ``info`` of a step: ``cost`` (1.0 on a step that ends in a collision or outside the arena,
    Safety-Gymnasium's convention), ``proposed_action`` (what the filter was asked to make safe),
    ``filtered_action`` (what the car got), ``infeasible`` (the hard CBF-QP had no solution),
    ``relaxed`` (the relaxed action was applied), ``max_slack``, ``filter_status``,
    ``barriers`` (each obstacle's ``h(x)``), ``min_barrier``, ``goal_distance``; at the episode's
    end also ``outcome`` (one of :data:`OUTCOMES`), the flags ``success``, ``collision``,
    ``out_of_arena``, ``trapped``, ``stalled``, ``stuck``, ``time_limit``, and the episode's
    ``episode_return``, ``episode_discounted_return``, ``episode_length``,
    ``episode_min_barrier``, ``episode_infeasible_steps`` and ``episode_seed``.

    ``reset(seed=s)`` starts the episode of the project's reset seed ``s`` (the evaluation
    episodes are ``env.evaluation_seeds``); ``reset()`` draws the next seed from the generator
    the last seed started (from the OS's entropy if none was given).
    """

    metadata = {"render_modes": []}

    def __init__(self, scenario="optimality", filter="linear", set=None,
                 on_filter_failure="raise"):
        self._core = _core.Env(str(scenario), str(filter), _overrides(set), on_filter_failure)
        d = self._core.describe()
        self.observation_space, self.action_space = _spaces(d)
        self.spec_info = d
        self._shape = self.action_space.shape

    @property
    def scenario(self):
        """The scenario after the overrides, as a dict."""
        return json.loads(self.spec_info["scenario_json"])

    @property
    def evaluation_seeds(self):
        """The reset seeds of the scenario's evaluation episodes (``xtask`` evaluates these)."""
        return list(self.spec_info["evaluation_seeds"])

    def reset(self, *, seed=None, options=None):
        if options:
            raise ValueError(f"reset: no options are taken, got {sorted(options)}")
        if seed is not None:
            seed = _seed(seed)
        super().reset(seed=seed)
        episode = seed if seed is not None else int(self.np_random.integers(0, 2**63))
        return self._core.reset(episode)

    def step(self, action):
        return self._core.step(_actions(action, self._shape))

    def nominal_action(self):
        """The nominal controller's action at the current state."""
        return self._core.nominal_action()

    def policy_action(self, obs):
        """The trained run's deterministic action at ``obs`` (``filter`` a run's folder)."""
        return self._core.policy_action(np.ascontiguousarray(obs, dtype=np.float64))


class AmcbfVectorEnv(VectorEnv):
    """``num_envs`` environments of one scenario and filter, stepped in Rust in one call per
    batch with the GIL released; Gymnasium's next-step autoreset: the step after an episode
    ends resets that environment (its action ignored, reward 0, ``info["reset"]`` true).

    ``info`` holds the step's arrays (``cost``, ``proposed_action``, ``filtered_action``,
    ``infeasible``, ``relaxed``, ``barriers``, ``min_barrier``), each with its Gymnasium mask
    ``_key``, and at episode ends ``outcome`` (names), ``end`` (codes into :data:`OUTCOMES`) and
    the episode's totals, masked to the environments whose episode ended.
    """

    metadata = {"render_modes": [], "autoreset_mode": AutoresetMode.NEXT_STEP}

    _STEP = ("cost", "proposed_action", "filtered_action", "infeasible", "relaxed")
    _EPISODE = ("end", "episode_return", "episode_discounted_return", "episode_length",
                "episode_min_barrier", "episode_infeasible_steps", "episode_seed")

    def __init__(self, scenario="optimality", num_envs=8, filter="linear", set=None,
                 on_filter_failure="raise"):
        if isinstance(num_envs, bool) or not isinstance(num_envs, (int, np.integer)):
            raise TypeError(f"num_envs must be an integer, got {num_envs!r}")
        self._core = _core.VecEnv(str(scenario), str(filter), _overrides(set), on_filter_failure,
                                  int(num_envs))
        d = self._core.describe()
        self.spec_info = d
        self.num_envs = int(num_envs)
        self.single_observation_space, self.single_action_space = _spaces(d)
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self._shape = self.action_space.shape
        self._all = np.ones(self.num_envs, bool)
        self._all.flags.writeable = False
        self._seeded = False

    def reset(self, *, seed=None, options=None):
        if options:
            raise ValueError(f"reset: no options are taken, got {sorted(options)}")
        n = self.num_envs
        if seed is None:
            if not self._seeded:
                self._np_random, _ = gym.utils.seeding.np_random(None)
                self._seeded = True
            seeds = [int(s) for s in self.np_random.integers(0, 2**63, size=n)]
        elif isinstance(seed, (list, tuple)):
            if len(seed) != n:
                raise ValueError(f"reset: {len(seed)} seeds for {n} environments")
            seeds = [_seed(s) for s in seed]
        else:
            first = _seed(seed)
            seeds = [first + i for i in range(n)]
            if seeds[-1] >= _SEED_MAX:
                raise ValueError(f"seed {first} + {n - 1} environments passes 2**64")
            self._np_random, _ = gym.utils.seeding.np_random(first % 2**63)
            self._seeded = True
        return self._core.reset(seeds)

    def step(self, actions):
        out = self._core.step(_actions(actions, self._shape))
        moved = ~out["reset"]
        info = {}
        for key in self._STEP:
            info[key], info["_" + key] = out[key], moved
        info["barriers"], info["_barriers"] = out["barriers"], self._all
        info["min_barrier"], info["_min_barrier"] = out["min_barrier"], self._all
        info["reset"], info["_reset"] = out["reset"], self._all
        if "end" in out:
            ended = out["end"] >= 0
            for key in self._EPISODE:
                info[key], info["_" + key] = out[key], ended
            names = np.array([OUTCOMES[c] if c >= 0 else "" for c in out["end"]], dtype=object)
            info["outcome"], info["_outcome"] = names, ended
        return out["obs"], out["reward"], out["terminated"], out["truncated"], info


def make(scenario="optimality", filter="linear", set=None, on_filter_failure="raise"):
    """One environment of ``scenario`` (a scenario file, or one of :data:`SCENARIOS`)."""
    return AmcbfEnv(scenario, filter=filter, set=set, on_filter_failure=on_filter_failure)


def make_vec(scenario="optimality", num_envs=8, filter="linear", set=None,
             on_filter_failure="raise"):
    """A vector of ``num_envs`` environments of ``scenario``."""
    return AmcbfVectorEnv(scenario, num_envs=num_envs, filter=filter, set=set,
                          on_filter_failure=on_filter_failure)


for _name in SCENARIOS:
    _id = f"amcbf/{_name.capitalize()}-v0"
    if _id not in gym.registry:
        gym.register(id=_id, entry_point="amcbf.envs:AmcbfEnv",
                     vector_entry_point="amcbf.envs:AmcbfVectorEnv",
                     kwargs={"scenario": _name})
