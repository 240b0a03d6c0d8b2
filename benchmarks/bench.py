"""Throughput benchmarks, printed side by side in one run.

    python benchmarks/bench.py [--only states,...]

- states: generating + labelling 1,000,000 states (no prompts); rendering prompts for 100,000.
- (later sections add the lockstep evaluator against sequential episodes and per-decision latency.)
"""

from __future__ import annotations

import argparse
import platform
import time

import numpy as np


def timed(fn, repeat: int = 3) -> float:
    best = float("inf")
    for _ in range(repeat):
        t = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t)
    return best


def bench_states() -> list[tuple[str, float, str]]:
    from pipeline.stages.states import sample_states, states_to_columns

    arr = sample_states(100_000, 0)
    rows = [
        ("generate+label 1,000,000 states", timed(lambda: sample_states(1_000_000, 7)), "target < 5 s"),
        ("render 100,000 compact prompts",
         timed(lambda: states_to_columns(arr, ["Q"], "compact", 0)), "target < 10 s"),
        ("render 100,000 full prompts", timed(lambda: states_to_columns(arr, ["Q"], "full", 0)), "target < 10 s"),
    ]
    return rows


SECTIONS = {"states": bench_states}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--only", default=",".join(SECTIONS), help=f"comma list of {list(SECTIONS)}")
    args = ap.parse_args()
    import os

    print(f"machine: {platform.machine()} {platform.processor() or ''} cores={os.cpu_count()} "
          f"python={platform.python_version()} numpy={np.__version__}")
    print(f"{'benchmark':<48} {'seconds':>10}  note")
    for name in args.only.split(","):
        for label, secs, note in SECTIONS[name]():
            print(f"{label:<48} {secs:>10.3f}  {note}")


if __name__ == "__main__":
    main()
