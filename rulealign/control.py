"""`rulealign control`: a trained agent live on a plant, with Algorithm 1 (validator, reprompting, fallback).

One step at a time: read T, decide (`loop.decide`), apply the executed action, log the step record (the same
record as the protocols, `rulealign.records`) to a JSONL file, flushed and fsynced, so a crash or a power cut loses
at most the step in flight. A live progress line shows step, T, band, action, heater and outcome.

Failing safe: every decision runs against a deadline tied to the plant's sample time (`deadline_s`); past it the
step executes the rules' action (or action 0, `deadline_fallback`) and says so, so the plant never holds an
agent-less value longer than one sample. An agent that gives no usable answer on `max_failed_steps` steps in a row
(an auth error, an outage, garbage, a hang) stops the run with an error instead of running on the fallback.
Stopping: Ctrl-C, SIGTERM or SIGHUP (a closed terminal or SSH session) stops at once and cleanly: the step in
flight is dropped (a resume redoes it), the plant is closed (TCLab heaters off), the log holds every finished
step, the summary is written, and the same command resumes it. A plant that fails (a dead or frozen board) or a
log that cannot be written (a full disk) ends the run in one line, heaters off, the summary written with the
cause; any other error also closes the plant first.
Resuming: a model plant (thermal, tclab_model) replays the logged actions on a fresh plant, checking each
reading against the log, and goes on from the same state; the real board (tclab) and gym plants go on from the
present reading with the logged step count and a_prev, and the board keeps the ambient (and so the heater's
feed-forward) the run started with.
"""

from __future__ import annotations

import json
import logging
import math
import os
import signal
import threading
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
DEADLINE_FALLBACKS = ("expert", "zero")
# fields a log can be resumed with other values of (none changes the plant's trajectory but through missed deadlines)
RESUMABLE_WITH = ("steps", "overwrite", "out", "device", "deadline_s", "deadline_fallback", "max_failed_steps")


class ControlStopped(RuntimeError):
    """A live run ended by the plant, the disk or an agent that does not answer: heaters off, summary written."""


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
    overwrite: bool = field(default=False, metadata={"help": "Start a new log even when one exists (every earlier "
                                                             "log is kept: <out>.old, <out>.old.1, ...)."})
    deadline_s: float | None = field(default=None, metadata={
        "help": "Seconds a step's decision (every attempt) may take; past it the step executes deadline_fallback. "
                "Default: 90 % of the sample time on TCLab plants, 5 s on the others."})
    deadline_fallback: str = field(default="expert", metadata={
        "help": f"What a step whose decision missed its deadline executes: one of {list(DEADLINE_FALLBACKS)} "
                "(expert: the rules' action; zero: action 0)."})
    max_failed_steps: int = field(default=5, metadata={
        "help": "Stop with an error after this many steps in a row on which the agent gave no usable answer (its "
                "requests failed, nothing it wrote parsed, or it missed the deadline)."})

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
        if Path(self.out).exists() and not Path(self.out).is_file():
            raise ValueError(f"out={self.out!r} exists and is not a regular file (a device or a pipe); allowed: the "
                             "path of a .jsonl file")
        if self.deadline_s is not None and not (math.isfinite(self.deadline_s) and self.deadline_s > 0):
            raise ValueError(f"deadline_s={self.deadline_s!r}; allowed: a number of seconds > 0 (or unset)")
        if self.deadline_fallback not in DEADLINE_FALLBACKS:
            raise ValueError(f"deadline_fallback={self.deadline_fallback!r}; allowed: {list(DEADLINE_FALLBACKS)}")
        if isinstance(self.max_failed_steps, bool) or not isinstance(self.max_failed_steps, int) \
                or self.max_failed_steps < 1:
            raise ValueError(f"max_failed_steps={self.max_failed_steps!r}; allowed: an integer >= 1")

    @property
    def loop(self) -> LoopConfig:
        return LoopConfig(n_max=self.n_max, validator=self.validator, fallback=self.fallback,
                          retry_temperature=self.retry_temperature)


