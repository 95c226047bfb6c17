"""MACAEnv from Python: the multi-UAV collision-avoidance environment of the MACA paper.

N UAVs fly a pre-planned horizontal lane while obstacles cross the arena; each UAV turns by
``a * yaw_max`` per step (``a`` in [-1, 1]) and is rewarded for keeping its heading and lane
with little turning. The simulator is Rust (``maca._maca``); this package puts the interfaces
Python RL code expects on top of it:

- :func:`parallel_env` -- a PettingZoo ``ParallelEnv`` (agents ``uav_0 ..``), with ``state()``
  for centralized critics;
- :class:`VecEnv` -- many environments stepped per call into numpy arrays ``[E, N, D]``, with
  auto-reset, for speed;
- :func:`eas` -- the emergency avoidance scheme for one UAV's local view;
- :func:`scenario` -- a scenario (name, TOML path or dict, plus overrides) as a dict.

Every bad input raises an exception that names what is wrong; a refused step leaves the
environment unchanged.
"""

from __future__ import annotations

import json
import os
from typing import Any, Mapping, Optional, Union

import numpy as np
from gymnasium.spaces import Box
from pettingzoo import ParallelEnv

from ._maca import Env as _Env
from ._maca import VecEnv as _VecEnv
from ._maca import __version__
from ._maca import eas as _eas
from ._maca import resolve_scenario as _resolve_scenario

__all__ = [
    "__version__",
    "scenario",
    "parallel_env",
    "MacaParallelEnv",
    "VecEnv",
    "eas",
]

ScenarioSpec = Union[str, "os.PathLike[str]", Mapping[str, Any]]


def _scenario_json(spec: ScenarioSpec, overrides: Mapping[str, Any]) -> str:
    """The validated scenario JSON for a name, a ``.toml`` path or a table, with overrides."""
    extra = json.dumps(dict(overrides)) if overrides else None
    if isinstance(spec, Mapping):
        return _resolve_scenario(None, json.dumps(dict(spec)), extra)
    if isinstance(spec, (str, os.PathLike)):
        return _resolve_scenario(os.fspath(spec), None, extra)
    raise TypeError(
        f"scenario must be a name such as '3u1o', a path to a .toml file or a dict, "
        f"got {type(spec).__name__}"
    )


def scenario(spec: ScenarioSpec = "3u1o", **overrides: Any) -> dict:
    """Every parameter of a scenario, as a dict.

    ``spec`` is a name (``<N>u<M>o``: ``2u1o``, ``3u1o``, ``4u2o``, ``8u4o``, ...), the path of
    a TOML scenario file, or a dict whose missing fields take the paper preset's values.
    Keyword overrides replace fields; nested tables are dicts, merged key by key::

        maca.scenario("3u1o", uav_speed=7.0, safety={"d_obs": 25.0})

    Unknown fields and invalid values raise ``ValueError`` naming the field.
    """
    return json.loads(_scenario_json(spec, overrides))


def eas(view: Mapping[str, Any], action: float, seed: int, scenario: ScenarioSpec = "3u1o") -> dict:
    """The emergency avoidance scheme for one UAV.

    ``view`` is what the UAV senses (``MacaParallelEnv.local_view(agent)`` gives one):
    ``heading`` (radians), ``speed`` (m/s), ``neighbors`` and ``obstacles`` as lists of
    ``[dx, dy, vx, vy]`` (offsets from the UAV in metres, velocities in m/s). A proposed
    ``action`` predicted safe after one step is kept; otherwise the nearest safe candidate of
    the draws seeded by ``seed`` replaces it (the safest candidate when none is safe).
    Returns ``{"action", "changed", "feasible"}``.
    """
    return _eas(dict(view), float(action), int(seed), _scenario_json(scenario, {}))


def _obs_box(high: np.ndarray) -> Box:
    high = np.asarray(high, dtype=np.float32)
    return Box(low=-high, high=high, dtype=np.float32)


