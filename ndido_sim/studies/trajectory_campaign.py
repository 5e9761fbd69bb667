"""Issue 16's campaigns: a grid of trajectory steps, and a Monte Carlo of upsets flown in the recover mode.

``trajectory-steps``: from level trim at each START_SPEEDS_M_S (full-scale, 3000 m), at STEP_AT_S the trajectory
command steps by (dV, dgamma, dchi) from COURSE_STEPS_DEG x GAMMA_STEPS_DEG x SPEED_STEPS_M_S, flown for
STEP_DURATION_S under each law; the climb or dive ends after GAMMA_HOLD_S (gamma_c back to 0), so that a 20 deg
dive at 250 m/s stays clear of the ground from 3000 m. Each step reports whether it was flown (no divergence: the
physics-based bounds of closed_loop), max_gamma_error_deg (tracking_metrics: after the bank is established),
max_load_factor_g, chi_settling_time_s and whether the course reversed (chi_reversed).

``upsets``: UPSET_RUNS draws of an initial condition (UPSET_DRAWS: attitude, body rates, speed and flow angles,
each uniform) at UPSET_ALTITUDE_M, flown for UPSET_DURATION_S in the recover mode. A run has recovered when
recovery_time_s is finite (law.recovery.recovered held once) and it did not diverge; the rate is reported with its
Wilson 95 % interval, with the recovery times, altitude lost and load factors as percentiles.

Goals (issue 16; figures of the campaign, not timed tests): every step flown, gamma error after the bank is
established <= GAMMA_ERROR_GOAL_DEG, load factor at most LOAD_FACTOR_MARGIN_G above ENV_NZ_MAX, no course
reversal, and >= RECOVERY_GOAL of the upsets recovered.
"""

from __future__ import annotations

import argparse
import itertools
import math
import sys
import time
from collections.abc import Callable, Iterable
from concurrent.futures import Executor
from typing import Any

import numpy as np
from tqdm import tqdm

from autopilot.law.parameters import LAW_NAMES, ParameterSet
from autopilot.scenario import Scenario, parse_scenario
from autopilot.tracking_metrics import T_ALPHA, T_CHI, T_NZ, T_TIME
from ndido_sim.errors import UsageError
from ndido_sim.plant_options import TRUTH_PLANT, PlantChoice, add_plant_arguments, plant_choice
from ndido_sim.run import RunResult, metrics, run_scenario
from ndido_sim.studies.output import finite_or_none, print_document
from ndido_sim.studies.statistics import wilson_interval

DEFAULT_LAWS = ("ndi", "ndi-do")
START_SPEEDS_M_S = (120.0, 150.0, 200.0)
COURSE_STEPS_DEG = (0.0, 45.0, 90.0, 180.0)
GAMMA_STEPS_DEG = (-20.0, 0.0, 20.0)
SPEED_STEPS_M_S = (-50.0, 0.0, 50.0)
STEP_ALTITUDE_M = 3000.0
STEP_AT_S = 2.0
STEP_DURATION_S = 60.0  # a 180 deg turn at the 60 deg bank limit and 200 m/s takes 37 s: time to settle after it
GAMMA_HOLD_S = 20.0  # the climb or dive lasts this long, then gamma_c = 0: 20 deg at 250 m/s for 20 s is 1700 m
REVERSAL_DEG = 10.0  # chi_reversed: the course moved this far back while still this far short of its command

UPSET_RUNS = 200
UPSET_ALTITUDE_M = 5000.0
UPSET_DURATION_S = 90.0
UPSET_DRAWS = {  # uniform ranges (the issue's: any attitude, rates up to 60 deg/s, 60-200 m/s; flow angles ours)
    "roll_deg": (-180.0, 180.0),
    "pitch_deg": (-85.0, 85.0),
    "heading_deg": (0.0, 360.0),
    "p_deg_s": (-60.0, 60.0),
    "q_deg_s": (-60.0, 60.0),
    "r_deg_s": (-60.0, 60.0),
    "speed_m_s": (60.0, 200.0),
    "alpha_deg": (-5.0, 25.0),  # inside the aero database's alpha range, around its attached-flow part
    "beta_deg": (-10.0, 10.0),
}

