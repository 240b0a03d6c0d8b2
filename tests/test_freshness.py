"""Nothing stale: a stage is fresh only when everything that makes its result is unchanged (its whole config but a
short named list, its inputs by content, an API controller's endpoint), and the runner checks the artifacts it
would skip, not only its stamps."""

import json
import os

import pytest
from trl import ModelConfig, SFTConfig

from rulealign.artifacts import config_hash, content_digest, is_fresh, write_manifest
from rulealign.cli import main
from rulealign.grpo import RuleGRPOConfig
from rulealign.stages.evaluate import EvalConfig, controller_names, run_key
from rulealign.stages.sft import ActionScriptArguments
from rulealign.training import RESULT_NEUTRAL_FIELDS, stage_key, train_key

CPU = dict(use_cpu=True, bf16=False)


def sft_args(**kw):
    return SFTConfig(output_dir="x", **CPU, **kw)


def grpo_args(**kw):
    base = dict(output_dir="x", per_device_train_batch_size=8, num_generations=4, **CPU)
    return RuleGRPOConfig(**{**base, **kw})


_CONFIDENT = dict(sampler_refresh_steps=2, sampler_ratio=True, verified_bonus=1.0, skip_zero_advantage=True)

# (what, the config before, the config after): each change alters what training computes
TRAINING_CHANGES = [
    ("sft learning_rate", sft_args(), sft_args(learning_rate=3e-4)),
    ("sft max_grad_norm", sft_args(), sft_args(max_grad_norm=0.01)),
    ("sft adam_beta2", sft_args(), sft_args(adam_beta2=0.95)),
    ("sft optim", sft_args(), sft_args(optim="sgd")),
    ("sft lr_scheduler_kwargs", sft_args(lr_scheduler_type="cosine_with_restarts"),
     sft_args(lr_scheduler_type="cosine_with_restarts", lr_scheduler_kwargs={"num_cycles": 3})),
    ("sft completion_only_loss", sft_args(), sft_args(completion_only_loss=False)),
    ("sft max_length", sft_args(), sft_args(max_length=77)),
    ("sft neftune_noise_alpha", sft_args(), sft_args(neftune_noise_alpha=5.0)),
    ("grpo epsilon_high", grpo_args(), grpo_args(epsilon_high=0.9)),
    ("grpo max_grad_norm", grpo_args(), grpo_args(max_grad_norm=0.01)),
    ("grpo generation_kwargs", grpo_args(), grpo_args(generation_kwargs={"temperature": 0.5})),
    ("grpo generation_batch_size", grpo_args(), grpo_args(generation_batch_size=16)),
    ("grpo num_iterations", grpo_args(), grpo_args(num_iterations=2)),
    ("grpo top_p", grpo_args(), grpo_args(top_p=0.9)),
    ("grpo mask_truncated_completions", grpo_args(), grpo_args(mask_truncated_completions=True)),
    ("grpo verified_bonus", grpo_args(), grpo_args(verified_bonus=1.0)),
    ("grpo skip_zero_advantage", grpo_args(), grpo_args(skip_zero_advantage=True)),
    ("grpo loss_buckets", grpo_args(), grpo_args(loss_buckets=2)),
    ("grpo skip_confident", grpo_args(**_CONFIDENT), grpo_args(**_CONFIDENT, skip_confident=0.01)),
]


@pytest.mark.parametrize("what,before,after", TRAINING_CHANGES, ids=[c[0] for c in TRAINING_CHANGES])
def test_a_training_field_that_changes_the_result_changes_the_stage_key(what, before, after):
    assert train_key(before) != train_key(after), what
    script, model = ActionScriptArguments(), ModelConfig(model_name_or_path="m")
    assert config_hash(stage_key(script, before, model)) != config_hash(stage_key(script, after, model))


