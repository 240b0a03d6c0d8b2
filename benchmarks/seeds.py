"""A recipe under several recipe seeds, and its bars per seed, side by side.

    python -m benchmarks.seeds --recipe recipes/tiny-cpu-tank --seeds 0 1
    python -m benchmarks.seeds --recipe recipes/tiny-cpu-paper --seeds 0 1 2 --collect_only

Each seed is `rulealign run RECIPE --seed N` (seed 0: the recipe as written; N > 0 shifts every seed field by
1000·N and writes under `<out>-seed<N>`), in its own process, its output in `<out>/seed<N>.log`. The runner skips
every stage that is still fresh, so a finished seed is not rerun and an interrupted one resumes at its first
unfinished stage. After each seed the table is rewritten (`<out>/seeds.json`, `<out>/seeds.md`, atomically), from
the files each run saved: its report's `report.json`, the GRPO stage's `heldout_eval.json` and the runner's stage
stamps (the wall time: the seconds of each stage's last run, added). `--collect_only` tables the runs already on
disk. The bars (issue #47 and #48): every held-out family ≥ 99.5 % with ≥ 99.9 % parsable answers, the closed loop's
Acc ≥ 99.5 %, and where the recipe has them, GRPO cutting the warm-up's errors over the held-out and family states by
≥ 50 % and the distilled Reprompt Agent fixing ≥ 80 % of protocol (i)'s wrong first answers, ≥ 20 points above the
best plain retry.
"""

from __future__ import annotations

import argparse
import json
import platform
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

BARS = {"family": 0.995, "family_format": 0.999, "closed_loop": 0.995, "grpo_cut": 0.5, "distilled": 0.8,
        "distilled_margin": 0.2}


JUDGED = ("families", "closed_loop", "grpo_cut", "distilled")


def host() -> str:
    """The CPU model and whether it has AVX-512 (the two host kinds round differently)."""
    name, avx512 = platform.processor() or platform.machine(), False
    try:
        text = Path("/proc/cpuinfo").read_text()
        first = dict(line.split(":", 1) for line in text.split("\n\n")[0].splitlines() if ":" in line)
        first = {k.strip(): v.strip() for k, v in first.items()}
        name = (f"{first.get('model name', name)}, CPU family {first.get('cpu family', '?')} "
                f"model {first.get('model', '?')}")
        avx512 = " avx512f" in text
    except OSError:
        pass
    return f"{name}, {'AVX-512' if avx512 else 'AVX2 only'}"


def _families(res: dict[str, Any]) -> dict[str, dict[str, float]]:
    """family -> {accuracy, format, n} of a controller's generalization result (thermal or rule-table report)."""
    gen = res.get("generalization") or {}
    if "per_family" in gen:
        return {f: {"accuracy": v["accuracy"], "format": v.get("format_rate", 1.0), "n": v.get("n", 0)}
                for f, v in gen["per_family"].items()}
    return {k.split(":", 1)[1]: {"accuracy": v.get("first_attempt_accuracy", v.get("accuracy")),
                                 "format": v.get("format_consistency", 1.0), "n": v.get("n", 0)}
            for k, v in gen.items() if k.startswith("set:")}


def _grpo_cut(stage_dir: Path, families: tuple[str, ...] | None = None) -> dict[str, Any] | None:
    """Errors of the GRPO stage's input and result over its held-out and family states (its heldout_eval.json):
    every family it scored, or those named in `families`."""
    p = stage_dir / "heldout_eval.json"
    if not p.is_file():
        return None
    d = json.loads(p.read_text())
    n = d.get("n", 0)

    def kept(per: dict | None) -> list[dict]:
        return [v for f, v in (per or {}).items() if families is None or f in families]

    before = round(n * d.get("error_rate_before", 0.0)) + sum(
        round(v["n"] * (1 - v["accuracy"])) for v in kept(d.get("per_family_before")))
    after = round(n * d.get("error_rate_after", 1 - d.get("accuracy", 1.0))) + sum(
        round(v["n"] * (1 - v["accuracy"])) for v in kept(d.get("per_family")))
    states = n + sum(v["n"] for v in kept(d.get("per_family")))
    return {"errors_before": before, "errors_after": after, "states": states,
            "cut": (before - after) / before if before else None}