GAMMA_ERROR_GOAL_DEG = 5.0
LOAD_FACTOR_MARGIN_G = 0.2
# Issue 24's closed-loop envelope goal, once the flight is inside the envelope: alpha <= ENV_ALPHA_MAX + 3 deg and
# n <= ENV_NZ_MAX + 0.3 g, measured (the truth's alpha and load factor), not commanded.
ENVELOPE_ALPHA_MARGIN_DEG = 3.0
ENVELOPE_NZ_MARGIN_G = 0.3
CAPTURED_FOR_S = 1.0  # "recovered from the initial condition": inside both limits for this long without a break
RECOVERY_GOAL = 0.99
PERCENTILES = (50.0, 95.0)


def _check_laws(laws: Iterable[str]) -> tuple[str, ...]:
    laws = tuple(laws)
    if len(set(laws)) != len(laws):
        raise UsageError(f"--laws: {','.join(laws)} names a law twice; give each once")
    unknown = [law for law in laws if law not in LAW_NAMES]
    if unknown or not laws:
        raise UsageError(
            f"--laws: unknown law(s) {', '.join(unknown) or '(none given)'}; choose from {', '.join(LAW_NAMES)}"
        )
    return laws


def step_scenario(speed: float, d_speed: float, d_gamma: float, d_chi: float) -> Scenario:
    """The trajectory step from level trim at `speed` (m/s) by (d_speed m/s, d_gamma deg, d_chi deg)."""
    text = f"""
name = "step-V{speed:g}-dV{d_speed:+g}-dgamma{d_gamma:+g}-dchi{d_chi:+g}"
vehicle = "full-scale"
mode = "trajectory"
duration_s = {STEP_DURATION_S}
[initial]
speed_m_s = {speed}
altitude_m = {STEP_ALTITUDE_M}
[[segment]]
start_s = 0.0
[[segment]]
start_s = {STEP_AT_S}
speed_m_s = {speed + d_speed}
gamma_deg = {d_gamma}
chi_deg = {d_chi}
[[segment]]
start_s = {STEP_AT_S + GAMMA_HOLD_S}
gamma_deg = 0.0
"""
    return parse_scenario(text, source="trajectory-steps")


def course_reversed(result: RunResult) -> bool:
    """Whether the course turned back by more than REVERSAL_DEG while still more than that short of its command.

    Progress is the course change along the way the vehicle ends up turning (the unwrapped chi); an overshoot
    corrected after arriving is not a reversal."""
    chi = np.unwrap(result.truth[:, T_CHI])
    chi_c = result.setpoints[-1, 2] if result.setpoints.size else chi[0]
    to_go = np.abs((chi_c - chi + math.pi) % (2 * math.pi) - math.pi)
    direction = math.copysign(1.0, chi[-1] - chi[0]) if chi[-1] != chi[0] else 1.0
    progress = direction * (chi - chi[0])
    fell_back = np.maximum.accumulate(progress) - progress
    limit = math.radians(REVERSAL_DEG)
    return bool(np.any((fell_back > limit) & (to_go > limit)))


def envelope_after_capture(truth: np.ndarray, alpha_max: float, nz_max: float) -> tuple[float, float, float]:
    """(capture time s, max alpha deg, max load factor g) of a record once it is inside the envelope.

    The flight is captured from the first row that begins CAPTURED_FOR_S of rows with alpha <= alpha_max (rad)
    and n <= nz_max (g): an upset's initial rotation may carry it out of the envelope in its first second, which
    is the initial condition's, not the protection's; a trajectory step starts captured (level trim). The
    maxima are over the record from that row on; NaN (all three) if the flight is never captured."""
    t = truth[:, T_TIME]
    inside = (truth[:, T_ALPHA] <= alpha_max) & (truth[:, T_NZ] <= nz_max)  # NaN rows are outside
    period = float(np.median(np.diff(t))) if t.size > 1 else math.nan
    rows = max(1, round(CAPTURED_FOR_S / period)) if period > 0.0 else 1
    run = np.convolve(inside, np.ones(rows), mode="valid") >= rows if inside.size >= rows else np.zeros(0, bool)
    if not run.any():
        return math.nan, math.nan, math.nan
    first = int(np.argmax(run))
    after = truth[first:]
    return float(t[first]), math.degrees(float(np.nanmax(after[:, T_ALPHA]))), float(np.nanmax(after[:, T_NZ]))


