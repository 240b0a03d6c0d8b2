import json

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import rulealign  # noqa: F401  (registers the env)
from rulealign.cli import main
from rulealign.plants.base import rollout_hrbc
from rulealign.plants.thermal import PlantParams, ThermalPlant
from rulealign.scenarios import sample_scenarios


def test_steady_state_and_time_constant():
    pl = ThermalPlant(PlantParams(sigma_q=0.0))
    T = np.array([0.0])
    for _ in range(2000):
        T = pl.step(T, np.array([10.0]), np.array([1]), np.zeros(1))
    assert T[0] == pytest.approx(20.0, abs=1e-6)  # T_out + a*Q/UA


@pytest.mark.parametrize("kind", ["paper", "feasible", "hard"])
def test_scenarios_ranges_and_determinism(kind):
    a = sample_scenarios(50, 300, seed=3, kind=kind)
    b = sample_scenarios(50, 300, seed=3, kind=kind)
    assert np.array_equal(a.T_out, b.T_out) and np.array_equal(a.noise, b.noise)
    assert a.T_out.min() >= -20 and a.T_out.max() <= 40
    assert np.allclose(a.T_set * 10, np.rint(a.T_set * 10))
    if kind == "paper":
        assert a.T0.min() >= 0 and a.T0.max() <= 45 and a.T_set.min() >= 0 and a.T_set.max() <= 40
    c = sample_scenarios(50, 300, seed=3, stream="train", kind=kind)
    assert not np.allclose(a.T0, c.T0)  # streams are disjoint


def test_simulate_records_obey_the_energy_balance(tmp_path, capsys):
    out = tmp_path / "hrbc.jsonl"
    assert main(["simulate", "--controller", "hrbc", "--episodes", "30", "--steps", "500", "--seed", "7",
                 "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "in-range rate" in printed and "after step 100" in printed
    recs = [json.loads(line) for line in out.read_text().splitlines()]
    assert len(recs) == 15_000
    need = {"episode", "step", "T", "T_out", "T_set", "T_low", "T_high", "T_safe_low", "T_safe_high", "a_prev",
            "expert_action", "rule", "T_next"}
    assert need <= set(recs[0])
    T, Tn, To, a = (np.array([r[k] for r in recs]) for k in ("T_exact", "T_next", "T_out", "expert_action"))
    resid = (Tn - T) * 20.0 - (0.5 * (To - T) + 5.0 * a)
    assert abs(resid.mean()) < 0.02 and resid.std() == pytest.approx(0.5, rel=0.03)
    kurt = ((resid - resid.mean()) ** 4).mean() / resid.var() ** 2
    assert kurt == pytest.approx(3.0, abs=0.25)  # Gaussian, not uniform (1.8) or heavy-tailed
    # a_prev is the previous step's action within an episode
    ep = np.array([r["episode"] for r in recs])
    prev = np.array([r["a_prev"] for r in recs])
    same = ep[1:] == ep[:-1]
    assert np.array_equal(prev[1:][same], a[:-1][same])
    irr = float(printed.split("in-range rate ")[1].split()[0])
    inr = [round(r["T_low"] * 10) <= round(r["T"] * 10) <= round(r["T_high"] * 10) for r in recs]
    assert irr == pytest.approx(np.mean(inr), abs=1e-4)


def test_feasible_irr_close_to_spec():
    r = rollout_hrbc(sample_scenarios(30, 500, seed=7, kind="feasible"))
    from rulealign.plants.base import in_range
    ir = in_range(r.T, r.thresholds["T_low"], r.thresholds["T_high"])
    assert 0.85 < ir.mean() < 0.97 and ir[:, 100:].mean() > 0.9


def test_gym_env():
    env = gym.make("rulealign/ThermalZone-v0", steps=50)
    check_env(env.unwrapped, skip_render_check=True)
    obs, info = env.reset(seed=0)
    assert env.action_space.start == -2 and env.action_space.n == 5
    steps = 0
    truncated = False
    while not truncated:
        obs, reward, terminated, truncated, info = env.step(info["expert_action"])
        assert reward == 1.0 and not terminated
        steps += 1
    assert steps == 50
    env.reset(seed=1)
    with pytest.raises(ValueError, match="allowed"):
        env.unwrapped.step(3)


def test_gym_env_observation_space_covers_the_declared_temperature_range():
    """A zone at the top or bottom of the declared T range (and every threshold of a supported spec) is observed as
    it is, not clipped to the space's edge."""
    from rulealign.spec import SUPPORTED_RANGE

    env = gym.make("rulealign/ThermalZone-v0", steps=5).unwrapped
    env.reset(seed=0)
    for T in SUPPORTED_RANGE.T:
        env.T = T
        obs = env._obs()
        assert obs[0] == np.float32(T) and env.observation_space.contains(obs)
    lo, hi = env.observation_space.low[:7], env.observation_space.high[:7]
    assert (lo <= SUPPORTED_RANGE.T[0] - SUPPORTED_RANGE.margin_max).all()
    assert (hi >= SUPPORTED_RANGE.T[1] + SUPPORTED_RANGE.margin_max).all()
