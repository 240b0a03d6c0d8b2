"""Closed-loop protocols one after another, or advanced together in one lockstep pool (`eval.lockstep_pool`)?

Runs the evaluation stage twice on the same checkpoint, the same scenarios and the same machine, one right after the
other: once with every closed-loop run on its own (protocol i, the starts, the TCLab twin, protocol iii with each
validator), once with all of them in one pool (bigger batches, fewer generate calls). Prints the wall time of each,
the ratio, and whether every metric came out the same (it must: the pool changes batching, not decisions). Saves
`<out>/lockstep_pool.json` and the two evaluation folders.

    python benchmarks/lockstep_pool.py                      # the demo's eval config and GRPO checkpoint (~11 min)
    python benchmarks/lockstep_pool.py --controller runs/tiny-cpu/sft --protocols closed_loop tclab
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import yaml

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

METRICS = ("accuracy", "first_attempt_accuracy", "format_consistency", "in_range_rate", "avg_reprompts",
           "fallback_rate", "n")


def run_metrics(folder: Path) -> dict:
    """The headline metrics of every run an evaluation saved for one controller (`<eval out>/<controller>`)."""
    runs = {}
    for s in sorted(folder.glob("*/summary.json")):
        d = json.loads(s.read_text())
        runs[s.parent.name] = {m: d.get(m) for m in METRICS}
    return runs


def run(args) -> dict:
    from rulealign.cli import main

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    base = yaml.safe_load(Path(args.config).read_text())
    name = Path(args.controller).name
    result: dict = {"controller": args.controller, "protocols": args.protocols, "arms": {}}
    for pool in (False, True):
        arm = "pooled" if pool else "one by one"
        cfg = {**base, "out": str(out / ("pooled" if pool else "sequential")), "controllers": [args.controller],
               "protocols": args.protocols, "lockstep_pool": pool, "reprompt_compare": []}
        path = out / f"eval_{'pooled' if pool else 'sequential'}.yaml"
        path.write_text(yaml.safe_dump(cfg, sort_keys=False))
        t0 = time.perf_counter()
        rc = main(["eval", "--config", str(path), "--overwrite", "true"])
        if rc:
            raise SystemExit(f"lockstep_pool: the evaluation ({arm}) failed ({rc})")
        seconds = time.perf_counter() - t0
        result["arms"][arm] = {"seconds": round(seconds, 1), "runs": run_metrics(Path(cfg["out"]) / name)}
    seq, pooled = result["arms"]["one by one"], result["arms"]["pooled"]
    result["speedup"] = round(seq["seconds"] / pooled["seconds"], 3)
    result["same_metrics"] = seq["runs"] == pooled["runs"]
    (out / "lockstep_pool.json").write_text(json.dumps(result, indent=1))
    print(f"\n{'run':<14} {'metrics one by one':<58} same in the pool")
    for r, m in seq["runs"].items():
        short = ", ".join(f"{k} {v:.4f}" if isinstance(v, float) else f"{k} {v}" for k, v in m.items()
                          if k in ("accuracy", "in_range_rate", "avg_reprompts"))
        print(f"{r:<14} {short:<58} {m == pooled['runs'].get(r)}")
    same = "every metric identical" if result["same_metrics"] else "METRICS DIFFER"
    print(f"\nwall: one by one {seq['seconds']:.0f} s, pooled {pooled['seconds']:.0f} s: {result['speedup']:.2f}x "
          f"({same}) -> {out / 'lockstep_pool.json'}")
    return result


def parse(argv: list[str] | None = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--config", default="recipes/tiny-cpu/eval.yaml", help="evaluation config to start from")
    p.add_argument("--controller", default="runs/tiny-cpu/grpo", help="checkpoint (HRBC runs beside it anyway)")
    p.add_argument("--protocols", nargs="+", default=["closed_loop", "remap", "tclab"],
                   help="closed-loop protocols to time (closed_loop brings the starts)")
    p.add_argument("--out", default="runs/bench-lockstep", help="output folder")
    return p.parse_args(argv)


if __name__ == "__main__":
    res = run(parse())
    sys.exit(0 if res["same_metrics"] else 1)