class VecEnv(_VecEnv):
    """``num_envs`` environments of one scenario, stepped together in Rust.

    ``reset(seed=None) -> obs``, ``step(actions) -> (obs, rewards, terminated, truncated,
    infos)`` with ``obs`` ``float32 [E, N, D]``, ``actions`` ``[E, N]`` in [-1, 1] (any float
    array; float32 C-contiguous is read without conversion), ``rewards`` ``float32 [E]`` (the
    swarm's global reward) and boolean ``terminated`` / ``truncated`` ``[E]``. An environment
    whose episode ends is reset at once with the pool's next seed; then ``infos["final_obs"]``
    (``[E, N, D]``, rows marked by ``infos["_final_obs"]``) is the observation the episode
    ended on and ``infos["episodes"]`` lists the finished episodes' metrics, each with its
    ``env``. With ``eas=True``, ``infos["eas"]`` (``[E, N]``) marks the actions EAS replaced.

    The first episodes get seeds ``seed .. seed + num_envs - 1``, later ones follow in order, so
    a run is reproducible from (scenario, seed, actions).
    """

    def __new__(
        cls,
        scenario: ScenarioSpec = "3u1o",
        num_envs: int = 64,
        *,
        seed: int = 0,
        eas: bool = False,
        **overrides: Any,
    ):
        text = _scenario_json(scenario, overrides)
        if isinstance(num_envs, bool) or not isinstance(num_envs, (int, np.integer)):
            raise TypeError(f"num_envs must be an int, got {type(num_envs).__name__}")
        if num_envs < 1:
            raise ValueError(f"num_envs must be at least 1, got {num_envs}")
        if seed < 0:
            raise ValueError(f"seed must be >= 0, got {seed}")
        return super().__new__(cls, text, int(num_envs), int(seed), bool(eas))

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        self.scenario = json.loads(self.scenario_json)
        #: One UAV's observation space.
        self.single_observation_space = _obs_box(self.obs_high)
        #: One UAV's action space.
        self.single_action_space = Box(-1.0, 1.0, shape=(1,), dtype=np.float32)
        high = np.broadcast_to(self.obs_high, (self.num_envs, self.n_uavs, self.obs_dim))
        self.observation_space = _obs_box(high)
        self.action_space = Box(-1.0, 1.0, shape=(self.num_envs, self.n_uavs), dtype=np.float32)

    def __repr__(self) -> str:
        return (
            f"maca.VecEnv('{self.scenario['name']}', num_envs={self.num_envs}, "
            f"n_uavs={self.n_uavs}, obs_dim={self.obs_dim}, eas={self.eas})"
        )


def parallel_env(
    scenario: ScenarioSpec = "3u1o",
    *,
    eas: bool = False,
    render_mode: Optional[str] = None,
    render_size: int = 480,
    **overrides: Any,
) -> "MacaParallelEnv":
    """A PettingZoo ``ParallelEnv`` of the scenario (see :func:`scenario` for ``scenario`` and
    the keyword overrides). With ``eas=True`` the emergency avoidance scheme filters every
    joint action before it is flown, and ``infos[agent]["eas"]`` says whether it replaced the
    agent's action. With ``render_mode="rgb_array"``, ``render()`` returns the episode so far
    as a ``uint8 [render_size, render_size, 3]`` picture."""
    return MacaParallelEnv(
        scenario, eas=eas, render_mode=render_mode, render_size=render_size, **overrides
    )


