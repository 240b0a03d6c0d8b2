"""The plant interface: the thermal zone unchanged through it, the TCLab twin and board, gym envs, and
`rulealign control`."""

import json
import math

import numpy as np
import pytest

from rulealign.loop import LoopConfig, RuleActionAgent, run_closed_loop
from rulealign.plants import PlantConfig, make_plant
from rulealign.plants.base import Plant, rollout_hrbc
from rulealign.plants.tclab import TCLAB_MODEL_GAIN, HeaterMap, TCLabModels
from rulealign.plants.thermal import PlantParams, ThermalZones
from rulealign.scenarios import sample_scenarios


# ----------------------------------------------------------------------------------------------------------------
# The thermal zone through the interface is the documented Euler step, bit for bit
# ----------------------------------------------------------------------------------------------------------------
def test_thermal_loop_through_the_interface_is_the_plain_energy_balance():
    p = PlantParams(C=15.0, UA=0.6, Q=4.0, sigma_q=0.7)
    scn = sample_scenarios(4, 80, seed=3, kind="paper")
    recs = run_closed_loop(scn, RuleActionAgent(), LoopConfig(validator="twin", fallback="agent"), None,
                           plant=p, progress=False)
    for r in recs:
        b, t = r["episode"], r["step"]
        T = r["T_exact"]
        drive = p.UA * (scn.T_out[b, t] - T) + p.Q * r["executed_action"] + p.sigma_q * scn.noise[b, t]
        expect = T + p.dt / p.C * drive
        assert r["T_next"] == expect  # the same float operations as before the interface: exactly equal
        assert r["T_out"] == scn.T_out[b, t] and r["actuator"] is None
    # a Plant instance and its parameters give the same records
    again = run_closed_loop(scn, RuleActionAgent(), LoopConfig(validator="twin", fallback="agent"), None,
                            plant=ThermalZones(p), progress=False)
    strip = lambda rs: [{k: v for k, v in r.items() if k != "latency_s"} for r in rs]  # noqa: E731
    assert strip(again) == strip(recs)
    roll = rollout_hrbc(scn, plant=p)
    T = np.array([[r["T_exact"] for r in recs if r["episode"] == b] for b in range(4)])
    assert np.array_equal(roll.T, T) and roll.actuator is None


class _SpyPlant(ThermalZones):
    closed = 0

    def close(self):
        type(self).closed += 1


class _Boom(RuleActionAgent):
    def __init__(self, at):
        super().__init__()
        self.calls, self.at = 0, at

    def act(self, rows, hints=None, do_sample=None, seed=None):
        self.calls += 1
        if self.calls == self.at:
            raise RuntimeError("agent crashed")
        return super().act(rows, hints, do_sample, seed)


def test_the_loop_closes_the_plant_on_an_exception():
    scn = sample_scenarios(2, 20, seed=1)
    with pytest.raises(RuntimeError, match="agent crashed"):
        run_closed_loop(scn, _Boom(5), LoopConfig(), None, plant=_SpyPlant(), progress=False)
    assert _SpyPlant.closed == 1


def test_plant_names_and_errors():
    assert isinstance(make_plant("thermal"), Plant) and isinstance(make_plant("tclab_model"), Plant)
    with pytest.raises(ValueError, match=r"plant='tclabx'; allowed: \['thermal', 'tclab_model', 'tclab'"):
        PlantConfig(plant="tclabx")
    with pytest.raises(ValueError, match="HeaterMap.step_pct"):
        PlantConfig(plant="tclab_model", heater_step=0)
    with pytest.raises(ValueError, match="PlantParams.C"):
        PlantConfig(C=-1)
    with pytest.raises(ValueError, match="validator='twin' needs a plant with a nominal thermal model"):
        run_closed_loop(sample_scenarios(1, 3, kind="tclab"), RuleActionAgent(), LoopConfig(validator="twin"),
                        plant=TCLabModels(), progress=False)


