"""The fixed evaluation sets published in `data/` (small JSONL files with dataset cards).

Anyone (any API model too) can be scored on exactly these states without running the pipeline:

    from rulealign.data import load_eval_set
    rows = load_eval_set("benchmark")                 # protocol (ii): 1,500 states
    datasets.load_dataset("json", data_files="data/benchmark/states.jsonl")   # the same, as a Dataset

`python -m rulealign.data` rebuilds every set from its seed stream; a test checks that the files in the
repository are exactly what the code generates.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path
from typing import Any

DATA_DIR = Path(__file__).resolve().parents[1] / "data"


def _benchmark() -> list[dict[str, Any]]:
    from .states import benchmark_rows

    return benchmark_rows(1500, 7, 2.0, 5.0)


FAMILY_SET_SIZE = 1000
FAMILY_SEED = 7  # root seed of the published families (the `generalization` stream)


def _family(name: str) -> Callable[[], list[dict[str, Any]]]:
    def build() -> list[dict[str, Any]]:
        from .states import STATE_KEYS, family_states, rows_from_columns

        return rows_from_columns(family_states(name, FAMILY_SET_SIZE, FAMILY_SEED), ("family", "T_set", *STATE_KEYS))

    return build


def _family_sets() -> dict[str, tuple[Callable[[], list[dict[str, Any]]], str]]:
    from .states import FAMILIES

    return {f"generalization/{name}": (_family(name), f"Generalization family `{name}` (docs/method.md §2, §7): "
                                       f"{desc}. {FAMILY_SET_SIZE} states of the `generalization` seed stream (root "
                                       "seed 7), which no stage trains on.")
            for name, (desc, _, _) in FAMILIES.items()}


# name -> (builder, card text)
EVAL_SETS: dict[str, tuple[Callable[[], list[dict[str, Any]]], str]] = {
    "benchmark": (_benchmark, "Protocol (ii) of docs/method.md §7: 1,500 rule-labelled states of the `benchmark` seed "
                  "stream (root seed 7), band 2, margin 5, unit Q; HRBC trajectories of paper and feasible scenarios "
                  "plus states on and near every threshold. Every model is scored on these same states."),
    **_family_sets(),
}


def eval_set_path(name: str) -> Path:
    return DATA_DIR / name / "states.jsonl"


def eval_set_file(name_or_path: str) -> Path:
    """The states.jsonl of a published evaluation set (by name, see EVAL_SETS) or a path given as it is."""
    p = eval_set_path(name_or_path) if name_or_path in EVAL_SETS else Path(name_or_path)
    if not p.is_file():
        raise FileNotFoundError(f"evaluation set {name_or_path!r}: {p} not found; allowed names: {sorted(EVAL_SETS)} "
                                "or the path of a states.jsonl")
    return p


def load_eval_set(name_or_path: str) -> list[dict[str, Any]]:
    """Rows of a published evaluation set, by name (see EVAL_SETS) or by the path of its states.jsonl."""
    p = eval_set_file(name_or_path)
    with open(p) as f:
        return [json.loads(line) for line in f if line.strip()]


def _card(name: str, text: str, rows: list[dict[str, Any]]) -> str:
    from collections import Counter

    rules = Counter(r["rule"] for r in rows)
    return (f"---\nlicense: apache-2.0\npretty_name: rulealign {name}\n---\n\n# rulealign evaluation set: {name}\n\n"
            f"{text}\n\nRows: {len(rows)}. Fields: {', '.join(rows[0])}. Temperatures are one-decimal values as "
            "shown to the model; `expert_action` and `rule` are the rules' answer on those values (integer tenths).\n\n"
            "Rule shares: " + ", ".join(f"{r} {c / len(rows):.3f}" for r, c in sorted(rules.items())) + "\n\n"
            "Rebuild: `python -m rulealign.data` (the test suite checks the files equal the generated sets).\n")


def build_eval_sets(out: Path = DATA_DIR) -> list[Path]:
    from .artifacts import write_jsonl_atomic
    from .states import expert_of_row

    written = []
    for name, (build, text) in EVAL_SETS.items():
        rows = build()
        for r in rows:
            r["expert_action"], r["rule"] = expert_of_row(r)
        folder = out / name
        folder.mkdir(parents=True, exist_ok=True)
        write_jsonl_atomic(folder / "states.jsonl", rows)
        (folder / "README.md").write_text(_card(name, text, rows))
        written.append(folder)
    return written


if __name__ == "__main__":
    for p in build_eval_sets():
        print(f"data: wrote {p}")
