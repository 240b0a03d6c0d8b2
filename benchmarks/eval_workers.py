"""Closed-loop evaluation in one process, or its episodes split over worker processes (`eval.workers`)?

Runs the evaluation stage's closed-loop protocols (protocol i with the starts, protocol iii with each validator,
in one lockstep pool) on each given checkpoint, side by side on the same machine, once in this process and once
with `--workers` processes (each with cpu_count // workers torch threads). Prints the wall time of each arm per
checkpoint, the ratio, and whether every metric came out the same (it must for greedy retries: the shards change
batching and threads, not decisions). Saves `<out>/eval_workers.json` and the evaluation folders.

    python benchmarks/eval_workers.py --controllers runs/tiny-cpu-paper/refresh runs/tiny-cpu-paper/sft@closed_loop

A controller entry may limit its protocols as in an evaluation config (`PATH@closed_loop`); else `--protocols`.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import yaml

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from lockstep_pool import run_metrics  # noqa: E402  (the same metrics, read the same way)


def run(args) -> dict:
    from rulealign.cli import main

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    base = yaml.safe_load(Path(args.config).read_text())
    result: dict = {"controllers": args.controllers, "protocols": args.protocols, "workers": args.workers,
                    "arms": {}}
    for workers in (1, args.workers):
        arm = f"workers {workers}"
        result["arms"][arm] = {}
        for controller in args.controllers:
            path_, _, only = controller.partition("@")
            name = Path(path_).name
            folder = out / f"w{workers}"
            cfg = {**base, "out": str(folder), "controllers": [f"{path_}@{only or ','.join(args.protocols)}"],
                   "protocols": args.protocols, "lockstep_pool": True, "reprompt_compare": [],
                   "reprompt_compare_controllers": [],
                   "workers": workers}
            cfg_file = out / f"eval_w{workers}_{name}.yaml"
            cfg_file.write_text(yaml.safe_dump(cfg, sort_keys=False))
            t0 = time.perf_counter()
            rc = main(["eval", "--config", str(cfg_file), "--overwrite", "true"])
            if rc:
                raise SystemExit(f"eval_workers: the evaluation of {controller} ({arm}) failed ({rc})")
            seconds = time.perf_counter() - t0
            result["arms"][arm][controller] = {"seconds": round(seconds, 1), "runs": run_metrics(folder / name)}
    one, many = result["arms"]["workers 1"], result["arms"][f"workers {args.workers}"]
    result["same_metrics"] = all(one[c]["runs"] == many[c]["runs"] for c in args.controllers)
    t1, tn = (sum(a[c]["seconds"] for c in args.controllers) for a in (one, many))
    result["speedup"] = round(t1 / tn, 3)
    (out / "eval_workers.json").write_text(json.dumps(result, indent=1))
    print(f"\n{'controller':<40} {'1 process':>10} {f'{args.workers} workers':>10} {'ratio':>7}  same metrics")
    for c in args.controllers:
        a, b = one[c]["seconds"], many[c]["seconds"]
        print(f"{c:<40} {a:>9.0f}s {b:>9.0f}s {a / b:>6.2f}x  {one[c]['runs'] == many[c]['runs']}")
    same = "every metric identical" if result["same_metrics"] else "METRICS DIFFER"
    print(f"\nall: {t1:.0f} s in one process, {tn:.0f} s with {args.workers} workers: {result['speedup']:.2f}x "
          f"({same}) -> {out / 'eval_workers.json'}")
    return result


def parse(argv: list[str] | None = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--config", default="recipes/tiny-cpu-paper/eval.yaml", help="evaluation config to start from")
    p.add_argument("--controllers", nargs="+", default=["runs/tiny-cpu-paper/refresh"], help="checkpoints")
    p.add_argument("--protocols", nargs="+", default=["closed_loop", "remap"],
                   help="closed-loop protocols to time (closed_loop brings the starts)")
    p.add_argument("--workers", type=int, default=2, help="worker processes of the second arm")
    p.add_argument("--out", default="runs/bench/eval_workers", help="output folder")
    return p.parse_args(argv)


if __name__ == "__main__":
    res = run(parse())
    sys.exit(0 if res["same_metrics"] else 1)
