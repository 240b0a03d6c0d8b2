"""The report: Markdown + a self-contained HTML page with PNG plots, from saved per-step records only.

`compute` recomputes every number from the records (and saves them all in `report.json`), `plots`
draws the figures, `render` turns sections into Markdown and HTML. `eval/verify_report.py` checks
`report.json` against the records without importing this package.
"""

from __future__ import annotations

import json
import logging
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from .compute import ablation, compute, load_comparisons, load_runs, reprompt_results, trace_episode, training_numbers
from .plots import (
    plot_confusion,
    plot_latency,
    plot_learning_curves,
    plot_starts,
    plot_tclab,
    plot_trace,
    plot_vs_hrbc,
)
from .render import (
    ablation_section,
    benchmark_section,
    closed_loop_section,
    figures_section,
    generalization_section,
    header_section,
    remap_section,
    render_html,
    render_markdown,
    reprompt_section,
    tclab_section,
    training_section,
)

logger = logging.getLogger(__name__)
__all__ = ["ReportConfig", "build_report", "headline", "load_comparisons", "reprompt_table"]


@dataclass
class ReportConfig:
    eval_dir: str = field(default="runs/eval", metadata={"help": "Folder written by `rulealign eval`."})
    rules: str = field(default="thermal", metadata={"help": "The rule table the evaluation followed."})
    out: str = field(default="runs/report", metadata={"help": "Report folder (report.md, report.html, PNGs)."})
    main: str | None = field(default=None, metadata={"help": "Controller the figures focus on (default: the first "
                                                              "non-HRBC one)."})
    base: str | None = field(default=None, metadata={"help": "Controller shown as the base-model ablation."})
    trace_episode: int = field(default=-1, metadata={"help": "Episode of the execution-trace figure "
                                                             "(-1: the one with the most reprompts)."})
    training_dirs: list[str] = field(default_factory=list, metadata={
        "help": "Checkpoint folders whose learning_curve.jsonl / heldout_eval.json go into the report."})
    reprompt_dir: str | None = field(default=None, metadata={
        "help": "Reprompt-stage folder whose comparison_heldout (held-out failures) goes into the report."})
    ablation: list[str] = field(default_factory=list, metadata={
        "help": "Stage ablation rows, in order, as 'label=controller' (e.g. 'untrained=tiny-model', 'SFT warm-up=sft', "
                "'+ GRPO=grpo'); the main controller's reprompt-arm replays follow. []: no ablation table."})

    def __post_init__(self) -> None:
        bad = [a for a in self.ablation if "=" not in a or not a.split("=", 1)[0] or not a.split("=", 1)[1]]
        if bad:
            raise ValueError(f"ablation entry {bad[0]!r}; allowed: 'label=controller', e.g. 'SFT warm-up=sft'")


def reprompt_table(records: list[dict[str, Any]], empty: list[str] = ()) -> tuple[list[dict[str, Any]], str]:
    """(numbers, Markdown section) of the reprompt comparisons."""
    results = reprompt_results(records)
    return results, reprompt_section(results, empty)