def _envelope_figures(result: RunResult) -> dict[str, Any]:
    parameters = ParameterSet()
    captured, alpha_deg, nz = envelope_after_capture(
        result.truth, parameters.get("ENV_ALPHA_MAX"), parameters.get("ENV_NZ_MAX")
    )
    return {
        "captured_at_s": finite_or_none(captured),
        "max_alpha_after_capture_deg": finite_or_none(alpha_deg),
        "max_load_factor_after_capture_g": finite_or_none(nz),
    }


def _envelope_summary(points: list[dict]) -> dict[str, Any]:
    """The worst measured alpha and n after capture over the flights, and whether issue 24's goal holds."""
    parameters = ParameterSet()
    alpha_goal = math.degrees(parameters.get("ENV_ALPHA_MAX")) + ENVELOPE_ALPHA_MARGIN_DEG
    nz_goal = parameters.get("ENV_NZ_MAX") + ENVELOPE_NZ_MARGIN_G
    alpha = _worst(p["max_alpha_after_capture_deg"] for p in points)
    nz = _worst(p["max_load_factor_after_capture_g"] for p in points)
    return {
        "never_captured": sum(1 for p in points if p["captured_at_s"] is None),
        "worst_alpha_after_capture_deg": alpha,
        "worst_load_factor_after_capture_g": nz,
        "alpha_over_goal": sum(1 for p in points if (p["max_alpha_after_capture_deg"] or -math.inf) > alpha_goal),
        "load_factor_over_goal": sum(
            1 for p in points if (p["max_load_factor_after_capture_g"] or -math.inf) > nz_goal
        ),
        "alpha_goal_deg": alpha_goal,
        "load_factor_goal_g": nz_goal,
        "alpha_within_goal": alpha is not None and alpha <= alpha_goal,
        "load_factor_within_goal": nz is not None and nz <= nz_goal,
    }


def _step_point(law: str, speed: float, step: tuple[float, float, float], plant: PlantChoice) -> dict[str, Any]:
    d_speed, d_gamma, d_chi = step
    result = run_scenario(step_scenario(speed, d_speed, d_gamma, d_chi), law, **plant.options())
    m = metrics(result)
    return {
        "law": law,
        "start_speed_m_s": speed,
        "d_speed_m_s": d_speed,
        "d_gamma_deg": d_gamma,
        "d_chi_deg": d_chi,
        "flown": not result.diverged,
        "divergence_reason": result.divergence_reason,
        "max_gamma_error_deg": finite_or_none(m["max_gamma_error_deg"]),
        "max_load_factor_g": finite_or_none(m["max_load_factor_g"]),
        "chi_settling_time_s": finite_or_none(m["chi_settling_time_s"]),
        "chi_reversed": course_reversed(result),
        **_envelope_figures(result),
    }


FLIGHTS_PER_TASK = 8  # flights per executor task: ~0.5 s of work, so a task's pickling and IPC are noise


def _fly_tasks(fly: Callable[..., dict], tasks: list[tuple]) -> list[dict]:
    """Several flights in one executor task (a module-level function: a process pool pickles it by name)."""
    return [fly(*task) for task in tasks]


