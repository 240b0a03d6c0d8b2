"""`rulealign control`: a trained agent live on a plant, with Algorithm 1 (validator, reprompting, fallback).

One step at a time: read T, decide (`loop.decide`), apply the executed action, log the step record (the same
record as the protocols, `rulealign.records`) to a JSONL file, flushed and fsynced, so a crash or a power cut loses
at most the step in flight. A live progress line shows step, T, band, action, heater and outcome.

Stopping: Ctrl-C (or SIGTERM) stops at once and cleanly: the step in flight is dropped (a resume redoes it), the
plant is closed (TCLab heaters off), the log holds every finished step, and the same command resumes it.
Any other error also closes the plant first.
Resuming: a model plant (thermal, tclab_model) replays the logged actions on a fresh plant, checking each
reading against the log, and goes on from the same state; the real board (tclab) and gym plants go on from the
present reading with the logged step count and a_prev.
"""

from __future__ import annotations

import json
import logging
import math
import os
import signal
from contextlib import contextmanager
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from .artifacts import write_json_atomic
from .loop import FALLBACKS, LoopConfig, apply_step, decide, make_validator, state_rows, step_seed
from .plants import PlantConfig
from .scenarios import Scenarios, rng_for
from .spec import RequirementSpec, thresholds_tenths, to_tenths

logger = logging.getLogger(__name__)
REPLAYABLE = ("thermal", "tclab_model")  # plants whose state a replay of the logged actions restores exactly


@dataclass
class ControlConfig:
    model: str = field(default="runs/tiny-cpu/grpo", metadata={
        "help": "Action agent: a checkpoint path, 'hrbc', 'vllm:<path>' or 'openai:<model>'."})
    out: str = field(default="runs/control/log.jsonl", metadata={
        "help": "JSONL log, one step record per line (resumed when it exists and the run matches)."})
    steps: int = field(default=360, metadata={"help": "Steps of the run (x the plant's sample time)."})
    T_set: float = field(default=40.0, metadata={"help": "Setpoint (degC)."})
    band: float = field(default=2.0, metadata={"help": "Half-width of the target band (degC)."})
    safety_margin: float = field(default=5.0, metadata={"help": "Distance of the safety limits from T_set (degC)."})
    unit: str = field(default="Q", metadata={"help": "Action unit symbol in the prompts."})
    ambient: float | None = field(default=None, metadata={
        "help": "Ambient temperature (degC) of model plants; default 21 (the TCLab's) / 15 (thermal). The board "
                "reads its own from its first reading at rest."})
    T0: float | None = field(default=None, metadata={"help": "Start temperature of model plants (default: ambient)."})
    seed: int = field(default=7, metadata={"help": "Seed of the plant noise and of sampled retries."})
    n_max: int = field(default=3, metadata={"help": "Attempts per step."})
    validator: str = field(default="rules", metadata={"help": "rules | twin (thermal only) | none."})
    fallback: str = field(default="expert", metadata={"help": f"On failure execute: {list(FALLBACKS)}."})
    reprompt: str = field(default="rule", metadata={
        "help": "'rule', 'empty', 'none', 'api', or a reprompt-agent checkpoint path."})
    retry_temperature: float = field(default=0.0, metadata={"help": "Sampling temperature of retries (0: greedy)."})
    prompt_style: str = field(default="compact", metadata={"help": "Prompt style of local models."})
    max_new_tokens: int = field(default=160, metadata={"help": "Completion budget of local models."})
    device: str | None = field(default=None, metadata={"help": "cpu / cuda."})
    api_base_url: str | None = field(default=None, metadata={"help": "OpenAI-compatible endpoint of API models."})
    api_key_env: str = field(default="OPENAI_API_KEY", metadata={"help": "Env var with the API key."})
    overwrite: bool = field(default=False, metadata={"help": "Start a new log even when one exists (the old one "
                                                             "is kept as <out>.old)."})

    def __post_init__(self) -> None:
        RequirementSpec(T_set=self.T_set, band=self.band, safety_margin=self.safety_margin, unit=self.unit)
        if isinstance(self.steps, bool) or self.steps < 1:
            raise ValueError(f"steps={self.steps!r}; allowed: an integer >= 1")
        for name in ("ambient", "T0"):
            v = getattr(self, name)
            if v is not None and not (math.isfinite(v) and -100 <= v <= 200):
                raise ValueError(f"{name}={v!r}; allowed: a temperature in [-100, 200] degC")
        LoopConfig(n_max=self.n_max, validator=self.validator, fallback=self.fallback,
                   retry_temperature=self.retry_temperature)  # validates
        if Path(self.out).is_dir():
            raise IsADirectoryError(f"out={self.out!r} is a folder; allowed: a .jsonl file path")

    @property
    def loop(self) -> LoopConfig:
        return LoopConfig(n_max=self.n_max, validator=self.validator, fallback=self.fallback,
                          retry_temperature=self.retry_temperature)


