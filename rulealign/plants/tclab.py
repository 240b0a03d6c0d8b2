"""The Temperature Control Lab as a `Plant` (docs/method.md §1.1): its digital twin and the real board.

- `TCLabModels` (`plant: tclab_model`): one `tclab.TCLabModel` per episode, advanced in lockstep faster than real
  time (`synced=False`, `update(t)`); the sensor noise comes from the scenarios, so every controller on the same
  scenarios reads the same noise.
- `TCLabBoard` (`plant: tclab`): the Arduino board over USB serial through `tclab.TCLab`, in real time at the
  sample time, one episode.

Both map an action -2..+2 to heater 1's power with `HeaterMap` and switch the heaters off on `close()`, which
every driver calls on any exit (end of run, exception, Ctrl-C).
"""

from __future__ import annotations

import contextlib
import io
import logging
import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ..scenarios import Scenarios

logger = logging.getLogger(__name__)

# tclab.TCLabModel's heater 1 at steady state (heater 2 off): P1*Q1/5720 = dH1*(1/20 + (5/6)/100), i.e. this many
# percent of heater power per degC above ambient (P1 = 200, the firmware's default).
TCLAB_MODEL_GAIN = 5720.0 / 200.0 * (1 / 20 + (5 / 6) / 100)
TCLAB_SENSOR_NOISE = 0.043  # degC, the std tclab.TCLabModel adds before quantising


