"""The thermal zone as a Gymnasium environment (`gymnasium.make("rulealign/ThermalZone-v0")`).

Kept apart from rulealign.plants so the plant, the rules, the agents and the loop import without gymnasium
(a bare GPU box: benchmarks/gpu_check.py).
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from .plants.base import Plant
from .plants.thermal import PlantParams, ThermalZones
from .scenarios import SCENARIO_KINDS, Scenarios, sample_scenarios
from .spec import THRESHOLD_KEYS, thresholds_tenths, to_tenths

OBS_FIELDS = ("T", "T_set", "T_low", "T_high", "T_safe_low", "T_safe_high", "T_out", "a_prev")


class ThermalZoneEnv(gym.Env):
    """One zone under a requirement spec, on any `Plant` (default: the paper's thermal zone; e.g.
    `gymnasium.make("rulealign/ThermalZone-v0", plant=TCLabModels(), scenario_kind="tclab")` for the TCLab twin).

    Action: Discrete(5, start=-2), the multiple of Q. Observation: what the rules read, as shown
    (one decimal): OBS_FIELDS. Reward: the docs/method.md §4 table of the action against the expert action.
    """

    metadata = {"render_modes": []}

    def __init__(
        self,
        steps: int = 500,
        band: float = 2.0,
        safety_margin: float = 5.0,
        plant: PlantParams | Plant | str | None = None,
        scenario_kind: str = "paper",
        reward_table: dict | None = None,
    ) -> None:
        from .rewards import RewardTable
        from .spec import RequirementSpec

        RequirementSpec(band=band, safety_margin=safety_margin)  # validates
        if scenario_kind not in SCENARIO_KINDS:
            raise ValueError(f"scenario_kind={scenario_kind!r}; allowed: {list(SCENARIO_KINDS)}")
        if isinstance(steps, bool) or not isinstance(steps, (int, np.integer)) or steps < 1:
            raise ValueError(f"steps={steps!r}; allowed: an integer >= 1")
        self.steps, self.band, self.safety_margin = int(steps), band, safety_margin
        if isinstance(plant, str):  # a plant name: thermal | tclab_model | gym:<id> (rulealign.plants)
            from .plants import make_plant

            plant = make_plant(plant)
        self.plant: Plant = plant if isinstance(plant, Plant) else ThermalZones(plant)
        self.scenario_kind = scenario_kind
        self.table = RewardTable.from_dict(reward_table)
        self.action_space = spaces.Discrete(5, start=-2)
        # the declared temperature range, widened by the largest margin so that every threshold of it fits too
        from .spec import SUPPORTED_RANGE as R

        low = np.array([R.T[0] - R.margin_max] * 7 + [-2.0], dtype=np.float32)
        high = np.array([R.T[1] + R.margin_max] * 7 + [2.0], dtype=np.float32)
        self.observation_space = spaces.Box(low, high, dtype=np.float32)
        self._scn: Scenarios | None = None

    def _thresholds(self) -> tuple[int, int, int, int]:
        th = thresholds_tenths(self._scn.T_set[0], self.band, self.safety_margin)
        return tuple(int(th[k]) for k in THRESHOLD_KEYS)

    def _obs(self) -> np.ndarray:
        lo, hi, slo, shi = self._thresholds()
        T_out = float(self.plant.ambient()[0]) if self.t < self.steps else self._scn.T_out[0, -1]
        vals = [to_tenths(self.T) / 10, self._scn.T_set[0], lo / 10, hi / 10, slo / 10, shi / 10,
                to_tenths(T_out) / 10, self.a_prev]
        return np.clip(np.asarray(vals, dtype=np.float32), self.observation_space.low,
                       self.observation_space.high)

    def expert(self) -> tuple[int, str]:
        from .rules import RULES, expert_action_tenths

        lo, hi, slo, shi = self._thresholds()
        a, idx = expert_action_tenths(to_tenths(self.T), lo, hi, slo, shi, self.a_prev)
        return int(a), RULES[int(idx)]

    RESET_OPTIONS = ("T0", "T_set")

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        """options: T0 and/or T_set (degC) to start a chosen scenario; nothing else is accepted."""
        super().reset(seed=seed)
        options = dict(options or {})
        unknown = sorted(set(options) - set(self.RESET_OPTIONS))
        if unknown:
            raise ValueError(f"reset options {unknown}; allowed: {list(self.RESET_OPTIONS)}")
        scn_seed = int(self.np_random.integers(0, 2**31 - 1))
        self._scn = sample_scenarios(1, self.steps, seed=scn_seed, stream="eval", kind=self.scenario_kind)
        if "T_set" in options:
            from .spec import RequirementSpec

            RequirementSpec(T_set=options["T_set"], band=self.band, safety_margin=self.safety_margin)
            self._scn.T_set[0] = float(to_tenths(options["T_set"]) / 10)
        if "T0" in options:
            to_tenths(options["T0"])  # finite and in range
            self._scn.T0[0] = float(options["T0"])
        self.T, self.a_prev, self.t = float(self.plant.reset(self._scn)[0]), 0, 0
        a, rule = self.expert()
        return self._obs(), {"expert_action": a, "rule": rule}

    def step(self, action):
        from .rewards import score

        if self._scn is None:
            raise RuntimeError("ThermalZoneEnv.step() before reset(): call reset() first")
        if self.t >= self.steps:
            raise RuntimeError(f"ThermalZoneEnv.step() after the episode ended (truncated at {self.steps} steps): "
                               "call reset()")
        ok = isinstance(action, (int, np.integer)) and not isinstance(action, bool) or (
            isinstance(action, np.ndarray) and action.shape == () and np.issubdtype(action.dtype, np.integer))
        if not ok or not self.action_space.contains(int(action)):
            raise ValueError(f"action={action!r}; allowed: an integer in -2..2 (the multiple of Q)")
        a = int(action)
        a_star, rule = self.expert()
        reward = float(score([a], [a_star], [rule], self.table)[0])
        lo, hi, _, _ = self._thresholds()
        in_range = lo <= int(to_tenths(self.T)) <= hi
        self.T = float(self.plant.step(np.array([a]))[0])
        self.a_prev, self.t = a, self.t + 1
        truncated = self.t >= self.steps
        next_a, next_rule = self.expert()
        # expert_action/rule describe the new observation (what to do next); scored_* the step just taken.
        info = {"expert_action": next_a, "rule": next_rule, "scored_expert_action": a_star,
                "scored_rule": rule, "in_range": in_range}
        if self.plant.actuator is not None:
            info["actuator"] = float(self.plant.actuator[0])
        return self._obs(), reward, False, truncated, info

    def close(self) -> None:
        self.plant.close()
        super().close()
