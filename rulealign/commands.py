"""The one command table: `rulealign <command>` (rulealign/cli.py) and the stage kinds of a recipe's
pipeline.yaml (rulealign/runner.py) both read it. Each entry names its dataclass configs (trainer
stages parse trl's configs too, as trl's own scripts do) and the function that runs them; imports
are lazy because the later stages pull in torch and trl.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any


@dataclass(frozen=True)
class Command:
    help: str
    module: str  # where the function lives
    function: str
    configs: tuple[str, ...]  # "module:Class" of each dataclass the command parses, in order
    stage: bool = True  # usable as a `kind` in pipeline.yaml

    def load(self) -> tuple[tuple[type, ...], Callable[..., Any]]:
        types = []
        for ref in self.configs:
            mod, name = ref.split(":")
            types.append(getattr(importlib.import_module(mod), name))
        return tuple(types), getattr(importlib.import_module(self.module), self.function)


_TRL = "trl"
COMMANDS: dict[str, Command] = {
    "states": Command("rule-labelled state datasets (stage 1)", "rulealign.stages.states", "build_states",
                      ("rulealign.stages.states:StatesConfig",)),
    "traces": Command("teacher reasoning traces with rejection sampling (stage 2)", "rulealign.stages.traces",
                      "build_traces",
                      ("rulealign.stages.traces:TracesConfig", "rulealign.api_teacher:APITeacherConfig")),
    "sft": Command("SFT warm-up of the action agent (stage 3; `accelerate launch recipes/sft.py` for several GPUs)",
                   "rulealign.stages.sft", "run_sft",
                   ("rulealign.stages.sft:ActionScriptArguments", f"{_TRL}:SFTConfig", f"{_TRL}:ModelConfig")),
    "grpo": Command("GRPO of the action agent with the reward table (stage 4)", "rulealign.stages.grpo", "run_grpo",
                    ("rulealign.stages.grpo:GRPOScriptArguments", "rulealign.grpo.config:RuleGRPOConfig",
                     f"{_TRL}:ModelConfig")),
    "visits": Command("the expert closed loop's states and the action agent's verified answers on them",
                      "rulealign.stages.visits", "run_visits", ("rulealign.stages.visits:VisitsConfig",)),
    "profile": Command("error profiling of the action agent (stage 5)", "rulealign.stages.profile", "run_profile",
                       ("rulealign.stages.profile:ProfileConfig",)),
    "hints": Command("teacher Wait... hints with the STaR filter (stage 6)", "rulealign.stages.hints", "run_hints",
                     ("rulealign.stages.hints:HintsConfig", "rulealign.api_teacher:APITeacherConfig")),
    "reprompt": Command("distillation of the Reprompt Agent (stage 7)", "rulealign.stages.reprompt", "run_reprompt",
                        ("rulealign.stages.reprompt:RepromptScriptArguments", f"{_TRL}:SFTConfig",
                         f"{_TRL}:ModelConfig")),
    "eval": Command("the three evaluation protocols (closed loop, benchmark, re-mapping)", "rulealign.stages.evaluate",
                    "run_evaluate", ("rulealign.stages.evaluate:EvalConfig",)),
    "report": Command("Markdown + HTML report with plots from saved evaluation records", "rulealign.report",
                      "build_report", ("rulealign.report:ReportConfig",)),
    "simulate": Command("closed-loop runs of the expert controller (HRBC), one JSON record per step",
                        "rulealign.simulate", "run_simulate",
                        ("rulealign.simulate:SimulateConfig", "rulealign.plants:PlantConfig")),
    "control": Command("a trained agent live on a plant (thermal, tclab_model, the TCLab board, a gym env) with "
                       "Algorithm 1", "rulealign.control", "run_control",
                       ("rulealign.control:ControlConfig", "rulealign.plants:PlantConfig"), stage=False),
    "act": Command("the action agent on a JSONL file of states (greedy, batched)", "rulealign.act", "run_act",
                   ("rulealign.act:ActConfig",), stage=False),
    "tiny-model": Command("build a tiny Qwen2 model + tokenizer from the task's own text", "rulealign.models",
                          "build_tiny_model", ("rulealign.models:TinyModelConfig",), stage=False),
}
STAGE_KINDS = tuple(name for name, c in COMMANDS.items() if c.stage)


def make_parser(types: Any, prog: str | None = None) -> Any:
    """trl's TrlParser for these dataclass configs (YAML `--config` and command-line overrides), with its help strings
    made safe: argparse %-formats every help string, and a field whose help says "5 %" or "(%)" made `--help`
    crash. The '%' signs that are not argparse's own `%(name)s` references are escaped. Every entry point (the
    `rulealign` commands, `rulealign run`, recipes/*.py, eval/*.py) builds its parser here."""
    import re

    from trl import TrlParser

    parser = TrlParser(types, prog=prog)
    for action in parser._actions:
        if action.help and "%" in action.help:
            action.help = re.sub(r"%(?!\(\w+\)[sdrf])", "%%", action.help)
    return parser
