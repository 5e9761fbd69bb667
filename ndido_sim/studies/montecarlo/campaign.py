"""Flying a campaign: the runs' draws made as their chunk is submitted to an executor, every finished run written
to the campaign file at once, Ctrl-C cancelling the pending runs and keeping the summary of those done."""

from __future__ import annotations

import sys
import threading
from collections.abc import Iterator, Sequence
from concurrent.futures import FIRST_COMPLETED, Executor, Future, wait
from pathlib import Path
from typing import Any

from tqdm import tqdm

from autopilot.law.parameters import LAW_NAMES
from autopilot.scenario import Scenario, load_scenario
from ndido_sim.plant_options import TRUTH_PLANT, PlantChoice
from ndido_sim.studies.montecarlo.campaign_file import campaign_header, open_campaign, write_line
from ndido_sim.studies.montecarlo.draws import (
    SEED_LIMIT,
    CampaignError,
    check_seed,
    draw_parameters,
    tunnel_intensity_range,
    turbulence_limit_m_s,
)
from ndido_sim.studies.montecarlo.lateral import LateralChoice, default_lateral
from ndido_sim.studies.montecarlo.runs import fly_chunk, fly_one
from ndido_sim.studies.montecarlo.summary import CampaignSummary

MAX_CHUNK = 20  # runs per task: ~0.7 s of flight, so per-task overhead (pickling, IPC, scheduler) is noise
MAX_IN_FLIGHT = 64  # chunks submitted ahead: bounds memory and makes an interrupt cancel quickly


class CampaignInterrupted(KeyboardInterrupt):
    """Ctrl-C during a campaign: pending runs were cancelled; ``summary`` holds the runs that finished."""

    def __init__(self, summary: CampaignSummary) -> None:
        super().__init__(f"interrupted after {len(summary.records)} of {summary.runs_requested} runs")
        self.summary = summary


class CampaignMemo:
    """The records of the runs flown so far, by campaign (scenario, law, seed, plant, lateral) and run index.

    Run ``i`` of a campaign draws from its own stream (draws.py), whatever the campaign's size, so its record is
    the same in any campaign of that key: a report that flies the first 200 runs of a 500-run campaign again
    (``ndido-sim reproduce``'s seven laws, its attribution) reads them here instead. A record's ``wall_time_s`` is
    that of the flight that made it; nothing a summary reports depends on it. Safe across threads (reproduce's
    feeder threads share one): reading a campaign's records while another thread adds to them would otherwise
    raise "dictionary changed size during iteration"."""

    def __init__(self) -> None:
        self._records: dict[tuple, dict[int, dict[str, Any]]] = {}
        self._lock = threading.Lock()

    def records(self, key: tuple, runs: int) -> dict[int, dict[str, Any]]:
        """The remembered records of runs 0..runs-1 of campaign `key`."""
        with self._lock:
            return {i: r for i, r in self._records.get(key, {}).items() if i < runs}

    def remember(self, key: tuple, record: dict[str, Any]) -> None:
        with self._lock:
            self._records.setdefault(key, {})[record["index"]] = record


def _batches(indices: Sequence[int], size: int) -> Iterator[Sequence[int]]:
    return (indices[k : k + size] for k in range(0, len(indices), size))


