"""Realtime loop timing: period jitter, deadline overruns, compute time and sensor-to-actuator latency.

- jitter: how late each step started against its 10 ms deadline (the timer's lateness);
- overruns: steps that started a whole period or more late (a period was lost);
- compute: the step's own time, from taking the sensors to having sent the actuators;
- latency: from the HIL_SENSOR's arrival (its receipt by the autopilot, not the plant's send) to the
  HIL_ACTUATOR_CONTROLS answering it, only for steps that used a sensor sample not used before;
- reused: steps that had no new sample and flew the previous one again (a lost or late sample).
Every sample is kept (24 bytes per period, about 9 MB an hour) for the exit summary; the periodic
report covers the samples since the previous report.
"""

from __future__ import annotations

import math
from array import array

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


class Series:
    def __init__(self) -> None:
        self.values = array("d")
        self._mark = 0

    def add(self, value: float) -> None:
        self.values.append(value)

    def stats_ms(self, since_mark: bool) -> tuple[float, float, float] | None:
        """(p50, p99, max) in ms, of everything or of the samples since the last mark."""
        data = np.frombuffer(self.values, dtype=np.float64)[self._mark if since_mark else 0 :]
        if data.size == 0:
            return None
        p50, p99 = np.percentile(data, [50.0, 99.0])
        return 1e3 * float(p50), 1e3 * float(p99), 1e3 * float(data.max())

    def mark(self) -> None:
        self._mark = len(self.values)


class LoopTiming:
    def __init__(self) -> None:
        self.jitter = Series()
        self.compute = Series()
        self.latency = Series()
        self.overruns = 0
        self.steps = 0
        self.reused = 0
        self._overruns_mark = 0
        self._steps_mark = 0
        self._reused_mark = 0

    def record(self, lateness_s: float, compute_s: float, latency_s: float | None, overrun: bool) -> None:
        self.steps += 1
        self.jitter.add(lateness_s)
        self.compute.add(compute_s)
        if latency_s is not None:
            self.latency.add(latency_s)
        else:
            self.reused += 1
        if overrun:
            self.overruns += 1

    def lines(self, since_mark: bool) -> list[str]:
        """Short lines (each fits one STATUSTEXT) describing the timing."""
        steps = self.steps - (self._steps_mark if since_mark else 0)
        overruns = self.overruns - (self._overruns_mark if since_mark else 0)
        reused = self.reused - (self._reused_mark if since_mark else 0)
        out = [f"RT {steps} steps, {overruns} overruns", f"RT {reused} steps on a reused sample"]
        for label, series in (("jitter", self.jitter), ("compute", self.compute), ("latency", self.latency)):
            s = series.stats_ms(since_mark)
            if s is not None:
                out.append(f"RT {label} ms p50 {s[0]:.3f} p99 {s[1]:.3f} max {s[2]:.3f}")
        return out

    def mark(self) -> None:
        for s in (self.jitter, self.compute, self.latency):
            s.mark()
        self._overruns_mark = self.overruns
        self._steps_mark = self.steps
        self._reused_mark = self.reused
