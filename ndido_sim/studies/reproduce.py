"""``ndido-sim reproduce``: regenerate every figure and table we can set beside the paper's.

Writes ``<out>/README.md`` and its PNG figures from scratch, by flying the shipped scenarios on both of our
plants: the design model (the one the controller inverts, the paper's own simulation setting) and the truth
model (what the plant flies beyond it, each effect from its source: docs/model.md). Each item gives the
paper's figure beside ours on each plant, and whether the paper's qualitative claim holds on each; then how
much each truth effect alone contributes, and Monte Carlo campaigns on the truth plant. Our database is not
the paper's, so figures differ; the report says so where they do, and nothing is tuned to match.
"""

from __future__ import annotations

import argparse
import datetime as dt
import math
import platform
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from concurrent.futures import Executor, Future, ProcessPoolExecutor, ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from autopilot.scenario import load_scenario
from flight_model.integrator import DEFAULT_STEP_S
from ndido_sim.errors import UsageError
from ndido_sim.plant_options import DESIGN_PLANT, TRUTH_PLANT, PlantChoice
from ndido_sim.run import T_P, T_Q, T_TIME, RunResult, metrics, run_scenario
from ndido_sim.studies import trajectory_campaign
from ndido_sim.studies.montecarlo.campaign import CampaignMemo
from sitl_plant.plant_model import file_truth

LAWS = ("ndi", "ndi-do", "indi")  # the laws the paper compares (its studies; the law table may hold more)
PLANTS = {"design": DESIGN_PLANT, "truth": TRUTH_PLANT}
PAPER = {
    "cobra_rmse_q_reduction": 0.772,
    "cobra_peak_q_deg_s": {"ndi": 59.0, "ndi-do": 44.0},
    "cobra_overshoot": {"ndi": 0.475, "ndi-do": 0.10},
    "split_s_rmse_reduction": 0.83,
    "aero_moment_margin": {"ndi": 0.04, "ndi-do": 0.41},
    "aero_moment_band_ndi_do": (0.27, 0.41),
    # The pre-test simulation, all surfaces (Section 5.1, Figs. 17, 18, 23; Section 6 for INDI and Table 3).
    "pretest_max_alpha_deg": {"ndi": 86.26, "ndi-do": 109.28, "indi": 94.9},
    "pretest_settling_rmse_deg": {"ndi": 0.54, "ndi-do": 0.15, "indi": 2.70},
    # The wind-tunnel test, inner elevons only (Section 5.2.2, Fig. 20).
    "tunnel_max_alpha_deg": {"ndi": 72.9, "ndi-do": 99.19},
}
COBRA_COMMAND_DEG_S = 40.0
PULL_UP_S = (2.0, 6.0)
ATTRIBUTION_SCENARIOS = ("cobra", "rig-aoa-pulse", "tunnel-aoa-pulse")
MONTE_CARLO_SCENARIOS = ("cobra", "rig-aoa-pulse", "tunnel-aoa-pulse")


@dataclass(frozen=True)
class Settings:
    """How much work the report does: `quick` keeps the test of the pipeline short."""

    quick: bool
    aero_step: float
    aero_stop: float
    mass_step: float
    monte_carlo_runs: int
    attribution_runs: int
    law_monte_carlo_runs: int  # per law and plant in the seven-law study
    upset_runs: int  # per law, issue 16's upset campaign
    trajectory_start_speeds: tuple[float, ...]  # issue 16's trajectory steps
    seed: int = 2026

    extended_step: float = 0.1
    extended_stop: float = 3.0
    departure_step_deg: float = 2.0  # the departure criteria's alpha step (no flights: 4 x 46 trims, ~15 s)

    @classmethod
    def make(cls, quick: bool) -> Settings:
        if quick:
            return cls(
                quick=True,
                aero_step=0.2,
                aero_stop=0.4,
                mass_step=0.4,
                monte_carlo_runs=4,
                attribution_runs=2,
                law_monte_carlo_runs=2,
                upset_runs=4,
                trajectory_start_speeds=(200.0,),
                extended_step=0.5,
                extended_stop=1.0,
                departure_step_deg=15.0,
            )
        return cls(
            quick=False,
            aero_step=0.01,
            aero_stop=0.6,
            mass_step=0.1,
            monte_carlo_runs=500,
            attribution_runs=100,
            law_monte_carlo_runs=200,
            upset_runs=trajectory_campaign.UPSET_RUNS,
            trajectory_start_speeds=trajectory_campaign.START_SPEEDS_M_S,
        )


@dataclass
class Report:
    """Sections of Markdown, and the structured figures for --json."""

    sections: list[str] = field(default_factory=list)
    figures: dict = field(default_factory=dict)

    def add(self, title: str, body: str) -> None:
        self.sections.append(f"## {title}\n\n{body.strip()}\n")


def _pct(x: float) -> str:
    return f"{100 * x:+.1f}%" if math.isfinite(x) else "n/a"


def _holds(condition: bool) -> str:
    return "**holds**" if condition else "**does not hold**"


def _fmt(value, digits: int = 2) -> str:
    return f"{value:.{digits}f}" if isinstance(value, int | float) and math.isfinite(value) else "-"


def pull_up_peak(result: RunResult) -> float:
    t = result.truth[:, T_TIME]
    window = (t >= PULL_UP_S[0]) & (t <= PULL_UP_S[1])
    return math.degrees(float(np.max(result.truth[window, T_Q])))


def _fly(name: str, laws=LAWS, plant: PlantChoice = TRUTH_PLANT, **options) -> dict[str, RunResult]:
    scenario = load_scenario(name)
    return {law: run_scenario(scenario, law, **plant.options(), **options) for law in laws}


