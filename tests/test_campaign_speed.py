"""Issue 25's campaign speed: what reproduce shares between its sections, and its flights on a pool, give the very
results of the serial path (each flight flown in turn, here, every campaign from scratch)."""

from __future__ import annotations

from concurrent.futures import Executor, ThreadPoolExecutor

import pytest

from ndido_sim.studies import montecarlo as mc
from ndido_sim.studies import trajectory_campaign
from ndido_sim.studies.montecarlo.campaign import CampaignMemo

SCENARIO, LAW, SEED = "cobra", "ndi-do", 11


class CountingExecutor(Executor):
    """Passes work on to a real executor and counts the Monte Carlo runs it was asked to fly."""

    def __init__(self, inner: Executor) -> None:
        self.inner, self.runs = inner, 0

    def submit(self, fn, /, *args, **kwargs):
        self.runs += len(args[2])  # fly_chunk(scenario, law, draws, ...)
        return self.inner.submit(fn, *args, **kwargs)


@pytest.fixture(scope="module")
def serial():
    """One thread: every task flown in turn in this process (numba's flight holds the GIL), the serial path."""
    with ThreadPoolExecutor(max_workers=1) as executor:
        yield executor


def without_wall_time(records: list[dict]) -> list[dict]:
    return [{k: v for k, v in r.items() if k != "wall_time_s"} for r in records]


def test_a_campaign_read_from_the_memo_is_the_campaign_flown_from_scratch(serial, tmp_path):
    fresh = mc.run_campaign(SCENARIO, LAW, 3, SEED, serial)
    memo, counting = CampaignMemo(), CountingExecutor(serial)
    longer = mc.run_campaign(SCENARIO, LAW, 5, SEED, counting, memo=memo)
    assert counting.runs == 5
    path = tmp_path / mc.CAMPAIGN_FILE
    shared = mc.run_campaign(SCENARIO, LAW, 3, SEED, counting, path, memo=memo)
    assert counting.runs == 5  # its three runs were the longer campaign's first three: none flown again
    assert shared.to_dict() == fresh.to_dict()
    assert without_wall_time(shared.records) == without_wall_time(longer.records[:3])
    assert sorted(r["index"] for r in mc.read_campaign(path)[1]) == [0, 1, 2]  # the file holds every run
    other = mc.run_campaign(SCENARIO, "ndi", 2, SEED, counting, memo=memo)  # another law: another campaign
    assert counting.runs == 7 and other.law == "ndi"


def test_flights_on_a_process_pool_are_the_serial_flights():
    runs = trajectory_campaign.FLIGHTS_PER_TASK + 1  # two tasks: the second a short one
    serial = trajectory_campaign.upsets(laws=("ndi-do",), runs=runs, seed=5, progress=False)
    with mc.make_executor("local", 2) as pool:
        pooled = trajectory_campaign.upsets(laws=("ndi-do",), runs=runs, seed=5, progress=False, executor=pool)
    assert pooled["points"] == serial["points"]  # the same flights, in the same order
    assert pooled["laws"] == serial["laws"]
