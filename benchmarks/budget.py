"""When does GRPO beat more teacher data? Teacher-trace budgets x {SFT only; SFT + GRPO; SFT + more SFT}.

For each budget B (teacher-written rows, hinted rows included) a recipe's stages run with their own configs
(`--recipe`, default recipes/tiny-cpu-paper: its GRPO, with the verified action reward on fresh states, is the one
measured to move a weak warm-up; recipes/tiny-cpu's pass-rate-filtered GRPO finishes a near-perfect one) and these
changes only:

- traces: B rows (B / (1 + hinted_fraction) traces + their hinted copies), from one shared states dataset;
- SFT warm-up: from one shared untrained tiny model, `--sft_epochs` passes over the B rows (steps = epochs x B /
  rows a step, where a step is per_device_train_batch_size x gradient_accumulation_steps rows; clipped to
  [--min_sft_steps, --max_sft_steps]; the defaults give the paper recipe's ~600 steps at 5k and the demo's 1,200
  at 60k);
- + GRPO: `--grpo_steps` steps with the reward table from the warm-up (its prompts are fresh states over the
  supported range: no teacher);
- + more SFT: the same warm-up trained on for the *same minutes* GRPO took (pass-rate filter and training), at
  the warm-up's measured seconds per step, with a fresh cosine schedule from a tenth of the warm-up's peak rate
  (a converged model restarted at the peak rate unlearns first).

Every checkpoint is scored by its stage on the same held-out states and generalization families (per-state
decisions saved beside it). The table (held-out, all families together and per family, minutes) is printed and
saved to `<out>/budget.json` and `<out>/budget.md`, with a plot of the error against the budget per arm
(`<out>/budget.png`). Stages are resumable: a rerun skips what is finished. The table keeps the rows of earlier
runs in the same `--out` made with the same settings, so budgets can be run a few at a time.

    python -m benchmarks.budget                                  # 1k, 5k, 20k, 60k: ~4 hours on a 2-core CPU
    python -m benchmarks.budget --budgets 1000 5000 --grpo_steps 80
"""

from __future__ import annotations

import argparse
import json
import math
import os
from pathlib import Path

import yaml


def stage(argv: list[str]) -> None:
    from rulealign.cli import main

    rc = main(argv)
    if rc:
        raise SystemExit(f"budget: `rulealign {' '.join(argv)}` failed ({rc})")


def manifest(folder: Path) -> dict:
    return json.loads((folder / "manifest.json").read_text())


def scores(folder: Path) -> dict:
    ev = json.loads((folder / "heldout_eval.json").read_text())
    fam = ev.get("per_family") or {}
    n = sum(f["n"] for f in fam.values())
    allfam = sum(f["accuracy"] * f["n"] for f in fam.values()) / n if n else None
    return {"heldout": ev["accuracy"], "families": allfam, "per_family": {k: v["accuracy"] for k, v in fam.items()}}


