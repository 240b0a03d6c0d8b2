"""benchmarks/budget.py at micro size: every budget gets SFT, + GRPO and + the same minutes of SFT, one table."""

import json
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

SFT = ["tiny_hidden_size=32", "tiny_layers=2", "eval_n=16", "curve_every=0", "eval_family_n=8",
       "copy_warmup_steps=2", "copy_warmup_rows=32", "per_device_train_batch_size=16", "max_new_tokens=64",
       "save_steps=4", "logging_steps=1"]
GRPO = ["prompt_pool=32", "min_prompts=8", "pass_rate_samples=1", "eval_n=16", "per_device_train_batch_size=8",
        "generation_batch_size=8", "num_generations=4", "max_completion_length=64", "max_new_tokens=64",
        "eval_family_n=8", "save_steps=2", "logging_steps=1"]


@pytest.mark.slow
def test_budget_benchmark_micro(tmp_path, monkeypatch):
    from benchmarks import budget

    monkeypatch.chdir(ROOT)
    out = tmp_path / "budget"
    flags = ["--out", str(out), "--min_sft_steps", "3", "--max_sft_steps", "6", "--sft_epochs", "2",
             "--grpo_steps", "2", "--states_n", "1000", "--sft", *SFT, "--grpo", *GRPO, "--states", "n_test=16"]
    rows = budget.main(["--budgets", "60", "120", *flags])
    assert [r["budget"] for r in rows] == [60, 120]
    for r in rows:
        # the teacher budget counts the hinted rows (the recipe adds 10 %)
        from datasets import load_from_disk

        traces = load_from_disk(str(out / f"b{r['budget']}" / "traces"))["train"]
        assert len(traces) == r["traces"] + r["hinted_rows"] <= r["budget"]
        assert sum(traces["hinted"]) == r["hinted_rows"] > 0
        # 2 passes over the budget's rows, a step being 16 x 4 rows (micro-batch x the recipe's accumulation):
        # ceil(2 x 60 / 64) = 2 -> the minimum 3; ceil(2 x 120 / 64) = 4
        assert r["sft_steps"] == {60: 3, 120: 4}[r["budget"]] and r["more_sft_steps"] >= 1
        assert r["sft_passes"] == round(r["sft_steps"] * 64 / r["budget"], 2)
        sft = json.loads((out / f"b{r['budget']}" / "sft" / "manifest.json").read_text())
        assert sft["global_step"] == r["sft_steps"]
        for arm in ("sft", "grpo", "more_sft"):
            assert 0.0 <= r[arm]["heldout"] <= 1.0 and set(r[arm]["per_family"]) >= {"unit_F"}
        more = json.loads((out / f"b{r['budget']}" / "sft_more" / "manifest.json").read_text())
        assert more["global_step"] == r["more_sft_steps"]  # the same minutes GRPO took, in SFT steps
        assert r["more_sft_minutes"] == round(more["train_seconds"] / 60, 2)  # what those steps took, measured
    saved = json.loads((out / "budget.json").read_text())
    assert saved == rows and "| 120 |" in (out / "budget.md").read_text()
    assert (out / "budget.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"  # the plot of the table
    # a rerun with fewer budgets reuses every finished stage: nothing is redrawn or retrained
    done = {p: p.read_text() for p in out.rglob("manifest.json")}
    assert budget.main(["--budgets", "60", *flags]) == rows[:1]
    assert {p: p.read_text() for p in out.rglob("manifest.json")} == done
    # ... and its table keeps the other budget's row of the earlier run (same settings)
    assert json.loads((out / "budget.json").read_text()) == rows and "| 120 |" in (out / "budget.md").read_text()
    with pytest.raises(SystemExit):
        budget.main(["--budgets", "0"])


def test_budget_states_do_not_follow_the_budgets_a_run_asks_for():
    import argparse

    from benchmarks import budget

    ns = lambda *b, n=None: argparse.Namespace(budgets=list(b), states_n=n)  # noqa: E731
    full = budget.states_n(ns(1000, 5000, 20000, 60000), 1 / 9)
    assert full == 54000 and budget.states_n(ns(1000, 5000), 1 / 9) == full == budget.states_n(ns(60000), 1 / 9)
    assert budget.states_n(ns(120000), 0.0) == 120000  # a budget above the default sweep's gets enough states
    assert budget.states_n(ns(1000, n=700), 0.1) == 700
    # the paper recipe adds 11.12 % hinted rows: 700 states make at most 777 rows
    with pytest.raises(SystemExit, match=r"--states_n=700 gives at most 777 teacher rows; the largest of "
                                         r"--budgets asks for 1000"):
        budget.main(["--budgets", "1000", "--states_n", "700", "--out", "/nonexistent/never-made"])
    assert not Path("/nonexistent").exists()  # refused before anything was made


def test_budget_table_keeps_only_rows_made_with_the_same_settings(tmp_path, capsys):
    from benchmarks import budget

    same, other = {"grpo_steps": 100}, {"grpo_steps": 80}
    rows = [{"budget": 1000, "settings": same}, {"budget": 5000, "settings": same}]
    (tmp_path / "budget.json").write_text(json.dumps(rows))
    # budgets this run makes again are its own; the others are carried over, in budget order
    assert budget.earlier_rows(tmp_path, same, [5000, 20000]) == rows[:1]
    assert budget.merged(rows[:1], [{"budget": 500}]) == [{"budget": 500}, rows[0]]
    assert (tmp_path / "budget.json").exists()
    # rows made otherwise are not tabled with this run's, and the file holding them is kept aside, not lost
    assert budget.earlier_rows(tmp_path, other, [20000]) == []
    assert json.loads((tmp_path / "budget.1.json").read_text()) == rows and not (tmp_path / "budget.json").exists()
    assert "other settings" in capsys.readouterr().out
    assert budget.earlier_rows(tmp_path / "none", same, [1000]) == []
