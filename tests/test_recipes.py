"""The shipped recipes parse with their stages' own argument classes and keep their stated budgets."""

from pathlib import Path

import pytest
import yaml

REPO = Path(__file__).resolve().parents[1]
RECIPES = sorted(p.parent.name for p in (REPO / "recipes").glob("*/pipeline.yaml"))


def stage_value(st, cfg, *names):
    """A stage's value of the first of `names` it sets: its pipeline.yaml `args` override the config's."""
    args = st.get("args", [])
    for name in names:
        if f"--{name}" in args:
            return args[args.index(f"--{name}") + 1]
    for name in names:
        if name in cfg:
            return cfg[name]
    return None


@pytest.mark.parametrize("recipe", RECIPES)
def test_every_stage_config_of_a_recipe_exists_and_points_inside_its_run_folder(recipe):
    pipe = yaml.safe_load((REPO / "recipes" / recipe / "pipeline.yaml").read_text())
    for st in pipe["stages"]:
        cfg = yaml.safe_load((REPO / "recipes" / recipe / st["config"]).read_text())
        assert st["output"].startswith(pipe["out"]), (recipe, st)
        assert stage_value(st, cfg, "out", "output_dir") == st["output"], (recipe, st["name"])


@pytest.mark.parametrize("recipe", RECIPES)
def test_every_stage_of_a_recipe_parses_with_its_args_and_its_stages_argument_classes(recipe):
    from rulealign.commands import make_parser
    from rulealign.runner import _stage_table

    pipe = yaml.safe_load((REPO / "recipes" / recipe / "pipeline.yaml").read_text())
    table = _stage_table()
    for st in pipe["stages"]:
        if yaml.safe_load((REPO / "recipes" / recipe / st["config"]).read_text()).get("bf16"):
            pytest.skip("a GPU recipe: transformers refuses bf16 on this CPU")
        types, _ = table[st["kind"]]
        args = ["--config", str(REPO / "recipes" / recipe / st["config"]), *st.get("args", [])]
        make_parser(types).parse_args_and_config(args=args)


def test_the_paper_budget_recipe_uses_at_most_5000_teacher_rows():
    """SPEC §6 / the paper: a warm-up on about 5,000 teacher traces, hinted rows included."""
    folder = REPO / "recipes" / "tiny-cpu-paper"
    pipe = yaml.safe_load((folder / "pipeline.yaml").read_text())
    traces = [st for st in pipe["stages"] if st["kind"] == "traces"]
    assert len(traces) == 1  # one teacher stage; the refresh retrains on its rows
    tr = yaml.safe_load((folder / traces[0]["config"]).read_text())
    assert tr["n"] + round(tr.get("hinted_fraction", 0.0) * tr["n"]) <= 5000
    for st in pipe["stages"]:
        if st["kind"] == "sft":
            cfg = yaml.safe_load((folder / st["config"]).read_text())
            assert stage_value(st, cfg, "train_data") == traces[0]["output"], st["name"]
    # GRPO's prompts are states over the supported range (a states stage, no teacher), not the teacher's traces
    grpo_st = next(st for st in pipe["stages"] if st["kind"] == "grpo")
    grpo = yaml.safe_load((folder / grpo_st["config"]).read_text())
    source = next(st for st in pipe["stages"] if st["output"] == stage_value(grpo_st, grpo, "train_data"))
    assert source["kind"] == "states"
    states = yaml.safe_load((folder / source["config"]).read_text())
    assert float(stage_value(source, states, "spec_fraction")) > 0


