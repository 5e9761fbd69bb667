"""Realtime loop timing: period jitter, deadline overruns, compute time and sensor-to-actuator latency.

- jitter: how late each step started against its 10 ms deadline (the timer's lateness);
- overruns: steps that started a whole period or more late (a period was lost); those the GCS link caused
  (service._gcs_held_up: a GCS pass's own work reached past the deadline) are counted apart from the rest,
  the machine's stalls;
- compute: the step's own time, from taking the sensors to having sent the actuators;
- latency: from the HIL_SENSOR's arrival (its receipt by the autopilot, not the plant's send) to the
  HIL_ACTUATOR_CONTROLS answering it, only for steps that used a sensor sample not used before;
- reused: steps that had no new sample and flew the previous one again (a lost or late sample).
Each series is a histogram of BIN_S bins up to RANGE_S (and the exact maximum), not a list of samples:
its memory is fixed however long the service runs (a list would grow 1.4 MB per 10 minutes at 100 Hz),
and p50/p99 come out to BIN_S. The exit summary covers the whole run; the periodic report, the samples
since the previous report.
"""

from __future__ import annotations

import math

import numpy as np

# The realtime timer's phase follows the sensor samples: a step starts SAMPLE_OFFSET_S after the plant's
# sample arrived, as a flight computer syncs its loop to its IMU's data-ready, instead of anywhere in the
# 10 ms between two samples (a uniform 0-10 ms latency). The period stays the timer's own 10 ms; each
# step moves the phase by PHASE_GAIN of its error, at most PHASE_SLEW_S (0.5% of a period).
SAMPLE_OFFSET_S = 0.001  # room for the plant's own timer to be late without the step missing its sample
PHASE_GAIN = 0.05
PHASE_SLEW_S = 0.00005


def phase_correction(next_deadline: float, arrival: float, period: float) -> float:
    """The shift (s) to add to next_deadline to bring it towards arrival + SAMPLE_OFFSET_S, modulo the period."""
    if not math.isfinite(arrival):
        return 0.0
    error = (next_deadline - arrival - SAMPLE_OFFSET_S + period / 2) % period - period / 2
    return -max(-PHASE_SLEW_S, min(PHASE_SLEW_S, PHASE_GAIN * error))


BIN_S = 5e-6  # histogram resolution: 5 us, a hundredth of the 0.5 ms targets
RANGE_S = 0.05  # beyond 50 ms a sample counts in the overflow bin (its value still sets the maximum)
N_BINS = round(RANGE_S / BIN_S)


class _Histogram:
    def __init__(self) -> None:
        self.counts = np.zeros(N_BINS + 1, dtype=np.int64)  # the last bin: overflow
        self.n = 0
        self.max = -math.inf

    def add(self, value: float) -> None:
        index = min(max(int(value / BIN_S), 0), N_BINS) if math.isfinite(value) else N_BINS
        self.counts[index] += 1
        self.n += 1
        self.max = max(self.max, value)

    def stats_ms(self) -> tuple[float, float, float] | None:
        """(p50, p99, max) in ms: a percentile is the upper edge of the bin it falls in (the maximum when
        that is the overflow bin), so it is never understated by more than BIN_S."""
        if self.n == 0:
            return None
        cumulative = np.cumsum(self.counts)

        def percentile(q: float) -> float:
            index = int(np.searchsorted(cumulative, math.ceil(q * self.n)))
            return self.max if index >= N_BINS else min((index + 1) * BIN_S, self.max)

        return 1e3 * percentile(0.50), 1e3 * percentile(0.99), 1e3 * self.max


class Series:
    """One timing quantity: the whole run's histogram and the one since the last mark."""

    def __init__(self) -> None:
        self.total = _Histogram()
        self.recent = _Histogram()

    def add(self, value: float) -> None:
        self.total.add(value)
        self.recent.add(value)

    def stats_ms(self, since_mark: bool) -> tuple[float, float, float] | None:
        """(p50, p99, max) in ms, of everything or of the samples since the last mark."""
        return (self.recent if since_mark else self.total).stats_ms()

    def mark(self) -> None:
        self.recent = _Histogram()


class LoopTiming:
    def __init__(self) -> None:
        self.jitter = Series()
        self.compute = Series()
        self.latency = Series()
        self.overruns = 0
        self.gcs_overruns = 0
        self.steps = 0
        self.reused = 0
        self._overruns_mark = 0
        self._gcs_overruns_mark = 0
        self._steps_mark = 0
        self._reused_mark = 0

    def record(
        self, lateness_s: float, compute_s: float, latency_s: float | None, overrun: bool, by_gcs: bool = False
    ) -> None:
        self.steps += 1
        self.jitter.add(lateness_s)
        self.compute.add(compute_s)
        if latency_s is not None:
            self.latency.add(latency_s)
        else:
            self.reused += 1
        if overrun:
            self.overruns += 1
            self.gcs_overruns += by_gcs

    def lines(self, since_mark: bool) -> list[str]:
        """Short lines (each fits one STATUSTEXT) describing the timing."""
        steps = self.steps - (self._steps_mark if since_mark else 0)
        overruns = self.overruns - (self._overruns_mark if since_mark else 0)
        by_gcs = self.gcs_overruns - (self._gcs_overruns_mark if since_mark else 0)
        reused = self.reused - (self._reused_mark if since_mark else 0)
        out = [
            f"RT {steps} steps, {overruns} overruns ({by_gcs} by the GCS link)",
            f"RT {reused} steps on a reused sample",
        ]
        for label, series in (("jitter", self.jitter), ("compute", self.compute), ("latency", self.latency)):
            s = series.stats_ms(since_mark)
            if s is not None:
                out.append(f"RT {label} ms p50 {s[0]:.3f} p99 {s[1]:.3f} max {s[2]:.3f}")
        return out

    def mark(self) -> None:
        for s in (self.jitter, self.compute, self.latency):
            s.mark()
        self._overruns_mark = self.overruns
        self._gcs_overruns_mark = self.gcs_overruns
        self._steps_mark = self.steps
        self._reused_mark = self.reused