def _identity(cfg: ControlConfig, plant: PlantConfig) -> dict[str, Any]:
    """What a log must match to be resumed (everything but RESUMABLE_WITH)."""
    c = {k: v for k, v in asdict(cfg).items() if k not in RESUMABLE_WITH}
    return {"control": c, "plant": asdict(plant)}


def keep_aside(path: Path) -> Path:
    """Move a file to the first free `<name>.old`, `<name>.old.1`, `<name>.old.2`, ...: no earlier copy is lost."""
    for i in range(10_000):
        dst = path.with_name(path.name + (".old" if i == 0 else f".old.{i}"))
        if not dst.exists():
            path.replace(dst)
            return dst
    raise ValueError(f"{path}: 10,000 earlier copies are kept beside it; remove some")


def deadline_of(cfg: ControlConfig, plant: PlantConfig) -> float:
    """The deadline of a step's decision: the configured one, else 90 % of a TCLab plant's sample time, else 5 s."""
    if cfg.deadline_s is not None:
        return float(cfg.deadline_s)
    return 0.9 * float(plant.sample_time) if plant.plant.startswith("tclab") else 5.0


def _scenario(cfg: ControlConfig, plant: PlantConfig, ambient: float | None = None) -> Scenarios:
    """The run's one scenario; `ambient`: the ambient a resumed board run started with (its feed-forward's)."""
    if plant.plant == "tclab":
        amb = math.nan if ambient is None else float(ambient)  # else the board's first reading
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


STOP_SIGNALS = tuple(getattr(signal, n) for n in ("SIGTERM", "SIGHUP") if hasattr(signal, n))


@contextmanager
def _stop_signals_as_interrupt():
    """SIGTERM (a service manager, `kill`) and SIGHUP (a closed terminal or SSH session) stop like Ctrl-C: at once,
    the step in flight dropped, heaters off."""
    def handler(signum, frame):
        raise KeyboardInterrupt
    try:
        old = {sig: signal.signal(sig, handler) for sig in STOP_SIGNALS}
    except ValueError:  # not the main thread
        yield
        return
    try:
        yield
    finally:
        for sig, h in old.items():
            signal.signal(sig, h)


class _Decider:
    """Runs each decision in a daemon thread and waits for it at most the deadline: a request that never returns
    (an endpoint that hangs) can neither hold the plant nor keep the run from stopping. While a late decision still
    runs, the next steps get none (no second request piles up behind it)."""

    def __init__(self) -> None:
        self.thread: threading.Thread | None = None

    def __call__(self, fn: Any, deadline: float) -> Any:
        if self.thread is not None and self.thread.is_alive():
            return None
        box: dict[str, Any] = {}

        def run() -> None:
            try:
                box["result"] = fn()
            except BaseException as e:  # noqa: BLE001  (re-raised in the caller's thread)
                box["error"] = e

        self.thread = threading.Thread(target=run, daemon=True, name="rulealign-decision")
        self.thread.start()
        self.thread.join(deadline)  # a stop signal interrupts the wait at once
        if self.thread.is_alive():
            return None
        self.thread = None
        if "error" in box:
            raise box["error"]
        return box["result"]


def _missed(deadline: float) -> dict[str, Any]:
    """The result of a step whose decision did not come within the deadline (counted as a failure)."""
    return {"attempts": [], "outcome": "failure", "latency_s": float(deadline), "tokens": 0, "leaked_hints": 0,
            "cached": False, "deadline_missed": True}


def _append(fh, rec: dict[str, Any]) -> None:
    fh.write(json.dumps(rec) + "\n")
    fh.flush()
    os.fsync(fh.fileno())


def _agents(cfg: ControlConfig, deadline: float) -> tuple[Any, Any]:
    from .controllers import make_agent
    from .reprompting import make_reprompt

    # an API request may not outlive the step's deadline, and is not retried past it
    agent = make_agent(cfg.model, device=cfg.device, max_new_tokens=cfg.max_new_tokens, batch_size=8,
                       prompt_style=cfg.prompt_style, api_base_url=cfg.api_base_url, api_key_env=cfg.api_key_env,
                       field_name="model", api_timeout_s=deadline, api_max_retries=0)
    reprompt = None if cfg.model == "hrbc" else make_reprompt(cfg.reprompt, cfg.device, 8)
    return agent, reprompt