def run(args) -> list[dict]:
    from rulealign.artifacts import write_text_atomic

    rec, out = Path(args.recipe), Path(args.out)
    cfg = {f.stem: yaml.safe_load(f.read_text()) for f in rec.glob("*.yaml")}
    hinted = float(cfg["traces"].get("hinted_fraction", 0.0))
    sft_overrides = dict(kv.split("=", 1) for kv in args.sft or [])
    # rows an optimizer step trains on: micro-batch x accumulation (batch_rebalance splits a step's rows, it adds none)
    step_rows = (int(sft_overrides.get("per_device_train_batch_size", cfg["sft"]["per_device_train_batch_size"]))
                 * int(sft_overrides.get("gradient_accumulation_steps",
                                         cfg["sft"].get("gradient_accumulation_steps", 1))))
    lr = float(cfg["sft"]["learning_rate"])
    sft_over, grpo_over = flags(args.sft), flags(args.grpo)
    states = out / "states"
    n_states = states_n(args, hinted)
    if n_states * (1 + hinted) < max(args.budgets):
        raise SystemExit(f"budget: --states_n={n_states} gives at most {int(n_states * (1 + hinted))} teacher rows; "
                         f"the largest of --budgets asks for {max(args.budgets)}")
    out.mkdir(parents=True, exist_ok=True)
    stage(["states", "--config", str(rec / "states.yaml"), "--out", str(states), "--n", str(n_states),
           *flags(args.states)])
    tiny = out / "tiny-model"
    settings = sweep_settings(args, cfg, n_states)
    earlier = earlier_rows(out, settings, args.budgets)
    rows = []
    for b in args.budgets:
        d = out / f"b{b}"
        n = int(math.floor(b / (1 + hinted)))  # the traces stage adds round(hinted_fraction * n) hinted copies
        stage(["traces", "--config", str(rec / "traces.yaml"), "--states", str(states), "--out", str(d / "traces"),
               "--n", str(n)])
        steps = min(max(int(math.ceil(args.sft_epochs * b / step_rows)), args.min_sft_steps), args.max_sft_steps)
        common = ["--train_data", str(d / "traces"), "--eval_states", str(states), *sft_over]
        stage(["sft", "--config", str(rec / "sft.yaml"), "--model_name_or_path", str(tiny), "--output_dir",
               str(d / "sft"), "--max_steps", str(steps), *common])
        sft_m = manifest(d / "sft")
        sec_per_step = sft_m["train_seconds"] / max(sft_m["global_step"], 1)
        stage(["grpo", "--config", str(rec / "grpo.yaml"), "--model_name_or_path", str(d / "sft"), "--output_dir",
               str(d / "grpo"), "--train_data", str(states), "--eval_states", str(states),
               "--max_steps", str(args.grpo_steps), "--select_round", "false", *grpo_over])  # its steps, not rounds
        g = manifest(d / "grpo")
        grpo_s = g["train_seconds"] + g.get("prompts", {}).get("filter_seconds", 0.0)
        more = max(int(round(grpo_s / sec_per_step)), 1)
        stage(["sft", "--config", str(rec / "sft.yaml"), "--model_name_or_path", str(d / "sft"), "--output_dir",
               str(d / "sft_more"), "--max_steps", str(more), "--build_tiny_model", "false",
               "--copy_warmup_steps", "0", "--warmup_steps", "0", "--learning_rate", str(lr / 10),
               "--curve_every", "0", *common])
        more_m = manifest(d / "sft_more")
        row = {"budget": b, "traces": n, "hinted_rows": int(round(hinted * n)), "sft_steps": steps,
               "sft_passes": round(steps * step_rows / b, 2),
               "sft_minutes": round(sft_m["train_seconds"] / 60, 2), "grpo_minutes": round(grpo_s / 60, 2),
               "more_sft_steps": more, "more_sft_minutes": round(more_m["train_seconds"] / 60, 2),
               "sft": scores(d / "sft"), "grpo": scores(d / "grpo"),
               "more_sft": scores(d / "sft_more"), "settings": settings}
        rows.append(row)
        write_text_atomic(out / "budget.json", json.dumps(merged(earlier, rows), indent=2) + "\n")
    table_rows = merged(earlier, rows)
    (out / "budget.md").write_text(table(table_rows) + "\n")
    plot(table_rows, out / "budget.png")
    return rows


def sweep_settings(args, cfg: dict, n_states: int) -> dict:
    """What makes a row comparable with another: the recipe's configs and every flag of the sweep but the budgets."""
    from rulealign.artifacts import config_hash

    return {"recipe": config_hash(cfg), "states_n": n_states, "sft_epochs": args.sft_epochs,
            "min_sft_steps": args.min_sft_steps, "max_sft_steps": args.max_sft_steps, "grpo_steps": args.grpo_steps,
            "sft": args.sft or [], "grpo": args.grpo or [], "states": args.states or []}


def earlier_rows(out: Path, settings: dict, budgets: list[int]) -> list[dict]:
    """The rows of an earlier run in `out` that this one keeps in its table: made with the same settings, for the
    budgets this run does not ask for (so `--budgets 20000 60000` after `--budgets 1000 5000` tables all four). An
    earlier budget.json holding rows made otherwise is kept aside as budget.<n>.json, never overwritten."""
    path = out / "budget.json"
    if not path.is_file():
        return []
    prev = json.loads(path.read_text())
    keep = [r for r in prev if r.get("settings") == settings and r["budget"] not in budgets]
    if any(r.get("settings") != settings for r in prev):
        n = 1 + sum(1 for _ in out.glob("budget.*.json"))
        os.replace(path, out / f"budget.{n}.json")
        print(f"budget: {path} held rows made with other settings; kept as {out / f'budget.{n}.json'}")
    return keep


def merged(earlier: list[dict], rows: list[dict]) -> list[dict]:
    return sorted(earlier + rows, key=lambda r: r["budget"])


def plot(rows: list[dict], path: Path) -> None:
    """Held-out and family error against the teacher budget, one line per arm, both axes log-scaled (a relative
    error cut, GRPO's bar, is the same distance at every budget). An error of 0 is drawn at 0.01 %."""
    import matplotlib.pyplot as plt

    x = [r["budget"] for r in rows]
    fig, axes = plt.subplots(1, 2, figsize=(9, 3.4), sharey=True)
    for ax, key, title in zip(axes, ("heldout", "families"), ("held-out states", "generalization families")):
        for (arm, label), style in zip(ARMS.items(), ("o-", "s-", "^--")):
            ax.plot(x, [max(100 * (1 - r[arm][key]), 0.01) if r[arm][key] is not None else float("nan")
                        for r in rows], style, label=label)
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_xticks(x, [f"{b:,}" for b in x])
        ax.minorticks_off()
        ax.set_xlabel("teacher rows (hinted included)")
        ax.set_title(title, fontsize=10)
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("greedy error, %")
    axes[0].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


