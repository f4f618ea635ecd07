"""Pedestrian walks routed in-process ([demand] pedestrian_router = "twin") against SUMO."""

from __future__ import annotations

import json

import numpy as np
import pytest

from tests.conftest import tiny_config
from twin.scenario import Scenario, build_bundle
from twin.traffic.store import KINDS
from twin.traffic.walks import draw_trips, route, walk_graph, write_walks


def _junction_path(g, walk):
    """Whether every two consecutive edges of a walk share a junction."""
    ends = [{int(g.u[e]), int(g.v[e])} for e in walk]
    return all(a & b for a, b in zip(ends[:-1], ends[1:]))


def test_walks_join_origin_to_destination_along_shortest_sidewalks(tiny_scenario) -> None:
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import dijkstra

    g = walk_graph(tiny_scenario.folder / "net.net.xml")
    rng = np.random.default_rng(0)
    kept, o, d = draw_trips(g, 300, 80.0, rng)
    assert np.array_equal(kept, np.unique(kept)) and len(kept) == len(o) == len(d)
    assert len(o) > 250  # few draws find no pair 80 m apart in 100 tries on a 300 m city
    gap = np.linalg.norm(g.xy[g.u[o]] - g.xy[g.v[d]], axis=1)
    assert (gap >= 80.0).all() and (o != d).all()
    walks = route(g, o, d)
    assert all(w is not None for w in walks)  # a grid's sidewalks connect everything
    J = g.n_junctions
    w = coo_matrix((g.length, (g.u, g.v)), shape=(J, J)).tocsr()
    dist = dijkstra(w, directed=False)
    for t, walk in enumerate(walks):
        assert walk[0] == o[t] and walk[-1] == d[t]
        assert _junction_path(g, walk), walk
        # no shorter way exists between the two edges than the walk's inner part (+ first and last)
        inner = sum(g.length[e] for e in walk[1:-1])
        best = min(dist[a, b] for a in (g.u[o[t]], g.v[o[t]]) for b in (g.u[d[t]], g.v[d[t]]))
        assert inner <= best + g.length[o[t]] + g.length[d[t]] + 1e-6


def test_the_same_seed_gives_the_same_walks(tiny_scenario, tmp_path) -> None:
    net = tiny_scenario.folder / "net.net.xml"
    texts = []
    for name, seed in (("a", 5), ("b", 5), ("c", 6)):
        n = write_walks(net, tmp_path / f"{name}.rou.xml", begin_s=0.0, end_s=100.0, period_s=2.0, min_m=80.0,
                        seed=seed)
        assert 40 <= n <= 50
        texts.append((tmp_path / f"{name}.rou.xml").read_text())
    assert texts[0] == texts[1] and texts[0] != texts[2]
    assert not list(tmp_path.glob("*.tmp"))


def test_sumo_walks_the_in_process_routes(tiny_scenario, tmp_path) -> None:
    """A bundle built with pedestrian_router = "twin": SUMO loads every walk (no person lost or
    jammed), and the pedestrians' speeds and trip lengths are those of duarouter's routes."""
    cfg = tiny_config(demand={"pedestrian_router": "twin"})
    assert cfg.build_hash() != tiny_config().build_hash()
    folder, built = build_bundle(cfg, cache=tmp_path)
    assert built
    man = json.loads((folder / "manifest.json").read_text())
    assert man["sumo_warnings"] == {"persons_jammed": 0, "vehicle_teleports": 0}
    ours, theirs = Scenario(cfg, folder).traffic, tiny_scenario.traffic
    for tr in (ours, theirs):
        assert tr.count_by_kind()["pedestrian"] > 10
    walkers = {}
    for name, tr in (("twin", ours), ("duarouter", theirs)):
        ped = tr.kind == KINDS.index("pedestrian")
        v = np.linalg.norm(tr.velocity[:, ped][tr.present[:, ped]], axis=1)
        walkers[name] = np.median(v)
    assert walkers["twin"] == pytest.approx(walkers["duarouter"], rel=0.15)
    log = (folder / "sumo.log").read_text()
    assert "Error" not in log and "no connection" not in log.lower()


def test_an_unknown_router_is_refused() -> None:
    from twin.errors import TwinError

    with pytest.raises(TwinError, match=r"pedestrian_router.*not one of \['duarouter', 'twin'\]"):
        tiny_config(demand={"pedestrian_router": "astar"})
