"""Which plant a command drives, by name (docs/method.md §1.1): `plant: thermal | tclab_model | tclab | gym:<env id>`,
with the plant's own parameters. `PlantConfig` is parsed beside a command's own config (`rulealign simulate`,
`rulealign control`), so its fields are command-line flags and YAML keys like any other.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from .base import Plant
from .tclab import TCLAB_MODEL_GAIN, TCLAB_SENSOR_NOISE, HeaterMap
from .thermal import PlantParams, ThermalZones

PLANT_NAMES = ("thermal", "tclab_model", "tclab", "gym:<env id>")


@dataclass
class PlantConfig:
    plant: str = field(default="thermal", metadata={"help": f"One of {list(PLANT_NAMES)}."})
    # thermal
    C: float = field(default=20.0, metadata={"help": "thermal: thermal capacity."})
    UA: float = field(default=0.5, metadata={"help": "thermal: loss coefficient."})
    Q: float = field(default=5.0, metadata={"help": "thermal: power unit of one action step."})
    sigma_q: float = field(default=0.5, metadata={"help": "thermal: process-noise std (power units)."})
    # TCLab (model and board)
    sample_time: float = field(default=5.0, metadata={"help": "tclab*: seconds per control step."})
    heater_step: float = field(default=5.0, metadata={"help": "tclab*: heater-1 power (%) per action unit."})
    heater_feedforward: float | None = field(default=None, metadata={
        "help": "tclab*: heater-1 power (%) at action 0; default: heater_gain x (T_set - ambient), which holds T_set "
                "at steady state."})
    heater_gain: float = field(default=TCLAB_MODEL_GAIN, metadata={
        "help": "tclab*: steady-state heater-1 power (%) per degC above ambient (the TCLab model's by default; "
                "measure a board's with a step test)."})
    sensor_noise: float = field(default=TCLAB_SENSOR_NOISE, metadata={"help": "tclab_model: sensor-noise std (degC)."})
    port: str = field(default="", metadata={"help": "tclab: serial port of the board (default: the first "
                                                    "Arduino found), e.g. /dev/ttyACM0 or COM3."})
    # gymnasium
    gym_temperature: str = field(default="rulealign.plants.gym:first_element", metadata={
        "help": "gym: 'module:function' mapping an observation to the temperature (degC)."})
    gym_action: str = field(default="rulealign.plants.gym:identity", metadata={
        "help": "gym: 'module:function' mapping an action -2..2 to the env's action."})
    gym_ambient: str | None = field(default=None, metadata={
        "help": "gym: 'module:function' mapping an observation to the ambient temperature (records' T_out)."})

    def __post_init__(self) -> None:
        if self.plant not in PLANT_NAMES[:3] and not (self.plant.startswith("gym:") and len(self.plant) > 4):
            raise ValueError(f"plant={self.plant!r}; allowed: {list(PLANT_NAMES)}")
        if self.plant == "thermal":
            _ = self.params  # validates
        elif self.plant.startswith("tclab"):
            make_plant(self)  # validates heater map, sample time, sensor noise (connects nothing before reset)

    @property
    def params(self) -> PlantParams:
        return PlantParams(C=self.C, UA=self.UA, Q=self.Q, sigma_q=self.sigma_q)

    @property
    def heater(self) -> HeaterMap:
        return HeaterMap(self.heater_step, self.heater_feedforward, self.heater_gain)

    @property
    def scenario_kind(self) -> str | None:
        """The scenario kind that suits the plant (None: the command's own default)."""
        return "tclab" if self.plant.startswith("tclab") else None

    def build(self, seed: int = 0) -> Plant:
        return make_plant(self, seed)


def make_plant(cfg: PlantConfig | str = "thermal", seed: int = 0) -> Plant:
    """A fresh plant (no episode started) from a config or a bare name with default parameters."""
    cfg = PlantConfig(plant=cfg) if isinstance(cfg, str) else cfg
    if cfg.plant == "thermal":
        return ThermalZones(cfg.params)
    if cfg.plant == "tclab_model":
        from .tclab import TCLabModels

        return TCLabModels(cfg.heater, cfg.sample_time, cfg.sensor_noise)
    if cfg.plant == "tclab":
        from .tclab import TCLabBoard

        return TCLabBoard(cfg.port, cfg.heater, cfg.sample_time)
    from .gym import GymPlant, load_function

    amb = load_function(cfg.gym_ambient, "gym_ambient") if cfg.gym_ambient else None
    return GymPlant(cfg.plant[4:], load_function(cfg.gym_temperature, "gym_temperature"),
                    load_function(cfg.gym_action, "gym_action"), amb, seed=seed)