def _identity(cfg: ControlConfig, plant: PlantConfig) -> dict[str, Any]:
    """What a log must match to be resumed (everything but the run length and overwrite)."""
    c = {k: v for k, v in asdict(cfg).items() if k not in ("steps", "overwrite", "out", "device")}
    return {"control": c, "plant": asdict(plant)}


def _scenario(cfg: ControlConfig, plant: PlantConfig) -> Scenarios:
    if plant.plant == "tclab":
        amb = math.nan  # the board's first reading
    else:
        amb = cfg.ambient if cfg.ambient is not None else (21.0 if plant.plant.startswith("tclab") else 15.0)
    T0 = cfg.T0 if cfg.T0 is not None else (amb if math.isfinite(amb) else 21.0)
    noise = rng_for(cfg.seed, "eval").standard_normal((1, cfg.steps))
    return Scenarios(np.array([float(T0)]), np.array([float(to_tenths(cfg.T_set) / 10)]),
                     np.full((1, cfg.steps), amb), noise, "control")


def read_log(path: Path) -> list[dict[str, Any]]:
    """The complete records of a log. A torn last line (a crash mid-write) is cut off the file, with a warning, so
    the resumed run appends after the last complete record."""
    data = path.read_bytes()
    recs, pos = [], 0
    lines = data.split(b"\n")
    for i, line in enumerate(lines):
        if not line.strip():
            pos += len(line) + 1
            continue
        try:
            recs.append(json.loads(line))
        except (json.JSONDecodeError, UnicodeDecodeError):
            if i == len(lines) - 1:  # no newline after it: the write in flight when the run died
                logger.warning("control: %s: cutting a torn last line (a crash mid-write)", path)
                with path.open("r+b") as fh:
                    fh.truncate(pos)
                break
            raise ValueError(f"{path}: line {i + 1} is not a JSON record; allowed: a log written by "
                             "`rulealign control` (give --overwrite to start a new one)") from None
        pos += len(line) + 1
    for i, r in enumerate(recs):
        if r.get("step") != i:
            raise ValueError(f"{path}: record {i} has step {r.get('step')!r}; the log is not one run "
                             "(give --overwrite to start a new one)")
    return recs


@contextmanager
def _sigterm_as_interrupt():
    """SIGTERM (a service manager, `kill`) stops like Ctrl-C: after the step in flight, heaters off."""
    def handler(signum, frame):
        raise KeyboardInterrupt
    try:
        old = signal.signal(signal.SIGTERM, handler)
    except ValueError:  # not the main thread
        yield
        return
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, old)


def _append(fh, rec: dict[str, Any]) -> None:
    fh.write(json.dumps(rec) + "\n")
    fh.flush()
    os.fsync(fh.fileno())


def _agents(cfg: ControlConfig) -> tuple[Any, Any]:
    from .controllers import make_agent
    from .reprompting import make_reprompt

    agent = make_agent(cfg.model, device=cfg.device, max_new_tokens=cfg.max_new_tokens, batch_size=8,
                       prompt_style=cfg.prompt_style, api_base_url=cfg.api_base_url, api_key_env=cfg.api_key_env,
                       field_name="model")
    reprompt = None if cfg.model == "hrbc" else make_reprompt(cfg.reprompt, cfg.device, 8)
    return agent, reprompt


