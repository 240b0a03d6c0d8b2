"""Multi-process training for real: `accelerate launch` with two CPU processes (gloo) runs SFT and GRPO.

recipes/accelerate/ddp-cpu.yaml is the DDP path of recipes/accelerate/ddp.yaml on CPU. Checked: both ranks step
(an epoch goes twice as fast as with one process, on the same per-device batch), one checkpoint and one manifest
are written (by the main process), and a second launch with more steps resumes from the checkpoint.
"""

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from rulealign.cli import main

REPO = Path(__file__).resolve().parents[1]
pytestmark = pytest.mark.slow


def launch(script: str, config: Path, *extra: str, processes: int = 2) -> subprocess.CompletedProcess:
    env = dict(os.environ, OMP_NUM_THREADS="1", TOKENIZERS_PARALLELISM="false")
    cmd = [sys.executable, "-m", "accelerate.commands.launch", "--config_file",
           str(REPO / "recipes" / "accelerate" / "ddp-cpu.yaml"), "--num_processes", str(processes),
           str(REPO / "recipes" / script), "--config", str(config), *extra]
    if processes == 1:
        cmd = [sys.executable, str(REPO / "recipes" / script), "--config", str(config), *extra]
    return subprocess.run(cmd, capture_output=True, text=True, cwd=REPO, env=env, timeout=900)


def micro(tmp: Path, name: str, over: dict) -> Path:
    cfg = yaml.safe_load((REPO / "recipes" / "tiny-cpu" / name).read_text().replace("runs/tiny-cpu", str(tmp)))
    cfg.update(over)
    path = tmp / f"{Path(name).stem}-{abs(hash(json.dumps(over, sort_keys=True))) % 10**6}.yaml"
    path.write_text(yaml.safe_dump(cfg))
    return path


SFT = {"tiny_hidden_size": 32, "tiny_layers": 2, "eval_n": 16, "curve_every": 0, "eval_families": [],
       "per_device_train_batch_size": 8, "warmup_steps": 1, "logging_steps": 1, "save_steps": 4,
       "save_total_limit": 1, "copy_warmup_steps": 2, "copy_warmup_rows": 32, "max_new_tokens": 64,
       "packing": False}
GRPO = {"max_steps": 2, "prompt_pool": 32, "min_prompts": 8, "pass_rate_filter": True, "pass_rate_samples": 1,
        "eval_n": 16,
        "eval_families": [], "per_device_train_batch_size": 8, "generation_batch_size": 16, "num_generations": 4,
        "max_completion_length": 64, "save_steps": 2, "logging_steps": 1, "max_new_tokens": 64}


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("ddp")
    assert main(["states", "--n", "800", "--n_test", "16", "--seed", "3", "--out", str(tmp / "states")]) == 0
    assert main(["traces", "--states", str(tmp / "states"), "--out", str(tmp / "traces"), "--n", "800"]) == 0
    return tmp


def epoch_at(out: Path, step: int) -> float:
    m = json.loads((out / "manifest.json").read_text())
    return next(h["epoch"] for h in m["log_history"] if h.get("step") == step and "loss" in h)


def test_two_process_sft_steps_on_both_ranks_writes_once_and_resumes(data):
    one, two = data / "sft1", data / "sft2"
    r1 = launch("sft.py", micro(data, "sft.yaml", {**SFT, "max_steps": 4, "output_dir": str(one)}), processes=1)
    assert r1.returncode == 0, r1.stderr[-4000:]
    r2 = launch("sft.py", micro(data, "sft.yaml", {**SFT, "max_steps": 4, "output_dir": str(two)}))
    assert r2.returncode == 0, r2.stderr[-4000:]
    # both ranks consume their own batches: at the same step, two processes are twice as far through the data
    assert epoch_at(two, 4) == pytest.approx(2 * epoch_at(one, 4), rel=0.05)
    # one checkpoint, one manifest, written by the main process; the held-out scoring ran once
    assert [p.name for p in two.glob("checkpoint-*")] == ["checkpoint-4"]
    m = json.loads((two / "manifest.json").read_text())
    assert m["complete"] and m["global_step"] == 4 and (two / "heldout_eval.json").is_file()
    assert r2.stdout.count("sft: held-out greedy accuracy") == 1
    # more steps: the second launch resumes from checkpoint-4 instead of starting over
    r3 = launch("sft.py", micro(data, "sft.yaml", {**SFT, "max_steps": 6, "output_dir": str(two)}))
    assert r3.returncode == 0, r3.stderr[-4000:]
    assert "resuming from" in r3.stderr and "checkpoint-4" in r3.stderr
    m = json.loads((two / "manifest.json").read_text())
    assert m["global_step"] == 6
    # steps 1-4 were not trained again (nor the drills): the resumed launch logs steps 5 and 6 only
    assert r3.stdout.count("'loss'") == 2 and r2.stdout.count("'loss'") == 4 + 2
    shutil.rmtree(one)


def test_two_process_grpo_steps_and_writes_once(data):
    sft = data / "sft-for-grpo"
    r = launch("sft.py", micro(data, "sft.yaml", {**SFT, "max_steps": 4, "output_dir": str(sft)}), processes=1)
    assert r.returncode == 0, r.stderr[-4000:]
    out = data / "grpo2"
    r2 = launch("grpo.py", micro(data, "grpo.yaml", {**GRPO, "model_name_or_path": str(sft), "output_dir": str(out)}))
    assert r2.returncode == 0, r2.stderr[-4000:]
    m = json.loads((out / "manifest.json").read_text())
    assert m["complete"] and m["global_step"] == 2
    # the pass-rate filter sampled its share of the pool on each rank and gathered the counts: all 32 are scored
    assert m["prompts"]["pool"] == 32 and m["prompts"]["kept"] >= 8
    assert "filter_seconds" in m["prompts"]
    assert [p.name for p in out.glob("checkpoint-*")] == ["checkpoint-2"]
    # the main process scores the held-out states, before and after: one line each, not one per rank
    assert r2.stdout.count("grpo: held-out greedy accuracy before GRPO") == 1
    assert r2.stdout.count("grpo: held-out greedy accuracy") == 2
    assert (out / "model.safetensors").is_file()
