"""Classify how the unrecovered upsets of a `ndido-sim sweep upsets --json` document end (issue 24 item 1).

    ndido-sim sweep upsets --runs 200 --seed 0 --json > upsets.json
    PYTHONPATH=. python bench/upset_failures.py upsets.json [--markdown]

Each failure is flown again (the same draw, law and plant) and classified from its truth record
(docs/control-laws.md, "Upset recovery", the failures classified):
- out of time: the last 2 s inside |alpha| <= ENV_ALPHA_MAX with every body rate below twice the recovery's
  10 deg/s: the spin was left, the recovery test did not hold by the end (speed or gamma still short);
- tumble: alpha spans more than TUMBLE_SPAN_DEG in the last 10 s, or passes +-TUMBLE_ALPHA_DEG;
- erect / inverted spin: the median |alpha| of the last 10 s past the limit, with the mean rotation about the flight
  path, p cos(alpha) + r sin(alpha), above the recovery's 10 deg/s (below it: a deep stall); the sign is the
  median alpha's;
- oscillation: anything else.
A ground impact is named with the state it hit in.
"""

from __future__ import annotations

import argparse
import json
import math
import sys

import numpy as np

from autopilot import tracking_metrics as tm
from autopilot.law.parameters import ParameterSet
from autopilot.law.recovery import RECOVERED_RATE_RAD_S
from ndido_sim.plant_options import DEFAULT_STEP_S, PlantChoice
from ndido_sim.run import RunResult, run_scenario
from ndido_sim.studies import trajectory_campaign as tc

WINDOW_S = 10.0  # the end state is judged over the last WINDOW_S...
CALM_S = 2.0  # ...and "left it" over the last CALM_S
TUMBLE_SPAN_DEG = 150.0
TUMBLE_ALPHA_DEG = 110.0
ALPHA_MAX = ParameterSet().get("ENV_ALPHA_MAX")


def _end_state(window: np.ndarray, tail: np.ndarray) -> str:
    alpha = window[:, tm.T_ALPHA]
    rotation = window[:, tm.T_P] * np.cos(alpha) + window[:, tm.T_R] * np.sin(alpha)
    rates = np.abs(tail[:, [tm.T_P, tm.T_Q, tm.T_R]])
    if np.all(np.abs(tail[:, tm.T_ALPHA]) <= ALPHA_MAX) and np.all(rates <= 2.0 * RECOVERED_RATE_RAD_S):
        return "out of time"
    if np.ptp(alpha) > math.radians(TUMBLE_SPAN_DEG) or np.max(np.abs(alpha)) > math.radians(TUMBLE_ALPHA_DEG):
        return "tumble"
    if np.median(np.abs(alpha)) > ALPHA_MAX:
        sign = "erect" if np.median(alpha) > 0.0 else "inverted"
        return f"{sign} spin" if abs(np.mean(rotation)) > RECOVERED_RATE_RAD_S else f"{sign} deep stall"
    return "oscillation"


def classify(result: RunResult) -> dict:
    """The class of an unrecovered upset and its figures: the final state (deg, deg/s, m/s, m), the time past
    |alpha| = ENV_ALPHA_MAX and of it inverted (s), and the largest rotation about the flight path (deg/s)."""
    truth = result.truth[np.all(np.isfinite(result.truth), axis=1)]
    end = truth[-1, tm.T_TIME]
    state = _end_state(truth[truth[:, tm.T_TIME] >= end - WINDOW_S], truth[truth[:, tm.T_TIME] >= end - CALM_S])
    if result.divergence_reason == "ground impact":
        state = f"ground impact ({state})"
    elif result.diverged:
        state = f"{result.divergence_reason} ({state})"
    alpha = truth[:, tm.T_ALPHA]
    period = float(np.median(np.diff(truth[:, tm.T_TIME])))
    rotation = np.abs(truth[:, tm.T_P] * np.cos(alpha) + truth[:, tm.T_R] * np.sin(alpha))
    last = truth[-1]
    return {
        "class": state,
        "end_s": float(end),
        "alpha_deg": math.degrees(last[tm.T_ALPHA]),
        "beta_deg": math.degrees(last[tm.T_BETA]),
        "pqr_deg_s": [math.degrees(last[k]) for k in (tm.T_P, tm.T_Q, tm.T_R)],
        "speed_m_s": float(last[tm.T_SPEED]),
        "altitude_m": float(last[tm.T_ALTITUDE]),
        "past_alpha_max_s": float(np.sum(np.abs(alpha) > ALPHA_MAX) * period),
        "inverted_s": float(np.sum(alpha < -ALPHA_MAX) * period),
        "max_rotation_deg_s": math.degrees(float(rotation.max())),
    }


def _markdown(rows: list[dict]) -> str:
    lines = [
        "| seed index | law | class | end alpha / beta (deg) | p, q, r (deg/s) | V (m/s) | h (m) "
        "| past the limit, inverted (s) | max rotation (deg/s) |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        c = r["classified"]
        pqr = ", ".join(f"{v:.0f}" for v in c["pqr_deg_s"])
        lines.append(
            f"| {r['index']} | {r['law']} | {c['class']} | {c['alpha_deg']:.0f} / {c['beta_deg']:.0f} | {pqr} "
            f"| {c['speed_m_s']:.0f} | {c['altitude_m']:.0f} | {c['past_alpha_max_s']:.0f}, {c['inverted_s']:.0f} "
            f"| {c['max_rotation_deg_s']:.0f} |"
        )
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("document", help="the JSON of `ndido-sim sweep upsets --json`")
    parser.add_argument("--markdown", action="store_true", help="a markdown table instead of JSON lines")
    args = parser.parse_args(argv)
    try:
        with open(args.document) as f:
            document = json.load(f)
        points, plant = document["points"], document["plant"]
        effects = plant.get("effects")
        step_s = plant.get("step_ms", DEFAULT_STEP_S * 1e3) * 1e-3
        choice = PlantChoice(plant["plant"], None if effects is None else frozenset(effects), step_s)
        failures = [point for point in points if not point["recovered"]]
    except (OSError, ValueError, KeyError, TypeError, AttributeError) as error:
        # a missing key, or a "plant" or point that is not an object: the message, not a traceback
        print(f"{args.document}: not a `sweep upsets --json` document ({error!r})", file=sys.stderr)
        return 2
    rows = []
    for point in failures:
        result = run_scenario(tc.upset_scenario(point["initial"]), point["law"], **choice.options())
        rows.append({"law": point["law"], "index": point["index"], "classified": classify(result)})
        if not args.markdown:
            print(json.dumps(rows[-1]), flush=True)
    if args.markdown:
        print(_markdown(rows))
    return 0


if __name__ == "__main__":
    sys.exit(main())
