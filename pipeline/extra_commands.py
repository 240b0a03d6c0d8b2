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


def _eval():
    from .stages.evaluate import EvalConfig, run_evaluate

    return (EvalConfig,), run_evaluate


register("eval", "the three evaluation protocols (closed loop, benchmark, re-mapping)", _eval)


def _report():
    from .report import ReportConfig, build_report

    return (ReportConfig,), build_report


register("report", "Markdown + HTML report with plots from saved evaluation records", _report)


def _profile():
    from .stages.reprompt import ProfileConfig, run_profile

    return (ProfileConfig,), run_profile


def _hints():
    from .stages.reprompt import HintsConfig, run_hints
    from .teachers import APITeacherConfig

    return (HintsConfig, APITeacherConfig), run_hints


register("profile", "error profiling of the action agent (stage 5)", _profile)
register("hints", "teacher Wait... hints with the STaR filter (stage 6)", _hints)