def default_chunk_size(runs: int) -> int:
    """About 50 tasks per campaign, at most MAX_CHUNK runs each (a short tail when the pool drains)."""
    return max(1, min(MAX_CHUNK, runs // 50))


def validate(scenario: str, law: str, runs: int, seed: int) -> Scenario:
    if law not in LAW_NAMES:
        raise CampaignError(f"unknown law '{law}'; choose one of: {', '.join(LAW_NAMES)}")
    if isinstance(runs, bool) or not isinstance(runs, int) or runs < 1:
        raise CampaignError(f"the number of runs must be a positive integer, got {runs!r}")
    if runs > SEED_LIMIT:
        raise CampaignError(f"at most 2^32 runs per campaign, got {runs}")
    check_seed("campaign seed", seed)
    return load_scenario(scenario)


def run_campaign(
    scenario: str,
    law: str,
    runs: int,
    seed: int,
    executor: Executor,
    out: Path | None = None,
    resume: bool = False,
    progress: bool = False,
    *,
    chunk_size: int | None = None,
    plant: PlantChoice = TRUTH_PLANT,
    lateral: LateralChoice | None = None,
    memo: CampaignMemo | None = None,
) -> CampaignSummary:
    """Fly runs 0..runs-1 of campaign ``seed`` on ``executor`` and summarise them.

    ``out``: the JSON-lines file (a header line, then one line per finished run, in
    completion order); None keeps the records in memory only. ``resume`` flies only
    the indices the file lacks, and refuses a file of another scenario, law or seed.
    ``plant``: the truth model (default) or the design model, as ``--plant``. ``lateral``: the
    lateral-directional tolerances drawn (None: default_lateral(plant), drawn on the truth plant only).
    ``memo``: runs of this campaign already flown (CampaignMemo) are taken from it, not flown again, and those
    flown here are added to it (the summary is the same either way; a campaign file gets them all).
    ``progress``: a tqdm bar on stderr (runs, failures, ETA). Ctrl-C cancels the
    pending runs and raises ``CampaignInterrupted`` with the summary of those done.
    A process pool of your own should start its workers with one BLAS thread each,
    as ``ndido_sim.studies.executors.make_executor`` does.
    """
    flown_scenario = validate(scenario, law, runs, seed)
    lateral = default_lateral(plant) if lateral is None else lateral
    bands, drawn = lateral.bands(), lateral.drawn()  # CampaignError for a bad bands file, before any run
    primary = flown_scenario.primary_metric
    turbulence_max = turbulence_limit_m_s(flown_scenario)
    tunnel_range = tunnel_intensity_range(flown_scenario)
    done: dict[int, dict[str, Any]] = {}
    f = None
    if out is not None:
        done, f = open_campaign(
            Path(out), campaign_header(scenario, flown_scenario, law, seed, runs, plant, lateral), resume
        )
    elif resume:
        raise CampaignError("resuming needs the campaign file (--out)")
    done = {i: r for i, r in done.items() if i < runs}  # a longer earlier campaign: summarise the first `runs`
    key = (scenario, law, seed, plant, lateral)
    if memo is not None:
        remembered = {i: r for i, r in memo.records(key, runs).items() if i not in done}
        for record in remembered.values() if f is not None else ():
            write_line(f, record)  # the file holds every run it summarises
        done.update(remembered)
    if chunk_size is not None and (isinstance(chunk_size, bool) or not isinstance(chunk_size, int) or chunk_size < 1):
        raise CampaignError(f"chunk_size must be a positive integer, got {chunk_size!r}")
    batches = _batches([i for i in range(runs) if i not in done], chunk_size or default_chunk_size(runs))

    def summary(interrupted: bool = False) -> CampaignSummary:
        records = [done[i] for i in sorted(done)]
        return CampaignSummary(scenario, law, seed, runs, primary, records, interrupted, plant, lateral)

    in_flight: set[Future] = set()
    bar = tqdm(total=runs, initial=len(done), unit="run", file=sys.stderr, disable=not progress, smoothing=0.1)
    failures = sum(1 for r in done.values() if r["diverged"])
    bar.set_postfix(failures=failures)
    try:
        while True:
            # Draws are made as their chunk is submitted: a huge campaign starts at once and holds little.
            while len(in_flight) < MAX_IN_FLIGHT and (batch := next(batches, None)) is not None:
                draws = [draw_parameters(seed, i, turbulence_max, tunnel_range, drawn) for i in batch]
                in_flight.add(executor.submit(fly_chunk, scenario, law, draws, plant, bands))
            if not in_flight:
                break
            finished, in_flight = wait(in_flight, return_when=FIRST_COMPLETED)
            for future in finished:
                records = future.result()
                for record in records:
                    done[record["index"]] = record
                    if memo is not None:
                        memo.remember(key, record)
                    failures += record["diverged"]
                    if f is not None:
                        write_line(f, record)
                bar.update(len(records))
                bar.set_postfix(failures=failures)
    except KeyboardInterrupt:
        for future in in_flight:
            future.cancel()
        raise CampaignInterrupted(summary(interrupted=True)) from None
    except BaseException:
        for future in in_flight:
            future.cancel()
        raise
    finally:
        bar.close()
        if f is not None:
            f.close()
    return summary()


def replay(
    scenario: str,
    law: str,
    campaign_seed: int,
    index: int,
    plant: PlantChoice = TRUTH_PLANT,
    lateral: LateralChoice | None = None,
) -> dict[str, Any]:
    """Re-fly run ``index`` of campaign ``campaign_seed`` in this process: its record, metrics bit for bit
    (``plant`` and ``lateral`` as the campaign's)."""
    flown = validate(scenario, law, 1, campaign_seed)
    lateral = default_lateral(plant) if lateral is None else lateral
    index = check_seed("index", index)
    draw = draw_parameters(
        campaign_seed, index, turbulence_limit_m_s(flown), tunnel_intensity_range(flown), lateral.drawn()
    )
    return fly_one(scenario, law, draw, plant, lateral.bands())