def _reprompt(report: dict[str, Any]) -> dict[str, Any] | None:
    """Protocol (i)'s wrong first answers replayed: the distilled agent greedy, and the best plain retry."""
    compare = report.get("_reprompt_compare") or []
    rows = [r for r in compare if r.get("source") == "closed_loop"]
    if not rows or not rows[0].get("wrong_first"):
        return {"wrong_first": 0} if compare else None  # compared, but protocol (i) had no wrong first answer
    dist = [r["reprompt_success_rate"] for r in rows if r["arm"] == "distilled" and r["retry_temperature"] == 0.0]
    plain = [r["reprompt_success_rate"] for r in rows if r["arm"] == "empty"]
    return {"wrong_first": rows[0]["wrong_first"], "distilled": dist[0] if dist else None,
            "best_plain_retry": max(plain) if plain else None}


def summarize(recipe: Path, seed: int, judged: tuple[str, ...] = ("families", "closed_loop"),
              cut_families: tuple[str, ...] | None = None) -> dict[str, Any]:
    """One seed's row, from the files its run saved (a run not finished: the stages it has, `finished` false)."""
    from rulealign.runner import load_pipeline, seeded_spec

    spec = seeded_spec(recipe, load_pipeline(recipe), seed)
    root = Path(spec["out"])
    stamps = {p.stem: json.loads(p.read_text()) for p in sorted((root / ".stamps").glob("*.json"))}
    names = [st["name"] for st in spec["stages"]]
    row: dict[str, Any] = {"seed": seed, "out": str(root), "finished": all(n in stamps for n in names),
                           "wall_s": round(sum(stamps[n].get("seconds", 0.0) for n in names if n in stamps), 1)}
    report_path = Path(spec.get("report") or root / "report") / "report.json"
    if report_path.is_file():
        report = json.loads(report_path.read_text())
        main = report.get("_main", "grpo")
        res = report.get(main) or {}
        fams = _families(res)
        if fams:
            low = min(fams, key=lambda f: fams[f]["accuracy"])
            n_all = sum(v["n"] for v in fams.values()) or 1
            row["families"] = {"lowest": low, "lowest_accuracy": fams[low]["accuracy"],
                               "all": sum(v["accuracy"] * v["n"] for v in fams.values()) / n_all,
                               "format": min(v["format"] for v in fams.values()), "n": n_all,
                               "per_family": fams}
        loop = res.get("closed_loop")
        if loop:
            row["closed_loop"] = {"accuracy": loop["accuracy"], "first_attempt": loop["first_attempt_accuracy"],
                                  "fallback": loop.get("fallback_rate"),
                                  "format": loop.get("format_consistency", loop.get("format_rate")),
                                  "in_range": loop.get("in_range_rate"),
                                  "hrbc_in_range": (report.get("hrbc") or {}).get("closed_loop", {}).get(
                                      "in_range_rate")}
        rep = _reprompt(report)
        if rep is not None:
            row["reprompt"] = rep
    grpo = [st for st in spec["stages"] if st["kind"] == "grpo"]
    if grpo:
        cut = _grpo_cut(Path(grpo[-1]["output"]), cut_families)
        if cut:
            row["grpo"] = cut
    row["bars"] = {k: v for k, v in bars(row).items() if k in judged}
    return row


def bars(row: dict[str, Any]) -> dict[str, bool]:
    """Each bar the row has the numbers for: met or not."""
    out: dict[str, bool] = {}
    if "families" in row:
        out["families"] = (row["families"]["lowest_accuracy"] >= BARS["family"]
                           and row["families"]["format"] >= BARS["family_format"])
    if "closed_loop" in row:
        out["closed_loop"] = row["closed_loop"]["accuracy"] >= BARS["closed_loop"]
    g = row.get("grpo")
    if g and g.get("cut") is not None:
        out["grpo_cut"] = g["cut"] >= BARS["grpo_cut"]
    r = row.get("reprompt")
    if r and r.get("wrong_first") and r.get("distilled") is not None:
        out["distilled"] = (r["distilled"] >= BARS["distilled"]
                            and r["distilled"] - (r.get("best_plain_retry") or 0.0) >= BARS["distilled_margin"])
    return out


def _pct(v: Any, digits: int = 2) -> str:
    return "–" if v is None else f"{100 * v:.{digits}f} %"