def test_fields_that_cannot_change_the_result_leave_the_key_alone():
    base = grpo_args()
    for kw in ({"logging_steps": 3}, {"output_dir": "elsewhere"}, {"report_to": "none"}, {"save_steps": 7},
               {"save_total_limit": 2}, {"disable_tqdm": True}, {"log_completions": True}):
        assert train_key(base) == train_key(grpo_args(**kw)), kw
    assert {"output_dir", "logging_steps", "report_to", "save_steps"} <= RESULT_NEUTRAL_FIELDS
    # every other field, a future trl's included, is in the key
    assert "epsilon_high" in train_key(base) and "adam_beta2" in train_key(base)


KEYS_OF_RECIPES = """
from rulealign.artifacts import config_hash
from rulealign.commands import COMMANDS, make_parser
from rulealign.training import stage_key
for cmd, yaml in (("sft", "recipes/tiny-cpu/sft.yaml"), ("grpo", "recipes/tiny-cpu/grpo.yaml"),
                  ("grpo", "recipes/tiny-cpu-paper/grpo.yaml"), ("sft", "recipes/tiny-cpu-paper/sft.yaml")):
    types, _ = COMMANDS[cmd].load()
    script, training, model = make_parser(types).parse_args_and_config(args=["--config", yaml])
    print(yaml, config_hash(stage_key(script, training, model, ())))
"""


def test_the_recipes_parse_to_the_same_key_in_every_process():
    """No field takes a time-, address- or process-dependent value: a rerun of `make demo` must still skip."""
    import subprocess
    import sys
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    outs = [subprocess.run([sys.executable, "-c", KEYS_OF_RECIPES], capture_output=True, text=True, cwd=root,
                           timeout=300, env={**os.environ, "PYTHONHASHSEED": str(seed)}) for seed in (1, 2)]
    assert all(o.returncode == 0 for o in outs), outs[0].stderr[-2000:]
    keys = [[line for line in o.stdout.splitlines() if line.startswith("recipes/")] for o in outs]
    assert keys[0] == keys[1] and len(keys[0]) == 4


def test_a_stage_started_from_another_stages_checkpoint_keys_on_its_content(tmp_path):
    """The paper recipe's refresh starts SFT from the GRPO checkpoint: retraining GRPO must make it stale."""
    ckpt = tmp_path / "grpo"
    ckpt.mkdir()
    (ckpt / "model.safetensors").write_bytes(b"weights one")
    write_manifest(ckpt, {"k": 1}, "grpo")
    script, training = ActionScriptArguments(), sft_args()
    model = ModelConfig(model_name_or_path=str(ckpt))
    key = config_hash(stage_key(script, training, model, (str(ckpt),)))
    (ckpt / "model.safetensors").write_bytes(b"weights two")  # retrained, the same path and config
    write_manifest(ckpt, {"k": 1}, "grpo")
    assert config_hash(stage_key(script, training, model, (str(ckpt),))) != key


def eval_cfg(tmp_path, **kw):
    return EvalConfig(out=str(tmp_path / "eval"), **kw)


EVAL_CHANGES = [("seed", 8), ("n_max", 2), ("retry_temperature", 0.5), ("band", 1.5), ("episodes", 3),
                ("steps", 40), ("decision_cache", False), ("tclab_heater_step", 7.0), ("remap_unit", "G"),
                ("max_new_tokens", 64), ("batch_size", 32), ("prompt_style", "full")]


@pytest.mark.parametrize("field,value", EVAL_CHANGES, ids=[c[0] for c in EVAL_CHANGES])
def test_an_eval_or_plant_field_changes_the_run_key(tmp_path, field, value):
    opts = {"validator": "rules", "fallback": "expert", "unit": "Q", "reprompt": "rule"}
    for run in ("closed_loop", "tclab"):
        assert (config_hash(run_key(eval_cfg(tmp_path), "hrbc", run, opts))
                != config_hash(run_key(eval_cfg(tmp_path, **{field: value}), "hrbc", run, opts))), (field, run)


