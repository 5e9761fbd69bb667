"""The realtime loops' helpers: the phase lock of the autopilot's timer, the wait split, the GC schedule.

Pure arithmetic and the interpreter's collector: nothing here depends on how fast the machine is.
"""

from __future__ import annotations

import gc
import math
import time

from autopilot.vehicle.loop_timing import PHASE_SLEW_S, SAMPLE_OFFSET_S, phase_correction
from ndido_process.realtime import SPIN_S, GarbageSchedule, spin_until, wait_timeout

PERIOD = 0.01


def test_phase_lock_converges_to_the_sample_plus_offset_and_is_slew_limited() -> None:
    arrival = 100.0037  # samples at 3.7 ms into each of our periods
    deadline = 100.01
    shifts = []
    for k in range(400):
        shift = phase_correction(deadline, arrival + k * PERIOD, PERIOD)
        shifts.append(shift)
        deadline += PERIOD + shift
    assert max(abs(s) for s in shifts) <= PHASE_SLEW_S + 1e-12  # the period never moves more than 0.5%
    phase = (deadline - arrival - SAMPLE_OFFSET_S) % PERIOD
    assert min(phase, PERIOD - phase) < 1e-6  # locked: the step starts SAMPLE_OFFSET_S after the sample
    assert phase_correction(deadline, math.nan, PERIOD) == 0.0  # no sample yet: the timer runs free


def test_phase_error_wraps_to_the_nearer_side() -> None:
    # A deadline 1 ms before its target moves later, one 1 ms after moves earlier (not 9 ms the other way).
    target = 5.0 + SAMPLE_OFFSET_S
    assert phase_correction(target - 0.001, 5.0, PERIOD) > 0.0
    assert phase_correction(target + 0.001, 5.0, PERIOD) < 0.0
    assert abs(phase_correction(target + PERIOD, 5.0, PERIOD)) < 1e-12  # a whole period off is in phase


def test_wait_leaves_the_spin_margin_and_spin_returns_at_once_when_early() -> None:
    assert math.isclose(wait_timeout(10.0, 9.99, 1.0), 0.01 - SPIN_S)  # wakes SPIN_S early, to spin the rest
    assert wait_timeout(10.0, 5.0, 0.05) == 0.05
    assert wait_timeout(10.0, 10.5, 1.0) == 0.0
    far = time.monotonic() + 10.0
    assert spin_until(far) < far  # ten seconds away: no busy wait


def test_garbage_schedule_turns_automatic_collection_off_and_back_on() -> None:
    schedule = GarbageSchedule()
    try:
        schedule.freeze()
        assert not gc.isenabled() and gc.get_freeze_count() > 0
        junk = []
        for _ in range(5000):  # cycles only the collector can free
            a: list = []
            a.append(a)
            junk.append(a)
        del junk, a
        schedule.collect()
        assert schedule.young == 1 and gc.get_count()[0] < 5000
    finally:
        schedule.release()
        gc.unfreeze()
    assert gc.isenabled()


def test_timing_series_percentiles_match_numpy_to_a_bin_and_memory_is_fixed() -> None:
    import numpy as np

    from autopilot.vehicle.loop_timing import BIN_S, LoopTiming

    rng = np.random.default_rng(3)
    samples = np.concatenate([rng.exponential(0.0002, 20000), [0.08, 0.12]])  # two stalls beyond the range
    timing = LoopTiming()
    size_before = timing.jitter.total.counts.nbytes
    for i, value in enumerate(samples):
        timing.record(float(value), 0.0001, None, overrun=value > 0.01)
        if i == 9999:
            timing.mark()
    p50, p99, peak = timing.jitter.stats_ms(since_mark=False)
    exact50, exact99 = 1e3 * np.percentile(samples, [50, 99])
    assert exact50 <= p50 <= exact50 + 1e3 * BIN_S + 1e-9 and exact99 <= p99 <= exact99 + 1e3 * BIN_S + 1e-9
    assert peak == 1e3 * 0.12
    recent = timing.jitter.stats_ms(since_mark=True)
    assert recent is not None and recent[2] == 1e3 * 0.12  # the stalls came after the mark
    assert timing.jitter.total.n == samples.size and timing.jitter.recent.n == samples.size - 10000
    assert timing.jitter.total.counts.nbytes == size_before  # fixed memory, however long it runs
    assert timing.overruns == 2 and timing.latency.stats_ms(since_mark=False) is None
    assert timing.lines(since_mark=False)[0] == f"RT {samples.size} steps, 2 overruns (0 by the GCS link)"
