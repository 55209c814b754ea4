"""Benchmark harness: figures as ratios of runs interleaved in one process.

These machines are noisy, so an absolute figure means little on its own. `compare` runs each
candidate in turn, round after round, and reports the median of each plus its ratio to the
first (the baseline), so slow-downs of the whole machine cancel out.
"""

from __future__ import annotations

import dataclasses
import json
import platform
import statistics
import sys
import time
from typing import Callable


@dataclasses.dataclass
class Timing:
    name: str
    seconds: list[float]
    work: float
    """units of work done by one call (ball-steps, samples, frames...)"""
    unit: str

    @property
    def median_s(self) -> float:
        return statistics.median(self.seconds)

    @property
    def rate(self) -> float:
        """units of work per second at the median time"""
        return self.work / self.median_s


def time_call(fn: Callable[[], object], rounds: int = 5, warmup: int = 1) -> list[float]:
    for _ in range(warmup):
        fn()
    out = []
    for _ in range(rounds):
        t0 = time.perf_counter()
        fn()
        out.append(time.perf_counter() - t0)
    return out


def compare(
    candidates: dict[str, tuple[Callable[[], object], float]], unit: str, rounds: int = 5, warmup: int = 1
) -> list[Timing]:
    """Time each `name -> (fn, work)` interleaved over `rounds`; the first entry is the baseline."""
    for fn, _ in candidates.values():
        for _ in range(warmup):
            fn()
    seconds: dict[str, list[float]] = {name: [] for name in candidates}
    for _ in range(rounds):
        for name, (fn, _) in candidates.items():
            t0 = time.perf_counter()
            fn()
            seconds[name].append(time.perf_counter() - t0)
    return [Timing(name, seconds[name], work, unit) for name, (_, work) in candidates.items()]


def report(title: str, timings: list[Timing], as_json: bool = False, extra: dict | None = None) -> dict:
    """Print timings with rates and ratios to the first; return the same as a dict."""
    base = timings[0].rate
    rows = [
        {
            "name": t.name,
            "median_s": t.median_s,
            f"{t.unit}_per_s": t.rate,
            "ratio_to_baseline": t.rate / base,
        }
        for t in timings
    ]
    result = {"benchmark": title, "machine": machine_description(), "results": rows, **(extra or {})}
    if as_json:
        print(json.dumps(result, indent=2))
    else:
        print(f"# {title}  ({result['machine']})")
        for t, row in zip(timings, rows):
            print(f"  {t.name:<40} {row[f'{t.unit}_per_s']:>14.4g} {t.unit}/s   x{row['ratio_to_baseline']:.3f}")
    return result


def machine_description() -> str:
    import os

    return f"{platform.machine()}, {os.cpu_count()} cpus, python {platform.python_version()}, {sys.platform}"
