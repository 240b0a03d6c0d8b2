"""No heater left on, nothing lost: live control fails safe (a deadline on every decision, stop signals, an agent
that never answers, a dead or frozen board, a full disk), and no command replaces what is not its own."""

import json
import os
import signal
import time

import pytest
from fake_openai import State, serve
from test_plants import _log

from rulealign.cli import main
from rulealign.loop import RuleActionAgent as R


@pytest.fixture
def endpoint(tmp_path, monkeypatch):
    """A fake OpenAI-compatible endpoint; set `.fail` to one of fake_openai.FAIL_MODES."""
    monkeypatch.setenv("FAKE_KEY", "k")
    st = State(tmp_path / "served.log", wrong_every=0)
    srv, url = serve(st)
    st.url = url
    yield st
    srv.shutdown()


def api_args(endpoint):
    return ["--model", "openai:fake", "--api_base_url", endpoint.url, "--api_key_env", "FAKE_KEY", "--n_max", "1",
            "--reprompt", "none"]


def step_times(monkeypatch, cls):
    """The wall time of every plant step (when the plant received an action)."""
    times, orig = [], cls.step

    def timed(self, actions):
        times.append(time.monotonic())
        return orig(self, actions)

    monkeypatch.setattr(cls, "step", timed)
    return times


@pytest.mark.parametrize("plant", ["tclab_model", "tclab"])
def test_a_hanging_endpoint_never_leaves_the_plant_without_an_action_longer_than_a_sample(
        tmp_path, endpoint, monkeypatch, capsys, plant, request):
    from rulealign.plants.tclab import TCLabBoard, TCLabModels

    endpoint.fail = "stall"  # answers nothing for 2.5 s, ten sample times
    sample = 0.25
    times = step_times(monkeypatch, TCLabBoard if plant == "tclab" else TCLabModels)
    out = tmp_path / "log.jsonl"
    args = ["control", *api_args(endpoint), "--plant", plant, "--sample_time", str(sample), "--T_set", "40",
            "--steps", "20", "--out", str(out)]
    if plant == "tclab":
        args += ["--port", request.getfixturevalue("board").port]
    t0 = time.monotonic()
    assert main(args) == 2  # an agent that never answers stops the run
    err = capsys.readouterr().err
    assert "gave no usable answer on 5 steps in a row" in err and "heaters off" in err and "Traceback" not in err
    recs = _log(out)
    assert len(recs) == 5
    # every step executed the rules' action, within the deadline (90 % of the sample time)
    assert all(r["outcome"] == "failure" and r["executed_action"] == r["expert_action"] for r in recs)
    assert all(r["latency_s"] <= sample for r in recs)
    gaps = [b - a for a, b in zip([t0, *times], times)]
    assert max(gaps[1:]) <= sample + 0.1, gaps  # between two actions at most one sample time
    summary = json.loads((tmp_path / "log.summary.json").read_text())
    assert summary["deadline_misses"] >= 1 and "no usable answer" in summary["stopped_by"]
    if plant == "tclab":
        b = request.getfixturevalue("board")
        assert b.Q1 == 0.0 and b.stopped


