"""Reprompt success on held-out failures for the distilled Reprompt Agent, the rule teacher and an empty
hint, in one run (the same comparison the reprompt stage writes to reprompt_eval.json).

    python -m benchmarks.reprompt_compare --recipe_dir runs/tiny-cpu --retry_temperatures 0 1

Does an action agent read hints? `--model DIR` replays the wrong answers of the checkpoint's own saved held-out
decisions (DIR/heldout_decisions.jsonl, written by the SFT and GRPO stages) with the rule teacher's hints and a
plain retry (no distilled agent needed):

    python -m benchmarks.reprompt_compare --model runs/tiny-cpu-paper/grpo
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from datasets import load_from_disk

from rulealign.reprompting import (
    EmptyRepromptAgent,
    ModelRepromptAgent,
    TeacherRepromptAgent,
    compare_reprompters,
    save_comparison,
    wrong_answers,
)
from rulealign.teachers import RuleTeacher


def _save(args: argparse.Namespace, summary: dict, records: list[dict]) -> None:
    if args.out:
        save_comparison(Path(args.out), summary, records, vars(args))
        print(f"records and summary: {args.out}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--recipe_dir", default="runs/tiny-cpu")
    ap.add_argument("--model", default=None, help="replay this checkpoint's saved held-out wrong answers instead")
    ap.add_argument("--n", type=int, default=1000,
                    help="profiled held-out failures to replay (recipe mode); held-out decisions to read (--model)")
    ap.add_argument("--out", default=None, help="also save the per-failure records and the summary to this folder")
    ap.add_argument("--n_max", type=int, default=3)
    ap.add_argument("--retry_temperatures", type=float, nargs="+", default=[0.0, 1.0])
    args = ap.parse_args()
    if args.model:
        path = Path(args.model) / "heldout_decisions.jsonl"
        if not path.is_file():
            raise SystemExit(f"--model {args.model}: no {path.name} (an SFT or GRPO stage's output folder has one)")
        rows = [json.loads(line) for line in path.read_text().splitlines()][: args.n]
        fails = wrong_answers(rows, [r["completion"] for r in rows], [r["agent_action"] for r in rows], "heldout")
        res, recs = compare_reprompters(args.model, {"rule_teacher": TeacherRepromptAgent(RuleTeacher()),
                                                     "empty": EmptyRepromptAgent()}, fails, args.n_max,
                                        args.retry_temperatures)
        res = {"model": args.model, "heldout": len(rows), **res}
        _save(args, res, recs)
        print(json.dumps(res, indent=2))
        return
    d = Path(args.recipe_dir)
    held = load_from_disk(str(d / "profile"))["heldout"].to_list()[: args.n]
    res, recs = compare_reprompters(str(d / "grpo"), {"distilled": ModelRepromptAgent.from_path(str(d / "reprompt")),
                                                  "rule_teacher": TeacherRepromptAgent(RuleTeacher()),
                                                  "empty": EmptyRepromptAgent()},
                                    held, args.n_max, args.retry_temperatures)
    _save(args, res, recs)
    print(json.dumps(res, indent=2))


if __name__ == "__main__":
    main()