@dataclass(frozen=True)
class HeaterMap:
    """Action -2..+2 -> heater 1 power in %: u = feed-forward + step_pct * a, clipped to [0, 100].

    The feed-forward holds T_set at steady state: `feedforward` % if given, else gain_pct_per_degC x
    (T_set - ambient) (the TCLab model's gain by default; measure your board's with a step test)."""

    step_pct: float = 5.0
    feedforward: float | None = None
    gain_pct_per_degC: float = TCLAB_MODEL_GAIN

    def __post_init__(self) -> None:
        for name in ("step_pct", "gain_pct_per_degC"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v <= 0:
                raise ValueError(f"HeaterMap.{name}={v!r}; allowed: a finite number > 0")
        ff = self.feedforward
        if ff is not None and (isinstance(ff, bool) or not isinstance(ff, (int, float)) or not 0 <= ff <= 100):
            raise ValueError(f"HeaterMap.feedforward={ff!r}; allowed: a heater power in [0, 100] % (or None: auto)")

    def base(self, T_set: np.ndarray, ambient: np.ndarray) -> np.ndarray:
        if self.feedforward is not None:
            return np.full(np.shape(T_set), float(self.feedforward))
        return np.clip(self.gain_pct_per_degC * (np.asarray(T_set, float) - np.asarray(ambient, float)), 0.0, 100.0)

    def __call__(self, actions: np.ndarray, base: np.ndarray) -> np.ndarray:
        a = np.asarray(actions, dtype=np.float64)
        if a.size and (np.any(a != np.rint(a)) or np.abs(a).max() > 2):
            raise ValueError(f"actions {a.tolist()}; allowed: integers in -2..2")
        return np.clip(base + self.step_pct * a, 0.0, 100.0)


def _check_sample_time(sample_time: Any) -> None:
    if not (isinstance(sample_time, (int, float)) and math.isfinite(sample_time) and sample_time > 0):
        raise ValueError(f"sample_time={sample_time!r}; allowed: seconds > 0")


def _quiet(fn: Callable[[], Any]) -> Any:
    """tclab prints to stdout on connect and close; keep it in the log instead."""
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        try:
            return fn()
        finally:
            for line in buf.getvalue().splitlines():
                if line.strip():
                    logger.debug("tclab: %s", line.strip())


def _model_class():
    from tclab import TCLabModel

    class SeededTCLabModel(TCLabModel):
        """`TCLabModel` whose sensor noise is the scenario's (z: a standard-normal draw per reading)."""

        z = 0.0
        sensor_noise = TCLAB_SENSOR_NOISE

        def measurement(self, T):
            return self.quantize(T + self.sensor_noise * self.z)

    return SeededTCLabModel


class TCLabModels:
    """B `tclab.TCLabModel`s in lockstep (`plant: tclab_model`). Heater 1 follows the `HeaterMap`; heater 2 stays
    off. The scenario gives each episode its start temperature (heater and sensor, T0), its ambient per step
    (T_out, the model's Ta) and its sensor noise; T1 as the board would report it (noisy, quantised to 0.32 degC)
    is what the controller reads and what the records keep."""

    name = "tclab_model"
    twin = None

    def __init__(self, heater: HeaterMap | None = None, sample_time: float = 5.0,
                 sensor_noise: float = TCLAB_SENSOR_NOISE) -> None:
        _check_sample_time(sample_time)
        if not (isinstance(sensor_noise, (int, float)) and math.isfinite(sensor_noise) and sensor_noise >= 0):
            raise ValueError(f"sensor_noise={sensor_noise!r}; allowed: a std in degC >= 0")
        self.heater = heater or HeaterMap()
        self.sample_time = float(sample_time)
        self.sensor_noise = float(sensor_noise)
        self.labs: list[Any] = []
        self.actuator: np.ndarray | None = None
        self._scn: Scenarios | None = None

    def reset(self, scenarios: Scenarios) -> np.ndarray:
        cls = _model_class()
        self._scn, self.t = scenarios, 0
        self.labs = []
        for b in range(len(scenarios)):
            lab = _quiet(lambda: cls(synced=False))
            lab.sensor_noise = self.sensor_noise
            T0 = float(scenarios.T0[b])
            lab.Ta = float(scenarios.T_out[b, 0])
            lab._T1 = lab._T2 = lab._H1 = lab._H2 = T0  # the start temperature of heaters and sensors
            lab.tlast = 0.0
            self.labs.append(lab)
        self._base = self.heater.base(scenarios.T_set, scenarios.T_out[:, 0])
        self.actuator = None
        return self._read()

    def _read(self) -> np.ndarray:
        out = np.empty(len(self.labs))
        for b, lab in enumerate(self.labs):
            lab.z = float(self._scn.noise[b, min(self.t, self._scn.steps - 1)])
            out[b] = lab.T1
        return out

    def ambient(self) -> np.ndarray:
        if self._scn is None:
            raise RuntimeError("TCLabModels.ambient() before reset(): call reset(scenarios) first")
        return self._scn.T_out[:, min(self.t, self._scn.steps - 1)]

    @property
    def feedforward(self) -> np.ndarray | None:
        """Heater 1's steady-state power (%) per episode, the actions' base (None before reset)."""
        return getattr(self, "_base", None)

    def step(self, actions: np.ndarray) -> np.ndarray:
        if self._scn is None:
            raise RuntimeError("TCLabModels.step() before reset(): call reset(scenarios) first")
        if self.t >= self._scn.steps:
            raise RuntimeError(f"TCLabModels.step(): the scenarios have {self._scn.steps} steps, all taken")
        u = self.heater(actions, self._base)
        t_next = (self.t + 1) * self.sample_time
        for b, lab in enumerate(self.labs):
            lab.Ta = float(self._scn.T_out[b, self.t])
            lab.Q1(float(u[b]))
            lab.update(t_next)
        self.actuator = u
        self.t += 1
        return self._read()

    def close(self) -> None:
        for lab in self.labs:
            _quiet(lab.close)  # heaters to 0, as on the board
        self.actuator = np.zeros(len(self.labs)) if self.labs else None


@contextlib.contextmanager
def _port_as_given(port: str):
    """tclab.TCLab looks a port up among the USB devices it knows (by VID:PID); a path the user names that exists
    (a board behind an unknown USB chip, a pseudo-terminal) is used as given."""
    import tclab.tclab as tt

    if not port or not Path(port).exists():
        yield
        return
    original = tt.find_arduino
    tt.find_arduino = lambda _p="": (port, f"serial device at {port}")
    try:
        yield
    finally:
        tt.find_arduino = original


def _release(lab: Any) -> None:
    """Close a board's serial port without talking to it, and tell tclab it is no longer connected (tclab allows
    one connection per process and frees it only in a `close()` that first sends commands)."""
    import tclab.tclab as tclab_module

    with contextlib.suppress(Exception):
        lab.sp.close()
    tclab_module._connected = False


class TCLabBoard:
    """The real Temperature Control Lab over USB serial (`plant: tclab`), in real time: `step` sets heater 1, waits
    for the next sample instant (one `sample_time` after the last) and reads T1. One episode (one board). The
    ambient is the first reading of a board at rest, unless the scenario gives one. `close()` switches both
    heaters off and closes the port; a step that overruns its sample time is counted (`overruns`) and logged."""

    name = "tclab"
    twin = None

    def __init__(self, port: str = "", heater: HeaterMap | None = None, sample_time: float = 5.0,
                 clock: Callable[[], float] = time.monotonic, sleep: Callable[[float], None] = time.sleep) -> None:
        _check_sample_time(sample_time)
        self.port, self.heater, self.sample_time = port, heater or HeaterMap(), float(sample_time)
        self.clock, self.sleep = clock, sleep
        self.lab: Any = None
        self.actuator: np.ndarray | None = None
        self.overruns = 0

    def connect(self) -> None:
        if self.lab is not None:
            return
        import tclab

        with _port_as_given(self.port):
            try:
                self.lab = _quiet(lambda: tclab.TCLab(port=self.port))
            except RuntimeError as e:  # tclab says "No Arduino device found." / "Failed to Connect."
                raise FileNotFoundError(f"port={self.port!r}: {e} (plug the board in, or give --port, e.g. "
                                        "/dev/ttyACM0 or COM3)") from e
        self.lab.Q1(0)
        self.lab.Q2(0)

    def reset(self, scenarios: Scenarios) -> np.ndarray:
        if len(scenarios) != 1:
            raise ValueError(f"plant=tclab runs one episode on one board; got {len(scenarios)} scenarios")
        self.connect()
        self._scn, self.t = scenarios, 0
        T = float(self.lab.T1)
        self._ambient = float(scenarios.T_out[0, 0]) if np.isfinite(scenarios.T_out[0, 0]) else T
        self._base = self.heater.base(scenarios.T_set, np.array([self._ambient]))
        self._next = self.clock() + self.sample_time
        return np.array([T])

    def ambient(self) -> np.ndarray:
        return np.array([self._ambient])

    @property
    def feedforward(self) -> np.ndarray | None:
        """Heater 1's steady-state power (%) the actions are added to, from the ambient at the start (None before)."""
        return getattr(self, "_base", None)

    def step(self, actions: np.ndarray) -> np.ndarray:
        if self.lab is None:
            raise RuntimeError("TCLabBoard.step() before reset(): call reset(scenarios) first")
        u = self.heater(actions, self._base)
        self.lab.Q1(float(u[0]))
        self.actuator = u
        wait = self._next - self.clock()
        if wait > 0:
            self.sleep(wait)
        else:
            self.overruns += 1
            logger.warning("tclab: step %d overran its %.1f s sample time by %.2f s", self.t, self.sample_time, -wait)
            self._next = self.clock()  # re-anchor: the next sample comes one period from now
        self._next += self.sample_time
        self.t += 1
        return np.array([float(self.lab.T1)])

    def close(self) -> None:
        lab, self.lab = self.lab, None
        if lab is None:
            return
        try:
            lab.Q1(0)
            lab.Q2(0)
            _quiet(lab.close)  # Q1 0, Q2 0, X (sleep mode), port closed
        except BaseException:
            _release(lab)  # a dead or frozen board: at least free the port for the next connection
            raise
        self.actuator = np.zeros(1)