def _fly_both(name: str, laws=LAWS, **options) -> dict[str, dict[str, RunResult]]:
    """{plant: {law: result}} on the design and the truth plant."""
    return {label: _fly(name, laws, plant, **options) for label, plant in PLANTS.items()}


# pyplot keeps one state per process: reproduce's threads (reproduce()) draw their figures one at a time.
PLOT_LOCK = threading.Lock()


def _drawn(plot: Callable[[], str]) -> str:
    with PLOT_LOCK:
        return plot()


def _figure(results: dict[str, RunResult], out: Path, filename: str, title: str) -> str:
    from ndido_sim.plots import plot_runs

    with PLOT_LOCK:
        plot_runs(list(results.values()), out / filename, title=title)
    return f"![{title}]({filename})"


def _figures_of(runs: dict[str, dict[str, RunResult]], out: Path, stem: str, title: str) -> str:
    return "\n\n".join(
        _figure(by_law, out, f"{stem}-{plant}.png", f"{title}, {plant} plant") for plant, by_law in runs.items()
    )


def _status(result: RunResult) -> str:
    return f"diverged at {result.sim_time_s:.1f} s" if result.diverged else "flown"


# --- Cobra ------------------------------------------------------------------------------------------------


def _cobra_figures(runs: dict[str, RunResult]) -> dict:
    m = {law: metrics(r) for law, r in runs.items()}
    peaks = {law: pull_up_peak(r) for law, r in runs.items()}
    return {
        "rmse_q_deg_s": {law: v["rmse_q_deg_s"] for law, v in m.items()},
        "rmse_reduction": 1.0 - m["ndi-do"]["rmse_q_deg_s"] / m["ndi"]["rmse_q_deg_s"],
        "peak_q_deg_s": peaks,
        "overshoot": {law: (p - COBRA_COMMAND_DEG_S) / COBRA_COMMAND_DEG_S for law, p in peaks.items()},
        "diverged": {law: r.diverged for law, r in runs.items()},
    }


def _cobra_claim(f: dict) -> bool:
    return f["rmse_reduction"] > 0.05 and f["overshoot"]["ndi-do"] < f["overshoot"]["ndi"]


def cobra_section(report: Report, out: Path) -> None:
    nominal = _fly_both("cobra")
    perturbed = _fly_both("cobra", laws=("ndi", "ndi-do"), aero_moment_delta=0.3)
    figures = {
        plant: {"nominal": _cobra_figures(nominal[plant]), "moments +30%": _cobra_figures(perturbed[plant])}
        for plant in PLANTS
    }
    report.figures["cobra"] = figures
    rows = []
    for case in ("nominal", "moments +30%"):
        d, t = figures["design"][case], figures["truth"][case]
        rows += [
            f"| {case}: pitch-rate RMSE NDI / NDI-DO (deg/s) | {d['rmse_q_deg_s']['ndi']:.2f} / "
            f"{d['rmse_q_deg_s']['ndi-do']:.2f} | {t['rmse_q_deg_s']['ndi']:.2f} / {t['rmse_q_deg_s']['ndi-do']:.2f} "
            "| - |",
            f"| {case}: NDI-DO's RMSE reduction | {100 * d['rmse_reduction']:.1f}% | {100 * t['rmse_reduction']:.1f}% "
            "| 77.2% |",
            f"| {case}: peak q in the pull-up NDI / NDI-DO (deg/s) | {d['peak_q_deg_s']['ndi']:.1f} / "
            f"{d['peak_q_deg_s']['ndi-do']:.1f} | {t['peak_q_deg_s']['ndi']:.1f} / {t['peak_q_deg_s']['ndi-do']:.1f} "
            "| 59 / 44 |",
            f"| {case}: overshoot of 40 deg/s NDI / NDI-DO | {100 * d['overshoot']['ndi']:.1f}% / "
            f"{100 * d['overshoot']['ndi-do']:.1f}% | {100 * t['overshoot']['ndi']:.1f}% / "
            f"{100 * t['overshoot']['ndi-do']:.1f}% | 47.5% / 10% |",
            f"| {case}: claim holds | {_holds(_cobra_claim(d))} | {_holds(_cobra_claim(t))} | |",
        ]
    body = f"""
Paper Section 4.1.1, Figs. 6-8: q_c 0 -> 40 -> -11.6 -> 0 deg/s at 200 m/s, 3000 m (`cobra`), rates mode,
all surfaces. The claim: "NDI-DO tracks better than NDI (RMSE reduced by a clear margin), with less
overshoot".

| item | design plant | truth plant | paper |
|---|---|---|---|
{chr(10).join(rows)}

On the design plant the controller's model is the plant, so nominal NDI cancels the dynamics almost exactly
and the observer has little to remove: the paper's 77.2% cannot appear there. The truth plant is where the
comparison means something: its unsteady aerodynamics, sensor lags and computation delay are model errors
neither law was designed against (the attribution section says which of them matter). Most of the RMSE left
on either plant is the rate-limited (60 deg/s) response to the 51.6 deg/s command step at 6 s, which no law
can remove.

{_figures_of(nominal, out, "cobra", "Cobra: NDI, NDI-DO and INDI")}
"""
    report.add("Cobra (Figs. 6, 7, 8)", body)


# --- Split-S ----------------------------------------------------------------------------------------------