def _flights(
    tasks: list[tuple], fly: Callable[..., dict], progress: bool, desc: str, executor: Executor | None = None
) -> list[dict]:
    """Each task's flight, in the tasks' order: here, or on `executor` in chunks of FLIGHTS_PER_TASK (every flight
    is independent and deterministic, so the points are the same either way)."""
    if executor is not None:
        chunks = [tasks[k : k + FLIGHTS_PER_TASK] for k in range(0, len(tasks), FLIGHTS_PER_TASK)]
        futures = [executor.submit(_fly_tasks, fly, chunk) for chunk in chunks]
        return [point for future in futures for point in future.result()]
    bar = tqdm(tasks, desc=desc, unit="flight", file=sys.stderr, disable=not progress, leave=False)
    return [fly(*task) for task in bar]


def _worst(values: Iterable[float | None]) -> float | None:
    finite = [v for v in values if v is not None]
    return max(finite) if finite else None


def _step_summary(points: list[dict], nz_limit: float) -> dict[str, Any]:
    flown = [p for p in points if p["flown"]]
    settling = [p["chi_settling_time_s"] for p in flown if p["d_chi_deg"] != 0.0]
    worst_gamma, worst_n = (
        _worst(p["max_gamma_error_deg"] for p in flown),
        _worst(p["max_load_factor_g"] for p in flown),
    )
    return {
        "steps": len(points),
        "flown": len(flown),
        "flown_fraction": len(flown) / len(points) if points else math.nan,
        "worst_gamma_error_deg": worst_gamma,
        "worst_load_factor_g": worst_n,
        "chi_reversals": sum(p["chi_reversed"] for p in points),
        "chi_unsettled": sum(1 for s in settling if s is None),
        "chi_settling_time_s": _percentiles([s for s in settling if s is not None]),
        "envelope": _envelope_summary(flown),
        "goals": {
            "every_step_flown": len(flown) == len(points),
            "gamma_error_within_goal": worst_gamma is not None and worst_gamma <= GAMMA_ERROR_GOAL_DEG,
            "load_factor_within_goal": worst_n is not None and worst_n <= nz_limit + LOAD_FACTOR_MARGIN_G,
            "no_chi_reversal": not any(p["chi_reversed"] for p in points),
        },
    }


def _percentiles(values: list[float]) -> dict[str, float | None]:
    if not values:
        return {f"p{q:g}": None for q in PERCENTILES} | {"max": None}
    array = np.asarray(values, dtype=float)
    return {f"p{q:g}": float(np.percentile(array, q)) for q in PERCENTILES} | {"max": float(array.max())}


def trajectory_steps(
    laws: Iterable[str] = DEFAULT_LAWS,
    plant: PlantChoice = TRUTH_PLANT,
    progress: bool = True,
    start_speeds: Iterable[float] = START_SPEEDS_M_S,
    executor: Executor | None = None,
) -> dict[str, Any]:
    """Fly the grid of trajectory steps under each law (on `executor` if given); the document `sweep
    trajectory-steps --json` prints."""
    laws = _check_laws(laws)
    steps = list(itertools.product(SPEED_STEPS_M_S, GAMMA_STEPS_DEG, COURSE_STEPS_DEG))
    tasks = [(law, speed, step, plant) for law in laws for speed in start_speeds for step in steps]
    start = time.perf_counter()
    points = _flights(tasks, _step_point, progress, "trajectory steps", executor)
    nz_limit = ParameterSet().get("ENV_NZ_MAX")
    return {
        "sweep": "trajectory-steps",
        "plant": plant.to_json(),
        "grid": {
            "start_speeds_m_s": list(start_speeds),
            "d_speed_m_s": list(SPEED_STEPS_M_S),
            "d_gamma_deg": list(GAMMA_STEPS_DEG),
            "d_chi_deg": list(COURSE_STEPS_DEG),
            "altitude_m": STEP_ALTITUDE_M,
            "step_at_s": STEP_AT_S,
            "duration_s": STEP_DURATION_S,
        },
        "load_factor_limit_g": nz_limit,
        "laws": {law: _step_summary([p for p in points if p["law"] == law], nz_limit) for law in laws},
        "points": points,
        "wall_time_s": time.perf_counter() - start,
    }


# --- upsets ------------------------------------------------------------------------------------------------------