# the default sweep's largest budget: the shared states' size must not follow the budgets a run asks for, or a
# rerun with fewer of them (`--budgets 1000 5000` after the full sweep) would redraw the states and, through them,
# retrain every finished budget
STATES_FOR = 60000


def states_n(args, hinted: float) -> int:
    """Training states shared by every budget: --states_n, else enough for max(60,000, the largest budget) rows."""
    if args.states_n is not None:
        return args.states_n
    return max(int(math.ceil(max(STATES_FOR, *args.budgets) / (1 + hinted))), 1000)


def flags(pairs: list[str] | None) -> list[str]:
    return [x for kv in (pairs or []) for x in ("--" + kv.split("=", 1)[0], kv.split("=", 1)[1])]


def pct(x) -> str:
    return "–" if x is None else f"{100 * x:.2f} %"


def table(rows: list[dict]) -> str:
    head = ("| teacher rows | SFT steps (passes, min) | SFT only: held-out / families | + GRPO (min) "
            "| + same minutes of SFT |\n|---|---|---|---|---|")
    body = [f"| {r['budget']:,} | {r['sft_steps']} ({r['sft_passes']}, {r['sft_minutes']}) | "
            f"{pct(r['sft']['heldout'])} / {pct(r['sft']['families'])} | "
            f"{pct(r['grpo']['heldout'])} / {pct(r['grpo']['families'])} "
            f"({r['grpo_minutes']}) | {pct(r['more_sft']['heldout'])} / {pct(r['more_sft']['families'])} "
            f"({r['more_sft_steps']} steps, {r['more_sft_minutes']} min) |" for r in rows]
    fams = list(dict.fromkeys(f for r in rows for arm in ARMS for f in r[arm]["per_family"]))  # the stages' order
    per = [f"| teacher rows | arm | {' | '.join(fams)} |", "|---|---|" + "---|" * len(fams)]
    per += [f"| {r['budget']:,} | {label} | " + " | ".join(pct(r[arm]["per_family"].get(f)) for f in fams) + " |"
            for r in rows for arm, label in ARMS.items()]
    return "\n".join([head, *body, "", "Held-out accuracy per generalization family:", "", *per])


ARMS = {"sft": "SFT only", "grpo": "+ GRPO", "more_sft": "+ same minutes of SFT"}


def main(argv: list[str] | None = None) -> list[dict]:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--budgets", type=int, nargs="+", default=[1000, 5000, 20000, 60000])
    ap.add_argument("--recipe", default="recipes/tiny-cpu-paper")
    ap.add_argument("--out", default="runs/budget")
    ap.add_argument("--sft_epochs", type=float, default=8.0)
    ap.add_argument("--min_sft_steps", type=int, default=200)
    ap.add_argument("--max_sft_steps", type=int, default=1200)
    ap.add_argument("--grpo_steps", type=int, default=100)
    ap.add_argument("--states_n", type=int, default=None,
                    help="training states shared by every budget (default: enough for max(60,000, the largest "
                         "budget) teacher rows, the same whichever budgets a run asks for, so a rerun with fewer "
                         "reuses every finished stage)")
    ap.add_argument("--sft", nargs="*", metavar="KEY=VALUE", help="overrides of every SFT run (e.g. eval_n=500)")
    ap.add_argument("--grpo", nargs="*", metavar="KEY=VALUE", help="overrides of every GRPO run")
    ap.add_argument("--states", nargs="*", metavar="KEY=VALUE", help="overrides of the states stage (e.g. n_test=500)")
    args = ap.parse_args(argv)
    if not args.budgets or min(args.budgets) < 1:
        ap.error(f"--budgets={args.budgets}; allowed: integers >= 1")
    for name in ("sft_epochs", "min_sft_steps", "max_sft_steps", "grpo_steps", "states_n"):
        if getattr(args, name) is not None and getattr(args, name) <= 0:
            ap.error(f"--{name}={getattr(args, name)}; allowed: a number > 0")
    if args.min_sft_steps > args.max_sft_steps:
        ap.error(f"--min_sft_steps={args.min_sft_steps} > --max_sft_steps={args.max_sft_steps}")
    bad = [kv for kv in (args.sft or []) + (args.grpo or []) + (args.states or []) if "=" not in kv]
    if bad:
        ap.error(f"--states/--sft/--grpo entry {bad[0]!r}; allowed: KEY=VALUE")
    rows = run(args)
    print(table(json.loads((Path(args.out) / "budget.json").read_text())))
    return rows


if __name__ == "__main__":
    main()