def split_s_section(report: Report, out: Path) -> None:
    runs = _fly_both("split-s")
    figures = {}
    for plant, by_law in runs.items():
        m = {law: metrics(r) for law, r in by_law.items()}
        figures[plant] = {
            "rmse_p_deg_s": {law: v["rmse_p_deg_s"] for law, v in m.items()},
            "rmse_q_deg_s": {law: v["rmse_q_deg_s"] for law, v in m.items()},
            "rmse_p_reduction": 1.0 - m["ndi-do"]["rmse_p_deg_s"] / m["ndi"]["rmse_p_deg_s"],
            "rmse_q_reduction": 1.0 - m["ndi-do"]["rmse_q_deg_s"] / m["ndi"]["rmse_q_deg_s"],
            "peak_p_deg_s": {law: math.degrees(float(np.max(np.abs(r.truth[:, T_P])))) for law, r in by_law.items()},
        }
    report.figures["split_s"] = figures
    d, t = figures["design"], figures["truth"]

    def laws(f: dict, key: str, digits: int = 2) -> str:
        return " / ".join(_fmt(f[key][law], digits) for law in LAWS)

    def claim(f: dict) -> bool:
        return f["rmse_p_reduction"] > 0.83 and f["rmse_q_reduction"] > 0.83

    body = f"""
Paper Section 4.1.2, Figs. 10-12: p_c 100 deg/s to inverted, then q_c 30 deg/s, idle in the dive (`split-s`).
The claim: "NDI-DO reduces both rate RMSEs by over 83%".

| item | design plant | truth plant | paper |
|---|---|---|---|
| roll-rate RMSE NDI / NDI-DO / INDI (deg/s) | {laws(d, "rmse_p_deg_s")} | {laws(t, "rmse_p_deg_s")} | - |
| pitch-rate RMSE NDI / NDI-DO / INDI (deg/s) | {laws(d, "rmse_q_deg_s")} | {laws(t, "rmse_q_deg_s")} | - |
| NDI-DO vs NDI, roll / pitch | {_pct(-d["rmse_p_reduction"])} / {_pct(-d["rmse_q_reduction"])} | \
{_pct(-t["rmse_p_reduction"])} / {_pct(-t["rmse_q_reduction"])} | over -83% |
| peak roll rate NDI / NDI-DO / INDI (deg/s) | {laws(d, "peak_p_deg_s", 1)} | {laws(t, "peak_p_deg_s", 1)} | - |
| claim holds | {_holds(claim(d))} | {_holds(claim(t))} | |

The RMSE is dominated on both plants by the actuator-rate-limited response to the command steps.

{_figures_of(runs, out, "split-s", "Split-S")}
"""
    report.add("Split-S (Figs. 10-12)", body)


# --- the rig: the pre-test simulation and the tunnel test ------------------------------------------------


def _alpha_figures(by_law: dict[str, RunResult]) -> dict:
    out = {}
    for law, r in by_law.items():
        m = metrics(r)
        out[law] = {
            "max_alpha_deg": m["max_alpha_deg"],
            "settling_rmse_alpha_deg": m["settling_rmse_alpha_deg"],
            "diverged": r.diverged,
            "sim_time_s": r.sim_time_s,
        }
    return out


def pretest_section(report: Report, out: Path) -> None:
    runs = _fly_both("rig-aoa-pulse")
    figures = {plant: _alpha_figures(by_law) for plant, by_law in runs.items()}
    report.figures["rig_aoa_pulse"] = figures
    rows = "\n".join(
        f"| {law} | {_fmt(figures['design'][law]['max_alpha_deg'])} | {_fmt(figures['truth'][law]['max_alpha_deg'])} "
        f"| {PAPER['pretest_max_alpha_deg'][law]:.2f} | {_fmt(figures['design'][law]['settling_rmse_alpha_deg'])} | "
        f"{_fmt(figures['truth'][law]['settling_rmse_alpha_deg'])} | {PAPER['pretest_settling_rmse_deg'][law]:.2f} |"
        for law in LAWS
    )

    def claims(f: dict) -> tuple[bool, bool]:
        larger = f["ndi-do"]["max_alpha_deg"] > f["ndi"]["max_alpha_deg"]
        settle = [f[law]["settling_rmse_alpha_deg"] for law in ("ndi-do", "ndi", "indi")]
        return larger, all(math.isfinite(s) for s in settle) and settle[0] < settle[1] < settle[2]

    (d_larger, d_settle), (t_larger, t_settle) = claims(figures["design"]), claims(figures["truth"])
    body = f"""
Paper Section 5.1, Figs. 17, 18 and 23 (and Section 6 for INDI and Table 3): the pre-test simulation of the
tunnel experiment, the scale model on the 3-DOF rig at 30 m/s, alpha_c 0 -> 120 -> 0 deg with all surfaces
(Fig. 18 commands the outer elevons and the wingtip rudders too), perfect sensors (`rig-aoa-pulse`; the paper
gives no timing, ours holds 120 deg from 1 s to 5 s). Settling RMSE is Table 3's: alpha over 9-15 s about its
final value.

| law | max alpha, design | truth | paper | settling RMSE, design | truth | paper |
|---|---|---|---|---|---|---|
{rows}

| claim | design plant | truth plant |
|---|---|---|
| NDI-DO reaches a larger alpha than NDI | {_holds(d_larger)} | {_holds(t_larger)} |
| NDI-DO settles best, INDI worst | {_holds(d_settle)} | {_holds(t_settle)} |

With all surfaces our laws follow the 120 deg command on the design plant (the paper's NDI stopped at
86 deg). On the truth plant the pulse does not come back: the attribution below flies each truth effect alone
(the servos' 50 Hz frame delay, 11.5 ms, is the rig's largest; docs/model.md, "Truth against design").

{_figures_of(runs, out, "rig-aoa-pulse", "Pre-test simulation: rig alpha pulse, all surfaces")}
"""
    report.add("Pre-test simulation: rig alpha pulse, all surfaces (Figs. 17, 18, 23)", body)


