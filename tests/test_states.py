import json

import numpy as np
import pytest
from datasets import DatasetDict, load_from_disk
from reference import reference_rule

from rulealign.cli import main
from rulealign.rules import RULES

COLUMNS = {"T", "T_set", "T_low", "T_high", "T_safe_low", "T_safe_high", "T_out", "a_prev", "expert_action", "rule",
           "unit", "prompt"}


@pytest.fixture(scope="module")
def states_dir(tmp_path_factory):
    out = tmp_path_factory.mktemp("s") / "states"
    assert main(["states", "--n", "20000", "--n_test", "3000", "--seed", "7", "--out", str(out)]) == 0
    return out


def test_columns_and_labels_recomputed(states_dir):
    dd = load_from_disk(str(states_dir))
    assert set(dd) == {"train", "test"} and len(dd["train"]) == 20000 and len(dd["test"]) == 3000
    for split in dd.values():
        assert COLUMNS <= set(split.column_names)
        cols = split.select_columns(["T", "T_low", "T_high", "T_safe_low", "T_safe_high", "a_prev", "expert_action",
                                     "rule"]).to_dict()
        for i in range(len(split)):
            ref = reference_rule(cols["T"][i], cols["T_low"][i], cols["T_high"][i], cols["T_safe_low"][i],
                                 cols["T_safe_high"][i], cols["a_prev"][i])
            assert ref == (cols["expert_action"][i], cols["rule"][i]), i
        assert set(cols["a_prev"]) <= {-2, -1, 0, 1, 2}


def test_coverage(states_dir):
    train = load_from_disk(str(states_dir))["train"]
    rules = np.array(train["rule"])
    for r in RULES:
        assert (rules == r).mean() >= 0.05, r
    T = np.rint(np.array(train["T"]) * 10)
    on = np.zeros(len(T), bool)
    for c in ("T_low", "T_high", "T_safe_low", "T_safe_high"):
        on |= T == np.rint(np.array(train[c]) * 10)
    assert on.mean() >= 0.02


def test_prompt_matches_row(states_dir):
    row = load_from_disk(str(states_dir))["test"][5]
    content = row["prompt"][0]["content"]
    assert row["prompt"][0]["role"] == "user"
    assert f"T={'-' if row['T'] < 0 else '+'}{abs(row['T']):05.1f}" in content and f"unit={row['unit']}" in content


def test_splits_disjoint_and_seeded(states_dir, tmp_path):
    dd = load_from_disk(str(states_dir))
    key = lambda s: set(zip(s["T"], s["T_set"], s["T_out"], s["a_prev"]))  # noqa: E731
    overlap = key(dd["train"]) & key(dd["test"])
    assert len(overlap) < 0.01 * len(dd["test"])
    out2 = tmp_path / "s2"
    main(["states", "--n", "500", "--n_test", "100", "--seed", "8", "--out", str(out2)])
    assert load_from_disk(str(out2))["train"]["T"][:50] != dd["train"]["T"][:50]


def test_card_manifest_and_skip(states_dir, caplog):
    card = (states_dir / "README.md").read_text()
    assert '"n": 20000' in card and '"seed": 7' in card
    m = json.loads((states_dir / "manifest.json").read_text())
    assert m["complete"] and m["config"]["n"] == 20000
    before = (states_dir / "manifest.json").stat().st_mtime_ns
    main(["states", "--n", "20000", "--n_test", "3000", "--seed", "7", "--out", str(states_dir)])
    assert (states_dir / "manifest.json").stat().st_mtime_ns == before  # fresh: skipped


def test_push_to_hub_is_called(states_dir, monkeypatch):
    calls = []
    monkeypatch.setattr(DatasetDict, "push_to_hub", lambda self, repo, **kw: calls.append(("ds", repo, kw)))
    import huggingface_hub

    monkeypatch.setattr(huggingface_hub.HfApi, "upload_file", lambda self, **kw: calls.append(("card", kw)))
    main(["states", "--n", "20000", "--n_test", "3000", "--seed", "7", "--out", str(states_dir),
          "--push_to_hub", "me/rulealign-states"])
    assert calls[0][:2] == ("ds", "me/rulealign-states")
    assert calls[1][1]["repo_id"] == "me/rulealign-states" and calls[1][1]["path_in_repo"] == "README.md"
    assert calls[1][1]["repo_type"] == "dataset"


def test_bad_config_names_field(tmp_path, capsys):
    assert main(["states", "--threshold_fraction", "1.5", "--out", str(tmp_path / "x")]) == 2
    assert "threshold_fraction" in capsys.readouterr().err
    assert main(["states", "--units", "Q", "2", "--out", str(tmp_path / "x")]) == 2