@pytest.mark.parametrize("mode", ["401", "null_content"])
def test_an_agent_that_fails_on_every_step_stops_the_run_instead_of_running_on_the_fallback(
        tmp_path, endpoint, capsys, mode):
    endpoint.fail = mode  # an auth error / a garbage reply
    out = tmp_path / "log.jsonl"
    assert main(["control", *api_args(endpoint), "--plant", "tclab_model", "--T_set", "40", "--steps", "30",
                 "--max_failed_steps", "3", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "gave no usable answer on 3 steps in a row" in err and "Traceback" not in err
    assert ("request(s) failed" in err) == (mode == "401")
    assert len(_log(out)) == 3
    assert "no usable answer" in json.loads((tmp_path / "log.summary.json").read_text())["stopped_by"]


def test_sighup_stops_at_once_with_the_heater_off_and_a_summary(tmp_path, board, monkeypatch):
    orig = R.act

    sent = {}

    def hangup(self, rows, hints=None, do_sample=None, seed=None):
        if rows[0]["step"] == 4:
            assert board.Q1 > 0
            sent["at"] = time.monotonic()
            os.kill(os.getpid(), signal.SIGHUP)  # the terminal or SSH session closed
            time.sleep(2.0)  # the signal stops the run at once, not after this decision
        return orig(self, rows, hints, do_sample, seed)

    monkeypatch.setattr(R, "act", hangup)
    out = tmp_path / "board.jsonl"
    before = signal.getsignal(signal.SIGHUP)
    assert main(["control", "--model", "hrbc", "--plant", "tclab", "--port", board.port, "--sample_time", "0.05",
                 "--T_set", "45", "--steps", "20", "--out", str(out)]) == 0
    assert time.monotonic() - sent["at"] < 1.5  # heater off and summary written before the decision came back
    assert len(_log(out)) == 4 and board.Q1 == 0.0 and board.stopped and board.commands[-1] == "X"
    assert json.loads((tmp_path / "board.summary.json").read_text())["stopped_by"] == "signal"
    assert signal.getsignal(signal.SIGHUP) == before


def test_a_resumed_board_run_keeps_the_ambient_and_feed_forward_it_started_with(tmp_path, board, capsys):
    out = tmp_path / "board.jsonl"
    args = ["control", "--model", "hrbc", "--plant", "tclab", "--port", board.port, "--sample_time", "0.05",
            "--T_set", "45", "--out", str(out)]
    assert main([*args, "--steps", "6"]) == 0
    first = _log(out)
    assert "heater feed-forward" in capsys.readouterr().out
    board.model._T1 += 10.0  # the board warmed up meanwhile: its reading is no ambient any more
    assert main([*args, "--steps", "10"]) == 0
    assert "with the ambient" in capsys.readouterr().out
    recs = _log(out)
    assert len(recs) == 10 and {r["T_out"] for r in recs} == {first[0]["T_out"]}
    base = first[0]["actuator"] - 5.0 * first[0]["executed_action"]
    assert all(r["actuator"] == pytest.approx(min(100.0, max(0.0, base + 5.0 * r["executed_action"]))) for r in recs)


@pytest.mark.parametrize("fault", ["dead", "frozen"])
def test_a_dead_or_frozen_board_ends_in_one_line_with_the_summary(tmp_path, board, monkeypatch, capsys, fault):
    orig = R.act

    def unplug(self, rows, hints=None, do_sample=None, seed=None):
        if rows[0]["step"] == 3:
            if fault == "dead":
                board.close()  # the USB cable pulled
            else:
                board.frozen = True  # the firmware hangs: commands are read, none answered
        return orig(self, rows, hints, do_sample, seed)

    monkeypatch.setattr(R, "act", unplug)
    out = tmp_path / "board.jsonl"
    assert main(["control", "--model", "hrbc", "--plant", "tclab", "--port", board.port, "--sample_time", "0.05",
                 "--T_set", "45", "--steps", "20", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "the plant failed at step 3" in err and "Traceback" not in err
    assert len(_log(out)) == 3
    summary = json.loads((tmp_path / "board.summary.json").read_text())
    assert summary["n"] == 3 and "the plant failed at step 3" in summary["stopped_by"]


def test_a_full_disk_ends_the_run_with_the_heater_off(tmp_path, board, monkeypatch, capsys):
    import errno

    import rulealign.control as control

    orig, calls = control._append, {"n": 0}

    def full(fh, rec):
        calls["n"] += 1
        if calls["n"] == 4:
            raise OSError(errno.ENOSPC, "No space left on device")
        return orig(fh, rec)

    monkeypatch.setattr(control, "_append", full)
    out = tmp_path / "board.jsonl"
    assert main(["control", "--model", "hrbc", "--plant", "tclab", "--port", board.port, "--sample_time", "0.05",
                 "--T_set", "45", "--steps", "20", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "cannot be written at step 3" in err and "No space left" in err
    assert board.Q1 == 0.0 and board.stopped and len(_log(out)) == 3


# ---- no silent overwrite ---------------------------------------------------------------------------------
def test_act_never_replaces_its_input_nor_an_existing_file_without_overwrite(tmp_path, capsys):
    inp = tmp_path / "x.jsonl"
    inp.write_text(json.dumps({"T": 20.0, "T_set": 25.0}) + "\n")
    before = inp.read_text()
    for out in (inp, tmp_path / "." / "x.jsonl"):
        assert main(["act", "--model", "hrbc", "--input", str(inp), "--output", str(out), "--overwrite", "true"]) == 2
        assert "is the input" in capsys.readouterr().err and inp.read_text() == before
    other = tmp_path / "o.jsonl"
    other.write_text("earlier results\n")
    assert main(["act", "--model", str(tmp_path / "m"), "--input", str(inp), "--output", str(other)]) == 2
    assert "exists; allowed: another path, or --overwrite true" in capsys.readouterr().err
    assert other.read_text() == "earlier results\n"


def test_control_overwrite_keeps_every_earlier_log_and_refuses_a_device(tmp_path, capsys):
    out = tmp_path / "log.jsonl"
    args = ["control", "--model", "hrbc", "--plant", "thermal", "--T_set", "20", "--out", str(out)]
    assert main([*args, "--steps", "3"]) == 0
    one = out.read_text()
    assert main([*args, "--steps", "4", "--overwrite", "true"]) == 0
    two = out.read_text()
    assert main([*args, "--steps", "5", "--overwrite", "true"]) == 0
    assert (tmp_path / "log.jsonl.old").read_text() == one and (tmp_path / "log.jsonl.old.1").read_text() == two
    assert len(_log(out)) == 5
    capsys.readouterr()
    assert main(["control", "--model", "hrbc", "--out", "/dev/null", "--overwrite", "true", "--steps", "2"]) == 2
    assert "not a regular file" in capsys.readouterr().err and os.path.exists("/dev/null")


def test_overwrite_never_deletes_a_folder_that_is_not_the_stages_own_and_no_temp_is_left(tmp_path, capsys,
                                                                                          monkeypatch):
    mine = tmp_path / "mine"
    mine.mkdir()
    (mine / "notes.txt").write_text("keep me")
    assert main(["states", "--n", "20", "--n_test", "0", "--out", str(mine), "--overwrite", "true"]) == 2
    assert (mine / "notes.txt").read_text() == "keep me"
    sub = tmp_path / "sub"
    sub.mkdir()
    monkeypatch.chdir(sub)
    assert main(["states", "--n", "20", "--n_test", "0", "--out", "..", "--overwrite", "true"]) == 2
    assert "holds files that are not a rulealign artifact" in capsys.readouterr().err
    assert not [p for p in tmp_path.parent.iterdir() if ".tmp-" in p.name]
    assert not [p for p in tmp_path.iterdir() if ".tmp-" in p.name] and (mine / "notes.txt").exists()


def test_a_failed_swap_leaves_no_temp_folder_and_the_old_artifact_in_place(tmp_path, monkeypatch):
    import rulealign.artifacts as artifacts

    out = tmp_path / "s"
    assert main(["states", "--n", "20", "--n_test", "0", "--out", str(out)]) == 0
    before = (out / "manifest.json").read_text()
    real = os.replace

    def failing(src, dst):  # the stage's folder swap fails (a file's atomic write still works)
        if os.path.isdir(src) and os.path.basename(src).startswith("s.tmp-"):
            raise PermissionError("the swap failed")
        return real(src, dst)

    monkeypatch.setattr(artifacts.os, "replace", failing)
    assert main(["states", "--n", "30", "--n_test", "0", "--out", str(out)]) == 2
    assert (out / "manifest.json").read_text() == before
    assert not [p for p in tmp_path.iterdir() if ".tmp-" in p.name or ".old-" in p.name]