def tunnel_section(report: Report, out: Path, monte_carlo: dict[str, dict]) -> None:
    runs = _fly_both("tunnel-aoa-pulse", laws=("ndi", "ndi-do"))
    figures = {plant: _alpha_figures(by_law) for plant, by_law in runs.items()}
    report.figures["tunnel_aoa_pulse"] = figures
    rows = "\n".join(
        f"| {law} | {_fmt(figures['design'][law]['max_alpha_deg'])} ({_status(runs['design'][law])}) | "
        f"{_fmt(figures['truth'][law]['max_alpha_deg'])} ({_status(runs['truth'][law])}) | "
        f"{PAPER['tunnel_max_alpha_deg'][law]:.2f} |"
        for law in ("ndi", "ndi-do")
    )
    mc_rows = "\n".join(
        f"| {law} | {_failure_cell(monte_carlo.get(f'tunnel-aoa-pulse/{law}'))} |" for law in ("ndi", "ndi-do")
    )
    larger = {p: f["ndi-do"]["max_alpha_deg"] > f["ndi"]["max_alpha_deg"] for p, f in figures.items()}
    body = f"""
Paper Section 5.2.2, Fig. 20: the wind-tunnel test itself, the pulse flown on the inner elevons alone (the
outer elevons and the rudders held at zero, as the test hardware allowed) with the test's sensors
(`tunnel-aoa-pulse`: realistic vane, IMU and AHRS noise, seed 0). The paper: NDI reached 72.9 deg, NDI-DO
99.19 deg. With the inner elevons alone the yaw axis has no surface: the middle loop flies the rates of the
roll and pitch axes it can reach and leaves yaw as it is (docs/control-laws.md, "Axes without a surface").

| law | max alpha, design plant | truth plant | paper |
|---|---|---|---|
{rows}

Claim "NDI-DO reaches a larger alpha than NDI": design {_holds(larger["design"])}, truth {_holds(larger["truth"])}.

The single runs above are one noise seed; the failure rate of the tunnel test on the truth plant, over a
Monte Carlo campaign (plant, sensors drawn; the section below gives its settings):

| law | failure rate (95% CI), truth plant |
|---|---|
{mc_rows}

What the airframe gives the tunnel pulse: with the inner elevons alone the yaw axis has no surface, and the
lateral-directional derivatives are those of a finless flat delta from their sources (docs/model.md, "Sideslip
and rates"): Cn_beta within +/-0.0004 /deg of zero up to 29 deg and negative above, a small Cn_r and a large
adverse Cn_p; on the rig a lateral root diverges above about 25 deg of alpha ("Departure criteria against
alpha" above). The campaign draws those derivatives within their bands on the truth plant (docs/model.md,
"Monte Carlo draws"); `ndido-sim montecarlo --scenario tunnel-aoa-pulse --law ndi-do --runs 200 --out DIR` ranks them by
the failure rate against each draw. Before issue 23 the unsourced tables (Cn_beta < 0 at every alpha) made the
model yaw into the support's stops: 68.4% (NDI) and 84.8% (NDI-DO) of 500 runs failed.

{_figures_of(runs, out, "tunnel-aoa-pulse", "Wind-tunnel test: inner elevons only, realistic sensors")}
"""
    report.add("Wind-tunnel test: inner elevons only (Fig. 20)", body)


# --- sweeps -----------------------------------------------------------------------------------------------


SWEEP_KINDS = ("paper", "extended")  # the aero-moment section's two sweeps: the paper's range, and beyond it


def aero_moment_sweeps(settings: Settings, executor: Executor) -> dict[tuple[str, str, str], Future]:
    """The aero-moment section's sweeps, {(plant, law, kind): future}, each a task of its own on `executor` (one
    task of all eight was the report's longest)."""
    from ndido_sim.studies.sweeps import aero_moment_sweep

    ranges = {
        "paper": (settings.aero_stop, settings.aero_step),
        "extended": (settings.extended_stop, settings.extended_step),
    }
    return {
        (plant, law, kind): executor.submit(aero_moment_sweep, "cobra", law, 0.0, stop, step, plant=choice)
        for kind, (stop, step) in ranges.items()
        for plant, choice in PLANTS.items()
        for law in ("ndi", "ndi-do")
    }


def aero_moment_section(report: Report, settings: Settings, futures: dict[tuple[str, str, str], Future]) -> None:
    from ndido_sim.studies.sweeps import paper_line

    laws = ("ndi", "ndi-do")
    sweeps, extended = (
        {plant: {law: futures[plant, law, kind].result() for law in laws} for plant in PLANTS} for kind in SWEEP_KINDS
    )
    report.figures["aero_moment"] = sweeps
    report.figures["aero_moment_extended"] = extended
    rows = "\n".join(
        f"| {law} | {plant} | {sweeps[plant][law]['summary']['text']} | {extended[plant][law]['summary']['text']} | "
        f"{paper_line(sweeps[plant][law]['paper']).removeprefix('paper: ')} |"
        for law in laws
        for plant in PLANTS
    )
    body = f"""
Paper Section 4.2, Figs. 14-16: the Cobra flown with the plant's inherent aerodynamic moments
x (1 + Delta) (`ndido-sim sweep aero-moment`: coarse step {100 * settings.aero_step:g}% to
{100 * settings.aero_stop:g}%, then {100 * settings.extended_step:g}% to {100 * settings.extended_stop:g}%,
boundaries bisected to 0.5%). "Tracks" means no divergence and a pitch-rate RMSE within 25% of
the nominal run's on the same plant (`ndido_sim/studies/sweeps.py` gives the reasons for that bound).

| law | plant | ours, paper's range | ours, extended | paper |
|---|---|---|---|---|
{rows}

Claim "NDI-DO tolerates a much larger moment error than NDI": compare the margins above. A rate loop with a
10 rad/s bandwidth rides through moment errors far larger than the paper's 4% (NDI) or 41% (NDI-DO) on
either of our plants; the paper's NDI lost the Cobra at 5%, which suggests model errors in their simulation
beyond the one they injected.
"""
    report.add("Aerodynamic-moment margin (Figs. 14-16)", body)


