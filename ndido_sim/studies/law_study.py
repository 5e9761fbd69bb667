"""``ndido-sim reproduce``'s "Beyond the paper: seven laws": every law on one airframe under one set of conditions.

The paper's Section 6 argues, without flying them, that ADRC and SMC would do worse than NDI-DO. Here all
seven laws of CTRL_LAW (and smc's second variant) fly the Cobra, the Split-S, the rig and the tunnel pulses
on the design and the truth plant, the aero-moment margin sweep and a Monte Carlo campaign, with the gains
each law has in ``params.toml`` (the paper's Table 2 where it applies, the three free parameters of the new
laws from ``ndido-sim tune``'s one procedure, frozen). Then each qualitative sentence of Section 6 is set
against the figures, with "holds" or "does not hold" on each plant.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from concurrent.futures import Executor, Future
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

from autopilot.law.parameters import LAW_NAMES, SMC_SUPER_TWISTING, ParameterSet
from autopilot.scenario import load_scenario
from ndido_sim.plant_options import DESIGN_PLANT, TRUTH_PLANT, PlantChoice
from ndido_sim.run import RunResult, run_with_noise_twin

if TYPE_CHECKING:
    from ndido_sim.studies.montecarlo.campaign import CampaignMemo

STUDY_PLANTS = {"design": DESIGN_PLANT, "truth": TRUTH_PLANT}
STUDY_SCENARIOS = ("cobra", "split-s", "rig-aoa-pulse", "tunnel-aoa-pulse")
MARGIN_SCENARIO = "cobra"
MONTE_CARLO_SCENARIO = "cobra"


@dataclass(frozen=True)
class Variant:
    """One row of the study: a law with its params.toml gains, or with named overrides (smc's variant)."""

    label: str
    law: str
    overrides: dict[str, float] = field(default_factory=dict)

    @property
    def is_default(self) -> bool:
        return not self.overrides


VARIANTS = (
    *(Variant(law, law) for law in LAW_NAMES),
    Variant("smc super-twisting", "smc", {"SMC_VARIANT": float(SMC_SUPER_TWISTING)}),
)
SMC_LABELS = ("smc", "smc super-twisting")  # the rows of both smc variants
COLUMNS = (  # (heading, metric or derived key, digits)
    ("RMSE", "rmse", 2),
    ("peak rate (deg/s)", "peak_rate_deg_s", 1),
    ("max alpha (deg)", "max_alpha_deg", 1),
    ("settling RMSE (deg)", "settling_rmse_alpha_deg", 2),
    ("control activity (deg/s)", "control_activity_deg_s", 1),
    ("chattering index", "chattering_index", 5),
    ("saturation", "saturation", 3),
    ("noise sensitivity", "noise_sensitivity", 2),
)


def fly_variant(scenario_name: str, variant: Variant, plant: PlantChoice) -> tuple[RunResult, dict]:
    """The flight with the scenario's sensors, and its metrics with noise_sensitivity from its twin."""
    scenario = load_scenario(scenario_name)
    result, m = run_with_noise_twin(
        scenario, variant.law, parameters=ParameterSet(variant.overrides), **plant.options()
    )
    row = {
        "diverged": result.diverged,
        "divergence_reason": result.divergence_reason,
        "primary_metric": scenario.primary_metric,
        "rmse": m[scenario.primary_metric],
        "peak_rate_deg_s": max(m["peak_p_deg_s"], m["peak_q_deg_s"]),
        "saturation": max(v for k, v in m.items() if k.startswith("saturation_")),
        **{k: m[k] for k in ("max_alpha_deg", "settling_rmse_alpha_deg", "control_activity_deg_s")},
        **{k: m[k] for k in ("chattering_index", "noise_sensitivity")},
    }
    return result, row


def _finite(value: float) -> float | None:
    return value if isinstance(value, int | float) and math.isfinite(value) else None


def _cell(value, digits: int) -> str:
    return f"{value:.{digits}f}" if _finite(value) is not None else "-"


def margin_sweep(law: str, plant: PlantChoice, stop: float, step: float) -> dict:
    """The aero-moment sweep a law's margin is read from (ndido-sim reproduce's own extended sweep of a law is
    this very sweep: it hands that one to fly_study instead of flying it twice)."""
    from ndido_sim.studies.sweeps import aero_moment_sweep

    return aero_moment_sweep(MARGIN_SCENARIO, law, 0.0, stop, step, plant=plant)


def _margin(sweep: dict) -> dict:
    summary = sweep["summary"]
    return {k: summary[k] for k in ("tracking_margin", "tracking_margin_beyond_range", "divergence_onset")}


def _fly_row(scenario: str, variant: Variant, plant: PlantChoice, keep: bool) -> tuple[dict, RunResult | None]:
    """fly_variant as an executor task: the row, and the flight only where the caller keeps it (the Cobra
    figures'): a flight's logs are a megabyte to send back."""
    result, row = fly_variant(scenario, variant, plant)
    return row, result if keep else None


def _failure(summary: dict) -> str:
    lo, hi = summary["failure_rate_ci95"]
    return f"{100 * summary['failure_rate']:.1f}% ({100 * lo:.1f}-{100 * hi:.1f}%)"


@dataclass
class StudyFigures:
    """Everything the section reports, as --json gives it."""

    flights: dict[str, dict[str, dict[str, dict]]] = field(default_factory=dict)  # plant/scenario/label
    margins: dict[str, dict[str, dict]] = field(default_factory=dict)  # plant/law
    monte_carlo: dict[str, dict[str, dict]] = field(default_factory=dict)  # plant/law
    cobra: dict[str, dict[str, RunResult]] = field(default_factory=dict)  # plant/law, for the figure

    def to_json(self) -> dict:
        return {"flights": self.flights, "margins": self.margins, "monte_carlo": self.monte_carlo}


@dataclass(frozen=True)
class StudyPlan:
    """How much the study flies: the margin sweep's range and step, and the campaign's size and seed."""

    margin_stop: float
    margin_step: float
    monte_carlo_runs: int
    seed: int


def fly_study(
    plan: StudyPlan,
    executor: Executor,
    progress: Callable[[str], None] = lambda _: None,
    *,
    sweeps: Mapping[tuple[str, str], Future] | None = None,
    memo: CampaignMemo | None = None,
    before_campaigns: Callable[[], None] = lambda: None,
) -> StudyFigures:
    """Every flight and margin sweep as a task of `executor` (submitted at once, collected in order), then the
    campaigns. `sweeps`: {(plant name, law): a future of margin_sweep's document} already under way (reproduce's
    own extended sweeps); `memo` and `before_campaigns` (called before the first campaign): reproduce's campaigns
    shared with its Monte Carlo section (CampaignMemo). The figures are those of flying each in turn."""
    from ndido_sim.studies.montecarlo import run_campaign

    sweeps = dict(sweeps or {})
    flights: dict[tuple[str, str, str], Future] = {}
    for plant_name, plant in STUDY_PLANTS.items():
        for scenario in STUDY_SCENARIOS:
            for variant in VARIANTS:
                keep = scenario == "cobra" and variant.is_default
                flights[plant_name, scenario, variant.label] = executor.submit(_fly_row, scenario, variant, plant, keep)
        for law in LAW_NAMES:
            if (plant_name, law) not in sweeps:
                sweeps[plant_name, law] = executor.submit(margin_sweep, law, plant, plan.margin_stop, plan.margin_step)
    figures = StudyFigures()
    for plant_name in STUDY_PLANTS:
        progress(f"seven laws on the {plant_name} plant")
        figures.cobra[plant_name] = {}
        by_scenario = figures.flights.setdefault(plant_name, {})
        for scenario in STUDY_SCENARIOS:
            rows = by_scenario.setdefault(scenario, {})
            for variant in VARIANTS:
                rows[variant.label], result = flights[plant_name, scenario, variant.label].result()
                if result is not None:
                    figures.cobra[plant_name][variant.law] = result
        figures.margins[plant_name] = {law: _margin(sweeps[plant_name, law].result()) for law in LAW_NAMES}
    before_campaigns()
    for plant_name, plant in STUDY_PLANTS.items():
        figures.monte_carlo[plant_name] = {
            law: run_campaign(
                MONTE_CARLO_SCENARIO, law, plan.monte_carlo_runs, plan.seed, executor, plant=plant, memo=memo
            ).to_dict()
            for law in LAW_NAMES
        }
    return figures


def flight_table(rows: dict[str, dict]) -> str:
    lines = [
        "| law | " + " | ".join(heading for heading, _, _ in COLUMNS) + " |",
        "|---|" + "---|" * len(COLUMNS),
    ]
    for label, row in rows.items():
        status = f" (diverged: {row['divergence_reason']})" if row["diverged"] else ""
        cells = " | ".join(_cell(row[key], digits) for _, key, digits in COLUMNS)
        lines.append(f"| {label}{status} | {cells} |")
    return "\n".join(lines)


def robustness_table(figures: StudyFigures) -> str:
    lines = [
        "| law | " + " | ".join(f"margin, {p} | failure rate, {p} (95% CI)" for p in STUDY_PLANTS) + " |",
        "|---|" + "---|---|" * len(STUDY_PLANTS),
    ]
    for law in LAW_NAMES:
        cells = []
        for plant in STUDY_PLANTS:
            cells += [_pct_margin(figures, plant, law), _failure(figures.monte_carlo[plant][law])]
        lines.append(f"| {law} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


# --- Section 6's sentences against the figures -----------------------------------------------------------


@dataclass(frozen=True)
class Claim:
    quote: str
    test: str  # what we compare, in words
    check: Callable[[StudyFigures, str], tuple[bool | None, str]]  # (holds, its figures) on a plant; None: unknown


def _row(figures: StudyFigures, plant: str, scenario: str, label: str) -> dict:
    return figures.flights[plant][scenario][label]


def _exceeds(figures: StudyFigures, plant: str, key: str, high: str, low: str, scenarios: tuple[str, ...]):
    """(high's `key` above low's on every scenario where both have it, the figures); None if none has (a
    diverged flight has no noise sensitivity)."""
    pairs = [(_row(figures, plant, s, high)[key], _row(figures, plant, s, low)[key]) for s in scenarios]
    known = [a > b for a, b in pairs if _finite(a) is not None and _finite(b) is not None]
    holds = all(known) if known else None
    return holds, "; ".join(f"{s} {_cell(a, 4)} vs {_cell(b, 4)}" for s, (a, b) in zip(scenarios, pairs, strict=True))


def _margin_of(figures: StudyFigures, plant: str, law: str) -> float:
    value = figures.margins[plant][law]["tracking_margin"]
    return -math.inf if value is None else value


def _margin_above(figures: StudyFigures, plant: str, high: str, lows: tuple[str, ...]) -> bool | None:
    """high's margin above the largest of lows'; None (undecided) when they all reach past the swept range."""
    margins = figures.margins[plant]
    if all(margins[law]["tracking_margin_beyond_range"] for law in (high, *lows)):
        return None
    return _margin_of(figures, plant, high) > max(_margin_of(figures, plant, law) for law in lows)


def _pct_margin(figures: StudyFigures, plant: str, law: str) -> str:
    margin = figures.margins[plant][law]
    if margin["tracking_margin"] is None:
        return "none"
    return f"{100 * margin['tracking_margin']:.0f}%{'+' if margin['tracking_margin_beyond_range'] else ''}"


def _noise(figures: StudyFigures, plant: str):
    return _exceeds(figures, plant, "noise_sensitivity", "adrc", "ndi-do", STUDY_SCENARIOS)


def _structure(figures: StudyFigures, plant: str):
    text = f"margin ndi-do {_pct_margin(figures, plant, 'ndi-do')} vs adrc {_pct_margin(figures, plant, 'adrc')}"
    return _margin_above(figures, plant, "ndi-do", ("adrc",)), text


def _smc_robust(figures: StudyFigures, plant: str):
    text = f"margin smc {_pct_margin(figures, plant, 'smc')} vs ndi {_pct_margin(figures, plant, 'ndi')}"
    return _margin_above(figures, plant, "smc", ("ndi",)), text + " (smc is ndi plus the switching term)"


def _smc_chatters(figures: StudyFigures, plant: str):
    results = [_exceeds(figures, plant, "chattering_index", v, "ndi-do", STUDY_SCENARIOS) for v in SMC_LABELS]
    verdicts = [h for h, _ in results]
    holds = False if False in verdicts else (None if None in verdicts else True)
    # <br>, not "|", between the variants: a bar would split the Markdown table's cell.
    return holds, "<br>".join(f"{v}: {t}" for v, (_, t) in zip(SMC_LABELS, results, strict=True))


def _ndi_do_continuous(figures: StudyFigures, plant: str):
    def chattering(scenario: str, label: str) -> float:
        return _row(figures, plant, scenario, label)["chattering_index"]

    holds = all(
        chattering(s, "ndi-do") <= chattering(s, "ndi")
        and all(chattering(s, "ndi-do") < chattering(s, v) for v in SMC_LABELS)
        for s in STUDY_SCENARIOS
    )
    text = "; ".join(
        f"{s} ndi-do {_cell(chattering(s, 'ndi-do'), 5)}, ndi {_cell(chattering(s, 'ndi'), 5)}" for s in STUDY_SCENARIOS
    )
    return holds, text


def _model_dependence(figures: StudyFigures, plant: str):
    incremental = ("indi-sync", "ibks")
    above = [_margin_above(figures, plant, law, ("ndi-do",)) for law in incremental]
    holds = None if all(a is None for a in above) else any(above)
    text = ", ".join(f"{law} {_pct_margin(figures, plant, law)}" for law in incremental)
    return holds, f"margin ndi-do {_pct_margin(figures, plant, 'ndi-do')} vs {text}"


CLAIMS = (
    Claim(
        "ADRC ... is generally more conservative in bandwidth, since the ESO must be tuned cautiously to avoid "
        "amplifying sensor noise",
        "adrc's noise sensitivity above ndi-do's, on every scenario where both flights complete",
        _noise,
    ),
    Claim(
        "its disturbance estimate carries no structural information about the underlying aerodynamic "
        "nonlinearity. The NDO used here instead leverages the analytically inverted aerodynamic model ..., "
        "consistent with the large tolerable aerodynamic-perturbation margin",
        "ndi-do's aero-moment margin (Cobra) above adrc's",
        _structure,
    ),
    Claim(
        "SMC achieves robustness through a discontinuous switching term ..., providing strong theoretical "
        "robustness guarantees",
        "smc's aero-moment margin above ndi's, the same law without the switching term",
        _smc_robust,
    ),
    Claim(
        "but at the cost of control-signal chattering",
        "both smc variants' chattering index above ndi-do's, on all four scenarios",
        _smc_chatters,
    ),
    Claim(
        "NDI-DO instead produces continuous control commands by construction, avoiding this chattering trade-off",
        "ndi-do's chattering index below both smc variants' and no higher than ndi's, on all four scenarios",
        _ndi_do_continuous,
    ),
    Claim(
        "at the cost of retaining some dependence on the accuracy of the baseline aerodynamic model",
        "an incremental law (measured, not modelled, acceleration) keeps a larger margin than ndi-do",
        _model_dependence,
    ),
)


VERDICTS = {True: "**holds**", False: "**does not hold**", None: "**undecided**"}


def claims_table(figures: StudyFigures) -> tuple[str, dict]:
    lines = ["| Section 6 | tested as | design plant | truth plant |", "|---|---|---|---|"]
    verdicts = {}
    for claim in CLAIMS:
        cells, verdicts[claim.quote] = [], {}
        for plant in STUDY_PLANTS:
            holds, evidence = claim.check(figures, plant)
            verdicts[claim.quote][plant] = {"holds": holds, "figures": evidence}
            cells.append(f"{VERDICTS[holds]}: {evidence}")
        lines.append(f'| "{claim.quote}" | {claim.test} | ' + " | ".join(cells) + " |")
    return "\n".join(lines), verdicts


# --- the section ------------------------------------------------------------------------------------------


def _tuning_lines() -> tuple[str, list[dict]]:
    from ndido_sim.studies.law_tuning import CHATTER_RATIO_BOUND, GRIDS, tune

    documents = [tune(law) for law in GRIDS]
    lines = [
        "| law | parameter | grid | pick | chattering bound | frozen in params.toml |",
        "|---|---|---|---|---|---|",
    ]
    for d in documents:
        grid = ", ".join(f"{p['value']:g}" for p in d["points"])
        lines.append(
            f"| {d['law']} | {d['parameter']} ({d['source']}) | {grid} | {d['pick']:g} | "
            f"{d['chattering_bound']:.2e} | {'yes' if d['frozen'] else 'NO: ' + str(d['params_toml_default'])} |"
        )
    text = "\n".join(lines)
    return f"{text}\n\nThe bound is {CHATTER_RATIO_BOUND:g} x ndi-do's chattering index on the same flight.", documents


def _cobra_figure(results: dict[str, RunResult], out: Path, plant: str) -> str:
    from ndido_sim.plots import plot_runs

    filename = f"laws-cobra-{plant}.png"
    title = f"Cobra: the seven laws, {plant} plant"
    plot_runs(list(results.values()), out / filename, title=title)
    return f"![{title}]({filename})"


def write_section(
    out: Path,
    plan: StudyPlan,
    executor: Executor,
    progress: Callable[[str], None] = lambda _: None,
    draw: Callable[[Callable[[], str]], str] = lambda plot: plot(),
    **shared,
) -> tuple[str, str, dict]:
    """Fly the study and return (title, Markdown body, figures for --json); the Cobra figures go to `out`.
    `draw` runs each plot (reproduce serialises its threads' pyplot with it); `shared`: fly_study's keywords."""
    tuning, tuning_documents = _tuning_lines()
    figures = fly_study(plan, executor, progress, **shared)
    claims, verdicts = claims_table(figures)
    tables = []
    for plant in STUDY_PLANTS:
        for scenario in STUDY_SCENARIOS:
            metric = next(iter(figures.flights[plant][scenario].values()))["primary_metric"]
            tables.append(
                f"**{scenario}, {plant} plant** (RMSE: {metric})\n\n{flight_table(figures.flights[plant][scenario])}"
            )
    pictures = "\n\n".join(
        draw(lambda plant=plant: _cobra_figure(figures.cobra[plant], out, plant)) for plant in STUDY_PLANTS
    )
    body = f"""
Section 6 reasons about ADRC and SMC without flying them, and names INDI and IBKS as relatives. Here every law
of `CTRL_LAW` flies the same airframe, scenarios, plants, sensors and seeds (`docs/control-laws.md` gives each
law's equations and sources): `ndi`, `ndi-do` and `indi` as the paper states them (Table 2; `indi` with its
simplified tau = 0.5 s filter), `adrc` (linear ADRC on the rate loop), `smc` (sliding-mode rate control,
boundary-layer variant by default, and the super-twisting variant as an extra row), `ibks` (incremental
backstepping) and `indi-sync` (INDI with the gyro and the actuator estimate through one second-order filter).

**Tuning.** Each new law has one free parameter no source fixes for this airframe. One procedure for all
(`ndido-sim tune`, fixed before any of them flew anything else): on the design plant's nominal Cobra with
realistic sensors (seed 0), the lowest pitch-rate RMSE among the grid values that do not diverge and whose
chattering index stays within the bound; the pick is frozen in `params.toml` for every other scenario and
plant. `ibks` flies `indi-sync`'s filter and NDI's gains; smc's super-twisting variant takes its gains from
the same stated disturbance bound, so neither has a parameter of its own to tune.

{tuning}

**Metrics** (`tracking_metrics`): RMSE of the primary channel; peak rate = the larger of peak p and q; settling
RMSE = alpha about its final value over 9-15 s (Table 3's window); control activity = RMS of the
surface-command rate vector; chattering index = the share of the surface commands' power above 5 Hz;
saturation = the largest fraction of time any surface spends at a limit; noise sensitivity = the primary RMSE
with realistic sensors over that with perfect ones, same seed. The margin is the aero-moment sweep's tracking
margin on the Cobra (`ndido-sim sweep aero-moment`, coarse step {plan.margin_step:g} up to
{plan.margin_stop:g}, boundaries bisected; "+" where the law still tracks at the end of the range); the failure
rate is a {plan.monte_carlo_runs}-run Monte Carlo of the Cobra (`ndido-sim montecarlo`, seed {plan.seed}).

{pictures}

{chr(10).join(chr(10) + t + chr(10) for t in tables)}

**Robustness** (Cobra)

{robustness_table(figures)}

**Section 6's sentences against these figures**

{claims}

A "does not hold" is a finding about these laws on this airframe and database with these gains and this
tuning procedure, not about ADRC or SMC in general; the figures behind each verdict are in the row.
"Undecided" means the figures cannot say: every margin compared reaches past the swept range, or every
flight the sentence needs diverged (a diverged flight has no noise sensitivity: "-"; a comparison skips
the scenarios where either flight diverged). The margin is relative to each law's own nominal flight
(within 25% of its RMSE), so a law that tracks poorly to begin with (`indi`, whose Cobra limit-cycles)
can show a large one.
"""
    document = {**figures.to_json(), "tuning": tuning_documents, "claims": verdicts}
    return "Beyond the paper: seven laws", body, document
