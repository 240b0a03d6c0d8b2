"""Errors after each lagged GRPO round: every checkpoint of a GRPO run scored as the GRPO stage scores its result.

    python -m benchmarks.round_curve --run runs/tiny-cpu-paper

With `sampler_refresh_steps` equal to `save_steps` (the paper recipe: 150) each checkpoint is a round's end. Each is
scored greedily on the recipe's 2,000 held-out states (`<run>/states`, test split) and 500 states of each
generalization family, with the stage's own code (`training.evaluate_heldout`, `training.evaluate_families`); the
warm-up (`<run>/sft`) comes first. With `symbol_shuffle` a checkpoint holds its step's deal of the letter vectors;
each is scored with the saved model's deal (letter i gets vector i), so the last checkpoint scores as the stage's
result. Writes `<out>/round_curve.json` (a row per checkpoint, written after each, so an
interrupted run resumes where it stopped) and prints errors over all states and the change from the warm-up.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path
from types import SimpleNamespace


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--run", default="runs/tiny-cpu-paper", help="a recipe's output folder (states, sft, grpo)")
    ap.add_argument("--grpo", default="grpo", help="the GRPO stage's folder inside --run")
    ap.add_argument("--n", type=int, default=2000, help="held-out states")
    ap.add_argument("--family_n", type=int, default=500)
    ap.add_argument("--out", default="runs/bench/round_curve")
    args = ap.parse_args(argv)
    run = Path(args.run)
    cks = sorted((run / args.grpo).glob("checkpoint-*"), key=lambda p: int(p.name.split("-")[1]))
    if not (run / "states").exists() or not cks:
        raise SystemExit(f"--run {run}: needs {run}/states and checkpoints under {run}/{args.grpo} "
                         "(run `rulealign run recipes/tiny-cpu-paper` first)")
    from rulealign.artifacts import write_json_atomic
    from rulealign.heldout import evaluate_families, evaluate_heldout, heldout_rows
    from rulealign.models import assign_symbol_rows, load_for_inference, read_symbol_marker, symbol_vectors
    from rulealign.states import FAMILIES

    script = SimpleNamespace(eval_families=list(FAMILIES), eval_family_n=args.family_n, eval_batch_size=256,
                             max_new_tokens=160, prompt_style="compact")
    rows = heldout_rows(str(run / "states"), args.n)
    marker = read_symbol_marker(run / args.grpo) or {}
    out = Path(args.out) / "round_curve.json"
    done = json.loads(out.read_text()) if out.exists() else {}
    for path in [run / "sft", *cks]:
        if path.name in done:
            continue
        t0 = time.perf_counter()
        model, tok = load_for_inference(str(path), "cpu", dtype="float32")
        if marker.get("mode") == "shuffled":  # a checkpoint holds its step's letter deal; the saved model deals i to i
            ids = marker["token_ids"]
            assign_symbol_rows(model, ids, symbol_vectors(len(ids), model.get_input_embeddings().weight.shape[1],
                                                          marker["std"], marker["seed"]))
        held = evaluate_heldout(model, tok, rows, script.eval_batch_size, script.max_new_tokens)
        fam = evaluate_families(model, tok, script)
        row = {"heldout_accuracy": held["accuracy"], "heldout_errors": held["errors"],
               "family_errors": {k: v["errors"] for k, v in fam.items()}}
        row["errors"] = row["heldout_errors"] + sum(row["family_errors"].values())
        done[path.name] = row
        write_json_atomic(out, done)
        print(f"{path.name}: held-out {held['accuracy']:.2%}, {row['errors']} errors over "
              f"{args.n + args.family_n * len(FAMILIES)} [{time.perf_counter() - t0:.0f} s]", flush=True)
    base = done["sft"]["errors"]  # the file's keys are sorted: print in training order
    print("errors: " + " -> ".join(f"{done[p.name]['errors']}" for p in [run / "sft", *cks]))
    change = [f"step {p.name.split('-')[1]} {(done[p.name]['errors'] - base) / base:+.1%}" for p in cks]
    print("change from the warm-up: " + ", ".join(change) + f" -> {out}")


if __name__ == "__main__":
    main()
