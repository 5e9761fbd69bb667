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

# One index constant per parameter, named as the parameter and generated from the table, so params.toml is the one
# list of the names: the compiled law reads ``params[prm.NDO_L_P]``, which numba folds to a constant as it does
# any module-level int (as Drake's named vectors generate their indices).
INDEX = {p.name: i for i, p in enumerate(TABLE)}
if clash := sorted(set(INDEX) & set(globals())):
    raise ParameterError(f"parameter names {clash} are names of this module already")
globals().update(INDEX)

LAW_NAMES = TABLE[INDEX["CTRL_LAW"]].values  # ("ndi", "ndi-do", "indi", ...): the one list of law names
LAW_NDI, LAW_NDI_DO, LAW_INDI, LAW_ADRC, LAW_SMC, LAW_IBKS, LAW_INDI_SYNC = (
    LAW_NAMES.index(name) for name in ("ndi", "ndi-do", "indi", "adrc", "smc", "ibks", "indi-sync")
)
SMC_SUPER_TWISTING = TABLE[INDEX["SMC_VARIANT"]].values.index("super-twisting")
NDO_SERVO_MODEL = TABLE[INDEX["NDO_INCREMENT"]].values.index("servo-model")
ADRC_ESO_SERVO_MODEL = TABLE[INDEX["ADRC_ESO_INPUT"]].values.index("servo-model")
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
        self._index = INDEX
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
