"""Any Gymnasium environment as a `Plant` (`plant: gym:<env id>`, docs/method.md §1.1).

The agent reads a temperature and answers an action -2..+2; a user's env has its own observation and action
spaces. Two small functions bridge them: `temperature(obs) -> float` (what the rules compare with the
thresholds) and `action(a) -> env action`. An optional `ambient(obs) -> float` fills the records' T_out. One env
per episode, stepped in lockstep; env b is reset with seed `seed + b`.
"""

from __future__ import annotations

import importlib
import math
import os
import sys
from collections.abc import Callable
from typing import Any

import numpy as np

from ..scenarios import Scenarios


def first_element(obs: Any) -> float:
    """Default `temperature`: the first element of the observation (rulealign/ThermalZone-v0's T)."""
    return float(np.asarray(obs, dtype=np.float64).reshape(-1)[0])


def identity(a: int) -> int:
    """Default `action`: the action itself (an env with Discrete(5, start=-2) actions)."""
    return int(a)


def _importable_cwd() -> None:
    """A user's env module lives in their project: import from the working directory too (as `python -m` does)."""
    cwd = os.getcwd()
    if cwd not in sys.path and "" not in sys.path:
        sys.path.insert(0, cwd)


def load_function(ref: str, field_name: str) -> Callable[..., Any]:
    """'package.module:function' -> the function (a clear error naming the field otherwise)."""
    _importable_cwd()
    mod, sep, name = str(ref).partition(":")
    if not sep or not mod or not name:
        raise ValueError(f"{field_name}={ref!r}; allowed: 'package.module:function'")
    try:
        fn = getattr(importlib.import_module(mod), name)
    except (ImportError, AttributeError) as e:
        raise ValueError(f"{field_name}={ref!r}: {e}") from e
    if not callable(fn):
        raise ValueError(f"{field_name}={ref!r} is not callable")
    return fn


class GymPlant:
    """B copies of a Gymnasium env in lockstep. `env` is an env id (registered, or 'module:EnvName-v0', which
    gymnasium imports first) or a callable returning a fresh env."""

    twin = None

    def __init__(self, env: str | Callable[[], Any], temperature: Callable[[Any], float] = first_element,
                 action: Callable[[int], Any] = identity, ambient: Callable[[Any], float] | None = None,
                 env_kwargs: dict[str, Any] | None = None, seed: int = 0) -> None:
        self.env_id = env if isinstance(env, str) else getattr(env, "__name__", "env")
        self.name = f"gym:{self.env_id}"
        if isinstance(env, str):
            import gymnasium as gym

            _importable_cwd()
            if env not in gym.registry and ":" not in env:
                raise ValueError(f"plant=gym:{env}: no such Gymnasium env id; registered ids include "
                                 f"{sorted(gym.registry)[:8]}... (or 'module:EnvName-v0' to import a module first)")
            self._make = lambda: gym.make(env, **(env_kwargs or {}))
        elif callable(env):
            self._make = env
        else:
            raise ValueError(f"env={env!r}; allowed: a Gymnasium env id or a callable returning an env")
        self.temperature, self.action, self.ambient_fn = temperature, action, ambient
        self.seed = int(seed)
        self.envs: list[Any] = []
        self.actuator: np.ndarray | None = None

    def _temps(self, obs: list[Any]) -> np.ndarray:
        T = np.array([float(self.temperature(o)) for o in obs])
        if not np.isfinite(T).all():
            raise ValueError(f"{self.name}: temperature(obs) gave {T.tolist()}; allowed: finite numbers (degC)")
        return T

    def reset(self, scenarios: Scenarios) -> np.ndarray:
        self.close()
        self.envs = [self._make() for _ in range(len(scenarios))]
        self._obs = [env.reset(seed=self.seed + b)[0] for b, env in enumerate(self.envs)]
        self.t, self.steps, self.actuator = 0, scenarios.steps, None
        return self._temps(self._obs)

    def ambient(self) -> np.ndarray:
        if self.ambient_fn is None:
            return np.full(len(self.envs), math.nan)
        return np.array([float(self.ambient_fn(o)) for o in self._obs])

    def step(self, actions: np.ndarray) -> np.ndarray:
        if not self.envs:
            raise RuntimeError(f"{self.name}: step() before reset(): call reset(scenarios) first")
        sent, obs = [], []
        for b, (env, a) in enumerate(zip(self.envs, np.asarray(actions).tolist())):
            u = self.action(int(a))
            o, _r, terminated, truncated, _info = env.step(u)
            if (terminated or truncated) and self.t + 1 < self.steps:
                raise ValueError(f"{self.name}: episode {b} ended at step {self.t + 1} "
                                 f"({'terminated' if terminated else 'truncated'}) before the run's {self.steps} "
                                 "steps; run fewer steps (or raise the env's max_episode_steps)")
            sent.append(u)
            obs.append(o)
        self._obs = obs
        try:
            self.actuator = np.asarray(sent, dtype=np.float64).reshape(len(sent))
        except (TypeError, ValueError):  # a structured env action: the records keep the agent's action only
            self.actuator = None
        self.t += 1
        return self._temps(obs)

    def close(self) -> None:
        for env in self.envs:
            env.close()
        self.envs = []