def table_3_section(report: Report, settings: Settings) -> None:
    from ndido_sim.studies.sweeps import mass_inertia_sweep

    sweeps = {
        plant: {
            law: mass_inertia_sweep("rig-aoa-pulse", law, 0.0, 0.8, settings.mass_step, plant=choice)
            for law in ("ndi", "ndi-do")
        }
        for plant, choice in PLANTS.items()
    }
    report.figures["table_3"] = sweeps
    lines = [
        "| delta | NDI design | NDI truth | NDI paper | NDI-DO design | NDI-DO truth | NDI-DO paper |",
        "|---|---|---|---|---|---|---|",
    ]
    points = {plant: {law: s["points"] for law, s in by_law.items()} for plant, by_law in sweeps.items()}
    for k, p_ndi in enumerate(points["design"]["ndi"]):
        cells = [
            _fmt(points["design"]["ndi"][k]["settling_rmse_alpha_deg"]),
            _fmt(points["truth"]["ndi"][k]["settling_rmse_alpha_deg"]),
            _fmt(p_ndi.get("paper_settling_rmse_alpha_deg")),
            _fmt(points["design"]["ndi-do"][k]["settling_rmse_alpha_deg"]),
            _fmt(points["truth"]["ndi-do"][k]["settling_rmse_alpha_deg"]),
            _fmt(points["design"]["ndi-do"][k].get("paper_settling_rmse_alpha_deg")),
        ]
        lines.append(f"| {100 * p_ndi['delta']:.0f}% | {' | '.join(cells)} |")

    def better(plant: str) -> bool:
        pairs = zip(points[plant]["ndi"], points[plant]["ndi-do"], strict=True)
        return all(
            (a["settling_rmse_alpha_deg"] or math.inf) >= (b["settling_rmse_alpha_deg"] or math.inf) for a, b in pairs
        )

    body = f"""
Paper Section 6, Table 3: settling-phase alpha RMSE (9-15 s) with the plant's mass and all inertias
x (1 + delta), on the pre-test simulation's alpha pulse (`rig-aoa-pulse`, all surfaces; `ndido-sim sweep
mass-inertia`).

{chr(10).join(lines)}

Claim "NDI-DO keeps the settling RMSE below NDI's at every delta": design {_holds(better("design"))}, truth
{_holds(better("truth"))}.
"""
    report.add("Table 3: mass and inertia", body)


# --- what each truth effect does ----------------------------------------------------------------------------


def _failure_cell(summary: dict | None) -> str:
    if summary is None:
        return "-"
    lo, hi = summary["failure_rate_ci95"]
    return f"{100 * summary['failure_rate']:.1f}% ({100 * lo:.1f}-{100 * hi:.1f}%, {summary['runs']} runs)"


def _campaign(
    scenario: str, law: str, runs: int, seed: int, executor: Executor, plant: PlantChoice, memo: CampaignMemo | None
) -> dict:
    from ndido_sim.studies.montecarlo import run_campaign

    return run_campaign(scenario, law, runs, seed, executor, None, False, False, plant=plant, memo=memo).to_dict()


def _with_executor(executor: Executor | None, work: Callable[[Executor], None]) -> None:
    from ndido_sim.studies.executors import make_executor

    own = executor is None
    executor = executor or make_executor("local", None)
    try:
        work(executor)
    finally:
        if own:
            executor.shutdown()