def run_control(cfg: ControlConfig, plant_cfg: PlantConfig | None = None) -> dict[str, Any]:
    from tqdm.auto import tqdm

    from .agents import take_failures
    from .metrics import summarize
    from .states import expert_of, state_of

    plant_cfg = plant_cfg or PlantConfig()
    loop = cfg.loop
    deadline = deadline_of(cfg, plant_cfg)
    pl = plant_cfg.build(cfg.seed)  # nothing is connected before reset()
    validator = make_validator(loop.validator, pl, loop.twin_horizon)
    out = Path(cfg.out)
    meta_path = out.with_name(out.name + ".meta.json")
    ident = _identity(cfg, plant_cfg)
    done: list[dict[str, Any]] = []
    start: dict[str, Any] | None = None  # what the run started with (the board's ambient and feed-forward)
    if out.exists() and not cfg.overwrite:
        old = json.loads(meta_path.read_text()) if meta_path.is_file() else None
        old_ident = {k: old.get(k) for k in ("control", "plant")} if old else None
        if old_ident != ident:
            diff = sorted(k for part in ("control", "plant") for k in set(ident[part]) | set((old or {}).get(part, {}))
                          if (old or {}).get(part, {}).get(k) != ident[part].get(k)) if old else ["(no meta file)"]
            raise ValueError(f"out={cfg.out!r} holds the log of another run (differs in {diff}); give the same "
                             "settings to resume it, another --out, or --overwrite")
        done = read_log(out)
        start = old.get("start")
        if len(done) >= cfg.steps:
            print(f"control: {out} already has {len(done)} steps (steps={cfg.steps}); nothing to do")
            return summarize(done)
    agent, reprompt = _agents(cfg, deadline)
    if cfg.overwrite and out.exists():
        kept = keep_aside(out)
        logger.info("control: the previous log is kept as %s", kept)
    scn = _scenario(cfg, plant_cfg, (start or {}).get("ambient") if done else None)
    th = thresholds_tenths(scn.T_set, cfg.band, cfg.safety_margin)
    write_json_atomic(meta_path, {**ident, "start": start})  # makes out's folder too

    stopped, cause, misses, failed_in_a_row = False, None, 0, 0
    decider = _Decider()
    with _stop_signals_as_interrupt():
        try:
            try:
                T = np.asarray(pl.reset(scn), dtype=np.float64)
            except Exception as e:  # noqa: BLE001  (a board that does not answer: one line, heaters off)
                raise ControlStopped(f"the plant failed at its start: {_one_line(e)}") from e
            a_prev = np.zeros(1, dtype=np.int64)
            if done:
                T, a_prev = _resume(pl, plant_cfg.plant, done, T)
                kept = (f" with the ambient {start['ambient']:.1f} degC and feed-forward "
                        f"{start['feedforward']:.1f} % it started with" if start and start.get("feedforward")
                        is not None else "")
                print(f"control: resuming {out} at step {len(done)}{kept}")
            else:
                ff = getattr(pl, "feedforward", None)  # TCLab plants: heater 1's steady-state power
                start = {"ambient": float(pl.ambient()[0]), "feedforward": None if ff is None else float(ff[0])}
                write_json_atomic(meta_path, {**ident, "start": start})
                if start["feedforward"] is not None:
                    print(f"control: ambient {start['ambient']:.1f} degC, heater feed-forward "
                          f"{start['feedforward']:.1f} %")
            with out.open("a") as fh, tqdm(total=cfg.steps, initial=len(done), desc=f"control {pl.name}",
                                           unit="step") as bar:
                for t in range(len(done), cfg.steps):
                    rows = state_rows(t, T, scn.T_set, th, pl.ambient(), a_prev, cfg.unit)
                    res = decider(lambda rows=rows, t=t: decide(rows, agent, validator, reprompt, loop,
                                                                seed=step_seed(cfg.seed, t))[0], deadline)
                    override = None
                    if res is None:  # no answer within the deadline: the plant gets the safe action now
                        misses += 1
                        res = _missed(deadline)
                        override = [expert_of(state_of(rows[0]))[0] if cfg.deadline_fallback == "expert" else 0]
                        logger.warning("control: step %d: the agent gave no answer within %.2f s; executed %s "
                                       "(deadline_fallback=%s)", t, deadline, override[0], cfg.deadline_fallback)
                    api_failures = take_failures(agent)
                    unusable = (res.get("deadline_missed") or api_failures
                                or (res["attempts"] and all(x["agent_action"] is None for x in res["attempts"])))
                    failed_in_a_row = failed_in_a_row + 1 if unusable else 0
                    try:
                        T_next, a_exec, (rec,) = apply_step(pl, "control", [plant_cfg.plant], t, T, th, a_prev,
                                                            rows, [res], loop.fallback, executed=override)
                    except Exception as e:  # noqa: BLE001  (a dead or frozen board)
                        raise ControlStopped(f"the plant failed at step {t}: {_one_line(e)}") from e
                    a, u = int(a_exec[0]), rec["actuator"]
                    try:
                        _append(fh, rec)
                    except OSError as e:
                        raise ControlStopped(f"the log {out} cannot be written at step {t}: {_one_line(e)}") from e
                    done.append(rec)
                    bar.update(1)
                    bar.set_postfix_str(f"T={rows[0]['T']:.1f} band=[{rows[0]['T_low']:.1f}, {rows[0]['T_high']:.1f}] "
                                        f"a={a:+d}{'' if u is None else f' heater={u:.0f}%'} {res['outcome']}"
                                        f" ({res['latency_s']:.2f} s)", refresh=False)
                    T, a_prev = T_next, a_exec
                    if failed_in_a_row >= cfg.max_failed_steps:
                        why = (f"{len(api_failures)} request(s) failed, first: {api_failures[0]}" if api_failures
                               else "no answer within the deadline" if res.get("deadline_missed")
                               else "nothing it wrote parsed as an action")
                        raise ControlStopped(f"the agent {cfg.model} gave no usable answer on {failed_in_a_row} "
                                             f"steps in a row ({why}); check its endpoint, key and model, or run "
                                             "--model hrbc")
        except KeyboardInterrupt:
            stopped = True
        except ControlStopped as e:
            cause = str(e)
        finally:
            try:
                pl.close()  # heaters off on every exit
            except Exception as e:  # noqa: BLE001  (a dead board cannot be closed: say so, keep the cause)
                logger.error("control: closing the plant failed: %s", _one_line(e))
                cause = cause or f"closing the plant failed: {_one_line(e)}"
    s = summarize(done) if done else {"n": 0}
    s.update(deadline_s=deadline, deadline_misses=misses, stopped_by=cause or ("signal" if stopped else None))
    summary_path = out.with_name(out.stem + ".summary.json")
    try:
        write_json_atomic(summary_path, s)
    except OSError as e:
        logger.error("control: the summary %s cannot be written: %s", summary_path, _one_line(e))
    head = (f"Acc {s['accuracy']:.4f} (first attempt {s['first_attempt_accuracy']:.4f}), IRR {s['in_range_rate']:.3f}"
            if done else "no step taken")
    if misses:
        head += f"; {misses} step(s) missed the {deadline:.2f} s deadline ({cfg.deadline_fallback} executed)"
    if cause:
        raise ControlStopped(f"control: stopped at step {len(done)} of {cfg.steps}: {cause}; plant closed (heaters "
                             f"off). {head}. Summary: {summary_path}")
    if stopped:
        print(f"control: stopped at step {len(done)} of {cfg.steps}; plant closed (heaters off). {head}. "
              f"The same command resumes {out}.")
    else:
        print(f"control: {len(done)} steps on {pl.name}: {head}; log {out}")
    return s


def _one_line(e: BaseException) -> str:
    return f"{type(e).__name__}: {' '.join(str(e).split()) or type(e).__name__}"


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
