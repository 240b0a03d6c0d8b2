"""Commands of the later stages, registered lazily (their imports are heavy)."""

from __future__ import annotations

from .cli import register


def _traces():
    from .stages.traces import TracesConfig, build_traces
    from .teachers import APITeacherConfig

    return (TracesConfig, APITeacherConfig), build_traces


def _tiny():
    from .models import TinyModelConfig, build_tiny_model

    return (TinyModelConfig,), build_tiny_model


register("traces", "teacher reasoning traces with rejection sampling (stage 2)", _traces)
register("tiny-model", "build a tiny Qwen2 model + tokenizer from the task's own text", _tiny)


def _act():
    from .act import ActConfig, run_act

    return (ActConfig,), run_act


register("act", "the action agent on a JSONL file of states (greedy, batched)", _act)