# ----------------------------------------------------------------------------------------------------------------
# TCLab: heater map, the twin in lockstep, seeded sensor noise
# ----------------------------------------------------------------------------------------------------------------
def test_heater_map_feedforward_step_and_clipping():
    hm = HeaterMap(step_pct=10.0)
    base = hm.base(np.array([41.0, 200.0]), np.array([21.0, 21.0]))
    assert base[0] == pytest.approx(TCLAB_MODEL_GAIN * 20) and base[1] == 100.0
    assert hm(np.array([2, -2]), np.array([50.0, 5.0])).tolist() == [70.0, 0.0]
    assert HeaterMap(feedforward=30.0).base(np.array([60.0]), np.array([21.0])).tolist() == [30.0]
    with pytest.raises(ValueError, match="allowed: integers in -2..2"):
        hm(np.array([3]), np.array([50.0]))
    with pytest.raises(ValueError, match=r"HeaterMap.feedforward=120"):
        HeaterMap(feedforward=120)


def test_tclab_model_feedforward_holds_the_setpoint_and_matches_tclab():
    """Action 0 for 2 h of lab time: the feed-forward alone settles at T_set (the gain is the model's own)."""
    scn = sample_scenarios(3, 1440, seed=2, kind="tclab")
    scn.noise[:] = 0.0
    pl = TCLabModels(HeaterMap(step_pct=5.0), sample_time=5.0, sensor_noise=0.0)
    T = pl.reset(scn)
    assert np.all(np.abs(T - 21.0) < 0.33)  # a cold start at ambient, as the thermistor reads it
    for _ in range(1440):
        T = pl.step(np.zeros(3, dtype=int))
    assert np.all(np.abs(T - scn.T_set) < 0.5), (T, scn.T_set)
    pl.close()
    assert pl.actuator.tolist() == [0.0, 0.0, 0.0] and all(lab._Q1 == 0 for lab in pl.labs)

    # the plant is tclab.TCLabModel itself: the same inputs give the package's own readings
    import contextlib
    import io

    from tclab import TCLabModel

    with contextlib.redirect_stdout(io.StringIO()):
        lab = TCLabModel(synced=False)
    lab.tlast = 0.0
    pl = TCLabModels(HeaterMap(step_pct=5.0), sample_time=5.0, sensor_noise=0.0)
    one = sample_scenarios(1, 50, seed=2, kind="tclab")
    one.noise[:] = 0.0
    pl.reset(one)
    for k in range(50):
        a = (k % 5) - 2
        got = pl.step(np.array([a]))[0]
        lab.Q1(float(pl.actuator[0]))
        lab.update(5.0 * (k + 1))
        assert got == lab.quantize(lab._T1)


def test_tclab_model_runs_see_the_same_sensor_noise():
    scn = sample_scenarios(3, 120, seed=4, kind="tclab")
    a = rollout_hrbc(scn, plant=TCLabModels())
    b = rollout_hrbc(scn, plant=TCLabModels())
    assert np.array_equal(a.T, b.T) and np.array_equal(a.actuator, b.actuator)
    assert np.all(a.actuator >= 0) and np.all(a.actuator <= 100)
    quant = a.T / 0.3223  # every reading on the thermistor's 0.32 degC grid
    assert np.allclose(quant, np.rint(quant), atol=1e-6)
    other = sample_scenarios(3, 120, seed=5, kind="tclab")
    other.T_set[:] = scn.T_set
    assert not np.array_equal(rollout_hrbc(other, plant=TCLabModels()).T, a.T)  # other noise, other readings


# ----------------------------------------------------------------------------------------------------------------
# Gymnasium: any env through two functions
# ----------------------------------------------------------------------------------------------------------------
def test_gym_adapter_drives_a_user_env_and_reports_its_errors():
    from examples.heated_room import heater_kw, outside, temperature
    from rulealign.plants.gym import GymPlant

    scn = sample_scenarios(2, 150, seed=1)
    scn.T_set[:] = 21.0
    pl = GymPlant("examples.heated_room:HeatedRoom-v0", temperature, heater_kw, outside, seed=3)
    recs = run_closed_loop(scn, RuleActionAgent(), LoopConfig(), None, plant=pl, progress=False)
    assert {r["T_out"] for r in recs} == {5.0}
    assert {r["actuator"] for r in recs} <= {0.0, 0.75, 1.5, 2.25, 3.0}
    late = [r["in_range"] for r in recs if r["step"] >= 60]
    assert np.mean(late) > 0.8  # the rules hold the user's room in its band
    with pytest.raises(ValueError, match="no such Gymnasium env id"):
        GymPlant("NoSuchEnv-v9")
    with pytest.raises(ValueError, match="gym_action='examples.heated_room:nope'"):
        make_plant(PlantConfig(plant="gym:examples.heated_room:HeatedRoom-v0", gym_action="examples.heated_room:nope"))
    bad = GymPlant("examples.heated_room:HeatedRoom-v0", lambda obs: math.nan)
    with pytest.raises(ValueError, match="temperature\\(obs\\) gave"):
        bad.reset(scn)


