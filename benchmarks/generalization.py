"""Accuracy by generalization family through `rulealign act` (greedy, batched), side by side per checkpoint.

The families (rulealign.states.FAMILIES, published in data/generalization) cover the supported spec range:
like training, hot and negative setpoints, narrow and wide bands/margins, the unseen unit F and unit
symbols never in the training pool; their states come from the `generalization` seed stream, which no
stage trains on. `--fresh SEED` draws new states of every family from that stream instead (another root
seed than the published one), and `--states FILE.jsonl` scores any state file (e.g. from your own
generator) as one more family. `--uniform N` adds a family from a deliberately plain generator written
apart from the package's samplers: setpoint, band and margin uniform over the whole supported range,
T uniform around the safety envelope (a fifth exactly on a threshold, a fifth within 0.3 degC of one),
any a_prev, and a unit of 1-3 random ASCII letters outside the training pool. The states and every
decision are saved under --out.

    python -m benchmarks.generalization --model runs/tiny-cpu/sft runs/tiny-cpu/grpo
    python -m benchmarks.generalization --rules tank --model runs/tiny-cpu-tank/grpo   # another table's families
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

STATE_FIELDS = ("T", "T_low", "T_high", "T_safe_low", "T_safe_high", "a_prev", "unit")


def family_states(name: str, n: int, fresh: int | None) -> list[dict]:
    from rulealign.data import load_eval_set
    from rulealign.states import family_states as draw
    from rulealign.states import rows_from_columns

    if fresh is None:
        return load_eval_set(f"generalization/{name}")[:n]
    return rows_from_columns(draw(name, n, fresh), STATE_FIELDS)


def uniform_states(n: int, seed: int) -> list[dict]:
    """States from anywhere in the supported range, drawn without the package's samplers (see the module doc)."""
    import random

    from rulealign.states import LETTERS, unit_pool

    rnd, pool, out = random.Random(seed), set(unit_pool()), []
    while len(out) < n:
        s = rnd.randint(-300, 1200)  # tenths: T_set in [-30, 120]
        b = rnd.randint(5, 50)  # band in [0.5, 5]
        m = rnd.randint(b + 1, 150)  # margin in (band, 15]
        th = [s - b, s + b, s - m, s + m]
        x = rnd.random()
        if x < 0.2:
            T = rnd.choice(th)
        elif x < 0.4:
            T = rnd.choice(th) + rnd.choice([-3, -2, -1, 1, 2, 3])
        else:
            T = rnd.randint(s - m - 100, s + m + 100)
        unit = "".join(rnd.choice(LETTERS) for _ in range(rnd.randint(1, 3)))
        if unit in pool:
            continue
        out.append({"T": T / 10, "T_low": th[0] / 10, "T_high": th[1] / 10, "T_safe_low": th[2] / 10,
                    "T_safe_high": th[3] / 10, "a_prev": rnd.randint(-2, 2), "unit": unit})
    return out


def main() -> None:
    from rulealign.cli import main as cli
    from rulealign.ruletable import default_table, table_named
    from rulealign.states import FAMILIES

    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--rules", default="thermal", help="the rule table (another one: its own families, "
                                                       "rulealign.table_states.families)")
    ap.add_argument("--model", nargs="+", default=["runs/tiny-cpu/grpo"])
    ap.add_argument("--out", default="runs/generalization")
    ap.add_argument("--n", type=int, default=1000, help="states per family")
    ap.add_argument("--families", nargs="+", default=None, help="default: every family of the table")
    ap.add_argument("--fresh", type=int, default=None, help="draw the families anew with this root seed")
    ap.add_argument("--states", nargs="*", default=[], help="extra JSONL state files, each scored as a family")
    ap.add_argument("--uniform", type=int, default=0, help="add N states of the plain uniform generator")
    ap.add_argument("--uniform_seed", type=int, default=2026)
    ap.add_argument("--batch_size", type=int, default=512)
    args = ap.parse_args()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    table = table_named(args.rules)
    fields = STATE_FIELDS
    if table is default_table():
        sets = {f: family_states(f, args.n, args.fresh) for f in args.families or list(FAMILIES)}
    else:
        from rulealign.heldout import family_rows
        from rulealign.ruletable.rows import prompt_keys
        from rulealign.table_states import families

        fields = prompt_keys(table)
        sets = {f: family_rows(f, args.n, 7 if args.fresh is None else args.fresh, table)
                for f in args.families or list(families(table))}
    if args.uniform and table is not default_table():
        raise SystemExit(f"--uniform is the thermal table's plain generator; rule table {table.name}: leave it out")
    if args.uniform:
        sets["uniform_any_spec"] = uniform_states(args.uniform, args.uniform_seed)
    for p in args.states:
        sets[Path(p).stem] = [json.loads(x) for x in Path(p).read_text().splitlines() if x.strip()]
    results = []
    for name, rows in sets.items():
        inp = out / f"{name}.jsonl"
        inp.write_text("".join(json.dumps({k: r[k] for k in fields if k in r}) + "\n" for r in rows))
        for model in args.model:
            dec = out / f"{name}__{Path(model).name}.jsonl"
            t0 = time.perf_counter()
            cli(["act", "--model", model, "--input", str(inp), "--output", str(dec), "--overwrite", "true",
                 "--batch_size", str(args.batch_size), "--rules", args.rules])
            recs = [json.loads(x) for x in dec.read_text().splitlines() if x.strip()]
            results.append({"family": name, "model": model, "n": len(recs),
                            "accuracy": sum(r["agent_action"] == r["expert_action"] for r in recs) / len(recs),
                            "parsable": sum(r["agent_action"] is not None for r in recs) / len(recs),
                            "tokens": sum(r["tokens"] for r in recs) / len(recs),
                            "seconds": round(time.perf_counter() - t0, 1)})
    for model in args.model:
        mine = [r for r in results if r["model"] == model]
        n = sum(r["n"] for r in mine)
        results.append({"family": "all", "model": model, "n": n,
                        "accuracy": sum(r["accuracy"] * r["n"] for r in mine) / n,
                        "parsable": sum(r["parsable"] * r["n"] for r in mine) / n,
                        "tokens": sum(r["tokens"] * r["n"] for r in mine) / n,
                        "seconds": sum(r["seconds"] for r in mine)})
    (out / "summary.json").write_text(json.dumps(results, indent=2) + "\n")
    names = [Path(m).name for m in args.model]
    print(f"{'family':<20} {'n':>6} " + " ".join(f"{m + ' acc / parsable':>30}" for m in names))
    for fam in [*sets, "all"]:
        rs = [next(r for r in results if r["family"] == fam and r["model"] == m) for m in args.model]
        print(f"{fam:<20} {rs[0]['n']:>6} " + " ".join(
            f"{100 * r['accuracy']:>13.2f} % / {100 * r['parsable']:>7.2f} %" for r in rs))
    print(f"(states and decisions: {out}; tokens per decision: "
          + ", ".join(f"{Path(r['model']).name} {r['tokens']:.1f}" for r in results if r["family"] == "all") + ")")


if __name__ == "__main__":
    main()
