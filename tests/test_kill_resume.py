"""A kill at any point of any stage loses at most the work in flight and never a finished artifact.

The micro recipe runs in a subprocess that is SIGKILLed once inside every stage kind (shortly after the
stage starts); each rerun must skip what finished, leave every finished artifact untouched, and the last
run must complete with a report that `eval/verify_report.py` confirms."""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
STAGES = ("states", "traces", "sft", "grpo", "profile", "hints", "reprompt", "eval", "report")


def _manifests(runs: Path) -> dict[str, str]:
    return {p.parent.name: p.read_text() for p in runs.glob("*/manifest.json")}


@pytest.mark.slow
def test_kill_inside_every_stage_then_resume(tmp_path):
    sys.path.insert(0, str(REPO / "tests"))
    from test_e2e import micro_recipe

    rec = micro_recipe(tmp_path)
    runs = tmp_path / "runs"
    env = {**os.environ, "WANDB_MODE": "offline", "HF_HUB_OFFLINE": "1", "TOKENIZERS_PARALLELISM": "false",
           "PYTHONUNBUFFERED": "1"}
    cmd = [sys.executable, "-m", "rulealign.cli", "run", str(rec)]
    killed: list[str] = []
    finished: dict[str, str] = {}
    for target in STAGES:
        proc = subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                                cwd=str(REPO), start_new_session=True)
        for line in proc.stdout:
            if f"] {target}: running" in line:
                time.sleep(0.8 if target in ("states", "traces", "hints", "report") else 3.0)
                os.killpg(proc.pid, signal.SIGKILL)
                killed.append(target)
                break
            if f"] {target}: up to date" in line or f"] {target}: done in" in line:
                continue
        proc.wait(timeout=600)
        # what had finished before this run is untouched, byte for byte
        now = _manifests(runs)
        for stage, text in finished.items():
            assert now.get(stage) == text, f"{stage} changed after a kill in {target}"
        finished = {k: v for k, v in now.items() if json.loads(v).get("complete")}
    done = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=900, cwd=str(REPO))
    assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-3000:]
    assert not list(runs.glob("*.tmp-*")) and not list(runs.glob(".*.tmp-*"))  # the rerun removed every leftover
    for stage, text in finished.items():
        assert _manifests(runs)[stage] == text
    assert len(killed) >= 6, killed  # stages that finish within the delay are killed in the next one
    v = subprocess.run([sys.executable, str(REPO / "eval" / "verify_report.py"), "--eval_dir", str(runs / "eval"),
                        "--report", str(runs / "report"), "--reprompt_dir", str(runs / "reprompt")],
                       capture_output=True, text=True)
    assert v.returncode == 0 and "0 differences" in v.stdout, v.stdout