def build_report(cfg: ReportConfig) -> Path:
    from ..artifacts import atomic_dir, write_json_atomic, write_manifest
    from ..ruletable import default_table, table_named

    if table_named(cfg.rules) is not default_table():
        from .table import build_table_report

        return build_table_report(cfg.eval_dir, cfg.out, cfg.rules)

    runs = load_runs(cfg.eval_dir)
    if not runs:
        raise FileNotFoundError(f"report: no records under eval_dir={cfg.eval_dir!r}; run `rulealign eval` first")
    numbers = compute(runs)
    ctrls = list(runs)
    main = cfg.main or next((c for c in ctrls if c != "hrbc"), ctrls[0])
    if main not in runs:
        raise ValueError(f"report: main={main!r}; allowed: {ctrls}")
    numbers["_main"] = main
    out = Path(cfg.out)
    with atomic_dir(out, "report") as tmp:
        figures: list[tuple[str, str]] = []
        cl = runs[main].get("closed_loop")
        if cl:
            ep = trace_episode(cl, cfg.trace_episode)
            plot_trace(cl, ep, tmp / "trace.png", f"{main}: execution trace, episode {ep} (protocol i)")
            figures.append(("trace.png", "Execution trace: green pass, blue reprompt success, red failure"))
            if "hrbc" in runs and "closed_loop" in runs["hrbc"] and main != "hrbc":
                paper_eps = sorted({r["episode"] for r in cl if (r["scenario_set"] or "paper") == "paper"})
                feas = sorted({r["episode"] for r in cl if r["scenario_set"] == "feasible"})
                eps = [paper_eps[0], paper_eps[1]] + feas[:2] if len(paper_eps) > 1 else paper_eps[:1]
                plot_vs_hrbc(cl, runs["hrbc"]["closed_loop"], eps, tmp / "vs_hrbc.png", main)
                figures.append(("vs_hrbc.png", f"{main} (black) against HRBC (red) on the same scenarios"))
            plot_latency(cl, tmp / "latency.png", f"{main}: latency per step (protocol i)")
            figures.append(("latency.png", "Latency distribution with p50 / p95 / p99"))
            plot_confusion(numbers[main]["closed_loop"], tmp / "confusion.png", f"{main}: confusion (protocol i)")
            figures.append(("confusion.png", "Expert action against the agent's final action (log colour)"))
        if "starts" in runs[main]:
            plot_starts(runs[main]["starts"], tmp / "starts.png", f"{main}: cold and hot starts, T0 in 12..42")
            figures.append(("starts.png", "Cold-start (T_out = 22) and hot-start (T_out = 28) trajectories"))
        tc = runs[main].get("tclab")
        if tc:
            eps = sorted({r["episode"] for r in tc})
            pick = eps[:: max(1, len(eps) // 3)][:3]
            plot_tclab(tc, runs.get("hrbc", {}).get("tclab"), pick, tmp / "tclab.png", main)
            figures.append(("tclab.png", "TCLab twin: T1 against the band (HRBC dashed red), heater 1 below"))
        training = ""
        if cfg.training_dirs:
            if plot_learning_curves(cfg.training_dirs, tmp / "learning_curve.png"):
                figures.append(("learning_curve.png", "SFT: held-out greedy accuracy against training wall time"))
            tn = training_numbers(cfg.training_dirs)
            if tn:
                numbers["_training"] = tn
            training = training_section(tn)
        comp, empty = load_comparisons(cfg.eval_dir, cfg.reprompt_dir)
        comparison = ""
        if comp or empty:
            numbers["_reprompt_compare"], comparison = reprompt_table(comp, empty)
        abl = ""
        if cfg.ablation:
            stages = [tuple(a.split("=", 1)) for a in cfg.ablation]
            missing = [c for _, c in stages if c not in runs]
            if missing:
                raise ValueError(f"report: ablation controller {missing[0]!r} has no records under {cfg.eval_dir}; "
                                 f"allowed: {ctrls}")
            numbers["_ablation"] = ablation(numbers, comp, stages, main)
            abl = ablation_section(numbers["_ablation"])
        sections = [header_section(), closed_loop_section(numbers, main, cfg.base), abl, benchmark_section(numbers),
                    remap_section(numbers), tclab_section(numbers), generalization_section(numbers), comparison,
                    training]
        (tmp / "report.md").write_text(render_markdown([*sections, figures_section(figures)]))
        (tmp / "report.html").write_text(render_html(sections, figures, tmp))
        write_json_atomic(tmp / "report.json", numbers)
        write_manifest(tmp, cfg, "report", {"main": main})
    print(f"report: {out / 'report.md'} and {out / 'report.html'}")
    return out


def headline(report_dir: str | Path, main: str | None = None) -> dict[str, Any]:
    """Protocol (i)'s paper-set numbers of the report's main controller (or of `main`)."""
    numbers = json.loads((Path(report_dir) / "report.json").read_text())
    s = numbers.get(main or numbers.get("_main", ""), {}).get("closed_loop", {})
    return s.get("set:paper", s)