def test_an_api_controllers_endpoint_and_the_states_content_are_in_its_key(tmp_path):
    opts = {"validator": "rules", "fallback": "expert", "unit": "Q", "reprompt": "rule"}
    a = run_key(eval_cfg(tmp_path, api_base_url="http://a/v1"), "openai:m", "benchmark", opts)
    for kw in ({"api_base_url": "http://b/v1"}, {"api_base_url": "http://a/v1", "api_prompt_style": "compact"}):
        assert config_hash(run_key(eval_cfg(tmp_path, **kw), "openai:m", "benchmark", opts)) != config_hash(a)
    # a local model's records do not depend on the API endpoint
    local = [config_hash(run_key(eval_cfg(tmp_path, api_base_url=u), "hrbc", "benchmark", opts))
             for u in ("http://a/v1", "http://b/v1")]
    assert local[0] == local[1]
    # the benchmark_set file by content
    f = tmp_path / "states.jsonl"
    f.write_text(json.dumps({"T": 20.0, "T_set": 25.0, "a_prev": 0, "unit": "Q"}) + "\n")
    k1 = config_hash(run_key(eval_cfg(tmp_path, benchmark_set=str(f)), "hrbc", "benchmark", opts))
    f.write_text(json.dumps({"T": 21.0, "T_set": 25.0, "a_prev": 0, "unit": "Q"}) + "\n")
    assert config_hash(run_key(eval_cfg(tmp_path, benchmark_set=str(f)), "hrbc", "benchmark", opts)) != k1


def test_controllers_whose_folders_share_a_name_get_folders_of_their_own(tmp_path):
    for d in ("a/grpo", "b/grpo", "c/sft"):
        (tmp_path / d).mkdir(parents=True)
    names = controller_names([str(tmp_path / "a/grpo"), f"{tmp_path / 'b/grpo'}@benchmark",
                              str(tmp_path / "c/sft"), "hrbc"])
    assert names == {str(tmp_path / "a/grpo"): "a-grpo", str(tmp_path / "b/grpo"): "b-grpo",
                     str(tmp_path / "c/sft"): "sft", "hrbc": "hrbc"}
    (tmp_path / "x/a/grpo").mkdir(parents=True)
    with pytest.raises(ValueError, match="would write to the same folder 'a-grpo'"):
        controller_names([str(tmp_path / "a/grpo"), str(tmp_path / "x/a/grpo")])


@pytest.mark.parametrize("mode", ["401", "500"])
def test_an_api_outage_is_a_failed_evaluation_not_a_result(tmp_path, mode, monkeypatch):
    from fake_openai import State, serve

    from rulealign.stages.evaluate import run_evaluate

    st = State(tmp_path / "served.log", wrong_every=0, fail=mode)
    srv, url = serve(st)
    endpoint_url = url
    monkeypatch.setenv("FAKE_KEY", "k")
    cfg = dict(controllers=["openai:fake@benchmark"], protocols=["benchmark"], benchmark_states=3,
               latency_states=0, api_base_url=url, api_key_env="FAKE_KEY", reprompt="none", n_max=1)
    try:
        with pytest.raises(RuntimeError, match="openai:fake could not answer 3 request"):
            run_evaluate(eval_cfg(tmp_path, **cfg))
        # from the command line: one line, exit 2
        args = ["eval", "--out", str(tmp_path / "eval"), "--controllers", "openai:fake@benchmark", "--protocols",
                "benchmark", "--benchmark_states", "3", "--latency_states", "0", "--api_base_url", endpoint_url,
                "--api_key_env", "FAKE_KEY", "--reprompt", "none", "--n_max", "1"]
        assert main(args) == 2
        assert not (tmp_path / "eval" / "openai-fake" / "benchmark").exists()
        st.fail = None  # the endpoint is back: the same config runs and saves a result
        run_evaluate(eval_cfg(tmp_path, **cfg))
        summary = json.loads((tmp_path / "eval" / "openai-fake" / "benchmark" / "summary.json").read_text())
        assert summary["accuracy"] == 1.0
    finally:
        srv.shutdown()


