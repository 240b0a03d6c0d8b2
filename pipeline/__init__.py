"""rulealign: rule-aligned small language models as closed-loop controllers."""

from __future__ import annotations

__version__ = "0.1.0"

import gymnasium as _gym

if "rulealign/ThermalZone-v0" not in _gym.registry:
    _gym.register(id="rulealign/ThermalZone-v0", entry_point="pipeline.plant:ThermalZoneEnv")
