"""Iterated self-training on reward-verified answers (expert iteration / ReST-EM for the action agent, no teacher):
how far does the verified reward take the paper-budget warm-up when it is used as a filter, round after round?

Round k: the round k-1 agent (round 0: `--model`) answers `--n` fresh training states, greedily, with up to
`--samples` sampled tries where it is wrong (`self_train.py`); the answers the verified reward scores `correct` (the
right action through the rules' own reasoning lines, computed from the state: no teacher call) are kept, and the
agent is fine-tuned on them alone (`rulealign sft` with `--sft_config`, `--max_steps`, `--learning_rate`, no drills,
no warm-up), which also scores it on the held-out states and families. Each round draws its own states: round k
answers training states [start + (k-1) n, start + k n).

    python benchmarks/self_train_rounds.py --model runs/tiny-cpu-paper/sft --traces runs/tiny-cpu-paper/traces \\
        --states runs/tiny-cpu-paper/states --rounds 5 --n 3000 --start 5000 --out runs/self_train_rounds

Writes OUT/rounds.json (one row a round, round 0 the input agent), OUT/rounds.md and OUT/rounds.png (held-out
error by round, overall and per family). Every round keeps its folders (OUT/r<k>_rows, OUT/r<k>_sft); a rerun with
the same settings resumes after the last finished round. README (Not yet done) has what it gave.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parent))

SETTINGS = ("model", "traces", "states", "n", "start", "samples", "sft_config", "max_steps", "learning_rate", "sft",
            "seed")


def heldout(folder: Path) -> dict | None:
    f = folder / "heldout_eval.json"
    return json.loads(f.read_text()) if f.is_file() else None


def families_error(ev: dict) -> tuple[int, int]:
    fam = ev.get("per_family") or {}
    return sum(v["errors"] for v in fam.values()), sum(v["n"] for v in fam.values())


def row(k: int, folder: Path, ev: dict, stats: dict | None, seconds: float | None) -> dict:
    fam_err, fam_n = families_error(ev)
    return {"round": k, "checkpoint": str(folder), "heldout_accuracy": ev["accuracy"], "heldout_errors": ev["errors"],
            "heldout_n": ev["n"], "format_rate": ev.get("format_rate"),
            "families": {f: v["accuracy"] for f, v in sorted((ev.get("per_family") or {}).items())},
            "errors_all": ev["errors"] + fam_err, "n_all": ev["n"] + fam_n,
            "states_answered": stats and stats["states"], "kept": stats and stats["kept"],
            "seconds": seconds}


def table(rows: list[dict]) -> str:
    fams = list(rows[0]["families"]) if rows else []
    base = rows[0]["errors_all"] if rows else 0
    head = ("| round | states answered → kept (verified) | held-out | " + " / ".join(fams)
            + " | errors in all | change from round 0 | minutes |")
    out = [head, "|" + "---|" * 7]
    for r in rows:
        change = "–" if r["round"] == 0 or not base else f"{100 * (r['errors_all'] - base) / base:+.1f} %"
        kept = "–" if r["kept"] is None else f"{r['states_answered']:,} → {r['kept']:,}"
        fam = " / ".join(f"{100 * r['families'][f]:.1f}" for f in fams)
        mins = "–" if r["seconds"] is None else f"{r['seconds'] / 60:.1f}"
        out.append(f"| {r['round']} | {kept} | {100 * r['heldout_accuracy']:.2f} % | {fam} | "
                   f"{r['errors_all']:,} of {r['n_all']:,} | {change} | {mins} |")
    return "\n".join(out) + "\n"


def plot(rows: list[dict], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ks = [r["round"] for r in rows]
    fig, ax = plt.subplots(figsize=(7, 4))
    ax.plot(ks, [100 * (1 - r["heldout_accuracy"]) for r in rows], "o-", lw=2, label="held-out")
    for f in rows[0]["families"]:
        ax.plot(ks, [100 * (1 - r["families"][f]) for r in rows], ".--", lw=1, label=f)
    ax.set_xlabel("self-training round (0: the input agent)")
    ax.set_ylabel("greedy error (%)")
    ax.set_xticks(ks)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, ncol=2)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main(argv: list[str] | None = None) -> list[dict]:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--model", required=True, help="round 0's agent (a checkpoint folder with heldout_eval.json)")
    ap.add_argument("--traces", required=True, help="the teacher traces it was trained on (their states are skipped)")
    ap.add_argument("--states", required=True, help="a states dataset: its train split gives the fresh states, its "
                                                    "test split the held-out ones")
    ap.add_argument("--out", required=True)
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--n", type=int, default=3000, help="training states answered a round")
    ap.add_argument("--start", type=int, default=5000, help="first training state of round 1")
    ap.add_argument("--samples", type=int, default=2, help="sampled tries on the states answered wrong greedily")
    ap.add_argument("--sft_config", default="recipes/tiny-cpu-paper/sft.yaml")
    ap.add_argument("--max_steps", type=int, default=200, help="SFT steps a round")
    ap.add_argument("--learning_rate", type=float, default=2e-4)
    ap.add_argument("--sft", nargs="*", default=[], metavar="KEY=VALUE", help="more SFT overrides")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)
    for name in ("rounds", "n", "max_steps"):
        if getattr(args, name) < 1:
            ap.error(f"--{name}={getattr(args, name)}; allowed: an integer >= 1")
    if args.start < 0 or args.samples < 0:
        ap.error(f"--start={args.start}, --samples={args.samples}; allowed: integers >= 0")
    bad = [kv for kv in args.sft if "=" not in kv]
    if bad:
        ap.error(f"--sft {bad[0]!r}; allowed: KEY=VALUE pairs (SFT config fields)")
    from datasets import load_from_disk

    n_train = len(load_from_disk(args.states)["train"])
    if args.start + args.rounds * args.n > n_train:
        ap.error(f"--start={args.start} + --rounds={args.rounds} x --n={args.n} needs "
                 f"{args.start + args.rounds * args.n} training states; {args.states} has {n_train}")
    ev0 = heldout(Path(args.model))
    if ev0 is None:
        ap.error(f"--model={args.model}: no heldout_eval.json (score it with the SFT stage's eval_states first)")

    import self_train
    from budget import flags, stage

    from rulealign.artifacts import write_json_atomic

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    settings = {k: getattr(args, k) for k in SETTINGS}
    saved = out / "settings.json"
    if saved.is_file() and json.loads(saved.read_text()) != settings:
        raise SystemExit(f"self_train_rounds: {out} holds rounds made with other settings ({saved}); "
                         "choose another --out")
    write_json_atomic(saved, settings)
    rows = [row(0, Path(args.model), ev0, None, None)]
    prev = Path(args.model)
    for k in range(1, args.rounds + 1):
        data, sft = out / f"r{k}_rows", out / f"r{k}_sft"
        done = out / f"r{k}.json"
        if done.is_file() and heldout(sft) is not None:  # finished earlier: resume after it
            rows.append(json.loads(done.read_text()))
            prev = sft
            print(f"self_train_rounds: round {k} is done ({sft}), skipping", flush=True)
            continue
        t0 = time.perf_counter()
        stats = self_train.main(["--model", str(prev), "--traces", args.traces, "--states", args.states,
                                 "--n", str(args.n), "--start", str(args.start + (k - 1) * args.n),
                                 "--samples", str(args.samples), "--seed", str(args.seed), "--self_only",
                                 "--out", str(data)])  # --self_only: stops when it keeps no answer
        stage(["sft", "--config", args.sft_config, "--model_name_or_path", str(prev), "--train_data", str(data),
               "--eval_states", args.states, "--output_dir", str(sft), "--max_steps", str(args.max_steps),
               "--learning_rate", str(args.learning_rate), "--build_tiny_model", "false",
               "--copy_warmup_steps", "0", "--warmup_steps", "0", "--curve_every", "0", *flags(args.sft)])
        r = row(k, sft, heldout(sft), stats, round(time.perf_counter() - t0, 1))
        write_json_atomic(done, r)
        rows.append(r)
        prev = sft
        print(f"self_train_rounds: round {k}: held-out {100 * r['heldout_accuracy']:.2f} %, errors in all "
              f"{r['errors_all']} (round 0: {rows[0]['errors_all']})", flush=True)
    write_json_atomic(out / "rounds.json", rows)
    (out / "rounds.md").write_text(table(rows))
    plot(rows, out / "rounds.png")
    print(table(rows))
    return rows


if __name__ == "__main__":
    main()
