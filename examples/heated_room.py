"""A user's own plant as a Gymnasium env, driven by a rulealign agent (README, "Bring your own plant").

The env knows nothing of rulealign: a room heated by a 0-3 kW heater, observation [T_room, T_outside] in degC,
action the heater power in kW. The two functions below are all the bridge the agent needs:

    rulealign control --plant gym:examples.heated_room:HeatedRoom-v0 \\
        --gym_temperature examples.heated_room:temperature --gym_action examples.heated_room:heater_kw \\
        --gym_ambient examples.heated_room:outside --model runs/tiny-cpu/grpo --T_set 21 --steps 200
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
from gymnasium import spaces


class HeatedRoom(gym.Env):
    """T' = (T_out - T) / tau + gain * P; one step is one minute."""

    def __init__(self, tau: float = 60.0, gain: float = 0.18, T_out: float = 5.0) -> None:
        self.tau, self.gain, self.T_out = tau, gain, T_out
        self.action_space = spaces.Box(0.0, 3.0, (1,), dtype=np.float32)
        self.observation_space = spaces.Box(-50.0, 80.0, (2,), dtype=np.float32)

    def _obs(self) -> np.ndarray:
        return np.array([self.T, self.T_out], dtype=np.float32)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.T = float(self.np_random.uniform(12.0, 18.0))
        return self._obs(), {}

    def step(self, action):
        P = float(np.clip(np.asarray(action, dtype=np.float64).reshape(-1)[0], 0.0, 3.0))
        noise = float(self.np_random.normal(0.0, 0.02))
        self.T += (self.T_out - self.T) / self.tau + self.gain * P + noise
        return self._obs(), 0.0, False, False, {}


gym.register(id="HeatedRoom-v0", entry_point="examples.heated_room:HeatedRoom", max_episode_steps=10_000)


def temperature(obs) -> float:
    """What the rules compare with the band: the room temperature."""
    return float(obs[0])


def outside(obs) -> float:
    """The records' T_out."""
    return float(obs[1])


def heater_kw(a: int) -> np.ndarray:
    """Action -2..+2 -> heater power: 1.5 kW holds about 21 degC against 5 degC outside; 0.75 kW per unit."""
    return np.array([1.5 + 0.75 * a], dtype=np.float32)
