"""The published evaluation sets in data/ are exactly what the code generates, and load as datasets."""

import json

from rulealign.data import EVAL_SETS, build_eval_sets, eval_set_path, load_eval_set
from rulealign.states import expert_of_row


def test_published_sets_match_the_generator(tmp_path):
    build_eval_sets(tmp_path)
    for name in EVAL_SETS:
        assert (tmp_path / name / "states.jsonl").read_text() == eval_set_path(name).read_text(), name
        assert (tmp_path / name / "README.md").read_text() == (eval_set_path(name).parent / "README.md").read_text()


def test_benchmark_set_labels_and_loading():
    rows = load_eval_set("benchmark")
    assert len(rows) == 1500
    assert all(expert_of_row(r) == (r["expert_action"], r["rule"]) for r in rows)
    from datasets import load_dataset

    ds = load_dataset("json", data_files=str(eval_set_path("benchmark")), split="train")
    assert len(ds) == 1500 and ds[0] == json.loads(eval_set_path("benchmark").read_text().splitlines()[0])