def draw_upsets(runs: int, seed: int) -> list[dict[str, float]]:
    """`runs` initial conditions, each key of UPSET_DRAWS uniform in its range (numpy's PCG64 from `seed`)."""
    rng = np.random.default_rng(seed)
    return [{key: float(rng.uniform(lo, hi)) for key, (lo, hi) in UPSET_DRAWS.items()} for _ in range(runs)]


def upset_scenario(draw: dict[str, float]) -> Scenario:
    initial = "\n".join(f"{key} = {value!r}" for key, value in draw.items())
    text = f"""
name = "upset"
vehicle = "full-scale"
mode = "recover"
duration_s = {UPSET_DURATION_S}
[initial]
altitude_m = {UPSET_ALTITUDE_M}
{initial}
[[segment]]
start_s = 0.0
"""
    return parse_scenario(text, source="upsets")


def _upset_point(law: str, index: int, draw: dict[str, float], plant: PlantChoice) -> dict[str, Any]:
    result = run_scenario(upset_scenario(draw), law, **plant.options())
    m = metrics(result)
    recovery = m["recovery_time_s"]
    return {
        "law": law,
        "index": index,
        "initial": draw,
        "recovered": math.isfinite(recovery) and not result.diverged,
        "divergence_reason": result.divergence_reason,
        "recovery_time_s": finite_or_none(recovery),
        "altitude_lost_m": finite_or_none(m["altitude_lost_m"]),
        "max_load_factor_g": finite_or_none(m["max_load_factor_g"]),
        **_envelope_figures(result),
    }


def _upset_summary(points: list[dict]) -> dict[str, Any]:
    recovered = [p for p in points if p["recovered"]]
    lo, hi = wilson_interval(len(recovered), len(points))  # the interval of the recovered share
    rate = len(recovered) / len(points) if points else math.nan
    return {
        "runs": len(points),
        "recovered": len(recovered),
        "recovery_rate": rate,
        "recovery_rate_ci95": [lo, hi],
        "meets_goal": rate >= RECOVERY_GOAL,
        "recovery_time_s": _percentiles([p["recovery_time_s"] for p in recovered]),
        "altitude_lost_m": _percentiles([p["altitude_lost_m"] for p in recovered]),
        "max_load_factor_g": _percentiles([p["max_load_factor_g"] for p in recovered if p["max_load_factor_g"]]),
        "not_recovered": [p["index"] for p in points if not p["recovered"]][:20],
        "envelope": _envelope_summary([p for p in points if not p["divergence_reason"]]),
    }


def upsets(
    laws: Iterable[str] = DEFAULT_LAWS,
    runs: int = UPSET_RUNS,
    seed: int = 0,
    plant: PlantChoice = TRUTH_PLANT,
    progress: bool = True,
    executor: Executor | None = None,
) -> dict[str, Any]:
    """Fly `runs` random upsets in the recover mode under each law (on `executor` if given); the document `sweep
    upsets --json` prints."""
    laws = _check_laws(laws)
    if not 1 <= runs <= 100_000:
        raise UsageError(f"--runs {runs}: give 1..100000 runs")
    if not 0 <= seed < 2**63:
        raise UsageError(f"--seed {seed}: give a whole number from 0 to 2^63 - 1")
    draws = draw_upsets(runs, seed)
    tasks = [(law, k, draw, plant) for law in laws for k, draw in enumerate(draws)]
    start = time.perf_counter()
    points = _flights(tasks, _upset_point, progress, "upsets", executor)
    return {
        "sweep": "upsets",
        "plant": plant.to_json(),
        "seed": seed,
        "draws": {key: list(span) for key, span in UPSET_DRAWS.items()},
        "altitude_m": UPSET_ALTITUDE_M,
        "duration_s": UPSET_DURATION_S,
        "laws": {law: _upset_summary([p for p in points if p["law"] == law]) for law in laws},
        "points": points,
        "wall_time_s": time.perf_counter() - start,
    }


# --- text and CLI ------------------------------------------------------------------------------------------------