def test_an_artifact_changed_by_hand_is_not_fresh(tmp_path):
    a = tmp_path / "a"
    a.mkdir()
    (a / "data.arrow").write_bytes(b"rows")
    write_manifest(a, {"k": 1}, "states")
    assert is_fresh(a, {"k": 1})
    (a / "data.arrow").write_bytes(b"rowz")
    assert not is_fresh(a, {"k": 1})
    (a / "data.arrow").unlink()
    assert not is_fresh(a, {"k": 1})
    assert content_digest(a) != json.loads((a / "manifest.json").read_text())["content_digest"]


def test_the_runner_reruns_a_stage_whose_artifact_was_rebuilt_or_edited_by_hand(tmp_path, capsys):
    from test_e2e import micro_recipe

    rec = micro_recipe(tmp_path)
    runs = tmp_path / "runs"
    assert main(["run", str(rec), "--only", "states", "traces"]) == 0
    capsys.readouterr()
    assert main(["run", str(rec), "--only", "states", "traces"]) == 0
    assert capsys.readouterr().out.count("up to date, skipped") == 2
    # the traces rebuilt by hand with other settings into the same folder: the runner's stamp no longer holds
    assert main(["traces", "--states", str(runs / "states"), "--out", str(runs / "traces"), "--n", "7"]) == 0
    capsys.readouterr()
    assert main(["run", str(rec), "--only", "states", "traces"]) == 0
    out = capsys.readouterr().out
    assert out.count("up to date, skipped") == 1 and "traces: done" in out
    rows = json.loads((runs / "traces" / "manifest.json").read_text())["config"]["traces"]["n"]
    assert rows != 7  # the recipe's traces again
    # a file of the states deleted: the stage makes them again; the traces that read them check their inputs (the
    # same content again: they stay)
    arrow = next((runs / "states").rglob("*.arrow"))
    arrow.unlink()
    before = (runs / "traces" / "manifest.json").read_text()
    assert main(["run", str(rec), "--only", "states", "traces"]) == 0
    out = capsys.readouterr().out
    assert arrow.exists() and "states: done" in out and "traces: done" in out
    assert (runs / "traces" / "manifest.json").read_text() == before


def test_a_finished_run_of_every_stage_still_skips_after_a_rerun_check(tmp_path, capsys):
    """The content check must not make a finished stage stale by itself (no stage writes after its manifest)."""
    from test_e2e import micro_recipe

    rec = micro_recipe(tmp_path)
    assert main(["run", str(rec), "--only", "states", "traces", "sft"]) == 0
    capsys.readouterr()
    os.utime(tmp_path / "runs" / "states")  # a touched folder is not a changed one
    assert main(["run", str(rec), "--only", "states", "traces", "sft"]) == 0
    assert capsys.readouterr().out.count("up to date, skipped") == 3


def test_the_sft_stage_keys_on_its_model_as_an_input(tmp_path, monkeypatch):
    """run_sft hands its model to the key with the data, so the refresh stage sees a retrained GRPO checkpoint."""
    import rulealign.stages.sft as sft

    seen = {}

    def capture(stage, script, training, model, inputs):
        seen["inputs"] = inputs
        raise RuntimeError("captured")

    monkeypatch.setattr(sft, "trainer_stage_start", capture)
    ckpt = tmp_path / "grpo"
    ckpt.mkdir()
    with pytest.raises(RuntimeError, match="captured"):
        sft.run_sft(ActionScriptArguments(train_data="t", eval_states="s"), sft_args(),
                    ModelConfig(model_name_or_path=str(ckpt)))
    assert str(ckpt) in seen["inputs"] and "t" in seen["inputs"]
