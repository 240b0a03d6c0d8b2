"""benchmarks/seeds.py: each recipe seed run in its own process, its bars tabled from the files the run saved."""

import json
from pathlib import Path

import pytest

PIPELINE = """out: {root}
report: {root}/report
stages:
  - {{name: sft,    kind: sft,    config: sft.yaml,    output: {root}/sft}}
  - {{name: grpo,   kind: grpo,   config: grpo.yaml,   output: {root}/grpo}}
  - {{name: report, kind: report, config: report.yaml, output: {root}/report}}
"""


def _fake_run(root: Path, seed_errors: int, stages=("sft", "grpo", "report")) -> None:
    """The files a finished table run leaves: stage stamps, the report's JSON, GRPO's held-out scores."""
    (root / ".stamps").mkdir(parents=True, exist_ok=True)
    for i, name in enumerate(stages):
        (root / ".stamps" / f"{name}.json").write_text(json.dumps({"seconds": 60.0 * (i + 1)}))
    fam = {"sampled": {"accuracy": 1.0, "format_rate": 1.0, "n": 500},
           "L_low_end": {"accuracy": 1 - seed_errors / 500, "format_rate": 0.998, "n": 500}}
    report = {"grpo": {"generalization": {"per_family": fam},
                       "closed_loop": {"accuracy": 0.999, "first_attempt_accuracy": 0.99, "fallback_rate": 0.001,
                                       "format_rate": 1.0, "in_range_rate": 0.7}},
              "hrbc": {"closed_loop": {"in_range_rate": 0.69}}}
    (root / "report").mkdir(parents=True, exist_ok=True)
    (root / "report" / "report.json").write_text(json.dumps(report))
    (root / "grpo").mkdir(parents=True, exist_ok=True)
    (root / "grpo" / "heldout_eval.json").write_text(json.dumps({
        "n": 2000, "accuracy": 0.999, "error_rate_before": 0.004, "error_rate_after": 0.001,
        "per_family_before": {"sampled": {"accuracy": 0.99, "n": 500}, "L_low_end": {"accuracy": 0.98, "n": 500}},
        "per_family": {"sampled": {"accuracy": 1.0, "n": 500}, "L_low_end": {"accuracy": 1 - seed_errors / 500,
                                                                             "n": 500}}}))


@pytest.fixture
def recipe(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    r = tmp_path / "recipes" / "micro"
    r.mkdir(parents=True)
    (r / "pipeline.yaml").write_text(PIPELINE.format(root="runs/micro"))
    return r


def test_seeds_are_run_apart_and_tabled_from_their_files(recipe, tmp_path, monkeypatch):
    from benchmarks import seeds

    calls = []

    def fake_call(cmd, stdout=None, stderr=None):
        seed = int(cmd[cmd.index("--seed") + 1])
        calls.append(cmd[-4:])
        # seed 0 writes under the recipe's own out, seed N under <out>-seedN; seed 1 misses the families bar
        _fake_run(tmp_path / ("runs/micro" if seed == 0 else f"runs/micro-seed{seed}"), seed_errors=3 * seed)
        return 0

    monkeypatch.setattr(seeds.subprocess, "call", fake_call)
    rows = seeds.main(["--recipe", "recipes/micro", "--seeds", "0", "1", "--out", "runs/seeds/micro"])
    assert calls == [["run", "recipes/micro", "--seed", "0"], ["run", "recipes/micro", "--seed", "1"]]
    assert [r["out"] for r in rows] == ["runs/micro", "runs/micro-seed1"]
    r0, r1 = rows
    assert r0["finished"] and r0["wall_s"] == 360.0  # 60 + 120 + 180 s of the three stages' stamps
    assert r0["families"]["lowest_accuracy"] == 1.0 and r0["families"]["format"] == 0.998
    assert r0["bars"] == {"families": False, "closed_loop": True}  # 99.8 % parsable is under 99.9 %
    assert r1["families"]["lowest"] == "L_low_end" and r1["families"]["lowest_accuracy"] == pytest.approx(0.994)
    # GRPO's errors over its held-out and family states: 8 + 5 + 10 before, 2 + 0 + 3 after
    assert r1["grpo"] == {"errors_before": 23, "errors_after": 5, "states": 3000, "cut": pytest.approx(18 / 23)}
    assert r1["closed_loop"]["hrbc_in_range"] == 0.69
    saved = json.loads((tmp_path / "runs/seeds/micro/seeds.json").read_text())
    assert [r["seed"] for r in saved["rows"]] == [0, 1] and "AVX" in saved["host"]
    md = (tmp_path / "runs/seeds/micro/seeds.md").read_text()
    assert "| 1 | 6.0 min | 99.40 % (L_low_end)" in md and "families ✗, closed_loop ✓" in md


def test_collect_only_tables_an_unfinished_run_and_runs_nothing(recipe, tmp_path, monkeypatch):
    from benchmarks import seeds

    monkeypatch.setattr(seeds.subprocess, "call", lambda *a, **k: pytest.fail("collect_only ran a seed"))
    _fake_run(tmp_path / "runs/micro-seed2", seed_errors=0, stages=("sft",))
    (tmp_path / "runs/micro-seed2/report/report.json").unlink()
    (row,) = seeds.main(["--recipe", "recipes/micro", "--seeds", "2", "--collect_only",
                         "--bars", "closed_loop", "grpo_cut"])
    assert not row["finished"] and row["wall_s"] == 60.0 and "families" not in row
    assert row["bars"] == {"grpo_cut": True}  # only the judged bars it has numbers for
    assert "(unfinished)" in (tmp_path / "runs/seeds/micro/seeds.md").read_text()
    # the cut over the held-out states and the named families alone: 8 + 5 before, 2 + 0 after
    (row,) = seeds.main(["--recipe", "recipes/micro", "--seeds", "2", "--collect_only", "--bars", "grpo_cut",
                         "--cut_families", "sampled"])
    assert row["grpo"] == {"errors_before": 13, "errors_after": 2, "states": 2500, "cut": pytest.approx(11 / 13)}


def test_seeds_benchmark_rejects_a_folder_without_a_pipeline(tmp_path, monkeypatch):
    from benchmarks import seeds

    monkeypatch.chdir(tmp_path)
    with pytest.raises(SystemExit, match="no pipeline.yaml there"):
        seeds.main(["--recipe", "nowhere"])
