"""The report: Markdown + a self-contained HTML page with PNG plots, from saved per-step records only.

Every number is recomputed here from `<eval>/<controller>/<run>/records` (never read from a
summary), and written to `report.json` beside the report so it can be checked.
"""

from __future__ import annotations

import base64
import json
import logging
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from .metrics import CONFUSION_COLS, summarize
from .rules import ACTIONS, RULES

logger = logging.getLogger(__name__)

PAPER = {
    "closed_loop_acc": "91.5 % (86.3–100 %)",
    "closed_loop_base_acc": "39.5 %",
    "closed_loop_irr": "95 % (re-mapping run; compare the feasible set)",
    "benchmark": {"GPT-4o": "93.07 % / 4.50 s / 0.16", "DeepSeek-V3": "98.47 % / 6.28 s / 0.09",
                  "SLM (Qwen2.5-1.5B GRPO)": "96.67 % / 3.84 s / 0.38"},
    "remap": {"format": "100 %", "acc": "74.1 %", "irr": "95 %"},
}


@dataclass
class ReportConfig:
    eval_dir: str = field(default="runs/eval", metadata={"help": "Folder written by `rulealign eval`."})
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


def load_runs(eval_dir: str | Path) -> dict[str, dict[str, list[dict[str, Any]]]]:
    from datasets import load_from_disk

    runs: dict[str, dict[str, list[dict[str, Any]]]] = {}
    for rec_dir in sorted(Path(eval_dir).glob("*/*/records")):
        ctrl, run = rec_dir.parent.parent.name, rec_dir.parent.name
        runs.setdefault(ctrl, {})[run] = load_from_disk(str(rec_dir)).to_list()
    return runs


def load_comparisons(eval_dir: str | Path, reprompt_dir: str | Path | None = None,
                     ) -> tuple[list[dict[str, Any]], list[str]]:
    """Per-failure records of every reprompt comparison (protocol (i) replays and the held-out failures),
    and the controllers whose protocol (i) run had no wrong first answer to replay."""
    from datasets import load_from_disk

    folders = [(f, f.parent.name) for f in sorted(Path(eval_dir).glob("*/reprompt_compare"))]
    if reprompt_dir:
        folders.append((Path(reprompt_dir) / "comparison_heldout", None))
    records, empty = [], []
    for folder, ctrl in folders:
        summ = folder / "summary.json"
        if ctrl is not None and summ.is_file() and json.loads(summ.read_text()).get("n_failures") == 0:
            empty.append(ctrl)
        elif (folder / "comparison").is_dir():
            records += [{**r, "controller": ctrl} for r in load_from_disk(str(folder / "comparison")).to_list()]
    return records, empty


def reprompt_table(records: list[dict[str, Any]], empty: list[str] = ()) -> tuple[list[dict[str, Any]], str]:
    from .stages.reprompt import summarize_comparison

    results = []
    for ctrl in sorted({str(r["controller"]) for r in records}):
        sub = [r for r in records if str(r["controller"]) == ctrl]
        for res in summarize_comparison(sub)["results"]:
            results.append({**res, "controller": None if ctrl == "None" else ctrl})
    order = {"closed_loop": 0, "heldout_greedy": 1, "heldout_sampled": 2}
    arms = {"distilled": 0, "rule_teacher": 1, "api_teacher": 2, "empty": 9}
    results.sort(key=lambda r: (str(r["controller"]), order.get(r["source"], 5), r["retry_temperature"],
                                arms.get(r["arm"], 5), r["arm"]))
    rows = []
    for r in results:
        where = {"closed_loop": f"protocol (i), {r['controller']}'s wrong first answers",
                 "heldout_greedy": "held-out failures, greedy first answer",
                 "heldout_sampled": "held-out failures, sampled first answer (T = 1)"}.get(
            r["source"], f"held-out failures ({r['source']})")
        rows.append([where, r["arm"], "greedy" if r["retry_temperature"] == 0 else f"T = {r['retry_temperature']:g}",
                     str(r["wrong_first"]), str(r["fixed"]), _pct(r["reprompt_success_rate"]),
                     f"{r['leaked_hints']} of {r['hints_written'] + r['leaked_hints']}"])
    for ctrl in empty:
        rows.insert(0, [f"protocol (i), {ctrl}'s wrong first answers", "all", "–", "0", "–", "– (none to replay)", "–"])
    md = ("## Reprompt agents on the same wrong first answers\n\nEach recorded wrong first answer is attempt 1; "
          "each arm then writes a hint for the latest wrong answer and re-asks the action agent, up to N_max "
          "attempts in all (empty = plain retry, no hint). Every arm sees the same failures and seeds.\n\n"
          + _table(["failures", "reprompt agent", "retry decoding", "wrong first answers", "made right",
                    "reprompt success rate", "hints rejected as leaks"], rows) + "\n") if rows else ""
    return results, md