class MacaParallelEnv(ParallelEnv):
    """MACAEnv as a PettingZoo ``ParallelEnv``.

    Agents are ``uav_0 .. uav_{N-1}``; each observes a ``float32`` vector (its own state, then
    the nearest neighbours and obstacles, see docs/model.md) and acts with a ``Box(-1, 1,
    (1,))`` turn command. All agents share the global reward of the swarm. An episode
    *terminates* for everyone on a collision (any UAV) or once every obstacle has left the
    arena, and is *truncated* at ``max_steps``; then ``agents`` is empty until ``reset``.

    ``infos[agent]`` holds ``collision`` (None, ``"obstacle"`` or ``"uav"``: what this UAV hit
    on this step), ``eas`` (whether EAS replaced its action), ``action`` (the action flown)
    and, on the last step, ``outcome`` and ``episode`` (the episode's metrics).
    ``state()`` is every observation concatenated, what MACA's centralized critic sees.

    ``reset(seed=s)`` starts the episode ``s`` (the same seed gives the same episode, also in
    ``maca rollout --seed s``); later ``reset()`` calls take ``s + 1``, ``s + 2``, ...; before
    any seed is given the first one is drawn at random.

    ``render_mode="rgb_array"``: ``render()`` returns the episode so far as a ``uint8
    [render_size, render_size, 3]`` array (a frame of ``maca plot trajectory --gif``: UAVs as
    triangles along their heading, pre-planned positions as rings, obstacles inside their
    collision radius, trails, rings where EAS replaced an action; no text), for video
    recorders; ``metadata["render_fps"]`` is 10, one step per frame.
    """

    metadata = {
        "name": "maca_v0",
        "render_modes": ["rgb_array"],
        "render_fps": 10,
        "is_parallelizable": True,
    }

    def __init__(
        self,
        scenario: ScenarioSpec = "3u1o",
        *,
        eas: bool = False,
        render_mode: Optional[str] = None,
        render_size: int = 480,
        **overrides: Any,
    ) -> None:
        if render_mode not in (None, "rgb_array"):
            raise ValueError(
                f"render_mode {render_mode!r} is not supported: the modes are None and "
                "'rgb_array' (frames as numpy arrays); `maca plot trajectory --gif` animates "
                "a trace"
            )
        if isinstance(render_size, bool) or not isinstance(render_size, (int, np.integer)):
            raise TypeError(f"render_size must be an int, got {type(render_size).__name__}")
        if not 64 <= render_size <= 4096:
            raise ValueError(f"render_size must be in 64..=4096 pixels, got {render_size}")
        self.render_mode = render_mode
        self.render_size = int(render_size)
        self._env = _Env(_scenario_json(scenario, overrides), record=render_mode == "rgb_array")
        self.scenario = json.loads(self._env.scenario_json)
        self.eas = bool(eas)
        n = self._env.n_uavs
        self.possible_agents = [f"uav_{i}" for i in range(n)]
        self._index = {a: i for i, a in enumerate(self.possible_agents)}
        self.agents: list = []
        high = self._env.obs_high
        space = _obs_box(high)
        self.observation_spaces = {a: space for a in self.possible_agents}
        act = Box(-1.0, 1.0, shape=(1,), dtype=np.float32)
        self.action_spaces = {a: act for a in self.possible_agents}
        self.state_space = _obs_box(np.tile(high, n))
        self._next_seed: Optional[int] = None
        self._running = False

    def observation_space(self, agent: str):
        return self.observation_spaces[agent]

    def action_space(self, agent: str):
        return self.action_spaces[agent]

    def _obs_dict(self, obs: np.ndarray) -> dict:
        return {a: obs[i] for i, a in enumerate(self.possible_agents)}

    def reset(self, seed: Optional[int] = None, options: Optional[dict] = None):
        if seed is None:
            if self._next_seed is None:
                self._next_seed = int(np.random.default_rng().integers(0, 2**62))
            seed = self._next_seed
        if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
            raise ValueError(f"seed must be a non-negative int, got {seed!r}")
        obs = self._env.reset(int(seed))
        self._next_seed = int(seed) + 1
        self.agents = list(self.possible_agents)
        self._running = True
        infos = {a: {"collision": None, "eas": False} for a in self.agents}
        return self._obs_dict(obs), infos

    def _joint_action(self, actions: Mapping[str, Any]) -> np.ndarray:
        if not isinstance(actions, Mapping):
            raise TypeError(
                f"actions must be a dict agent -> action, got {type(actions).__name__}"
            )
        unknown = [a for a in actions if a not in self._index]
        if unknown:
            raise ValueError(
                f"unknown agents {unknown}: the agents are {self.possible_agents}"
            )
        missing = [a for a in self.agents if a not in actions]
        if missing:
            raise ValueError(
                f"actions missing for {missing}: every live agent acts in every step"
            )
        joint = np.zeros(len(self.possible_agents), dtype=np.float32)
        for agent, value in actions.items():
            try:
                a = np.asarray(value, dtype=np.float32)
            except (TypeError, ValueError) as e:
                raise TypeError(f"action of {agent} is not a number: {value!r}") from e
            if a.size != 1:
                raise ValueError(
                    f"action of {agent} must have shape (1,), got shape {a.shape}"
                )
            joint[self._index[agent]] = a.reshape(())
        return joint

    def step(self, actions: Mapping[str, Any]):
        if not self._running:
            raise RuntimeError(
                "the episode has ended (or never started): call reset(seed) first"
            )
        joint = self._joint_action(actions)
        obs, reward, terminated, truncated, outcome, collisions, flown, changed = self._env.step(
            joint, self.eas
        )
        hit = {}
        for c in collisions:
            if c["kind"] == "uav_obstacle":
                hit[c["uav"]] = "obstacle"
            else:
                for u in c["uavs"]:
                    hit[u] = "uav"
        agents = self.agents
        rewards = {a: float(reward) for a in agents}
        terminations = {a: bool(terminated) for a in agents}
        truncations = {a: bool(truncated) for a in agents}
        infos = {
            a: {
                "collision": hit.get(i),
                "eas": bool(changed[i]),
                "action": float(flown[i]),
            }
            for i, a in enumerate(agents)
        }
        if outcome is not None:
            metrics = self._env.episode_metrics()
            for a in agents:
                infos[a]["outcome"] = outcome
                infos[a]["episode"] = metrics
            self.agents = []
            self._running = False
        return self._obs_dict(obs), rewards, terminations, truncations, infos

    def state(self) -> np.ndarray:
        """Every UAV's observation, concatenated: ``float32 [N * D]``."""
        return self._env.state()

    def local_view(self, agent: str) -> dict:
        """What ``agent`` senses now (the input of :func:`maca.eas`)."""
        if agent not in self._index:
            raise ValueError(f"unknown agent {agent!r}: the agents are {self.possible_agents}")
        return self._env.local_view(self._index[agent])

    def episode_metrics(self) -> dict:
        """The current episode's metrics (final once it has ended): outcome, length, return,
        minimum distances to obstacles and between UAVs, energy per UAV, EAS interventions."""
        return self._env.episode_metrics()

    def positions(self) -> dict:
        """UAV positions ``[N, 2]``, headings ``[N]``, planned positions ``[N, 2]`` and obstacle
        positions and velocities ``[M, 2]``, in metres, radians and m/s."""
        return {
            "uavs": self._env.uav_positions(),
            "headings": self._env.uav_headings(),
            "planned": self._env.planned_positions(),
            "obstacles": self._env.obstacle_positions(),
            "obstacle_velocities": self._env.obstacle_velocities(),
        }

    def render(self) -> Optional[np.ndarray]:
        """With ``render_mode="rgb_array"``: the episode so far, ``uint8 [H, W, 3]`` (after the
        episode ended, its last state, until the next ``reset``). Without a render mode:
        None."""
        if self.render_mode is None:
            return None
        if self._next_seed is None:
            raise RuntimeError("nothing to render yet: call reset(seed) first")
        return self._env.render(self.render_size)