def _figure(value: float | None, spec: str = ".1f") -> str:
    return "-" if value is None else f"{value:{spec}}"


def _envelope_line(e: dict) -> str:
    return (
        f"    after capture: max alpha {_figure(e['worst_alpha_after_capture_deg'])} deg"
        f" (goal {e['alpha_goal_deg']:.1f}, {e['alpha_over_goal']} over), max n"
        f" {_figure(e['worst_load_factor_after_capture_g'], '.2f')} g (goal {e['load_factor_goal_g']:.1f},"
        f" {e['load_factor_over_goal']} over), {e['never_captured']} never captured"
    )


def _envelope_cell(e: dict) -> str:
    return (
        f"{_figure(e['worst_alpha_after_capture_deg'])} deg ({e['alpha_over_goal']}) / "
        f"{_figure(e['worst_load_factor_after_capture_g'], '.2f')} g ({e['load_factor_over_goal']})"
    )


def format_steps(document: dict) -> str:
    limit = document["load_factor_limit_g"]
    lines = [f"trajectory steps ({document['plant']['plant']} plant), load-factor limit {limit:g} g"]
    for law, s in document["laws"].items():
        settling = s["chi_settling_time_s"]
        lines.append(
            f"  {law:<10s} flown {s['flown']}/{s['steps']}  worst gamma error {_figure(s['worst_gamma_error_deg'])} deg"
            f"  worst n {_figure(s['worst_load_factor_g'], '.2f')} g  chi reversals {s['chi_reversals']}"
            f"  chi settling p50 {_figure(settling['p50'])} s, max {_figure(settling['max'])} s"
            f" ({s['chi_unsettled']} unsettled)"
        )
        lines.append(_envelope_line(s["envelope"]))
        failed = [k for k, ok in s["goals"].items() if not ok]
        lines.append("    goals: " + ("all met" if not failed else "not met: " + ", ".join(failed)))
    return "\n".join(lines)


def format_upsets(document: dict) -> str:
    lines = [f"upsets ({document['plant']['plant']} plant, seed {document['seed']})"]
    for law, s in document["laws"].items():
        lo, hi = s["recovery_rate_ci95"]
        lines.append(
            f"  {law:<10s} recovered {s['recovered']}/{s['runs']} = {100 * s['recovery_rate']:.1f} %"
            f" (95 % CI {100 * lo:.1f}-{100 * hi:.1f} %)  time p50 {_figure(s['recovery_time_s']['p50'])} s"
            f"  altitude lost p50 {_figure(s['altitude_lost_m']['p50'], '.0f')} m,"
            f" p95 {_figure(s['altitude_lost_m']['p95'], '.0f')} m"
        )
        lines.append(_envelope_line(s["envelope"]))
    return "\n".join(lines)


def _laws(text: str) -> tuple[str, ...]:
    return tuple(t.strip() for t in text.split(",") if t.strip())


def run_steps(args: argparse.Namespace) -> int:
    document = trajectory_steps(args.laws, plant_choice(args), args.progress)
    return print_document(document, args.json, format_steps)


def run_upsets(args: argparse.Namespace) -> int:
    document = upsets(args.laws, args.runs, args.seed, plant_choice(args), args.progress)
    return print_document(document, args.json, format_upsets)