def run_control(cfg: ControlConfig, plant_cfg: PlantConfig | None = None) -> dict[str, Any]:
    from tqdm.auto import tqdm

    from .metrics import summarize

    plant_cfg = plant_cfg or PlantConfig()
    loop = cfg.loop
    pl = plant_cfg.build(cfg.seed)  # nothing is connected before reset()
    validator = make_validator(loop.validator, pl, loop.twin_horizon)
    out = Path(cfg.out)
    meta_path = out.with_name(out.name + ".meta.json")
    ident = _identity(cfg, plant_cfg)
    done: list[dict[str, Any]] = []
    if out.exists() and not cfg.overwrite:
        old = json.loads(meta_path.read_text()) if meta_path.is_file() else None
        if old != ident:
            diff = sorted(k for part in ("control", "plant") for k in set(ident[part]) | set((old or {}).get(part, {}))
                          if (old or {}).get(part, {}).get(k) != ident[part].get(k)) if old else ["(no meta file)"]
            raise ValueError(f"out={cfg.out!r} holds the log of another run (differs in {diff}); give the same "
                             "settings to resume it, another --out, or --overwrite")
        done = read_log(out)
        if len(done) >= cfg.steps:
            print(f"control: {out} already has {len(done)} steps (steps={cfg.steps}); nothing to do")
            return summarize(done)
    agent, reprompt = _agents(cfg)
    if cfg.overwrite and out.exists():
        out.replace(out.with_name(out.name + ".old"))
        logger.info("control: the previous log is kept as %s.old", out)
    scn = _scenario(cfg, plant_cfg)
    th = thresholds_tenths(scn.T_set, cfg.band, cfg.safety_margin)
    write_json_atomic(meta_path, ident)  # makes out's folder too

    stopped = False
    with _sigterm_as_interrupt():
        try:
            T = np.asarray(pl.reset(scn), dtype=np.float64)
            a_prev = np.zeros(1, dtype=np.int64)
            if done:
                T, a_prev = _resume(pl, plant_cfg.plant, done, T)
                print(f"control: resuming {out} at step {len(done)}")
            with out.open("a") as fh, tqdm(total=cfg.steps, initial=len(done), desc=f"control {pl.name}",
                                           unit="step") as bar:
                for t in range(len(done), cfg.steps):
                    rows = state_rows(t, T, scn.T_set, th, pl.ambient(), a_prev, cfg.unit)
                    res = decide(rows, agent, validator, reprompt, loop, seed=step_seed(cfg.seed, t))[0]
                    T_next, a_exec, (rec,) = apply_step(pl, "control", [plant_cfg.plant], t, T, th, a_prev, rows,
                                                        [res], loop.fallback)
                    a, u = int(a_exec[0]), rec["actuator"]
                    _append(fh, rec)
                    done.append(rec)
                    bar.update(1)
                    bar.set_postfix_str(f"T={rows[0]['T']:.1f} band=[{rows[0]['T_low']:.1f}, {rows[0]['T_high']:.1f}] "
                                        f"a={a:+d}{'' if u is None else f' heater={u:.0f}%'} {res['outcome']}"
                                        f" ({res['latency_s']:.2f} s)", refresh=False)
                    T, a_prev = T_next, a_exec
        except KeyboardInterrupt:
            stopped = True
        finally:
            pl.close()  # heaters off on every exit
    s = summarize(done) if done else {"n": 0}
    write_json_atomic(out.with_name(out.stem + ".summary.json"), s)
    head = (f"Acc {s['accuracy']:.4f} (first attempt {s['first_attempt_accuracy']:.4f}), IRR {s['in_range_rate']:.3f}"
            if done else "no step taken")
    if stopped:
        print(f"control: stopped at step {len(done)} of {cfg.steps}; plant closed (heaters off). {head}. "
              f"The same command resumes {out}.")
    else:
        print(f"control: {len(done)} steps on {pl.name}: {head}; log {out}")
    return s


def _resume(pl: Any, name: str, done: list[dict[str, Any]], T: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Bring a fresh plant to where the log stopped (see the module docstring)."""
    if name not in REPLAYABLE:
        return T, np.array([int(done[-1]["executed_action"])])
    for r in done:
        if abs(float(T[0]) - float(r["T_exact"])) > 1e-9:
            raise ValueError(f"control: replaying the log on a fresh {name} plant gave T={float(T[0])!r} at step "
                             f"{r['step']} where the log has {r['T_exact']!r}; the plant or its parameters differ "
                             "(give --overwrite to start a new log)")
        T = np.asarray(pl.step(np.array([int(r["executed_action"])])), dtype=np.float64)
    return T, np.array([int(done[-1]["executed_action"])])
