"""GRPO of the action agent: one trainer class (`RuleGRPOTrainer`) configured by one config (`RuleGRPOConfig`),
its sampler in rounds (`sampler`) and its row operations on a batch (`rows`)."""

from .config import RuleGRPOConfig
from .trainer import RuleGRPOTrainer

__all__ = ["RuleGRPOConfig", "RuleGRPOTrainer"]
