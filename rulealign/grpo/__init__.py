"""GRPO of the action agent: one trainer class (`RuleGRPOTrainer`) configured by one config (`RuleGRPOConfig`),
its sampler in rounds (`sampler`) and its row operations on a batch (`rows`)."""

from typing import Any

from .config import RuleGRPOConfig

__all__ = ["RuleGRPOConfig", "RuleGRPOTrainer"]


def __getattr__(name: str) -> Any:
    if name == "RuleGRPOTrainer":  # imported on use: trl's trainer module is slow to import and logs on import
        from .trainer import RuleGRPOTrainer

        return RuleGRPOTrainer
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