def attribution_section(
    report: Report, settings: Settings, executor: Executor | None, memo: CampaignMemo | None = None
) -> None:
    """Each truth effect alone on the design plant: the Cobra and the pre-test pulse (one flight each) and the
    tunnel pulse (a campaign)."""
    cobra, pretest = load_scenario("cobra"), load_scenario("rig-aoa-pulse")
    cases: dict[str, PlantChoice] = {"design (none)": DESIGN_PLANT}
    for name in ATTRIBUTION_SCENARIOS:
        for effect in sorted(file_truth(load_scenario(name).vehicle).enabled()):
            cases.setdefault(effect, PlantChoice("truth", frozenset({effect})))
    cases["truth (all)"] = TRUTH_PLANT
    figures: dict[str, dict] = {}

    def work(pool: Executor) -> None:
        scale_model = file_truth("scale-model").enabled()
        full_scale = file_truth("full-scale").enabled()
        for label, choice in cases.items():
            row: dict = {}
            if choice.effects is None or choice.effects <= full_scale:
                flown = {law: run_scenario(cobra, law, **choice.options()) for law in ("ndi", "ndi-do")}
                row["cobra"] = {
                    law: {"rmse_q_deg_s": metrics(r)["rmse_q_deg_s"], "peak_q_deg_s": pull_up_peak(r)}
                    for law, r in flown.items()
                }
            if choice.effects is None or choice.effects <= scale_model:
                row["pretest"] = {
                    law: metrics(run_scenario(pretest, law, **choice.options()))["settling_rmse_alpha_deg"]
                    for law in ("ndi", "ndi-do")
                }
                row["tunnel"] = {
                    law: _campaign(
                        "tunnel-aoa-pulse", law, settings.attribution_runs, settings.seed, pool, choice, memo
                    )
                    for law in ("ndi", "ndi-do")
                }
            figures[label] = row

    _with_executor(executor, work)
    report.figures["attribution"] = {
        label: {
            k: (
                v
                if k in ("cobra", "pretest")
                else {
                    law: {"failure_rate": s["failure_rate"], "failure_rate_ci95": s["failure_rate_ci95"]}
                    for law, s in v.items()
                }
            )
            for k, v in row.items()
        }
        for label, row in figures.items()
    }
    lines = [
        "| effect alone | Cobra q RMSE NDI / NDI-DO (deg/s) | NDI-DO vs NDI | Cobra peak q NDI / NDI-DO | "
        "pre-test settling RMSE NDI / NDI-DO (deg) | tunnel pulse failure NDI | tunnel pulse failure NDI-DO |",
        "|---|---|---|---|---|---|---|",
    ]
    for label, row in figures.items():
        c = row.get("cobra")
        if c is None:
            cobra_cells = "- | - | -"
        else:
            change = c["ndi-do"]["rmse_q_deg_s"] / c["ndi"]["rmse_q_deg_s"] - 1.0
            cobra_cells = (
                f"{c['ndi']['rmse_q_deg_s']:.2f} / {c['ndi-do']['rmse_q_deg_s']:.2f} | {_pct(change)} | "
                f"{c['ndi']['peak_q_deg_s']:.1f} / {c['ndi-do']['peak_q_deg_s']:.1f}"
            )
        pre = row.get("pretest")
        pretest_cell = "-" if pre is None else f"{_fmt(pre['ndi'])} / {_fmt(pre['ndi-do'])}"
        tunnel = row.get("tunnel", {})
        lines.append(
            f"| {label} | {cobra_cells} | {pretest_cell} | {_failure_cell(tunnel.get('ndi'))} | "
            f"{_failure_cell(tunnel.get('ndi-do'))} |"
        )
    body = f"""
Each truth effect flown alone on top of the design model (`--effects NAME`), beside the design plant (no
effect) and the whole truth model: the Cobra (rates mode, perfect sensors, one flight), the pre-test pulse
(`rig-aoa-pulse`, all surfaces, perfect sensors, one flight: Table 3's settling RMSE) and the tunnel test's
pulse (inner elevons only, realistic sensors; the failure rate of a {settings.attribution_runs}-run campaign,
seed {settings.seed}, with the Monte Carlo's draws of the plant). An effect a vehicle's file leaves off, or
that it does not have (the full-scale vehicle has no servo model beyond the design's and no tunnel), shows
"-". The figures of each effect and their sources: docs/model.md, "Truth against design".

{chr(10).join(lines)}
"""
    report.add("What each truth effect does (attribution)", body)


# --- Monte Carlo ----------------------------------------------------------------------------------------------


def monte_carlo_section(
    report: Report, settings: Settings, executor: Executor | None, memo: CampaignMemo | None = None
) -> dict[str, dict]:
    summaries: dict[str, dict] = {}

    def work(pool: Executor) -> None:
        for scenario in MONTE_CARLO_SCENARIOS:
            for law in ("ndi", "ndi-do"):
                summaries[f"{scenario}/{law}"] = _campaign(
                    scenario, law, settings.monte_carlo_runs, settings.seed, pool, TRUTH_PLANT, memo
                )

    _with_executor(executor, work)
    report.figures["monte_carlo"] = summaries
    lines = [
        "| scenario | law | runs | failure rate (95% CI) | failure reasons | primary RMSE p50 / p95 "
        "| max abs(beta) p50 / p95 (deg) |",
        "|---|---|---|---|---|---|---|",
    ]
    for key, s in summaries.items():
        scenario, law = key.split("/")
        lo, hi = s["failure_rate_ci95"]
        metric = "rmse_q_deg_s" if scenario == "cobra" else "rmse_alpha_deg"
        pct, beta = s["percentiles"].get(metric, {}), s["percentiles"].get("max_abs_beta_deg", {})
        reasons = ", ".join(f"{n} {r}" for r, n in s["divergence_reasons"].items()) or "-"
        lines.append(
            f"| {scenario} | {law} | {s['runs']} | {100 * s['failure_rate']:.1f}% ({100 * lo:.1f}-{100 * hi:.1f}%) | "
            f"{reasons} | {_fmt(pct.get('p50'))} / {_fmt(pct.get('p95'))} | {_fmt(beta.get('p50'))} / "
            f"{_fmt(beta.get('p95'))} |"
        )
    body = f"""
Beyond the paper: {settings.monte_carlo_runs} runs per law on the truth plant, with the plant's moments, mass and
inertia, CG, actuator lag, lateral-directional derivatives within their bands, turbulence and sensor noise
drawn at random (seed {settings.seed};
`ndido-sim montecarlo --help` and docs/model.md list the distributions; each run replays from its seed with
`--replay`). Realistic sensors throughout (Section 5.2.1 bands).

{chr(10).join(lines)}

The rates-mode Cobra commands no sideslip, and with sensor noise breaking the symmetry our directionally
unstable airframe (Cn_beta < 0, docs/model.md) can yaw off while post-stall without tripping a divergence
check (the max-beta column).
"""
    report.add("Monte Carlo on the truth plant (beyond the paper)", body)
    return summaries


# --- Beyond the paper: trajectory steps and upsets (issue 16) ------------------------------------------------


