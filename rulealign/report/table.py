"""The report of a rule table's evaluation (rulealign.table_eval): Markdown + HTML with two figures, every number
recomputed here from the saved per-step records (`records.jsonl` of each controller's run) and saved in
report.json beside them."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np


def load_table_runs(eval_dir: str | Path) -> dict[str, dict[str, list[dict[str, Any]]]]:
    """controller -> protocol -> records."""
    out: dict[str, dict[str, list[dict[str, Any]]]] = {}
    for f in sorted(Path(eval_dir).glob("*/*/records.jsonl")):
        ctrl, proto = f.parent.parent.name, f.parent.name
        with open(f) as fh:
            out.setdefault(ctrl, {})[proto] = [json.loads(x) for x in fh if x.strip()]
    return out


def compute_table(runs: dict[str, dict[str, list[dict[str, Any]]]], table: Any) -> dict[str, Any]:
    from ..table_eval import metrics

    return {ctrl: {proto: metrics(recs, table) for proto, recs in protos.items()} for ctrl, protos in runs.items()}


def _pct(v: float | None) -> str:
    return "–" if v is None else f"{100 * v:.2f} %"


def render_table_report(numbers: dict[str, Any], table: Any) -> str:
    lines = [f"# rulealign report: rule table `{table.name}`", "",
             f"{table.description}", "",
             f"Rules ({len(table.rules)}, first match wins): "
             + ", ".join(f"`{r.name}` → {r.then}" for r in table.rules) + ".", ""]
    hr = numbers.get("hrbc", {}).get("closed_loop", {})
    lines += ["## Closed loop (Algorithm 1: the rules validate, the rule teacher's hints reprompt, HRBC falls back)",
              "", "| controller | steps | Acc | first attempt | format | reprompts/step | fallback | in range | "
              "HRBC in range |", "|---|---|---|---|---|---|---|---|---|"]
    for ctrl, protos in numbers.items():
        m = protos.get("closed_loop")
        if not m or ctrl == "hrbc":
            continue
        lines.append(f"| {ctrl} | {m['n']} | {_pct(m['accuracy'])} | {_pct(m['first_attempt_accuracy'])} | "
                     f"{_pct(m['format_rate'])} | {m['avg_reprompts']:.3f} | {_pct(m['fallback_rate'])} | "
                     f"{_pct(m['in_range_rate'])} | {_pct(hr.get('in_range_rate'))} |")
    fam_ctrls = [c for c, p in numbers.items() if "generalization" in p and c != "hrbc"]
    if fam_ctrls:
        fams = list(numbers[fam_ctrls[0]]["generalization"]["per_family"])
        lines += ["", "## Held-out families of the declared ranges (greedy first answers)", "",
                  "| family | " + " | ".join(f"{c} acc / parsable" for c in fam_ctrls) + " |",
                  "|---|" + "---|" * len(fam_ctrls)]
        for f in fams:
            cells = []
            for c in fam_ctrls:
                v = numbers[c]["generalization"]["per_family"].get(f)
                cells.append("–" if v is None else f"{_pct(v['accuracy'])} / {_pct(v['format_rate'])} (n {v['n']})")
            lines.append(f"| {f} | " + " | ".join(cells) + " |")
    lines += ["", "## First-attempt accuracy per rule (closed loop)", "",
              "| rule | " + " | ".join(c for c in numbers if c != "hrbc") + " |",
              "|---|" + "---|" * len([c for c in numbers if c != "hrbc"])]
    for r in table.rule_names:
        cells = []
        for c, protos in numbers.items():
            if c == "hrbc":
                continue
            v = (protos.get("closed_loop") or {}).get("per_rule_first_attempt", {}).get(r)
            cells.append(_pct(v))
        lines.append(f"| {r} | " + " | ".join(cells) + " |")
    lines += ["", "Every number here is recomputed from the records.jsonl files under the eval folder "
              "(report.json holds them all)."]
    return "\n".join(lines) + "\n"


def plot_episode(runs: dict[str, dict[str, list[dict[str, Any]]]], table: Any, out: Path) -> str | None:
    """One closed-loop episode of the first model controller: its readings and thresholds, and its actions."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ctrl = next((c for c in runs if c != "hrbc" and "closed_loop" in runs[c]), None)
    if ctrl is None:
        return None
    recs = [r for r in runs[ctrl]["closed_loop"] if r["episode"] == 0]
    t = [r["t"] for r in recs]
    fig, axes = plt.subplots(len(table.readings) + 1, 1, figsize=(9, 2.4 * (len(table.readings) + 1)), sharex=True)
    from ..ruletable.sample import reading_pairs

    pairs = reading_pairs(table)
    for ax, q in zip(axes, table.readings):
        ax.plot(t, [r[q.name] for r in recs], label=q.name, color="black")
        for o in pairs[q.name]:
            if o in recs[0] and o != q.name:
                ax.plot(t, [r[o] for r in recs], "--", linewidth=0.8, label=o)
        ax.set_ylabel(f"{q.name} ({q.unit})" if q.unit else q.name)
        ax.legend(fontsize=7, ncol=4, loc="upper right")
    names = {a.value: a.text.replace("{unit}", table.unit or "") for a in table.actions}
    values = sorted(names)
    axes[-1].step(t, [values.index(r["executed"]) for r in recs], where="post", label="executed")
    bad = [(r["t"], values.index(r["executed"])) for r in recs if not r["first_ok"]]
    if bad:
        axes[-1].scatter(*zip(*bad), color="red", s=12, label="first answer wrong", zorder=3)
    axes[-1].set_yticks(range(len(values)), [names[v] for v in values])
    axes[-1].set_xlabel("step")
    axes[-1].legend(fontsize=7)
    fig.suptitle(f"{table.name}: episode 0 under {ctrl}")
    fig.tight_layout()
    p = out / "episode.png"
    fig.savefig(p, dpi=110)
    plt.close(fig)
    return "episode.png"


