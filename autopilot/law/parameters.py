"""The control law's parameters as data (``params.toml``), validated and packed for the compiled core.

Each parameter has a MAVLink-safe name (<= 16 characters), unit, range, default and description; an
enumerated one lists its ``values`` (names, numbered from 0), as PX4's ``*_params.yaml`` does, and its
range follows from them. The law names are CTRL_LAW's values. ``ParameterSet`` is the mutable, validated
view the SITL and ``ndido-sim`` share; ``ParameterSet.values`` is the float64 vector the compiled
controller reads through the index constants below (one per parameter, named as the parameter).
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass
from importlib import resources

import numpy as np

MAX_NAME_LENGTH = 16  # MAVLink PARAM_VALUE.param_id is char[16]


class ParameterError(ValueError):
    """An unknown parameter or a value outside its range."""


@dataclass(frozen=True)
class Parameter:
    name: str
    unit: str
    min: float
    max: float
    default: float
    description: str
    integer: bool = False
    values: tuple[str, ...] = ()  # an enumerated parameter's names, value k = values[k]


def _parameter(entry: dict) -> Parameter:
    values = tuple(entry.get("values", ()))
    if values:  # enumerated: a whole number indexing its names, the range following from them
        if "min" in entry or "max" in entry:
            raise ParameterError(f"parameter {entry['name']}: an enumerated parameter's range follows from its values")
        entry = {**entry, "min": 0, "max": len(values) - 1, "integer": True}
    return Parameter(
        name=entry["name"],
        unit=entry["unit"],
        min=float(entry["min"]),
        max=float(entry["max"]),
        default=float(entry["default"]),
        description=entry["description"],
        integer=bool(entry.get("integer", False)),
        values=values,
    )


def load_table() -> tuple[Parameter, ...]:
    text = resources.files("autopilot.law").joinpath("params.toml").read_text()
    table = tuple(_parameter(e) for e in tomllib.loads(text)["param"])
    for p in table:
        if len(p.name) > MAX_NAME_LENGTH or not p.name.isascii():
            raise ParameterError(f"parameter name '{p.name}' is not MAVLink-safe (ASCII, <= 16 characters)")
        if not p.min <= p.default <= p.max:
            raise ParameterError(f"parameter {p.name}: default {p.default} outside [{p.min}, {p.max}]")
    return table


TABLE = load_table()
N_PARAMS = len(TABLE)

# Index constants, in table order (checked below, so the two cannot drift apart).
(
    NDI_OMEGA_P,
    NDI_OMEGA_Q,
    NDI_OMEGA_R,
    MID_OMEGA_A,
    MID_OMEGA_B,
    MID_OMEGA_M,
    MID_K_NDI,
    MID_K_NDIDO,
    MID_MUDOT_MAX,
    OUT_OMEGA_V,
    OUT_OMEGA_G,
    OUT_OMEGA_C,
    ENV_NZ_MAX,
    NDO_L_P,
    NDO_L_Q,
    NDO_L_R,
    INDI_TAU,
    ALLOC_SIGMA_MIN,
    ALLOC_MASK,
    CTRL_LAW,
    AOA_SOLVE_ITER,
    ADRC_W_C,
    ADRC_W_O,
    SMC_VARIANT,
    SMC_D_FRAC,
    SMC_ETA,
    SMC_PHI,
    SYNC_FILT_WN,
    SYNC_FILT_ZETA,
    ENV_MU_MAX,
    ENV_ALPHA_MAX,
    ENV_VS_FACTOR,
    ENV_PROTECT,
    FS_GCS_ACTION,
) = range(N_PARAMS)
_CONSTANT_NAMES = [
    "NDI_OMEGA_P",
    "NDI_OMEGA_Q",
    "NDI_OMEGA_R",
    "MID_OMEGA_A",
    "MID_OMEGA_B",
    "MID_OMEGA_M",
    "MID_K_NDI",
    "MID_K_NDIDO",
    "MID_MUDOT_MAX",
    "OUT_OMEGA_V",
    "OUT_OMEGA_G",
    "OUT_OMEGA_C",
    "ENV_NZ_MAX",
    "NDO_L_P",
    "NDO_L_Q",
    "NDO_L_R",
    "INDI_TAU",
    "ALLOC_SIGMA_MIN",
    "ALLOC_MASK",
    "CTRL_LAW",
    "AOA_SOLVE_ITER",
    "ADRC_W_C",
    "ADRC_W_O",
    "SMC_VARIANT",
    "SMC_D_FRAC",
    "SMC_ETA",
    "SMC_PHI",
    "SYNC_FILT_WN",
    "SYNC_FILT_ZETA",
    "ENV_MU_MAX",
    "ENV_ALPHA_MAX",
    "ENV_VS_FACTOR",
    "ENV_PROTECT",
    "FS_GCS_ACTION",
]
if tuple(_CONSTANT_NAMES) != tuple(p.name for p in TABLE):
    raise ParameterError("autopilot/params.toml and the index constants in parameters.py disagree")

LAW_NAMES = TABLE[CTRL_LAW].values  # ("ndi", "ndi-do", "indi", ...): the one list of law names
LAW_NDI, LAW_NDI_DO, LAW_INDI, LAW_ADRC, LAW_SMC, LAW_IBKS, LAW_INDI_SYNC = (
    LAW_NAMES.index(name) for name in ("ndi", "ndi-do", "indi", "adrc", "smc", "ibks", "indi-sync")
)
SMC_SUPER_TWISTING = TABLE[SMC_VARIANT].values.index("super-twisting")
# Parameters that change which law, or which form of it, flies: a change restarts the law's observer,
# compensator and filter states (the SITL's on_param_change), as a new law does.
LAW_STRUCTURE_PARAMS = ("CTRL_LAW", "SMC_VARIANT")


def law_choices() -> str:
    """The laws as a user reads them: "0 ndi, 1 ndi-do, 2 indi"."""
    return ", ".join(f"{code} {name}" for code, name in enumerate(LAW_NAMES))


def law_code(name: str) -> int:
    if name not in LAW_NAMES:
        raise ParameterError(f"unknown law '{name}'; choose one of: {', '.join(LAW_NAMES)}")
    return LAW_NAMES.index(name)


class ParameterSet:
    """Validated parameter values; refused changes leave every value as it was."""

    def __init__(self, overrides: dict[str, float] | None = None) -> None:
        self.values = np.array([p.default for p in TABLE], dtype=np.float64)
        self._index = {p.name: i for i, p in enumerate(TABLE)}
        for name, value in (overrides or {}).items():
            self.set(name, value)

    def spec(self, name: str) -> Parameter:
        if name not in self._index:
            raise ParameterError(f"unknown parameter '{name}'")
        return TABLE[self._index[name]]

    def get(self, name: str) -> float:
        self.spec(name)
        return float(self.values[self._index[name]])

    def set(self, name: str, value: float) -> None:
        p = self.spec(name)
        value = float(value)
        if not math.isfinite(value) or not p.min <= value <= p.max:
            raise ParameterError(f"{name} = {value:g} is outside its range [{p.min:g}, {p.max:g}] {p.unit}".rstrip())
        if p.integer and value != round(value):
            raise ParameterError(f"{name} takes a whole number, got {value:g}")
        self.values[self._index[name]] = value

    def copy(self) -> ParameterSet:
        other = ParameterSet()
        other.values[:] = self.values
        return other

    def items(self) -> list[tuple[str, float]]:
        return [(p.name, float(v)) for p, v in zip(TABLE, self.values, strict=True)]