def trajectory_section(report: Report, settings: Settings, executor: Executor | None = None) -> None:
    steps = trajectory_campaign.trajectory_steps(
        progress=False, start_speeds=settings.trajectory_start_speeds, executor=executor
    )
    upsets = trajectory_campaign.upsets(runs=settings.upset_runs, seed=0, progress=False, executor=executor)
    report.figures["trajectory_steps"] = {law: s for law, s in steps["laws"].items()}
    report.figures["upsets"] = {law: s for law, s in upsets["laws"].items()}
    report.add(
        "Beyond the paper: trajectory steps and upset recovery", trajectory_campaign.report_section(steps, upsets)
    )


# --- Beyond the paper: seven laws ------------------------------------------------------------------------------


def seven_laws_section(report: Report, out: Path, settings: Settings, executor: Executor | None, **shared) -> None:
    """`shared`: law_study.fly_study's keywords (reproduce's sweeps and campaigns it need not fly again) and
    write_section's `draw`."""
    from ndido_sim.studies import law_study

    def work(pool: Executor) -> None:
        plan = law_study.StudyPlan(
            settings.extended_stop, settings.extended_step, settings.law_monte_carlo_runs, settings.seed
        )
        title, body, figures = law_study.write_section(out, plan, pool, **shared)
        report.figures["seven_laws"] = figures
        report.add(title, body)

    _with_executor(executor, work)


# --- the departure criteria (issue 23, item 4) ----------------------------------------------------------------


def departure_section(report: Report, out: Path, settings: Settings) -> None:
    """The criteria and the open-loop lateral roots against alpha: no flight, a trim and a Jacobian per point."""
    from ndido_sim.studies import departure

    title, body, figures = departure.report_section(out, settings.departure_step_deg)
    report.figures["departure_criteria"] = figures
    report.add(title, body)


# --- the whole report -----------------------------------------------------------------------------------------


def _version() -> str:
    from importlib.metadata import version

    try:
        commit = subprocess.run(
            ["git", "rev-parse", "--short", "HEAD"],
            capture_output=True,
            text=True,
            check=False,
            cwd=Path(__file__).parent,
        ).stdout.strip()
    except OSError:
        commit = ""
    return f"ndido {version('ndido')}" + (f" (git {commit})" if commit else "")


def header(settings: Settings) -> str:
    return f"""# Reproducing the paper on our model

Generated by `ndido-sim reproduce{" --quick" if settings.quick else ""}` from {_version()} on
{dt.date.today().isoformat()}, Python {platform.python_version()}. Do not edit by hand: regenerate.

- **Plants**: every claim is flown on two. The **design plant** is the model the controller carries and
  inverts (static tables, first-order actuators at their commands, still air, sensors that report the
  state when sampled): the paper's own simulation setting. The **truth plant** adds what a real vehicle has
  and the law does not know, each effect with its source (`docs/model.md`, "Truth against design"):
  Goman-Khrabrov unsteady aerodynamics, servo dynamics and deadband (scale model), the IMU's anti-alias
  filter, vane dynamics and lever arm, AHRS latency, the flight computer's delay (full scale) or the servos'
  frame delay (scale model) and, on the rig, tunnel unsteadiness. An alpha pulse that does not come back
  within 2 deg of its command over 9-15 s is not flown (the test vanes' coarsest accuracy).
- **Model**: our aerodynamic database from public figures, not the paper's; full-scale vehicle for the
  6-DOF maneuvers, the Table 1 scale model on the 3-DOF rig.
- **Controller**: `docs/control-laws.md`, Table 2 gains.
- **Sensors**: perfect for the paper's simulation items, realistic (Section 5.2.1 bands, seeded) for the
  tunnel test and the Monte Carlo campaigns. Integration: RK4 at {DEFAULT_STEP_S * 1e3:g} ms (`docs/model.md`,
  "Integration step"), control at 100 Hz.
- **Seeds**: Monte Carlo campaign seed {settings.seed}.

Each item gives the paper's figure beside ours on each plant, and whether the paper's qualitative claim
holds on each. Nothing in either plant, the gains or the metrics is tuned to match.
"""


# The sections that fly in one process, by name: reproduce runs each as one task of the pool, beside the other
# sections' tasks, so that both cores work throughout (in turn, one after the other, they left a core idle for
# minutes). The sections of many flights (the sweeps, the trajectory steps and upsets, the campaigns, the seven
# laws) are not among them: their flights are tasks of their own.
SERIAL_SECTIONS: dict[str, Callable[[Report, Path, Settings], None]] = {
    "departure criteria": departure_section,
    "Cobra": lambda report, out, settings: cobra_section(report, out),
    "Split-S": lambda report, out, settings: split_s_section(report, out),
    "pre-test rig pulse": lambda report, out, settings: pretest_section(report, out),
    "Table 3 sweeps": lambda report, out, settings: table_3_section(report, settings),
}
# Every section in the report's order (the Monte Carlo's is moved before the seven laws' when written).
SECTION_ORDER = (
    "departure criteria",
    "Cobra",
    "Split-S",
    "pre-test rig pulse",
    "Monte Carlo",
    "tunnel test",
    "aero-moment sweeps",
    "Table 3 sweeps",
    "attribution",
    "trajectory steps and upsets",
    "seven laws",
)


def warm_numba_cache() -> None:
    """One Monte Carlo run here before the pool starts: with a cold numba cache this process compiles the flight
    once and the workers load it, instead of every worker compiling the same code at once."""
    from ndido_sim.studies.montecarlo import replay

    replay("cobra", "ndi-do", 0, 0)