def plot_families(numbers: dict[str, Any], out: Path) -> str | None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ctrls = [c for c, p in numbers.items() if "generalization" in p and c != "hrbc"]
    if not ctrls:
        return None
    fams = list(numbers[ctrls[0]]["generalization"]["per_family"])
    fig, ax = plt.subplots(figsize=(9, 3.5))
    w = 0.8 / len(ctrls)
    for k, c in enumerate(ctrls):
        acc = [100 * numbers[c]["generalization"]["per_family"][f]["accuracy"] for f in fams]
        ax.bar(np.arange(len(fams)) + k * w, acc, w, label=c)
    ax.axhline(99.5, color="red", linewidth=0.8, linestyle="--", label="99.5 %")
    ax.set_xticks(np.arange(len(fams)) + 0.4 - w / 2, fams, rotation=30, ha="right", fontsize=8)
    ax.set_ylim(min(90, ax.get_ylim()[0]), 100.5)
    ax.set_ylabel("greedy accuracy (%)")
    ax.legend(fontsize=8)
    fig.tight_layout()
    p = out / "families.png"
    fig.savefig(p, dpi=110)
    plt.close(fig)
    return "families.png"


def build_table_report(eval_dir: str, out_dir: str, rules: str) -> Path:
    from ..artifacts import atomic_dir, write_json_atomic, write_manifest
    from ..ruletable import table_named

    table = table_named(rules)
    runs = load_table_runs(eval_dir)
    if not runs:
        raise FileNotFoundError(f"report: no records under eval_dir={eval_dir!r}; run `rulealign eval` first")
    numbers = compute_table(runs, table)
    out = Path(out_dir)
    with atomic_dir(out, "report") as tmp:
        from .render import figures_section, render_html, render_markdown

        figures = []
        if plot_episode(runs, table, tmp):
            figures.append(("episode.png", "One closed-loop episode: readings and thresholds, the executed actions, "
                                           "wrong first answers in red"))
        if plot_families(numbers, tmp):
            figures.append(("families.png", "Greedy accuracy per held-out family"))
        body = render_table_report(numbers, table)
        (tmp / "report.md").write_text(render_markdown([body, figures_section(figures)]))
        (tmp / "report.html").write_text(render_html([body], figures, tmp))
        write_json_atomic(tmp / "report.json", numbers)
        write_manifest(tmp, {"eval_dir": eval_dir, "rules": rules}, "report")
    print(f"report: {out / 'report.md'}")
    return out
