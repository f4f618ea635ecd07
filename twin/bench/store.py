"""`twin bench store [NAME]`: load time, resident memory, and the cost of one step's users."""

from __future__ import annotations

import time
from typing import Any

import numpy as np

from twin.bench.timing import per_call_s, rss_mb
from twin.scenario import Scenario


def run(scn: Scenario, *, quick: bool = False, seed: int = 0, **_: Any) -> dict[str, Any]:
    rss0 = rss_mb()
    t0 = time.perf_counter()
    fresh = Scenario(scn.config, scn.folder)
    tr, city = fresh.traffic, fresh.city
    load_s = time.perf_counter() - t0
    rss1 = rss_mb()
    rng = np.random.default_rng(seed)
    steps = rng.integers(0, tr.n_steps, size=64)
    times = tr.times[steps]
    i = iter(range(1 << 62))

    def one() -> None:
        s = tr.at(times[next(i) % len(times)])
        s.xy, s.velocity  # noqa: B018 - the arrays the caller uses

    at_s = per_call_s(one, repeats=5 if quick else 9)
    users = tr.users_at_step(int(steps[0]))
    hist_s = per_call_s(lambda: tr.velocity_history(users, int(steps[0]), scn.config.coverage.history), repeats=5)
    return {
        "scenario": scn.config.name, "load_s": load_s, "rss_mb": rss1, "rss_bundle_mb": rss1 - rss0,
        "users_per_step_mean": float(tr.present_count.mean()),
        "samples": tr.n_samples, "store_mb": tr.nbytes / 1e6, "at_us": at_s * 1e6,
        "velocity_history_us": hist_s * 1e6, "buildings": len(city.footprints),
        "target_at_us": 50.0, "target_rss_mb": 500.0,
    }
