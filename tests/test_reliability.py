"""Defects found by trying to break the pipeline (issue: nothing lost, nothing silently wrong). Each test failed
before its fix."""

import json
import os
import sys
from pathlib import Path

import numpy as np
import pytest

from rulealign.cli import main

sys.path.insert(0, str(Path(__file__).parent))


# ---- D1: an output path replaces only a previous artifact of the same stage ---------------------------------
def test_output_folder_with_foreign_files_is_never_wiped(tmp_path, capsys):
    out = tmp_path / "mine"
    (out / "sub").mkdir(parents=True)
    (out / "notes.txt").write_text("keep me")
    (out / "sub" / "data.bin").write_bytes(b"\x00\x01")
    assert main(["states", "--n", "20", "--n_test", "0", "--out", str(out)]) == 2
    assert "not a rulealign artifact" in capsys.readouterr().err
    assert (out / "notes.txt").read_text() == "keep me" and (out / "sub" / "data.bin").exists()


def test_output_path_that_is_a_file_is_an_error(tmp_path, capsys):
    f = tmp_path / "states"
    f.write_text("a file")
    assert main(["states", "--n", "20", "--n_test", "0", "--out", str(f)]) == 2
    assert "is an existing file" in capsys.readouterr().err
    assert f.read_text() == "a file" and not list(tmp_path.glob("states.old-*"))


def test_own_artifact_is_replaced_and_overwrite_reruns_only_its_own(tmp_path):
    out = tmp_path / "s"
    assert main(["states", "--n", "20", "--n_test", "0", "--out", str(out)]) == 0
    assert main(["states", "--n", "30", "--n_test", "0", "--out", str(out)]) == 0  # its own previous output
    traces = tmp_path / "t"
    assert main(["traces", "--states", str(out), "--out", str(traces), "--n", "10"]) == 0
    assert main(["states", "--n", "20", "--n_test", "0", "--out", str(traces)]) == 2  # a traces artifact
    # --overwrite reruns a stage over its own artifact, never over another stage's
    assert main(["states", "--n", "20", "--n_test", "0", "--out", str(traces), "--overwrite", "true"]) == 2
    assert main(["states", "--n", "20", "--n_test", "0", "--out", str(out), "--overwrite", "true"]) == 0


# ---- D2: a mistyped override never deletes a finished artifact --------------------------------------------
def test_bad_override_removes_nothing(tmp_path, capsys):
    from test_e2e import micro_recipe

    rec = micro_recipe(tmp_path)
    assert main(["run", str(rec), "--only", "states"]) == 0
    states, stamp = tmp_path / "runs" / "states", tmp_path / "runs" / ".stamps" / "states.json"
    before = (states / "manifest.json").read_text()
    capsys.readouterr()
    for bad in (["--set", "states.bogus=1"], ["--set", "nostage.n=1"], ["--set", "states.n=abc"],
                ["--only", "statez"]):
        assert main(["run", str(rec), "--only", "states", *bad]) == 2, bad
        assert "run:" in capsys.readouterr().err
        assert (states / "manifest.json").read_text() == before and stamp.exists()


def test_runner_deletes_nothing_a_stage_still_finds_fresh(tmp_path, capsys):
    """A comment edited in a stage's YAML, or a stamp written by another version of the runner, costs no finished
    artifact (session 18: a comment added to traces.yaml made the runner delete the traces and a finished SFT)."""
    import yaml
    from test_e2e import micro_recipe

    rec = micro_recipe(tmp_path)
    runs = tmp_path / "runs"
    assert main(["run", str(rec), "--only", "states", "traces"]) == 0
    before = {n: (runs / n / "manifest.json").read_text() for n in ("states", "traces")}
    (rec / "traces.yaml").write_text("# a comment: the same values\n" + (rec / "traces.yaml").read_text())
    capsys.readouterr()
    assert main(["run", str(rec), "--only", "states", "traces"]) == 0
    assert capsys.readouterr().out.count("up to date, skipped") == 2
    # a stamp this runner does not recognise (another version's): the stage finds its own artifact fresh
    (runs / ".stamps" / "traces.json").write_text(json.dumps({"stamp": "from-another-version"}))
    assert main(["run", str(rec), "--only", "states", "traces"]) == 0
    assert {n: (runs / n / "manifest.json").read_text() for n in ("states", "traces")} == before
    assert main(["run", str(rec), "--only", "states", "traces"]) == 0  # and the stamp is renewed
    assert capsys.readouterr().out.count("up to date, skipped") == 3  # states twice, traces once
    # a changed value still rebuilds the stage
    cfg = yaml.safe_load((rec / "traces.yaml").read_text())
    cfg["seed"] = int(cfg.get("seed", 7)) + 1
    (rec / "traces.yaml").write_text(yaml.safe_dump(cfg))
    assert main(["run", str(rec), "--only", "states", "traces"]) == 0
    assert (runs / "traces" / "manifest.json").read_text() != before["traces"]
    assert (runs / "states" / "manifest.json").read_text() == before["states"]


