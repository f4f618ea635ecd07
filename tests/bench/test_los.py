"""twin bench los: the benchmark runs and its raw embreex floor agrees with the engine."""

from __future__ import annotations

import numpy as np

from twin.bench.los import make_segments, occluded_raw, prepare_rays, run, synthetic_scenario
from twin.radio.embree import EmbreeLos


def test_bench_smoke():
    res = run(synthetic_scenario(blocks=4, size_m=400.0, users=300, steps=2), json=False, rays=40_000)
    for key in ("rays", "engine_mrays_s", "embree_raw_mrays_s", "ratio_vs_raw", "threads", "agreement"):
        assert key in res
    assert res["rays"] >= 40_000 and res["agreement"] >= 0.999 and res["agreement_raw"] == 1.0
    assert 0.0 < res["culled_share"] < 1.0
    assert "Mrays/s" in res["report"]


def test_raw_floor_traces_the_engines_segments():
    scn = synthetic_scenario(blocks=4, size_m=400.0, users=300, steps=2)
    points, uavs, _ = make_segments(scn, 5000)
    eng = EmbreeLos(scn.city.mesh, threads=1)
    o, d, t = prepare_rays(eng, points, uavs)
    assert o.dtype == d.dtype == t.dtype == np.float32 and o.shape == d.shape == (len(points), 3)
    assert np.array_equal(~occluded_raw(eng, o, d, t), eng.visible_segments(points, uavs))
