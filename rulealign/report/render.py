"""The report's text: sections built as a list of Markdown strings, HTML rendered by the `markdown` library."""

from __future__ import annotations

import base64
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from ..metrics import CONFUSION_COLS
from ..rules import ACTIONS, RULES
from ..states import FAMILIES
from .compute import PAPER

FAMILY_ORDER = list(FAMILIES)


def pct(x: float) -> str:
    return "–" if x is None or (isinstance(x, float) and math.isnan(x)) else f"{100 * x:.2f} %"


def table(header: list[str], rows: list[list[str]]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(r) + " |" for r in rows]
    return "\n".join(lines)


def _lat(s: dict[str, Any]) -> str:
    L = s["latency_s"]
    return f"{1000 * L['mean']:.1f} / {1000 * L['p50']:.1f} / {1000 * L['p95']:.1f} / {1000 * L['p99']:.1f} / " \
           f"{1000 * L['max']:.1f}"


def _irr(s: dict[str, Any], h: dict[str, Any] | None, st: str) -> str:
    x = s.get(f"set:{st}")
    if not x or "in_range_rate" not in x:
        return "–"
    ref = ""
    if h and f"set:{st}" in h:
        ref = f" (HRBC {pct(h[f'set:{st}']['in_range_rate'])})"
    return f"{pct(x['in_range_rate'])} / {pct(x['in_range_rate_after'])}{ref}"


def header_section() -> str:
    return ("# rulealign report\n\n"
            "Every number below is recomputed from the per-step records saved under the evaluation folder "
            "(`report.json` holds them all). Latency is per control step, all attempts and hint writing included "
            "(mean / p50 / p95 / p99 / max, ms); a step answered from the greedy decision cache (a prompt seen before) "
            "keeps the latency of the call that computed its answer. IRR: share of steps with T_low <= T <= T_high "
            "(all steps / after step 100), beside HRBC on the same scenarios.\n")


def _controllers(numbers: dict[str, Any]) -> list[str]:
    return [c for c in numbers if not c.startswith("_")]


def closed_loop_section(numbers: dict[str, Any], main: str | None, base: str | None) -> str:
    ctrls, hrbc = _controllers(numbers), numbers.get("hrbc", {})
    rows = []
    for c in ctrls:
        s = numbers[c].get("closed_loop")
        if not s:
            continue
        paper = PAPER["closed_loop_acc"] if c == main else (PAPER["closed_loop_base_acc"] if c == base else "")
        sp = s.get("set:paper", s)
        rows.append([c, pct(sp["accuracy"]), pct(sp["first_attempt_accuracy"]),
                     f"{pct(sp.get('per_episode_accuracy_min'))} – {pct(sp.get('per_episode_accuracy_max'))}",
                     f"{sp['avg_reprompts']:.3f}", pct(sp["fallback_rate"]),
                     _irr(s, hrbc.get("closed_loop"), "paper"), _irr(s, hrbc.get("closed_loop"), "feasible"),
                     _lat(sp), f"{sp['tokens_per_decision']:.1f}", pct(sp["format_consistency"]), paper])
    md: list[str] = []
    if rows:
        first = next(numbers[c]["closed_loop"] for c in ctrls if numbers[c].get("closed_loop"))
        sp = first.get("set:paper", first)
        eps = sp.get("episodes", 0)
        md += [f"## Protocol (i): closed loop, {eps} randomised experiments × {sp['n'] // max(eps, 1)} steps", "",
               table(["controller", "Acc", "first-attempt Acc", "per-experiment Acc (min – max)", "reprompts/step",
                      "fallback", "IRR paper set", "IRR feasible set", "latency ms", "tokens/decision",
                      "format", "paper"], rows), ""]
    if main and "closed_loop" in numbers.get(main, {}):
        s = numbers[main]["closed_loop"].get("set:paper", numbers[main]["closed_loop"])
        md += [f"### Per-rule accuracy ({main}, protocol i)", "",
               table(["rule", "steps", "Acc"], [[r, str(s["per_rule_count"][r]), pct(s["per_rule_accuracy"][r])]
                                                for r in RULES if r in s["per_rule_accuracy"]]), ""]
        md += [f"### Confusion matrix ({main}, protocol i; rows expert, columns agent's final answer)", "",
               table(["expert \\ agent"] + [str(c) if c is not None else "invalid" for c in CONFUSION_COLS],
                     [[str(a)] + [str(v) for v in row] for a, row in zip(ACTIONS, s["confusion"])]), ""]
    return "\n".join(md)


