"""rulealign: rule-aligned small language models as closed-loop controllers."""

from __future__ import annotations

__version__ = "0.1.0"

try:  # the Gymnasium environment is optional: the plant, rules, agents and loop need only numpy
    import gymnasium as _gym
except ImportError:  # pragma: no cover - a bare GPU box (benchmarks/gpu_check.py)
    _gym = None

if _gym is not None and "rulealign/ThermalZone-v0" not in _gym.registry:
    _gym.register(id="rulealign/ThermalZone-v0", entry_point="rulealign.env:ThermalZoneEnv")