def add_parsers(kinds: argparse._SubParsersAction) -> None:
    """Register `trajectory-steps` and `upsets` on `ndido-sim sweep`'s subparsers."""
    laws_help = f"comma-separated laws (default {','.join(DEFAULT_LAWS)}), of: {', '.join(LAW_NAMES)}"
    steps = kinds.add_parser(
        "trajectory-steps",
        help="issue 16: a grid of trajectory steps (dV, dgamma, dchi) from trim at 120, 150 and 200 m/s",
        description=(
            f"From level trim at {', '.join(f'{v:g}' for v in START_SPEEDS_M_S)} m/s ({STEP_ALTITUDE_M:g} m), step the "
            f"trajectory command at {STEP_AT_S:g} s by dV {SPEED_STEPS_M_S} m/s, dgamma {GAMMA_STEPS_DEG} deg and "
            f"dchi {COURSE_STEPS_DEG} deg, and fly {STEP_DURATION_S:g} s. Reports the steps flown without divergence, "
            "the worst gamma error after the bank is established, the worst load factor, the chi settling times and "
            "course reversals, against issue 16's goals."
        ),
    )
    ranges = ", ".join(f"{k} {lo:g}..{hi:g}" for k, (lo, hi) in UPSET_DRAWS.items())
    upset = kinds.add_parser(
        "upsets",
        help="issue 16: a Monte Carlo of upsets flown in the recover mode (recovery rate, altitude lost)",
        description=(
            f"Draw random initial conditions ({ranges}) at {UPSET_ALTITUDE_M:g} m and fly the recover mode for "
            f"{UPSET_DURATION_S:g} s. Reports the recovery rate with its Wilson 95 % interval and the recovery time, "
            "altitude lost and load factor percentiles."
        ),
    )
    upset.add_argument("--runs", type=int, default=UPSET_RUNS, help=f"upsets per law (default {UPSET_RUNS})")
    upset.add_argument("--seed", type=int, default=0, help="the draws' seed (default 0)")
    for parser, handler in ((steps, run_steps), (upset, run_upsets)):
        parser.add_argument("--laws", type=_laws, default=DEFAULT_LAWS, help=laws_help)
        parser.add_argument("--json", action="store_true", help="print one JSON object on stdout")
        parser.add_argument("--no-progress", dest="progress", action="store_false", help="no progress bar on stderr")
        add_plant_arguments(parser)
        parser.set_defaults(handler=handler)


# --- the report's section ----------------------------------------------------------------------------------------