def markdown(recipe: Path, rows: list[dict[str, Any]], host_name: str) -> str:
    lines = [f"# `{recipe}` by recipe seed", "", f"Host: {host_name}. Bars: families, every family ≥ 99.5 % (≥ 99.9 % "
             "parsable); closed_loop, Acc ≥ 99.5 %; grpo_cut, GRPO's error cut over its held-out and family states "
             "≥ 50 %; distilled, the distilled Reprompt Agent fixing ≥ 80 % of protocol (i)'s wrong first answers, "
             "≥ 20 points above the best plain retry.", "",
             "| seed | wall | families: lowest / all (parsable) | closed loop: Acc / first attempt / fallback | "
             "in range (HRBC) | GRPO errors before → after | distilled / best plain retry (wrong first) | bars |",
             "|---|---|---|---|---|---|---|---|"]
    for r in rows:
        f, c, g, p = r.get("families"), r.get("closed_loop"), r.get("grpo"), r.get("reprompt")
        fam = (f"{_pct(f['lowest_accuracy'])} ({f['lowest']}) / {_pct(f['all'])} ({_pct(f['format'])})"
               if f else "–")
        loop = f"{_pct(c['accuracy'])} / {_pct(c['first_attempt'])} / {_pct(c['fallback'])}" if c else "–"
        irr = f"{_pct(c['in_range'], 1)} ({_pct(c['hrbc_in_range'], 1)})" if c else "–"
        cut = (f"{g['errors_before']} → {g['errors_after']} of {g['states']}"
               + (f" ({-100 * g['cut']:+.1f} %)" if g.get("cut") is not None else "") if g else "–")
        rep = ("–" if not p else "no wrong first answer" if not p.get("wrong_first") else
               f"{_pct(p.get('distilled'), 1)} / {_pct(p.get('best_plain_retry'), 1)} ({p['wrong_first']})")
        met = ", ".join(f"{k} {'✓' if v else '✗'}" for k, v in r["bars"].items()) or "–"
        wall = f"{r['wall_s'] / 60:.1f} min" + ("" if r["finished"] else " (unfinished)")
        lines.append(f"| {r['seed']} | {wall} | {fam} | {loop} | {irr} | {cut} | {rep} | {met} |")
    return "\n".join(lines) + "\n"


def write(out: Path, recipe: Path, rows: list[dict[str, Any]], host_name: str) -> None:
    from rulealign.artifacts import write_json_atomic, write_text_atomic

    write_json_atomic(out / "seeds.json", {"recipe": str(recipe), "host": host_name, "bars": BARS, "rows": rows})
    write_text_atomic(out / "seeds.md", markdown(recipe, rows, host_name))


def main(argv: list[str] | None = None) -> list[dict[str, Any]]:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--recipe", default="recipes/tiny-cpu", help="a recipe folder with pipeline.yaml")
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1], help="recipe seeds (integers >= 0)")
    ap.add_argument("--out", default=None, help="where the table goes (default: runs/seeds/<recipe name>)")
    ap.add_argument("--collect_only", action="store_true", help="table the runs on disk; run nothing")
    ap.add_argument("--bars", nargs="+", default=["families", "closed_loop"], choices=JUDGED,
                    help="the bars judged per seed (the rule tables' issue: families, closed_loop; the paper "
                         "recipe's: closed_loop grpo_cut distilled)")
    ap.add_argument("--cut_families", nargs="+", default=None,
                    help="the families GRPO's error cut counts beside its held-out states (default: every family "
                         "the stage scored)")
    args = ap.parse_args(argv)
    recipe = Path(args.recipe)
    if not (recipe / "pipeline.yaml").is_file():
        raise SystemExit(f"--recipe {recipe}: no pipeline.yaml there; allowed: a recipe folder, e.g. "
                         f"{sorted(str(p.parent) for p in Path('recipes').glob('*/pipeline.yaml'))}")
    bad = [s for s in args.seeds if s < 0]
    if bad:
        raise SystemExit(f"--seeds {bad[0]}; allowed: integers >= 0")
    out = Path(args.out or f"runs/seeds/{recipe.name}")
    host_name = host()
    rows: list[dict[str, Any]] = []
    for seed in args.seeds:
        if not args.collect_only:
            log = out / f"seed{seed}.log"
            out.mkdir(parents=True, exist_ok=True)
            print(f"seeds: {recipe} seed {seed} (log {log})", flush=True)
            t0 = time.perf_counter()
            with open(log, "a") as fh:
                rc = subprocess.call([sys.executable, "-m", "rulealign.cli", "run", str(recipe), "--seed", str(seed)],
                                     stdout=fh, stderr=subprocess.STDOUT)
            print(f"seeds: seed {seed} exited {rc} after {time.perf_counter() - t0:.0f} s", flush=True)
        rows.append(summarize(recipe, seed, tuple(args.bars),
                              tuple(args.cut_families) if args.cut_families else None))
        write(out, recipe, rows, host_name)
    print(markdown(recipe, rows, host_name))
    return rows


if __name__ == "__main__":
    main()