# ---- D5: huge or non-finite numbers are refused where they enter -------------------------------------------
@pytest.mark.parametrize("line", [{"T": 1e308, "T_set": 25}, {"T": 20, "T_low": 1e300, "T_high": 27,
                                                                "T_safe_low": 20, "T_safe_high": 30},
                                  {"T": float("nan"), "T_set": 25}])
def test_act_refuses_huge_and_non_finite(tmp_path, capsys, line):
    p = tmp_path / "s.jsonl"
    p.write_text(json.dumps(line) + "\n")
    assert main(["act", "--model", str(tmp_path / "m"), "--input", str(p), "--output", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert "s.jsonl:1" in err and ("finite" in err or "T_safe_low <" in err)


def test_plant_parameters_must_be_finite_and_stable(capsys):
    from rulealign.plants.thermal import PlantParams

    for kw in ({"UA": float("inf")}, {"C": float("nan")}, {"UA": 30.0}):
        with pytest.raises(ValueError, match="UA|C"):
            PlantParams(**kw)
    assert main(["simulate", "--UA", "inf", "--out", "/dev/null"]) == 2
    from rulealign.spec import to_tenths

    with pytest.raises(ValueError, match="finite"):
        to_tenths([1.0, float("inf")])


# ---- D6: a standalone stage sees a changed input ----------------------------------------------------------
def test_traces_rerun_when_the_states_were_rebuilt(tmp_path, capsys):
    s, t = tmp_path / "s", tmp_path / "t"
    main(["states", "--n", "50", "--n_test", "0", "--seed", "1", "--out", str(s)])
    main(["traces", "--states", str(s), "--out", str(t), "--n", "20"])
    first = json.loads((t / "manifest.json").read_text())["finished_at"]
    capsys.readouterr()
    main(["states", "--n", "50", "--n_test", "0", "--seed", "2", "--out", str(s)])
    import time

    time.sleep(1.1)
    main(["traces", "--states", str(s), "--out", str(t), "--n", "20"])
    assert json.loads((t / "manifest.json").read_text())["finished_at"] != first
    from datasets import load_from_disk

    new = {(r["T"], r["T_low"], r["a_prev"]) for r in load_from_disk(str(s))["train"]}
    assert all((r["T"], r["T_low"], r["a_prev"]) in new for r in load_from_disk(str(t))["train"])


def test_traces_kept_when_the_states_were_remade_with_the_same_content(tmp_path, capsys):
    """A states folder deleted and made again by the same config holds the same data: its traces stay fresh
    (found in the budget sweep: a redrawn states set retrained every budget)."""
    import shutil

    s, t = tmp_path / "s", tmp_path / "t"
    main(["states", "--n", "50", "--n_test", "0", "--seed", "1", "--out", str(s)])
    main(["traces", "--states", str(s), "--out", str(t), "--n", "20"])
    before = (t / "manifest.json").read_text()
    digest = json.loads((s / "manifest.json").read_text())["content_digest"]
    shutil.rmtree(s)
    import time

    time.sleep(1.1)  # a new finish time
    main(["states", "--n", "50", "--n_test", "0", "--seed", "1", "--out", str(s)])
    assert json.loads((s / "manifest.json").read_text())["content_digest"] == digest
    capsys.readouterr()
    main(["traces", "--states", str(s), "--out", str(t), "--n", "20"])
    assert (t / "manifest.json").read_text() == before


def test_content_digest_covers_data_not_manifests_cards_or_checkpoints(tmp_path):
    from rulealign.artifacts import content_digest, input_identity, write_manifest

    a = tmp_path / "a"
    (a / "train").mkdir(parents=True)
    (a / "train" / "data.arrow").write_bytes(b"rows")
    (a / "checkpoint-5").mkdir()
    (a / "checkpoint-5" / "trainer_state.json").write_text("{}")
    write_manifest(a, {"k": 1}, "states")
    d = content_digest(a)
    (a / "README.md").write_text("a new card")
    (a / "checkpoint-5" / "optimizer.pt").write_bytes(b"moments")
    (a / "train" / "cache-0123abcd.arrow").write_bytes(b"a reader's filter")  # datasets' cache: not the artifact's
    write_manifest(a, {"k": 1}, "states")
    assert content_digest(a) == d
    assert input_identity(a) == [{"content": d}]
    (a / "train" / "data.arrow").write_bytes(b"rowz")
    assert content_digest(a) != d
    assert input_identity(a) == [{"content": content_digest(a)}]  # by content, whatever its manifest says
    (a / "train" / "data.arrow").write_bytes(b"rows")
    (a / "train" / "data.arrow").rename(a / "train" / "data2.arrow")  # a file's name is content too
    assert content_digest(a) != d
    # a folder that is no artifact of ours (a user's model) and a file are known by their content too; a hub name
    # by itself
    (tmp_path / "user").mkdir()
    (tmp_path / "user" / "config.json").write_text("{}")
    (tmp_path / "states.jsonl").write_text("{}\n")
    ids = input_identity(tmp_path / "user", tmp_path / "states.jsonl", "Qwen/Qwen2.5-1.5B-Instruct", None)
    assert ids[0] == {"content": content_digest(tmp_path / "user")} and list(ids[1]) == ["file"]
    assert ids[2] == {"name": "Qwen/Qwen2.5-1.5B-Instruct"} and ids[3] is None
    (tmp_path / "states.jsonl").write_text("{}\n{}\n")
    assert input_identity(tmp_path / "states.jsonl")[0] != ids[1]


def test_content_digest_ignores_a_datasets_fingerprint_but_not_its_columns(tmp_path):
    """A split's `_fingerprint` hashes the code that made it: the same rows made by an edited map function are the
    same content."""
    from rulealign.artifacts import content_digest

    a = tmp_path / "a" / "train"
    a.mkdir(parents=True)
    (a / "data-00000-of-00001.arrow").write_bytes(b"rows")
    state = {"_data_files": [{"filename": "data-00000-of-00001.arrow"}], "_fingerprint": "0fc020695912efab",
             "_format_columns": ["prompt", "completion"], "_format_type": None}
    (a / "state.json").write_text(json.dumps(state))
    d = content_digest(a.parent)
    (a / "state.json").write_text(json.dumps({**state, "_fingerprint": "1234"}, indent=2))
    assert content_digest(a.parent) == d
    (a / "state.json").write_text(json.dumps({**state, "_format_columns": ["prompt"]}))
    assert content_digest(a.parent) != d
    (a / "state.json").write_text("not json")  # any other state.json is bytes like every file
    assert content_digest(a.parent) != d


def test_every_option_is_part_of_the_config_hash_at_every_value():
    """No option is left out of a stage's hash at some value: a config without a field (as an artifact made before
    the field existed) hashes otherwise, and so does every other value (the stage reruns once)."""
    import dataclasses

    from rulealign.artifacts import config_hash
    from rulealign.stages.hints import HintsConfig
    from rulealign.stages.traces import TracesConfig

    for cfg, name in ((TracesConfig(n=7), "hinted_completion"), (HintsConfig(target=9), "reasoning")):
        without = {f.name: getattr(cfg, f.name) for f in dataclasses.fields(cfg) if f.name != name}
        assert config_hash(cfg) != config_hash(without)
        assert config_hash({"stage": cfg}) != config_hash({"stage": without})  # nested in a stage key too
    assert config_hash(TracesConfig(hinted_completion="follow")) != config_hash(TracesConfig())
    assert config_hash(HintsConfig(reasoning=True)) != config_hash(HintsConfig())


# ---- D7: the gym env follows Gymnasium's conventions -------------------------------------------------------
def test_env_conventions():
    import gymnasium as gym
    from gymnasium.utils.env_checker import check_env

    from rulealign.env import ThermalZoneEnv

    env = gym.make("rulealign/ThermalZone-v0", steps=3).unwrapped
    check_env(env, skip_render_check=True)
    with pytest.raises(RuntimeError, match="reset"):
        ThermalZoneEnv().step(0)
    env.reset(seed=1)
    for bad in (1.7, -0.5, "1", True, 3):
        with pytest.raises(ValueError, match="allowed"):
            env.step(bad)
    for _ in range(3):
        env.step(np.int64(0))
    with pytest.raises(RuntimeError, match="ended"):
        env.step(0)
    with pytest.raises(ValueError, match="allowed"):
        env.reset(options={"T_start": 3})
    obs, _ = env.reset(options={"T0": 33.3, "T_set": 21.0})
    assert obs[0] == pytest.approx(33.3) and obs[1] == pytest.approx(21.0)
    with pytest.raises(ValueError, match="finite"):
        ThermalZoneEnv(reward_table={"correct": float("nan")})


# ---- D8: expected errors are one line, exit 2; --debug keeps the traceback ---------------------------------
def test_clear_errors(tmp_path, capsys):
    bad_yaml = tmp_path / "bad.yaml"
    bad_yaml.write_text("n: [1,\n  2\nx: }")
    binary = tmp_path / "bin.jsonl"
    binary.write_bytes(b"\x00\xff\xfe")
    no_stages = tmp_path / "rec"
    no_stages.mkdir()
    (no_stages / "pipeline.yaml").write_text("out: runs/x\n")
    cases = [
        (["states", "--config", str(bad_yaml)], "invalid YAML at line 3"),
        (["states", "--config", str(tmp_path / "nope.yaml")], "nope.yaml"),
        (["states", "--episode_steps", "0"], "episode_steps=0"),
        (["act", "--input", str(binary), "--model", str(tmp_path)], "not a UTF-8 text file"),
        (["act", "--device", "tpu"], "device='tpu'"),
        (["act", "--max_new_tokens", "0"], "max_new_tokens=0"),
        (["simulate", "--C", "0"], "PlantParams.C"),
        (["run", str(no_stages)], "non-empty list `stages:`"),
        (["tiny-model", "--vocab_size", "0", "--out", str(tmp_path / "tm")], "vocab_size=0"),
    ]
    for args, msg in cases:
        assert main(args) == 2, args
        err = capsys.readouterr().err
        assert msg in err and "Traceback" not in err and len(err.strip().splitlines()) == 1, (args, err)
    line = tmp_path / "s.jsonl"
    line.write_text('{"T": 20, "T_set": 25, "band": "x"}\n')
    assert main(["act", "--input", str(line), "--model", str(tmp_path)]) == 2
    assert "s.jsonl:1" in capsys.readouterr().err
    with pytest.raises(ValueError):
        main(["states", "--episode_steps", "0", "--debug"])


def test_missing_model_folder_is_not_a_hub_id(tmp_path, capsys):
    p = tmp_path / "s.jsonl"
    p.write_text('{"T": 20, "T_set": 25}\n')
    assert main(["act", "--model", str(tmp_path / "runs" / "nope"), "--input", str(p)]) == 2
    assert "no such checkpoint folder" in capsys.readouterr().err


# ---- D9: a killed run's leftovers are removed by the rerun -------------------------------------------------
def test_leftovers_of_a_killed_run_are_removed(tmp_path):
    dead = 999_999_999
    out = tmp_path / "s"
    (tmp_path / f"s.tmp-{dead}").mkdir()
    (tmp_path / f"s.tmp-{dead}" / "part").write_text("x")
    (tmp_path / f".a.jsonl.tmp-{dead}").write_text("half")
    assert main(["states", "--n", "20", "--n_test", "0", "--out", str(out)]) == 0
    assert not (tmp_path / f"s.tmp-{dead}").exists()
    from rulealign.artifacts import write_jsonl_atomic

    write_jsonl_atomic(tmp_path / "a.jsonl", [{"x": 1}])
    assert not (tmp_path / f".a.jsonl.tmp-{dead}").exists()
    with pytest.raises(ValueError, match="is a folder"):
        write_jsonl_atomic(tmp_path, [{"x": 1}])


# ---- D11: the grammar's whitespace is ASCII; the unit is validated ------------------------------------------
@pytest.mark.parametrize("ws", ["\x1c", "\x1f", "\x85", "\xa0", "\u2028", "\u3000"])
def test_unicode_whitespace_is_invalid(ws):
    from rulealign.text import parse_completion

    assert parse_completion(f"<answer>{ws}+Q{ws}</answer>", "Q").action is None
    assert parse_completion(f"<answer>+Q</answer>{ws}", "Q").action is None
    assert parse_completion("<answer> +Q </answer>\n", "Q").action == 1


def test_empty_unit_parses_nothing():
    from rulealign.text import parse_action_text

    assert parse_action_text("+", "") is None and parse_action_text("+2", "") is None
    assert parse_action_text("0", "") is None and parse_action_text("-2Q", "Q") == -2


# ---- D12: odd values are refused --------------------------------------------------------------------------
def test_zero_steps_and_inverted_thresholds_and_empty_input(tmp_path, capsys):
    from trl import ModelConfig, SFTConfig

    from rulealign.stages.sft import ActionScriptArguments, run_sft

    args = SFTConfig(output_dir=str(tmp_path / "sft"), max_steps=0, use_cpu=True, bf16=False, report_to="none")
    with pytest.raises(ValueError, match="max_steps=0"):
        run_sft(ActionScriptArguments(train_data=str(tmp_path / "t")), args, ModelConfig(model_name_or_path="x"))
    assert not (tmp_path / "sft" / "manifest.json").exists()
    p = tmp_path / "s.jsonl"
    p.write_text('{"T": 20, "T_low": 27, "T_high": 23, "T_safe_low": 20, "T_safe_high": 30}\n')
    assert main(["act", "--input", str(p), "--model", str(tmp_path)]) == 2
    assert "T_safe_low < T_low <= T_high < T_safe_high" in capsys.readouterr().err
    p.write_text("\n")
    assert main(["act", "--input", str(p), "--model", str(tmp_path)]) == 2
    assert "no states" in capsys.readouterr().err


# ---- D4: a kill during a checkpoint save never blocks the resume --------------------------------------------
def test_incomplete_checkpoints_are_skipped(tmp_path):
    import torch
    from safetensors.torch import save_file

    from rulealign.training import last_checkpoint

    def ckpt(step: int, truncate: bool = False, empty_config: bool = False) -> Path:
        c = tmp_path / f"checkpoint-{step}"
        c.mkdir()
        (c / "config.json").write_text("" if empty_config else "{}")
        (c / "trainer_state.json").write_text("{}")
        save_file({"w": torch.zeros(64, 64)}, str(c / "model.safetensors"))
        if truncate:
            data = (c / "model.safetensors").read_bytes()
            (c / "model.safetensors").write_bytes(data[: len(data) // 2])
        return c

    ckpt(10)
    ckpt(20, empty_config=True)
    ckpt(30, truncate=True)
    assert last_checkpoint(str(tmp_path)) == str(tmp_path / "checkpoint-10")
    assert not (tmp_path / "checkpoint-20").exists() and len(list(tmp_path.glob("incomplete-checkpoint-*"))) == 2
    assert os.path.isdir(tmp_path / "checkpoint-10")


def test_repeated_set_flags_all_apply(tmp_path):
    from datasets import load_from_disk
    from test_e2e import micro_recipe

    rec = micro_recipe(tmp_path)
    assert main(["run", str(rec), "--only", "states", "--set", "states.n=123", "--set", "states.n_test=7"]) == 0
    dd = load_from_disk(str(tmp_path / "runs" / "states"))
    assert len(dd["train"]) == 123 and len(dd["test"]) == 7


def test_trace_figure_shows_a_correction_or_a_feasible_episode_at_work():
    from rulealign.report.compute import trace_episode

    def ep(e, sset, in_range, reprompts=0):
        return [{"episode": e, "step": t, "scenario_set": sset, "in_range": ok, "n_attempts": 1 + (t == 3) * reprompts,
                 "fallback": False} for t, ok in enumerate(in_range)]

    never = [False] * 10
    reach_hold = [False, False] + [True] * 8
    inside_all = [True] * 10
    recs = ep(0, "paper", never) + ep(1, "feasible", inside_all) + ep(2, "feasible", reach_hold)
    assert trace_episode(recs) == 2  # not episode 0, where the temperature never reaches the band
    assert trace_episode(recs + ep(3, "paper", never, reprompts=2)) == 3  # a correction to show wins
    assert trace_episode(recs, requested=1) == 1


@pytest.mark.parametrize("command", sorted(__import__("rulealign.commands", fromlist=["COMMANDS"]).COMMANDS))
def test_every_command_prints_its_help(command, capsys):
    # argparse %-formats help strings: a field whose help said "(%)" made `rulealign eval --help` crash
    from rulealign.cli import main

    with pytest.raises(SystemExit) as e:
        main([command, "--help"])
    assert e.value.code == 0
    assert f"usage: rulealign {command}" in capsys.readouterr().out


@pytest.mark.parametrize("script", ["recipes/sft.py", "recipes/grpo.py", "recipes/reprompt.py", "eval/run.py",
                                    "eval/report.py"])
def test_every_script_prints_its_help(script):
    # the same parser as the commands (rulealign.cli.make_parser): `python recipes/grpo.py --help` crashed on a '%'
    import subprocess
    import sys
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    r = subprocess.run([sys.executable, str(root / script), "--help"], capture_output=True, text=True, cwd=root,
                       timeout=120)
    assert r.returncode == 0, r.stderr[-2000:]
    assert r.stdout.startswith(f"usage: {Path(script).name}") and "(default:" in r.stdout


def test_stage_logging_drops_a_library_line_repeated_every_step_and_keeps_the_rest(caplog):
    import logging

    from rulealign.cli import setup_logging

    setup_logging()
    setup_logging()  # idempotent: one filter, however often a process sets logging up
    acc = logging.getLogger("accelerate.accelerator")
    assert sum(type(f).__name__ == "_DropMessage" for f in acc.filters) == 1
    with caplog.at_level(logging.INFO):
        acc.info("[RANK 0] The used dataset had no length, returning gathered tensors. You should drop the remainder.")
        acc.info("Gradient accumulation steps: 4")
        logging.getLogger("rulealign.stages.sft").info("The used dataset had no length")  # only accelerate's is dropped
    assert [(r.name, r.getMessage()) for r in caplog.records] == [
        ("accelerate.accelerator", "Gradient accumulation steps: 4"),
        ("rulealign.stages.sft", "The used dataset had no length")]


# ---- D18: a hints stage whose STaR filter kept nothing (a GRPO agent that lost its hint reading) ----------------
def test_empty_split_stays_loadable_and_reprompt_says_why_it_cannot_train(tmp_path, capsys):
    from datasets import Dataset, DatasetDict, load_from_disk

    from rulealign.artifacts import save_dataset_dir

    hints = tmp_path / "hints"
    empty = Dataset.from_dict({"prompt": [], "completion": [], "hint": []})
    save_dataset_dir(DatasetDict({"train": empty, "other": Dataset.from_dict({"a": [1, 2]})}), hints, {"k": 1},
                     "hints", "card")
    loaded = load_from_disk(str(hints))  # datasets alone writes no shard for an empty split: IndexError here
    assert len(loaded["train"]) == 0 and loaded["other"]["a"] == [1, 2]
    save_dataset_dir(empty, tmp_path / "plain", {"k": 1}, "hints", "card")
    assert len(load_from_disk(str(tmp_path / "plain"))) == 0
    assert main(["reprompt", "--hints", str(hints), "--profile", str(tmp_path / "profile"),
                 "--action_model", str(tmp_path / "agent"), "--output_dir", str(tmp_path / "reprompt"),
                 "--use_cpu", "true", "--report_to", "none"]) == 2
    err = capsys.readouterr().err
    assert "holds no kept hints" in err and "Traceback" not in err, err
    assert not (tmp_path / "reprompt").exists()
