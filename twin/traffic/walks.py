"""Pedestrian demand routed in-process: random walks on the sidewalk graph by Dijkstra.

``[demand] pedestrian_router = "twin"`` writes the same ``<person><walk edges=.../></person>``
routes as randomTrips.py + duarouter, drawn and routed here: duarouter's intermodal router
spends ~10 ms per pedestrian on a 25 x 25-block grid and grows with the network, so a crowd on a
large city spent most of its build there (docs/TRAFFIC.md). The draws follow randomTrips.py's
rules: origin and destination uniform over the edges pedestrians may use, at least
``min_trip_m`` apart from the origin's start junction to the destination's end junction (redrawn
up to 100 times, else dropped), one departure every ``pedestrian_period_s``. A walk starts at
the start of its first edge and ends at the end of its last (SUMO's defaults); in between it takes
the shortest sidewalk path, each street in the edge that points the way the person walks.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path
from xml.sax.saxutils import quoteattr

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import dijkstra

from twin.errors import TwinError

MAX_TRIES = 100  # randomTrips.py's --maxtries
CHUNK = 256  # Dijkstra sources per call: bounds the (sources x junctions) distance matrix


@dataclass(frozen=True)
class WalkGraph:
    """The edges pedestrians may use, as an undirected graph over junctions."""

    edges: list[str]  # edge ids, the draw order
    u: np.ndarray  # (E,) start junction index
    v: np.ndarray  # (E,) end junction index
    length: np.ndarray  # (E,) [m]
    xy: np.ndarray  # (J, 2) junction positions [m]

    @property
    def n_junctions(self) -> int:
        return len(self.xy)


def _walkable(lane: ET.Element) -> bool:
    allow, disallow = lane.get("allow"), lane.get("disallow")
    if allow is not None:
        return "pedestrian" in allow.split() or allow == "all"
    return disallow is None or "pedestrian" not in disallow.split()


def walk_graph(net: Path) -> WalkGraph:
    """The sidewalk graph of a SUMO .net.xml: every normal edge with a lane pedestrians may use."""
    junctions: dict[str, int] = {}
    xy: list[tuple[float, float]] = []
    edges, ends, lengths = [], [], []
    for _, el in ET.iterparse(net, events=("end",)):
        if el.tag == "edge":
            if el.get("function") is None:
                lanes = el.findall("lane")
                if any(_walkable(lane) for lane in lanes):
                    edges.append(el.get("id"))
                    ends.append((el.get("from"), el.get("to")))
                    lengths.append(float(lanes[0].get("length")))
            el.clear()
        elif el.tag == "junction":
            if el.get("type") != "internal":
                junctions[el.get("id")] = len(xy)
                xy.append((float(el.get("x")), float(el.get("y"))))
            el.clear()
    if not edges:
        raise TwinError(f"{net.name} has no edge that pedestrians may use; build the network with sidewalks")
    try:
        u = np.array([junctions[a] for a, _ in ends], dtype=np.int64)
        v = np.array([junctions[b] for _, b in ends], dtype=np.int64)
    except KeyError as e:
        raise TwinError(f"{net.name}: an edge ends at junction {e.args[0]!r}, which the file does not define; "
                        "rebuild the network") from None
    return WalkGraph(edges, u, v, np.asarray(lengths), np.asarray(xy, dtype=np.float64).reshape(-1, 2))


def draw_trips(g: WalkGraph, n: int, min_m: float,
               rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(kept, origin, destination): which of ``n`` trips found an edge pair ``min_m`` apart in
    MAX_TRIES draws, and their edge indices; the others are left out (randomTrips.py's rule)."""
    E = len(g.edges)
    o = rng.integers(0, E, size=(n, MAX_TRIES))
    d = rng.integers(0, E, size=(n, MAX_TRIES))
    gap = np.linalg.norm(g.xy[g.u[o]] - g.xy[g.v[d]], axis=-1)
    ok = (gap >= min_m) & (o != d)
    first = ok.argmax(axis=1)
    found = ok[np.arange(n), first]
    rows = np.flatnonzero(found)
    return rows, o[rows, first[rows]], d[rows, first[rows]]