def benchmark_section(numbers: dict[str, Any]) -> str:
    rows = []
    for c in _controllers(numbers):
        s = numbers[c].get("benchmark")
        if not s:
            continue
        b1 = numbers[c].get("benchmark_batch1")
        lat = (f"{1000 * b1['latency_s']['p50']:.1f} / {1000 * b1['latency_s']['p95']:.1f} / "
               f"{1000 * b1['latency_s']['p99']:.1f} ({b1['n']})") if b1 else "–"
        rows.append([c, pct(s["accuracy"]), pct(s["first_attempt_accuracy"]), lat,
                     f"{s['throughput_per_s']:.0f}" if s.get("throughput_per_s") == s.get("throughput_per_s") else "–",
                     f"{s['avg_reprompts']:.3f}", f"{s['tokens_per_decision']:.1f}"])
    if not rows:
        return ""
    return "\n".join(["## Protocol (ii): cross-model benchmark, the same 1,500 states for every model", "",
                      "Latency is per decision at batch 1 (one request at a time, the paper's mode: p50 / p95 / p99 "
                      "over the first states, all attempts included); throughput is decisions per second when the "
                      "states are sent in batched calls.", "",
                      table(["controller", "Acc", "first-attempt Acc", "latency per decision, batch 1 (ms)",
                             "throughput, batched (decisions/s)", "reprompts/state", "tokens/decision"], rows), "",
                      "Paper (Acc / latency / reprompts): "
                      + "; ".join(f"{k} {v}" for k, v in PAPER["benchmark"].items()), ""])


def remap_section(numbers: dict[str, Any]) -> str:
    hrbc = numbers.get("hrbc", {})
    rows = []
    for c in _controllers(numbers):
        for run in sorted(r for r in numbers[c] if r.startswith("remap_")):
            s = numbers[c][run]
            h = hrbc.get(run) or hrbc.get("closed_loop")
            rows.append([c, run.removeprefix("remap_"), pct(s["format_consistency"]),
                         pct(s.get("set:paper", s)["accuracy"]), _irr(s, h, "paper"), _irr(s, h, "feasible"),
                         f"{PAPER['remap']['format']} / {PAPER['remap']['acc']} / {PAPER['remap']['irr']}"])
    if not rows:
        return ""
    return "\n".join(["## Protocol (iii): symbolic re-mapping (unit F), the agent's own actions drive the plant", "",
                      table(["controller", "validator", "format consistency", "Acc (paper set)", "IRR paper set",
                             "IRR feasible set", "paper (format / Acc / IRR)"], rows), ""])


def tclab_section(numbers: dict[str, Any]) -> str:
    """The tclab protocol: protocol (i) on the Temperature Control Lab's digital twin, each controller beside HRBC
    on the same scenarios and sensor noise."""
    h = numbers.get("hrbc", {}).get("tclab")
    rows = []
    for c in _controllers(numbers):
        s = numbers[c].get("tclab")
        if not s:
            continue
        d = "" if not h or c == "hrbc" else f"{100 * (s['in_range_rate'] - h['in_range_rate']):+.2f}"
        rows.append([c, pct(s["accuracy"]), pct(s["first_attempt_accuracy"]), f"{s['avg_reprompts']:.3f}",
                     pct(s["fallback_rate"]), pct(s["in_range_rate"]), pct(s["in_range_rate_after"]),
                     pct(h["in_range_rate"]) if h else "–", d, _lat(s)])
    if not rows:
        return ""
    first = next(numbers[c]["tclab"] for c in _controllers(numbers) if numbers[c].get("tclab"))
    eps = first.get("episodes", 0)
    return "\n".join([
        f"## TCLab digital twin: {eps} cold starts × {first['n'] // max(eps, 1)} steps (`tclab.TCLabModel`)", "",
        "Heater 1 = feed-forward + step per action unit; the thermistor's noisy, quantised reading is what the agent "
        "reads and what IRR judges; HRBC on the same scenarios and sensor noise.", "",
        table(["controller", "Acc", "first-attempt Acc", "reprompts/step", "fallback", "IRR", "IRR after step 100",
               "HRBC IRR", "IRR − HRBC (points)", "latency ms"], rows), ""])


def generalization_section(numbers: dict[str, Any]) -> str:
    """Greedy first-answer accuracy and format consistency per generalization family and controller."""
    ctrls = [c for c in _controllers(numbers) if "generalization" in numbers[c]]
    if not ctrls:
        return ""
    fams = sorted({k.removeprefix("set:") for c in ctrls for k in numbers[c]["generalization"] if k.startswith("set:")},
                  key=lambda f: FAMILY_ORDER.index(f) if f in FAMILY_ORDER else 99)
    rows = []
    for f in fams:
        row = [f]
        for c in ctrls:
            s = numbers[c]["generalization"].get(f"set:{f}")
            row.append(f"{pct(s['accuracy'])} / {pct(s['format_consistency'])} ({s['n']})" if s else "–")
        rows.append(row)
    allrow = ["all families"] + [f"{pct(numbers[c]['generalization']['accuracy'])} / "
                                 f"{pct(numbers[c]['generalization']['format_consistency'])} "
                                 f"({numbers[c]['generalization']['n']})" for c in ctrls]
    return "\n".join(["## Generalization: the supported spec range, by family", "",
                      "Greedy first answer on the published held-out states of each family (data/generalization, "
                      "a seed stream no stage trains on): accuracy / format consistency (states).", "",
                      table(["family", *ctrls], [*rows, allrow]), ""])