def serial_section(name: str, out: Path, settings: Settings) -> tuple[Report, float]:
    """One of SERIAL_SECTIONS on a report of its own (what a pool worker runs), and its wall seconds."""
    report = Report()
    start = time.perf_counter()
    SERIAL_SECTIONS[name](report, out, settings)
    return report, time.perf_counter() - start


def reproduce(out: Path, quick: bool = False, executor: Executor | None = None) -> Report:
    """Fly everything and write out/README.md with its figures; returns the report.

    One pool for the whole report (one start-up, not one per study), and nothing flown twice: the seven laws'
    margins of NDI and NDI-DO are the aero-moment section's extended sweeps, and a campaign's runs that another
    section flew come from the CampaignMemo. The largest tasks are submitted first (each sweep, then the
    single-process sections), then three threads of this process feed the pool as they go: the Monte Carlo,
    the tunnel test and the attribution; the trajectory steps and upsets; the seven laws (whose campaigns wait
    for the Monte Carlo's, whose runs they share). So the pool's queue is never empty until the end. On another
    executor than a local process pool the single-process sections run here first (their figures go to this
    machine's `out`). Each section's wall time is printed as it completes (where the minutes go)."""
    from ndido_sim.studies.executors import make_executor

    settings = Settings.make(quick)
    out.mkdir(parents=True, exist_ok=True)
    done: dict[str, Report] = {}
    campaigns: dict[str, dict] = {}
    memo = CampaignMemo()
    monte_carlo_done = threading.Event()
    start = time.perf_counter()

    def progress(name: str, seconds: float) -> None:
        print(f"{name}: {seconds:.1f} s (done at {time.perf_counter() - start:.0f} s)", file=sys.stderr)

    def in_process(name: str, work: Callable[[Report], None]) -> None:
        report, begun = Report(), time.perf_counter()
        work(report)
        done[name] = report
        progress(name, time.perf_counter() - begun)

    def on_done(task: Future) -> None:  # in the pool's thread, as each single-process section completes
        if not task.cancelled() and task.exception() is None:
            progress(tasks[task], task.result()[1])

    def monte_carlo(report: Report) -> None:
        try:
            campaigns.update(monte_carlo_section(report, settings, pool, memo))
        finally:
            monte_carlo_done.set()  # the seven laws' campaigns wait for these runs (or for the error)

    def campaigns_and_tunnel() -> None:
        in_process("Monte Carlo", monte_carlo)
        in_process("tunnel test", lambda r: tunnel_section(r, out, campaigns))
        in_process("attribution", lambda r: attribution_section(r, settings, pool, memo))

    def seven_laws() -> None:
        margins = {(plant, law): sweeps[plant, law, "extended"] for plant in PLANTS for law in ("ndi", "ndi-do")}
        shared = {"sweeps": margins, "memo": memo, "before_campaigns": monte_carlo_done.wait, "draw": _drawn}
        in_process("seven laws", lambda r: seven_laws_section(r, out, settings, pool, **shared))

    own = executor is None
    if own:
        warm_numba_cache()
    pool = executor or make_executor("local", None)
    try:
        sweeps = aero_moment_sweeps(settings, pool)
        # Only a local process pool: its workers write the figures into this machine's `out`, and each has a
        # matplotlib of its own (threads would share pyplot's state; a Dask worker may have another disk).
        if not isinstance(pool, ProcessPoolExecutor):
            for name, work in SERIAL_SECTIONS.items():
                in_process(name, lambda r, work=work: work(r, out, settings))
        tasks = {pool.submit(serial_section, name, out, settings): name for name in SERIAL_SECTIONS if name not in done}
        for task in tasks:
            task.add_done_callback(on_done)
        with ThreadPoolExecutor(max_workers=3, thread_name_prefix="reproduce") as threads:
            feeders = [
                threads.submit(campaigns_and_tunnel),
                threads.submit(
                    in_process, "trajectory steps and upsets", lambda r: trajectory_section(r, settings, pool)
                ),
                threads.submit(seven_laws),
            ]
            in_process("aero-moment sweeps", lambda r: aero_moment_section(r, settings, sweeps))
            for feeder in feeders:
                feeder.result()
        for task, name in tasks.items():
            done[name] = task.result()[0]
    finally:
        if own:
            pool.shutdown(cancel_futures=True)
    report = Report()
    for name in SECTION_ORDER:
        report.sections.extend(done[name].sections)
        report.figures.update(done[name].figures)
    monte_carlo_section_text = report.sections.pop(4)  # flown early for the tunnel section's rates, printed last
    report.sections.insert(len(report.sections) - 1, monte_carlo_section_text)  # the seven laws close the report
    (out / "README.md").write_text(header(settings) + "\n" + "\n".join(report.sections))
    return report


def configure(parser: argparse.ArgumentParser) -> None:
    """``ndido-sim reproduce``'s options and handler."""
    parser.description = (
        "Fly every study we can set beside the paper's, on the design and the truth plant, then the seven "
        "laws beyond it (Section 6's sentences judged) and issue 16's trajectory steps and upsets, and write "
        "OUT/README.md with its figures (8-15 minutes on 2 cores; --quick checks the pipeline)."
    )
    parser.add_argument("--out", default="docs/results", help="output folder (default docs/results)")
    parser.add_argument("--quick", action="store_true", help="coarse steps and few runs: checks the pipeline")
    parser.set_defaults(handler=_run)


def _run(args: argparse.Namespace) -> int:
    out = Path(args.out)
    if out.exists() and not out.is_dir():
        raise UsageError(f"--out '{out}' exists and is not a folder")
    reproduce(out, quick=args.quick)
    print(f"wrote {out / 'README.md'}", file=sys.stderr)
    return 0
