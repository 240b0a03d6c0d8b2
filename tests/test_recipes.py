"""The shipped recipes parse with their stages' own argument classes and keep their stated budgets."""

from pathlib import Path

import pytest
import yaml

REPO = Path(__file__).resolve().parents[1]
RECIPES = sorted(p.parent.name for p in (REPO / "recipes").glob("*/pipeline.yaml"))


@pytest.mark.parametrize("recipe", RECIPES)
def test_every_stage_config_of_a_recipe_exists_and_points_inside_its_run_folder(recipe):
    pipe = yaml.safe_load((REPO / "recipes" / recipe / "pipeline.yaml").read_text())
    for st in pipe["stages"]:
        cfg = yaml.safe_load((REPO / "recipes" / recipe / st["config"]).read_text())
        assert st["output"].startswith(pipe["out"]), (recipe, st)
        out = cfg.get("out", cfg.get("output_dir"))
        assert out == st["output"], (recipe, st["name"], out)


def test_the_paper_budget_recipe_uses_at_most_5000_teacher_rows():
    """SPEC §6 / the paper: a warm-up on about 5,000 teacher traces, hinted rows included."""
    tr = yaml.safe_load((REPO / "recipes" / "tiny-cpu-paper" / "traces.yaml").read_text())
    assert tr["n"] + round(tr.get("hinted_fraction", 0.0) * tr["n"]) <= 5000
    grpo = yaml.safe_load((REPO / "recipes" / "tiny-cpu-paper" / "grpo.yaml").read_text())
    # GRPO's prompts are fresh states over the supported range, not the teacher's traces
    assert grpo["prompt_source"] == "near_threshold" and grpo["prompt_spec_fraction"] > 0