def ablation_section(rows: list[dict[str, Any]]) -> str:
    """The stage ablation table (rulealign.report.compute.ablation)."""
    if not rows:
        return ""
    fams = sorted({f for r in rows for f in r.get("families", {})},
                  key=lambda f: FAMILY_ORDER.index(f) if f in FAMILY_ORDER else 99)
    body = []
    for r in rows:
        fam = [pct(r["families"][f]) if f in r.get("families", {}) else "" for f in fams]
        if "n" in r:
            rest = [pct(r["first_attempt_accuracy"]), pct(r["accuracy"]), f"{r['avg_reprompts']:.3f}",
                    pct(r["fallback_rate"])]
        else:
            rest = ["–"] * 4
        body.append([r["row"], *fam, *rest])
    steps = next((r["n"] for r in rows if "n" in r), None)
    scope = (f" over all its scenario sets together ({steps:,} steps: with `feasible` set, the paper set and the "
             "feasible set; the protocol (i) table above shows the paper set alone)" if steps else "")
    return "\n".join(["## Stage ablation: what each stage adds", "",
                      "Same scenarios and seeds in every row. Families: greedy first answer on the published "
                      "held-out states of each family. Protocol (i): the stage's own closed-loop run (with the "
                      f"eval's reprompt agent and validator){scope}; the reprompt rows replay the main agent's "
                      "wrong first answers of that run with each arm (N_max as in the eval): Acc after "
                      "reprompting = (first-attempt passes + fixed) / steps, fallback = unfixed / steps.", "",
                      table(["row", *fams, "(i) first attempt", "(i) after reprompting", "reprompts / step",
                             "fallback"], body), ""])


def training_section(numbers: dict[str, dict[str, Any]]) -> str:
    rows = [[name, str(t["n"]), pct(t["accuracy_before"]) if t["accuracy_before"] is not None else "–",
             pct(t["accuracy"]), str(t["errors"])] for name, t in numbers.items()]
    if not rows:
        return ""
    return "\n".join(["## Training: held-out greedy accuracy", "",
                      table(["stage", "held-out states", "before the stage", "after", "errors after"], rows), ""])


def figures_section(figures: Sequence[tuple[str, str]], src: Any = None) -> str:
    """Figures as Markdown images; `src(path)` gives the image source (default: the file name beside the report)."""
    if not figures:
        return ""
    return "\n".join(["## Figures", ""] + [f"![{t}]({src(p) if src else p})\n\n*{t}*\n" for p, t in figures])


def render_markdown(sections: Sequence[str]) -> str:
    return "\n".join(s for s in sections if s)


def render_html(sections: Sequence[str], figures: Sequence[tuple[str, str]], folder: Path) -> str:
    """A self-contained page: the same sections through the `markdown` library, figures inlined as data URIs."""
    import markdown

    def data_uri(p: str) -> str:
        return "data:image/png;base64," + base64.b64encode((folder / p).read_bytes()).decode()

    body = markdown.markdown(render_markdown([*sections, figures_section(figures, data_uri)]),
                             extensions=["tables"], output_format="html")
    style = ("body{font-family:sans-serif;max-width:1200px;margin:auto}table{border-collapse:collapse;font-size:13px}"
             "td,th{border:1px solid #ccc;padding:3px 6px}img{max-width:100%}")
    return (f"<!doctype html><html><head><meta charset='utf-8'><title>rulealign report</title><style>{style}</style>"
            f"</head><body>{body}</body></html>")


def reprompt_section(results: list[dict[str, Any]], empty: Sequence[str] = ()) -> str:
    rows = []
    for r in results:
        where = {"closed_loop": f"protocol (i), {r['controller']}'s wrong first answers",
                 "heldout_greedy": "held-out failures, greedy first answer",
                 "heldout_sampled": "held-out failures, sampled first answer (T = 1)"}.get(
            r["source"], f"held-out failures ({r['source']})")
        rows.append([where, r["arm"], "greedy" if r["retry_temperature"] == 0 else f"T = {r['retry_temperature']:g}",
                     str(r["wrong_first"]), str(r["fixed"]), pct(r["reprompt_success_rate"]),
                     f"{r['leaked_hints']} of {r['hints_written'] + r['leaked_hints']}"])
    for ctrl in empty:
        rows.insert(0, [f"protocol (i), {ctrl}'s wrong first answers", "all", "–", "0", "–", "– (none to replay)", "–"])
    md = ("## Reprompt agents on the same wrong first answers\n\nEach recorded wrong first answer is attempt 1; "
          "each arm then writes a hint for the latest wrong answer and re-asks the action agent, up to N_max "
          "attempts in all (empty = plain retry, no hint). Every arm sees the same failures and seeds.\n\n"
          + table(["failures", "reprompt agent", "retry decoding", "wrong first answers", "made right",
                    "reprompt success rate", "hints rejected as leaks"], rows) + "\n") if rows else ""
    return md