def _pct(x: float) -> str:
    return "–" if x is None or (isinstance(x, float) and np.isnan(x)) else f"{100 * x:.2f} %"


def _split(records: list[dict[str, Any]], s: str) -> list[dict[str, Any]]:
    return [r for r in records if r.get("scenario_set") == s]


def compute(runs: dict[str, dict[str, list[dict[str, Any]]]]) -> dict[str, Any]:
    """All report numbers from records."""
    out: dict[str, Any] = {}
    for ctrl, rs in runs.items():
        out[ctrl] = {}
        for run, recs in rs.items():
            s = summarize(recs)
            sets = sorted({r["scenario_set"] for r in recs if r.get("scenario_set")})
            for st in sets:
                s[f"set:{st}"] = summarize(_split(recs, st))
            out[ctrl][run] = s
    return out


# --------------------------------------------------------------------------------------------
# Plots
# --------------------------------------------------------------------------------------------
OUTCOME_COLORS = {"pass": "#2ca02c", "reprompt_success": "#1f77b4", "failure": "#d62728"}


def _episode(recs: list[dict[str, Any]], ep: int) -> list[dict[str, Any]]:
    return sorted((r for r in recs if r["episode"] == ep), key=lambda r: r["step"])


def plot_trace(recs, ep: int, path: Path, title: str) -> None:
    import matplotlib.pyplot as plt

    e = _episode(recs, ep)
    t = np.array([r["step"] for r in e])
    T = np.array([r["T_exact"] for r in e])
    fig, ax = plt.subplots(figsize=(9, 3.6))
    ax.axhspan(e[0]["T_low"], e[0]["T_high"], color="#bbbbbb", alpha=0.35, label="target band")
    ax.axhline(e[0]["T_safe_low"], color="k", ls=":", lw=0.8)
    ax.axhline(e[0]["T_safe_high"], color="k", ls=":", lw=0.8, label="safety limits")
    ax.plot(t, T, color="k", lw=1.0, label="T")
    ax.plot(t, [r["T_out"] for r in e], color="#ff7f0e", lw=0.8, alpha=0.7, label="T_out")
    for o, c in OUTCOME_COLORS.items():
        m = np.array([r["outcome"] == o for r in e])
        if m.any():
            ax.scatter(t[m], T[m], s=9 if o == "pass" else 22, color=c, zorder=3, label=f"{o} ({m.sum()})")
    ax.set_xlabel("step")
    ax.set_ylabel("°C")
    ax.set_title(title)
    ax.legend(fontsize=7, ncol=3, loc="best")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_vs_hrbc(agent_recs, hrbc_recs, eps: list[int], path: Path, label: str) -> None:
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(eps), figsize=(4 * len(eps), 3.2), squeeze=False)
    for ax, ep in zip(axes[0], eps):
        a, h = _episode(agent_recs, ep), _episode(hrbc_recs, ep)
        ax.axhspan(a[0]["T_low"], a[0]["T_high"], color="#bbbbbb", alpha=0.35)
        ax.plot([r["T_exact"] for r in h], "r-.", lw=1.2, label="HRBC")
        ax.plot([r["T_exact"] for r in a], "k-", lw=0.9, label=label)
        ax.set_title(f"episode {ep} (T_set {a[0]['T_set']:.1f})", fontsize=9)
        ax.set_xlabel("step")
    axes[0][0].set_ylabel("°C")
    axes[0][0].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_starts(recs, path: Path, title: str) -> None:
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(10, 3.4), sharey=True)
    for ax, (name, amb) in zip(axes, (("cold start", 22.0), ("hot start", 28.0))):
        eps = sorted({r["episode"] for r in recs if abs(r["T_out"] - amb) < 1e-9})
        for ep in eps:
            e = _episode(recs, ep)
            ax.plot([r["T_exact"] for r in e], lw=0.9)
        if eps:
            e0 = _episode(recs, eps[0])
            ax.axhspan(e0[0]["T_low"], e0[0]["T_high"], color="#bbbbbb", alpha=0.35)
        ax.set_title(f"{name}: T_out = {amb:.0f} °C, T_set = 25", fontsize=9)
        ax.set_xlabel("step")
    axes[0].set_ylabel("°C")
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_learning_curves(dirs: list[str], path: Path) -> list[list[str]]:
    """Held-out accuracy against training wall time (from each stage's learning_curve.jsonl)."""
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 3.4))
    rows = []
    for d in dirs:
        f = Path(d) / "learning_curve.jsonl"
        if not f.is_file():
            continue
        pts = [json.loads(x) for x in f.read_text().splitlines() if x.strip()]
        ax.plot([p["train_seconds"] / 60 for p in pts], [100 * p["accuracy"] for p in pts], "o-", label=Path(d).name)
        rows += [[Path(d).name, str(p["step"]), f"{p['train_seconds']:.0f}", _pct(p["accuracy"])] for p in pts]
    ax.set_xlabel("training wall time (min)")
    ax.set_ylabel("held-out greedy accuracy (%)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return rows


def plot_latency(recs, path: Path, title: str) -> None:
    import matplotlib.pyplot as plt

    lat = np.array([r["latency_s"] for r in recs]) * 1000
    fig, ax = plt.subplots(figsize=(6, 3.2))
    ax.hist(lat, bins=60, color="#777777")
    for q, c in ((50, "g"), (95, "b"), (99, "r")):
        v = np.percentile(lat, q)
        ax.axvline(v, color=c, ls="--", label=f"p{q} = {v:.1f} ms")
    ax.set_xlabel("latency per step, all attempts (ms)")
    ax.set_ylabel("steps")
    ax.set_title(title, fontsize=9)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_confusion(summary: dict[str, Any], path: Path, title: str) -> None:
    import matplotlib.pyplot as plt

    conf = np.array(summary["confusion"])
    fig, ax = plt.subplots(figsize=(4.8, 3.8))
    ax.imshow(np.log1p(conf), cmap="Blues")
    ax.set_xticks(range(len(CONFUSION_COLS)), [str(c) if c is not None else "inv" for c in CONFUSION_COLS])
    ax.set_yticks(range(len(ACTIONS)), [str(a) for a in ACTIONS])
    ax.set_xlabel("agent (final)")
    ax.set_ylabel("expert")
    for i in range(conf.shape[0]):
        for j in range(conf.shape[1]):
            if conf[i, j]:
                ax.text(j, i, str(conf[i, j]), ha="center", va="center", fontsize=7)
    ax.set_title(title, fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


# --------------------------------------------------------------------------------------------
# Markdown
# --------------------------------------------------------------------------------------------
def _table(header: list[str], rows: list[list[str]]) -> str:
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
        ref = f" (HRBC {_pct(h[f'set:{st}']['in_range_rate'])})"
    return f"{_pct(x['in_range_rate'])} / {_pct(x['in_range_rate_after'])}{ref}"


def build_markdown(numbers: dict[str, Any], main: str | None, base: str | None, figures: list[tuple[str, str]]) -> str:
    ctrls = [c for c in numbers if not c.startswith("_")]
    hrbc = numbers.get("hrbc", {})
    md = ["# rulealign report", "",
          "Every number below is recomputed from the per-step records saved under the evaluation folder "
          "(`report.json` holds them all). Latency is per control step, all attempts and hint writing included "
          "(mean / p50 / p95 / p99 / max, ms). IRR: share of steps with T_low <= T <= T_high (all steps / after "
          "step 100), beside HRBC on the same scenarios.", ""]
    # protocol (i)
    rows = []
    for c in ctrls:
        s = numbers[c].get("closed_loop")
        if not s:
            continue
        paper = PAPER["closed_loop_acc"] if c == main else (PAPER["closed_loop_base_acc"] if c == base else "")
        sp = s.get("set:paper", s)
        rows.append([c, _pct(sp["accuracy"]), _pct(sp["first_attempt_accuracy"]),
                     f"{_pct(sp.get('per_episode_accuracy_min'))} – {_pct(sp.get('per_episode_accuracy_max'))}",
                     f"{sp['avg_reprompts']:.3f}", _pct(sp["fallback_rate"]),
                     _irr(s, hrbc.get("closed_loop"), "paper"), _irr(s, hrbc.get("closed_loop"), "feasible"),
                     _lat(sp), f"{sp['tokens_per_decision']:.1f}", _pct(sp["format_consistency"]), paper])
    if rows:
        first = next(numbers[c]["closed_loop"] for c in ctrls if numbers[c].get("closed_loop"))
        sp = first.get("set:paper", first)
        eps = sp.get("episodes", 0)
        md += [f"## Protocol (i): closed loop, {eps} randomised experiments × {sp['n'] // max(eps, 1)} steps", "",
               _table(["controller", "Acc", "first-attempt Acc", "per-experiment Acc (min – max)", "reprompts/step",
                       "fallback", "IRR paper set", "IRR feasible set", "latency ms", "tokens/decision",
                       "format", "paper"], rows), ""]
    if main and "closed_loop" in numbers.get(main, {}):
        s = numbers[main]["closed_loop"].get("set:paper", numbers[main]["closed_loop"])
        md += [f"### Per-rule accuracy ({main}, protocol i)", "",
               _table(["rule", "steps", "Acc"], [[r, str(s["per_rule_count"][r]), _pct(s["per_rule_accuracy"][r])]
                                                 for r in RULES if r in s["per_rule_accuracy"]]), ""]
        md += [f"### Confusion matrix ({main}, protocol i; rows expert, columns agent's final answer)", "",
               _table(["expert \\ agent"] + [str(c) if c is not None else "invalid" for c in CONFUSION_COLS],
                      [[str(a)] + [str(v) for v in row] for a, row in zip(ACTIONS, s["confusion"])]), ""]
    # protocol (ii)
    rows = []
    for c in ctrls:
        s = numbers[c].get("benchmark")
        if s:
            rows.append([c, _pct(s["accuracy"]), _pct(s["first_attempt_accuracy"]),
                         f"{1000 * s['latency_s']['mean']:.1f}", f"{s['avg_reprompts']:.3f}",
                         f"{s['tokens_per_decision']:.1f}"])
    if rows:
        md += ["## Protocol (ii): cross-model benchmark, the same 1,500 states for every model", "",
               _table(["controller", "Acc", "first-attempt Acc", "latency mean (ms)", "reprompts/state",
                       "tokens/decision"], rows), "",
               "Paper (Acc / latency / reprompts): " + "; ".join(f"{k} {v}" for k, v in PAPER["benchmark"].items()),
               ""]
    # protocol (iii)
    rows = []
    for c in ctrls:
        for run in sorted(r for r in numbers[c] if r.startswith("remap_")):
            s = numbers[c][run]
            h = hrbc.get(run) or hrbc.get("closed_loop")
            rows.append([c, run.removeprefix("remap_"), _pct(s["format_consistency"]),
                         _pct(s.get("set:paper", s)["accuracy"]), _irr(s, h, "paper"), _irr(s, h, "feasible"),
                         f"{PAPER['remap']['format']} / {PAPER['remap']['acc']} / {PAPER['remap']['irr']}"])
    if rows:
        md += ["## Protocol (iii): symbolic re-mapping (unit F), the agent's own actions drive the plant", "",
               _table(["controller", "validator", "format consistency", "Acc (paper set)", "IRR paper set",
                       "IRR feasible set", "paper (format / Acc / IRR)"], rows), ""]
    if figures:
        md += ["## Figures", ""] + [f"![{t}]({p})\n\n*{t}*\n" for p, t in figures]
    return "\n".join(md)


def _html(md_text: str, figures: list[tuple[str, str]], out: Path) -> str:
    import html

    body = []
    in_table = False
    for line in md_text.splitlines():
        if line.startswith("|"):
            cells = [c.strip() for c in line.strip("|").split("|")]
            if set(line.replace("|", "").strip()) <= {"-"}:
                continue
            if not in_table:
                body.append("<table>")
                in_table = True
                body.append("<tr>" + "".join(f"<th>{html.escape(c)}</th>" for c in cells) + "</tr>")
            else:
                body.append("<tr>" + "".join(f"<td>{html.escape(c)}</td>" for c in cells) + "</tr>")
            continue
        if in_table:
            body.append("</table>")
            in_table = False
        if line.startswith("!["):
            continue
        if line.startswith("#"):
            level = len(line) - len(line.lstrip("#"))
            body.append(f"<h{level}>{html.escape(line.lstrip('#').strip())}</h{level}>")
        elif line.strip():
            body.append(f"<p>{html.escape(line)}</p>")
    if in_table:
        body.append("</table>")
    for p, t in figures:
        data = base64.b64encode((out / p).read_bytes()).decode()
        body.append(f"<figure><img src='data:image/png;base64,{data}'/><figcaption>{html.escape(t)}</figcaption>"
                    "</figure>")
    style = ("body{font-family:sans-serif;max-width:1200px;margin:auto}table{border-collapse:collapse;font-size:13px}"
             "td,th{border:1px solid #ccc;padding:3px 6px}img{max-width:100%}")
    return f"<!doctype html><html><head><meta charset='utf-8'><title>rulealign report</title><style>{style}</style>" \
           f"</head><body>{''.join(body)}</body></html>"


def build_report(cfg: ReportConfig) -> Path:
    from .artifacts import atomic_dir, write_json_atomic

    runs = load_runs(cfg.eval_dir)
    if not runs:
        raise FileNotFoundError(f"report: no records under eval_dir={cfg.eval_dir!r}; run `rulealign eval` first")
    numbers = compute(runs)
    ctrls = list(runs)
    main = cfg.main or next((c for c in ctrls if c != "hrbc"), ctrls[0])
    if main not in runs:
        raise ValueError(f"report: main={main!r}; allowed: {ctrls}")
    base = cfg.base
    out = Path(cfg.out)
    with atomic_dir(out) as tmp:
        figures: list[tuple[str, str]] = []
        cl = runs[main].get("closed_loop")
        if cl:
            paper_eps = sorted({r["episode"] for r in cl if r.get("scenario_set", "paper") == "paper"})
            if cfg.trace_episode >= 0:
                ep = cfg.trace_episode
            else:
                counts = {e: 0 for e in paper_eps}
                for r in cl:
                    if r["episode"] in counts:
                        counts[r["episode"]] += r["n_attempts"] - 1
                ep = max(counts, key=lambda e: (counts[e], -e))
            plot_trace(cl, ep, tmp / "trace.png", f"{main}: execution trace, episode {ep} (protocol i)")
            figures.append(("trace.png", "Execution trace: green pass, blue reprompt success, red failure"))
            if "hrbc" in runs and "closed_loop" in runs["hrbc"] and main != "hrbc":
                feas = sorted({r["episode"] for r in cl if r.get("scenario_set") == "feasible"})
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
        training_md = []
        if cfg.training_dirs:
            curve_rows = plot_learning_curves(cfg.training_dirs, tmp / "learning_curve.png")
            if curve_rows:
                figures.append(("learning_curve.png", "SFT: held-out greedy accuracy against training wall time"))
            rows = []
            for d in cfg.training_dirs:
                acc = {}
                for tag in ("heldout_before", "heldout"):  # recomputed from the saved per-state decisions
                    f = Path(d) / f"{tag}_decisions.jsonl"
                    if f.is_file():
                        recs = [json.loads(x) for x in f.read_text().splitlines() if x.strip()]
                        ok = [r["predicted"] == r["action"] for r in recs]
                        acc[tag] = (float(np.mean(ok)), len(ok), len(ok) - int(sum(ok)))
                if "heldout" in acc:
                    a, n, err = acc["heldout"]
                    before = _pct(acc["heldout_before"][0]) if "heldout_before" in acc else "–"
                    rows.append([Path(d).name, str(n), before, _pct(a), str(err)])
                    numbers.setdefault("_training", {})[Path(d).name] = {
                        "n": n, "accuracy": a, "errors": err,
                        "accuracy_before": acc["heldout_before"][0] if "heldout_before" in acc else None}
            if rows:
                training_md = ["## Training: held-out greedy accuracy", "",
                               _table(["stage", "held-out states", "before the stage", "after", "errors after"],
                                      rows), ""]
        md = build_markdown(numbers, main, base, figures)
        comp, empty = load_comparisons(cfg.eval_dir, cfg.reprompt_dir)
        if comp or empty:
            numbers["_reprompt_compare"], comp_md = reprompt_table(comp, empty)
            md = md.replace("\n## Figures", "\n" + comp_md + "\n## Figures", 1) if "\n## Figures" in md \
                else md + "\n" + comp_md
        if training_md:
            md = md.replace("\n## Figures", "\n" + "\n".join(training_md) + "\n## Figures", 1)
        (tmp / "report.md").write_text(md)
        (tmp / "report.html").write_text(_html(md, figures, tmp))
        write_json_atomic(tmp / "report.json", numbers)
    print(f"report: {out / 'report.md'} and {out / 'report.html'}")
    return out


def headline(report_dir: str | Path, main: str) -> dict[str, Any]:
    numbers = json.loads((Path(report_dir) / "report.json").read_text())
    s = numbers.get(main, {}).get("closed_loop", {})
    return s.get("set:paper", s)