def test_env_runs_on_the_tclab_twin():
    import gymnasium as gym

    env = gym.make("rulealign/ThermalZone-v0", plant=TCLabModels(), scenario_kind="tclab", steps=30)
    obs, info = env.reset(seed=0)
    assert abs(obs[0] - 21.0) < 0.4
    for _ in range(30):
        obs, r, term, trunc, info = env.step(info["expert_action"])
    assert trunc and 0.0 <= info["actuator"] <= 100.0
    env.close()


# ----------------------------------------------------------------------------------------------------------------
# rulealign control: logs, resume, clean stop, the board on a pseudo-terminal
# ----------------------------------------------------------------------------------------------------------------
def _log(path):
    return [json.loads(line) for line in path.read_text().splitlines()]


def test_control_logs_resumes_by_replay_and_refuses_another_run(tmp_path, monkeypatch):
    from rulealign.cli import main
    from rulealign.loop import RuleActionAgent as R

    out = tmp_path / "log.jsonl"
    args = ["control", "--model", "hrbc", "--plant", "tclab_model", "--T_set", "45", "--out", str(out)]
    assert main([*args, "--steps", "40"]) == 0
    full = tmp_path / "full.jsonl"
    assert main(["control", "--model", "hrbc", "--plant", "tclab_model", "--T_set", "45", "--out", str(full),
                 "--steps", "70"]) == 0
    assert main([*args, "--steps", "70"]) == 0  # resumed: replays 40 steps, then goes on
    a, b = _log(out), _log(full)
    strip = lambda rs: [{k: v for k, v in r.items() if k not in ("latency_s", "attempts")} for r in rs]  # noqa: E731
    assert strip(a) == strip(b) and [r["step"] for r in a] == list(range(70))
    assert all(r["actuator"] is not None for r in a)
    # a different spec on the same log: refused, naming the field
    assert main([*args[:-4], "--T_set", "46", "--out", str(out), "--steps", "80"]) == 2
    # a torn last line (a crash mid-write) is dropped and redone
    text = out.read_text().splitlines()
    out.write_text("\n".join(text[:-1]) + "\n" + text[-1][:30])
    assert main([*args, "--steps", "70"]) == 0
    assert strip(_log(out)) == strip(b)
    # Ctrl-C mid-run: a clean stop, every finished step logged; the same command resumes
    calls = {"n": 0}
    orig = R.act

    def interrupted(self, rows, hints=None, do_sample=None, seed=None):
        calls["n"] += 1
        if calls["n"] == 11:
            raise KeyboardInterrupt
        return orig(self, rows, hints, do_sample, seed)

    stop = tmp_path / "stop.jsonl"
    monkeypatch.setattr(R, "act", interrupted)
    sargs = ["control", "--model", "hrbc", "--plant", "tclab_model", "--T_set", "45", "--out", str(stop),
             "--steps", "70"]
    assert main(sargs) == 0
    assert len(_log(stop)) == 10
    monkeypatch.setattr(R, "act", orig)
    assert main(sargs) == 0
    assert strip(_log(stop)) == strip(b)
    # SIGTERM (a service manager stopping the run) stops the same way
    import os
    import signal

    def terminated(self, rows, hints=None, do_sample=None, seed=None):
        if rows[0]["step"] == 5:
            os.kill(os.getpid(), signal.SIGTERM)
        return orig(self, rows, hints, do_sample, seed)

    term = tmp_path / "term.jsonl"
    monkeypatch.setattr(R, "act", terminated)
    before = signal.getsignal(signal.SIGTERM)
    assert main([*sargs[:-4], "--out", str(term), "--steps", "70"]) == 0
    assert len(_log(term)) == 5
    assert signal.getsignal(signal.SIGTERM) == before  # the handler is only installed for the run