def test_the_paper_recipe_picks_grpos_round_on_a_validation_split_written_before_it_apart_from_the_judged_set():
    folder = REPO / "recipes" / "tiny-cpu-paper"
    pipe = yaml.safe_load((folder / "pipeline.yaml").read_text())
    names = [st["name"] for st in pipe["stages"]]
    grpo_st = next(st for st in pipe["stages"] if st["kind"] == "grpo")
    grpo = yaml.safe_load((folder / grpo_st["config"]).read_text())
    assert grpo["select_round"] is True
    assert grpo["save_steps"] == grpo["sampler_refresh_steps"] and grpo["save_total_limit"] >= (
        grpo["max_steps"] // grpo["sampler_refresh_steps"])
    val = next(st for st in pipe["stages"] if st["output"] == grpo["select_states"])
    assert val["kind"] == "states" and names.index(val["name"]) < names.index(grpo_st["name"])
    states = yaml.safe_load((folder / val["config"]).read_text())
    assert int(stage_value(val, states, "n_test")) >= grpo["select_n"]
    judged = next(st for st in pipe["stages"] if st["output"] == grpo["eval_states"])
    assert judged is not val and int(stage_value(val, states, "seed")) != int(stage_value(judged, states, "seed"))


def test_a_recipe_seed_moves_every_output_and_shifts_every_seed(tmp_path, monkeypatch):
    """`rulealign run RECIPE --seed N`: outputs under `<out>-seedN`, every seed field of every stage shifted (the
    tiny model's init seed included), and what ran is kept beside the runs; seed 0 is the recipe as written."""
    from rulealign.commands import make_parser
    from rulealign.runner import SEED_STEP, _stage_table, seed_fields, seeded_recipe, shift_seeds

    monkeypatch.chdir(tmp_path)
    recipe = REPO / "recipes" / "tiny-cpu"
    pipe = yaml.safe_load((recipe / "pipeline.yaml").read_text())
    spec, folder = seeded_recipe(recipe, pipe, 2)
    assert spec["out"] == "runs/tiny-cpu-seed2" and spec["report"] == "runs/tiny-cpu-seed2/report"
    table = _stage_table()
    shifted = {}
    for st, st0 in zip(spec["stages"], pipe["stages"]):
        assert st["output"] == st0["output"].replace("runs/tiny-cpu/", "runs/tiny-cpu-seed2/")
        text = (folder / st["config"]).read_text()
        assert "runs/tiny-cpu/" not in text
        types, _ = table[st["kind"]]
        base = make_parser(types).parse_args_and_config(args=["--config", str(recipe / st["config"])])
        moved = make_parser(types).parse_args_and_config(args=["--config", str(folder / st["config"])])
        shift_seeds(tuple(moved), 2)
        for b, m in zip(base, moved):
            for name in seed_fields(b):
                assert getattr(m, name) == getattr(b, name) + 2 * SEED_STEP, (st["name"], name)
                shifted.setdefault(st["name"], []).append(name)
    assert {"states", "traces", "sft", "grpo", "profile", "hints", "reprompt", "eval"} <= set(shifted)
    assert "tiny_seed" in shifted["sft"] and "seed" in shifted["grpo"]


def test_a_recipe_seed_moves_the_paths_in_stage_args_too(tmp_path, monkeypatch):
    """The paper recipe's extra states stage and its hint refresh name their paths in `args`: seed N writes and reads
    them under `<out>-seedN` (seed 1 once wrote its GRPO prompts to seed 0's folder and then could not find them)."""
    from rulealign.runner import seeded_recipe

    monkeypatch.chdir(tmp_path)
    recipe = REPO / "recipes" / "tiny-cpu-paper"
    pipe = yaml.safe_load((recipe / "pipeline.yaml").read_text())
    spec, _ = seeded_recipe(recipe, pipe, 1)
    with_args = [st for st in spec["stages"] if st.get("args")]
    assert {st["name"] for st in with_args} >= {"grpo_states", "refresh"}
    for st, st0 in zip(spec["stages"], pipe["stages"]):
        for a, a0 in zip(st.get("args", []), st0.get("args", [])):
            assert "runs/tiny-cpu-paper/" not in a
            assert a == a0.replace("runs/tiny-cpu-paper/", "runs/tiny-cpu-paper-seed1/")
    refresh = next(st for st in spec["stages"] if st["name"] == "refresh")
    assert refresh["args"][refresh["args"].index("--output_dir") + 1] == "runs/tiny-cpu-paper-seed1/refresh"