def report_section(steps: dict, upset_runs: dict) -> str:
    """The Markdown of `ndido-sim reproduce`'s section on issue 16's campaigns, from their two documents."""
    limit = steps["load_factor_limit_g"]
    step_rows = [
        "| law | steps flown | worst gamma error after the bank is established (deg) | worst load factor (g) "
        "| chi settling p50 / p95 / max (s) | course reversals | unsettled courses "
        "| max alpha / n after capture (flights over the goal) |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for law, s in steps["laws"].items():
        t = s["chi_settling_time_s"]
        step_rows.append(
            f"| {law} | {s['flown']}/{s['steps']} ({100 * s['flown_fraction']:.0f} %) | "
            f"{_figure(s['worst_gamma_error_deg'])} | {_figure(s['worst_load_factor_g'], '.2f')} | "
            f"{_figure(t['p50'])} / {_figure(t['p95'])} / {_figure(t['max'])} | {s['chi_reversals']} | "
            f"{s['chi_unsettled']} | {_envelope_cell(s['envelope'])} |"
        )
    goal_rows = ["| goal | " + " | ".join(steps["laws"]) + " |", "|---|" + "---|" * len(steps["laws"])]
    goals = {
        "every step flown": "every_step_flown",
        f"gamma error after the bank is established <= {GAMMA_ERROR_GOAL_DEG:g} deg": "gamma_error_within_goal",
        f"load factor <= {limit:g} + {LOAD_FACTOR_MARGIN_G:g} g": "load_factor_within_goal",
        "no course reversal": "no_chi_reversal",
    }
    for text, key in goals.items():
        cells = " | ".join("holds" if s["goals"][key] else "does not hold" for s in steps["laws"].values())
        goal_rows.append(f"| {text} | {cells} |")
    failed = [p for p in steps["points"] if not p["flown"]]
    by_case: dict[str, int] = {}
    for p in failed:
        key = f"dgamma {p['d_gamma_deg']:+g} deg from {p['start_speed_m_s']:g} m/s"
        by_case[key] = by_case.get(key, 0) + 1
    failures = ", ".join(f"{k}: {n}" for k, n in sorted(by_case.items(), key=lambda kv: -kv[1])) or "none"
    climbing = sum(1 for p in failed if p["d_gamma_deg"] > 0.0)
    upset_rows = [
        "| law | recovered | rate (95 % CI) | recovery time p50 / p95 (s) | altitude lost p50 / p95 / max (m) "
        "| max load factor p50 / p95 (g) | max alpha / n after capture (flights over the goal) | goal >= 99 % |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for law, s in upset_runs["laws"].items():
        lo, hi = s["recovery_rate_ci95"]
        t, h, n = s["recovery_time_s"], s["altitude_lost_m"], s["max_load_factor_g"]
        upset_rows.append(
            f"| {law} | {s['recovered']}/{s['runs']} | {100 * s['recovery_rate']:.1f} % "
            f"({100 * lo:.1f}-{100 * hi:.1f} %) "
            f"| {_figure(t['p50'])} / {_figure(t['p95'])} | {_figure(h['p50'], '.0f')} / {_figure(h['p95'], '.0f')} / "
            f"{_figure(h['max'], '.0f')} | {_figure(n['p50'], '.2f')} / {_figure(n['p95'], '.2f')} | "
            f"{_envelope_cell(s['envelope'])} | {'holds' if s['meets_goal'] else 'does not hold'} |"
        )
    draws = ", ".join(f"{k} {lo:g}..{hi:g}" for k, (lo, hi) in UPSET_DRAWS.items())
    grid = steps["grid"]
    speeds = ", ".join(f"{v:g}" for v in grid["start_speeds_m_s"])
    runs = next(iter(upset_runs["laws"].values()))["runs"]
    met = [law for law, s in upset_runs["laws"].items() if s["meets_goal"]]
    verdict = (
        f"The {RECOVERY_GOAL:.0%} goal holds for {', '.join(met)}."
        if met
        else f"The {RECOVERY_GOAL:.0%} goal does not hold."
    )
    return f"""
Issue 16's campaigns, on the {steps["plant"]["plant"]} plant, perfect sensors. The paper flies none of them: its
abstract and conclusions name autonomous upset recovery as the law's purpose, and these figures ask whether our
implementation gets there. The goals are the issue's, fixed before the campaigns flew.

**Trajectory steps** (`ndido-sim sweep trajectory-steps`). From level trim at {speeds}
m/s ({grid["altitude_m"]:g} m), at {grid["step_at_s"]:g} s the command steps by dV {grid["d_speed_m_s"]} m/s,
dgamma {grid["d_gamma_deg"]} deg (held {GAMMA_HOLD_S:g} s, then level) and dchi {grid["d_chi_deg"]} deg; each flies
{grid["duration_s"]:g} s. A step is flown when the physics-based bounds (docs/control-laws.md) never call it
diverged. Metrics as defined in docs/control-laws.md, "Trajectory metrics".

{chr(10).join(step_rows)}

{chr(10).join(goal_rows)}

Steps not flown, by their climb and start speed: {failures}; {climbing} of the {len(failed)} climb. Alpha and the load
factor are limited in closed loop from their measured values (docs/control-laws.md, "Envelope protection"); "after
capture" is from the first second the flight spends inside both limits, against issue 24's goal of alpha <=
ENV_ALPHA_MAX + {ENVELOPE_ALPHA_MARGIN_DEG:g} deg and n <= {limit:g} + {ENVELOPE_NZ_MARGIN_G:g} g; docs/control-laws.md,
"Spin recovery", says why it does not hold. "Disturbance observer" gives the speeds where each law oscillates.

**Upsets** (`ndido-sim sweep upsets --runs {runs} --seed {upset_runs["seed"]}`).
Uniform draws of {draws}, at {upset_runs["altitude_m"]:g} m, flown {upset_runs["duration_s"]:g} s in the recover
mode. Recovered: the recovery test of docs/control-laws.md held (wings level, gamma within 5 deg, rates below
10 deg/s, speed within 10 % of 200 m/s) before the end, without a divergence.

{chr(10).join(upset_rows)}

{verdict} docs/control-laws.md, "Upset recovery", gives what we changed, what we did not, and why.
"""