def route(g: WalkGraph, origin: np.ndarray, dest: np.ndarray) -> list[list[int] | None]:
    """Each trip's walk as edge indices (origin first, destination last), or None where the
    sidewalk graph does not connect them."""
    J = g.n_junctions
    # per junction pair: the shortest edge pointing each way, and the shorter one as the weight
    pair_edge: dict[tuple[int, int], int] = {}
    shortest: dict[tuple[int, int], float] = {}
    for e in range(len(g.edges)):
        a, b, L = int(g.u[e]), int(g.v[e]), float(g.length[e])
        if (a, b) not in pair_edge or L < g.length[pair_edge[(a, b)]]:
            pair_edge[(a, b)] = e
        key = (min(a, b), max(a, b))
        shortest[key] = min(L, shortest.get(key, np.inf))
    rows = np.array([k[0] for k in shortest] + [k[1] for k in shortest], dtype=np.int64)
    cols = np.array([k[1] for k in shortest] + [k[0] for k in shortest], dtype=np.int64)
    vals = np.array(list(shortest.values()) * 2)
    sym = coo_matrix((vals, (rows, cols)), shape=(J, J)).tocsr()
    paths: list[list[int] | None] = [None] * len(origin)
    cost = np.full(len(origin), np.inf)
    # a walk leaves its first edge at either end (it starts at the edge's start, so the far end
    # costs the edge's length) and enters its last at either end (it ends at the edge's end)
    starts = np.stack([g.u[origin], g.v[origin]], axis=1)  # (n, 2)
    start_cost = np.stack([np.zeros(len(origin)), g.length[origin]], axis=1)
    ends = np.stack([g.u[dest], g.v[dest]], axis=1)
    end_cost = np.stack([g.length[dest], np.zeros(len(dest))], axis=1)
    sources = np.unique(starts)
    for c0 in range(0, len(sources), CHUNK):
        src = sources[c0:c0 + CHUNK]
        dist, pred = dijkstra(sym, directed=False, indices=src, return_predecessors=True)
        row_of = {int(s): i for i, s in enumerate(src)}
        for t in np.flatnonzero(np.isin(starts, src).any(axis=1)):
            best, pick = cost[t], None  # a start end routed from an earlier chunk competes
            for i in range(2):
                r = row_of.get(int(starts[t, i]))
                for j in range(2 if r is not None else 0):
                    c = start_cost[t, i] + dist[r, ends[t, j]] + end_cost[t, j]
                    if c < best:
                        best, pick = c, (r, i, j)
            if pick is None:
                continue
            r, i, j = pick
            nodes = [int(ends[t, j])]
            while nodes[-1] != starts[t, i]:
                nodes.append(int(pred[r, nodes[-1]]))
            path = [int(origin[t])]
            for a, b in zip(nodes[::-1][:-1], nodes[::-1][1:]):
                e = pair_edge.get((a, b), pair_edge.get((b, a)))
                if e != path[-1]:
                    path.append(e)
            if path[-1] != dest[t]:
                path.append(int(dest[t]))
            cost[t], paths[t] = best, path
    return paths


def write_walks(net: Path, out: Path, *, begin_s: float, end_s: float, period_s: float, min_m: float,
                seed: int, prefix: str = "p") -> int:
    """Write ``out`` (.rou.xml) with one walk every ``period_s`` in [begin_s, end_s); returns how
    many persons it holds."""
    g = walk_graph(net)
    departs = begin_s + period_s * np.arange(int(np.ceil((end_s - begin_s) / period_s - 1e-9)))
    rng = np.random.default_rng(seed)
    kept, o, d = draw_trips(g, len(departs), min_m, rng)
    departs = departs[kept]  # a trip left out leaves its departure empty, as in randomTrips.py
    walks = route(g, o, d)
    tmp = out.with_name(out.name + ".tmp")
    n = 0
    with open(tmp, "w") as f:
        f.write('<?xml version="1.0" encoding="UTF-8"?>\n<routes>\n')
        for i, (t, w) in enumerate(zip(departs, walks)):
            if w is None:
                continue
            edges = " ".join(g.edges[e] for e in w)
            f.write(f'    <person id={quoteattr(f"{prefix}{i}")} depart="{t:.2f}">\n'
                    f'        <walk edges={quoteattr(edges)}/>\n    </person>\n')
            n += 1
        f.write("</routes>\n")
    tmp.replace(out)
    return n
