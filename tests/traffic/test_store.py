"""The per-user segment store against the dense layout it replaced, bit for bit, on one SUMO run."""

from __future__ import annotations

import numpy as np
import pytest

from tests.traffic.dense_reference import DenseStore, assign_classes_dense, dense_from_rows
from twin.errors import TwinError
from twin.traffic.simulate import record_samples, store_from_samples
from twin.traffic.store import TrajectoryStore


def _bits(a: np.ndarray) -> bytes:
    a = np.ascontiguousarray(a)
    return a.dtype.str.encode() + str(a.shape).encode() + a.tobytes()


@pytest.fixture(scope="module")
def both(tiny_scenario) -> tuple[TrajectoryStore, DenseStore, np.ndarray, np.ndarray]:
    """The store built from one recording, the dense reference built from the same rows, and their shortfalls."""
    cfg, folder = tiny_scenario.config, tiny_scenario.folder
    routes = [folder / "pedestrians.rou.xml", folder / "vehicles.rou.xml"]
    times, keys, rows = record_samples(folder / "net.net.xml", routes, cfg.demand, cfg.seed)
    store, shortfall = store_from_samples(times, keys, rows, cfg.users, cfg.demand.step_s, cfg.seed)
    T, U = len(times), len(keys)
    xy, vel, heading = dense_from_rows(T, U, rows)
    kind = np.array([kd for kd, _ in keys], dtype=np.int8)
    cls, short_dense = assign_classes_dense(~np.isnan(xy[..., 0]), kind, cfg.users, cfg.demand.step_s,
                                            np.random.default_rng(cfg.seed))
    dense = DenseStore(np.asarray(times) - times[0], np.array([o for _, o in keys], dtype=str), kind, cls,
                       xy, vel, heading)
    return store, dense, shortfall, short_dense


def test_same_recording_as_the_bundle(both, tiny_scenario) -> None:
    store, *_ = both
    assert store == tiny_scenario.traffic


def test_classes_and_spans_match_the_dense_layout(both) -> None:
    store, dense, shortfall, short_dense = both
    assert _bits(store.user_class) == _bits(dense.user_class) and _bits(shortfall) == _bits(short_dense)
    assert np.array_equal(store.first_step, dense.first_step) and np.array_equal(store.last_step, dense.last_step)
    assert _bits(store.present_by_class()) == _bits(dense.present_by_class().astype(np.int64))
    assert np.array_equal(store.present_count, dense.present.sum(1))


@pytest.mark.parametrize("which", ["disk", "memory"])
def test_snapshots_and_histories_bit_for_bit(both, tiny_scenario, which: str) -> None:
    store, dense, *_ = both
    tr = tiny_scenario.traffic if which == "disk" else store
    rng = np.random.default_rng(0)
    for k in range(tr.n_steps):
        s = tr.snapshot(k)
        want = dense.snapshot(k)
        got = (s.index, s.ids, s.xy, s.velocity, s.kind, s.user_class)
        assert all(_bits(g) == _bits(w) for g, w in zip(got, want)), k
        anyone = rng.choice(tr.n_users, size=7)  # present or not, repeated
        for users in (s.index, anyone):
            for H in (1, 6, 12):
                (h1, c1), (h2, c2) = tr.velocity_history(users, k, H), dense.velocity_history(users, k, H)
                assert _bits(h1) == _bits(h2) and _bits(c1) == _bits(c2), (k, H)


def test_dense_views_index_like_the_arrays(both) -> None:
    store, dense, *_ = both
    T, U = dense.present.shape
    rng = np.random.default_rng(1)
    steps, users = rng.integers(0, T, (5, 9)), rng.integers(0, U, (5, 9))
    col = users[:, :1]
    for view, arr in ((store.xy, dense.xy), (store.velocity, dense.velocity), (store.heading, dense.heading),
                      (store.present, dense.present)):
        assert view.shape == arr.shape and len(view) == T
        assert _bits(np.asarray(view)) == _bits(arr)
        for key in [(3, users[0]), (slice(2, 9), users[1]), (steps, users), (steps[:, :1] + np.arange(3), col),
                    7, (-1, slice(None)), (slice(None), 4), (slice(None), users[0]), (steps[0], slice(1, 5))]:
            assert _bits(view[key]) == _bits(arr[key]), key
    assert _bits(store.xy[store.present]) == _bits(dense.xy[dense.present])
    assert _bits(store.xy[3, users[0], 1]) == _bits(dense.xy[3, users[0], 1])
    with pytest.raises(IndexError):
        store.xy[T, 0]


def test_memory_grows_with_the_samples_present(both, tiny_scenario) -> None:
    store, dense, *_ = both
    T, U = dense.present.shape
    assert store.n_samples == int(dense.present.sum())
    per_sample = (store.nbytes - 8 * (T + 1) - U * (store.ids.itemsize + 26)) / store.n_samples
    assert per_sample <= 40  # 20 B of values and 16 B of index per sample, gaps aside
    tr = tiny_scenario.traffic
    assert isinstance(tr._xy.base, np.memmap) and not tr._xy.flags.writeable  # mapped, read-only


def test_an_old_dense_file_asks_for_a_rebuild(both, tmp_path) -> None:
    _, dense, *_ = both
    old = tmp_path / "traffic.npz"
    np.savez_compressed(old, times=dense.times, ids=dense.ids, kind=dense.kind, user_class=dense.user_class,
                        xy=dense.xy, velocity=dense.velocity, heading=dense.heading)
    with pytest.raises(TwinError, match=r"older dense layout; rebuild with 'twin build tinytest --force'"):
        TrajectoryStore.load(old, hint="tinytest")


def test_from_dense_roundtrip(both, tmp_path) -> None:
    store, dense, *_ = both
    again = TrajectoryStore.from_dense(dense.times, dense.ids, dense.kind, dense.user_class, dense.xy,
                                       dense.velocity, dense.heading)
    assert again == store
    p = tmp_path / "t.npz"
    again.save(p)
    assert TrajectoryStore.load(p) == store and not list(tmp_path.glob("*.tmp*"))