def test_control_drives_the_tclab_board_and_leaves_the_heater_off(tmp_path, board, monkeypatch):
    """`rulealign control --plant tclab --port PTY` through tclab.TCLab and pyserial against the fake board: the
    heater is on during the run and off afterwards, also when the run dies mid-way."""
    from rulealign.cli import main
    from rulealign.loop import RuleActionAgent as R

    out = tmp_path / "board.jsonl"
    seen = []
    orig = R.act

    def watch(self, rows, hints=None, do_sample=None, seed=None):
        seen.append(board.Q1)
        return orig(self, rows, hints, do_sample, seed)

    monkeypatch.setattr(R, "act", watch)
    args = ["control", "--model", "hrbc", "--plant", "tclab", "--port", board.port, "--sample_time", "0.05",
            "--T_set", "40", "--out", str(out)]
    assert main([*args, "--steps", "8"]) == 0
    recs = _log(out)
    assert len(recs) == 8 and max(seen[1:]) > 0  # heater was driven
    assert all(r["actuator"] == pytest.approx(
        min(100.0, max(0.0, TCLAB_MODEL_GAIN * (40 - recs[0]["T_out"]) + 5.0 * r["executed_action"]))) for r in recs)
    assert board.Q1 == 0.0 and board.Q2 == 0.0 and board.stopped and board.commands[-1] == "X"

    def boom(self, rows, hints=None, do_sample=None, seed=None):
        if rows[0]["step"] == 11:
            raise RuntimeError("agent crashed mid-run")
        return orig(self, rows, hints, do_sample, seed)

    monkeypatch.setattr(R, "act", boom)
    board.stopped = False
    with pytest.raises(RuntimeError, match="agent crashed mid-run"):
        main([*args, "--steps", "16"])  # resumes at step 8, dies at step 11
    assert len(_log(out)) == 11
    assert board.Q1 == 0.0 and board.stopped and board.commands[-1] == "X"


def test_eval_tclab_protocol_and_its_report_section(tmp_path):
    from rulealign.report import ReportConfig, build_report
    from rulealign.stages.evaluate import EvalConfig, run_evaluate

    cfg = EvalConfig(out=str(tmp_path / "eval"), controllers=["hrbc"], protocols=["tclab"], tclab_episodes=3,
                     tclab_steps=120, seed=7)
    run_evaluate(cfg)
    s = json.loads((tmp_path / "eval" / "hrbc" / "tclab" / "summary.json").read_text())
    assert s["n"] == 360 and s["accuracy"] == 1.0 and s["episodes"] == 3
    assert s["hrbc"]["tclab"]["in_range_rate"] == pytest.approx(s["in_range_rate"])  # the same scenarios and noise
    from datasets import load_from_disk

    recs = load_from_disk(str(tmp_path / "eval" / "hrbc" / "tclab" / "records")).to_list()
    assert {r["scenario_set"] for r in recs} == {"tclab"} and all(0 <= r["actuator"] <= 100 for r in recs)
    assert all(abs(r["T_exact"] - 21.0) < 0.4 for r in recs if r["step"] == 0)  # cold starts at ambient
    assert all(30 <= r["T_set"] <= 55 for r in recs)
    build_report(ReportConfig(eval_dir=str(tmp_path / "eval"), out=str(tmp_path / "report")))
    md = (tmp_path / "report" / "report.md").read_text()
    assert "## TCLab digital twin: 3 cold starts × 120 steps" in md and (tmp_path / "report" / "tclab.png").is_file()
    with pytest.raises(ValueError, match="tclab_episodes=0"):
        EvalConfig(tclab_episodes=0)


def test_ctrl_c_on_the_board_leaves_the_heater_off(tmp_path, board, monkeypatch):
    from rulealign.cli import main
    from rulealign.loop import RuleActionAgent as R

    orig = R.act

    def ctrl_c(self, rows, hints=None, do_sample=None, seed=None):
        if rows[0]["step"] == 4:
            assert board.Q1 > 0  # heating when the user presses Ctrl-C
            raise KeyboardInterrupt
        return orig(self, rows, hints, do_sample, seed)

    monkeypatch.setattr(R, "act", ctrl_c)
    out = tmp_path / "board.jsonl"
    assert main(["control", "--model", "hrbc", "--plant", "tclab", "--port", board.port, "--sample_time", "0.05",
                 "--T_set", "45", "--steps", "20", "--out", str(out)]) == 0
    assert len(_log(out)) == 4
    assert board.Q1 == 0.0 and board.Q2 == 0.0 and board.stopped and board.commands[-1] == "X"
