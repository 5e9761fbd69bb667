"""A maneuver's tracking metrics, from its record: the one definition ``ndido-sim run`` and ``ndido-gcs`` share.

The record is a table of flight-state rows, one per control period (columns ``T_*``, SI units and
radians), with the scenario's setpoint of each period and the surface commands flown. ndido-sim
fills it from its truth; the ground station fills it from the vehicle's NDIDO_FLIGHT_STATE stream,
so the two report the same keys computed the same way (the GCS's to float32 rounding of the wire).
The metrics themselves are in degrees, deg/s or m/s: this is a user-facing edge.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from autopilot.scenario import CHANNELS

SETTLING_WINDOW_S = (9.0, 15.0)  # Table 3's settling-phase window

# Flight-state columns of a record row.
T_TIME, T_SPEED, T_ALPHA, T_BETA, T_MU, T_GAMMA, T_CHI, T_P, T_Q, T_R, T_PHI, T_THETA, T_PSI, T_ALTITUDE = range(14)
N_TRUTH = 14
# The column of each commanded channel, per mode (in the order of scenario.CHANNELS).
CHANNEL_COLUMNS = {
    "rates": (T_P, T_Q, T_R),
    "aero-angles": (T_ALPHA, T_BETA, T_MU),
    "trajectory": (T_SPEED, T_GAMMA, T_CHI),
}
WRAPPED_COLUMNS = (T_MU, T_CHI)  # angles whose error is taken on the circle


def _rmse(error: np.ndarray) -> float:
    """RMS of the finite entries (a GCS record may miss samples lost on the link); NaN when none is."""
    error = error[np.isfinite(error)]
    return float(np.sqrt(np.mean(error**2))) if error.size else math.nan


def _finite(column: np.ndarray) -> np.ndarray:
    return column[np.isfinite(column)]


def _max(values: np.ndarray) -> float:
    values = _finite(values)
    return float(np.max(values)) if values.size else math.nan


def _last(values: np.ndarray) -> float:
    values = _finite(values)
    return float(values[-1]) if values.size else math.nan


def tracking_metrics(
    mode: str,
    record: np.ndarray,
    setpoints: np.ndarray,
    surface_commands: np.ndarray,
    surface_limits: np.ndarray,
    surface_names: Sequence[str],
) -> dict[str, float]:
    """Tracking metrics in deg, deg/s (or m/s), as ``ndido-sim run --json`` reports them.

    record: (n + 1, N_TRUTH), row k the state at the start of period k (row n: after the last);
    setpoints: (n, 3+) the scenario's commands of each period (SI, rad); surface_commands: (n, 6) rad;
    surface_limits: (6,) rad. A row missing in a GCS record is NaN and is left out of every figure.
    """
    end_of_period = record[1:]  # the state at the end of each period, against that period's command
    out: dict[str, float] = {}
    for c, ((name, degrees), column) in enumerate(zip(CHANNELS[mode], CHANNEL_COLUMNS[mode], strict=True)):
        error = end_of_period[:, column] - setpoints[:, c]
        if column in WRAPPED_COLUMNS:
            error = (error + math.pi) % (2 * math.pi) - math.pi
        out["rmse_" + name] = math.degrees(_rmse(error)) if degrees else _rmse(error)
    out["peak_p_deg_s"] = math.degrees(_max(np.abs(record[:, T_P])))
    out["peak_q_deg_s"] = math.degrees(_max(np.abs(record[:, T_Q])))
    out["max_alpha_deg"] = math.degrees(_max(record[:, T_ALPHA]))
    # Lateral departure: the rates mode does not command beta, so a run can tumble sideways
    # without tripping the divergence checks; this shows it.
    out["max_abs_beta_deg"] = math.degrees(_max(np.abs(record[:, T_BETA])))
    final_alpha = _last(record[:, T_ALPHA])
    out["final_alpha_deg"] = math.degrees(final_alpha)
    out["final_pitch_deg"] = math.degrees(_last(record[:, T_THETA]))
    t = record[:, T_TIME]
    window = (t >= SETTLING_WINDOW_S[0]) & (t <= SETTLING_WINDOW_S[1])
    out["settling_rmse_alpha_deg"] = (
        math.degrees(_rmse(record[window, T_ALPHA] - final_alpha)) if window.any() else math.nan
    )
    flown = np.all(np.isfinite(surface_commands), axis=1)
    saturated = np.abs(surface_commands[flown]) >= surface_limits - 1e-9
    for j, name in enumerate(surface_names):
        out[f"saturation_{name}"] = float(np.mean(saturated[:, j])) if saturated.size else 0.0
    return out


def format_metrics(metrics: dict[str, float]) -> list[str]:
    """Indented lines of a metrics dict for a terminal: the tracking figures, then the saturated fractions."""
    lines = [f"  {k:<34s}{v:12.4f}" for k, v in metrics.items() if not k.startswith("saturation_")]
    lines.append("  saturated fraction of time:")
    lines += [f"    {k[11:]:<32s}{v:12.3f}" for k, v in metrics.items() if k.startswith("saturation_")]
    return lines
