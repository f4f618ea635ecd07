"""The compiled world loops give exactly the answers of the numpy forms they replaced."""

import numpy as np

from twin.planning.kernels import TILE, legs_clear, path_roof, roof_heights, tile_max


def _roof_numpy(h, x0, y0, res, xy):
    nx, ny = h.shape
    i = np.clip(((xy[:, 0] - x0) // res).astype(np.int64), 0, nx - 1)
    j = np.clip(((xy[:, 1] - y0) // res).astype(np.int64), 0, ny - 1)
    return h[i, j]


def _legs_numpy(h, x0, y0, res, a, b, k):
    f = np.linspace(0.0, 1.0, k)[None, :, None]
    pts = a[:, None, :] * (1.0 - f) + b[:, None, :] * f
    roof = _roof_numpy(h, x0, y0, res, pts[..., :2].reshape(-1, 2)).reshape(len(a), k)
    return (roof < pts[..., 2]).all(axis=1)


def test_kernels_match_numpy():
    rng = np.random.default_rng(3)
    h = np.where(rng.random((90, 70)) < 0.3, rng.uniform(5, 60, (90, 70)), 0.0)
    x0, y0, res = -13.0, 7.5, 2.0
    xy = rng.uniform(-40, 200, (5000, 2))  # points outside the raster too (clamped)
    assert np.array_equal(roof_heights(h, x0, y0, res, xy), _roof_numpy(h, x0, y0, res, xy))
    top = tile_max(h)
    assert top.shape == (-(-90 // TILE), -(-70 // TILE))
    assert top.max() == h.max() and np.all(top[:, :] >= h[::TILE, ::TILE])
    a = np.c_[rng.uniform(-20, 180, (400, 2)), rng.uniform(0, 70, 400)]
    b = a + np.c_[rng.uniform(-30, 30, (400, 2)), rng.uniform(-10, 10, 400)]
    for k in (1, 2, 17, 40):
        got = legs_clear(h, top, x0, y0, res, a, b, k)
        assert np.array_equal(got, _legs_numpy(h, x0, y0, res, a, b, k)), k
    assert 0 < legs_clear(h, top, x0, y0, res, a, b, 40).mean() < 1


def test_leg_runs_skipped_by_the_tiles_give_the_sample_by_sample_answer():
    """Where whole tiles are open or low, runs of samples pass on the tiles' bound; the answer is
    still the per-sample one, for legs that graze a tall roof, end just above one or leave the
    raster (clamped to the edge cells)."""
    rng = np.random.default_rng(4)
    h = np.zeros((200, 160))
    for _ in range(25):  # blocks of 4-12 cells, 10-50 m, with open tiles between them
        i, j, n = rng.integers(0, 190), rng.integers(0, 150), rng.integers(4, 12)
        h[i:i + n, j:j + n] = np.maximum(h[i:i + n, j:j + n], rng.uniform(10, 50))
    x0, y0, res = 3.0, -4.0, 2.0
    top = tile_max(h)
    a = np.c_[rng.uniform(-30, 430, (3000, 2)), rng.uniform(0, 60, 3000)]
    b = a + np.c_[rng.uniform(-150, 150, (3000, 2)), rng.uniform(-20, 20, 3000)]
    b[::5, 2] = a[::5, 2]  # level legs
    roof_b = roof_heights(h, x0, y0, res, b[:, :2])
    b[1::5, 2] = roof_b[1::5] + 1e-9  # ending a hair above a roof
    for k in (2, 16, 17, 33, 120):
        got = legs_clear(h, top, x0, y0, res, a, b, k)
        assert np.array_equal(got, _legs_numpy(h, x0, y0, res, a, b, k)), k
    clear = legs_clear(h, top, x0, y0, res, a, b, 120)
    assert 0.2 < clear.mean() < 0.9
    for p, q in zip(a[:500], b[:500]):  # the highest roof under a leg: every sample's, as numpy's
        k = int(np.ceil(np.hypot(*(q[:2] - p[:2])) / res)) + 1
        f = np.linspace(0.0, 1.0, k)[:, None]
        want = _roof_numpy(h, x0, y0, res, p[:2] * (1.0 - f) + q[:2] * f).max()
        assert path_roof(h, top, x0, y0, res, p[0], p[1], q[0], q[1]) == want


def _move_numpy(w, actions):
    """UavWorld.move's rules in numpy (the reference for the compiled ``fly``): the straight leg
    when it clears the roofs, else "climb (or descend), then move", refused over a roof too tall."""
    a = np.clip(np.nan_to_num(np.asarray(actions, dtype=np.float64).reshape(w.n_uavs, 3)), -1.0, 1.0)
    reach = w.v_max * w.dt_s
    clearance = w.config.building_clearance_m
    dp = a * reach
    dp *= np.minimum(1.0, reach / np.maximum(np.linalg.norm(dp, axis=1), 1e-12))[:, None]
    old = w.pos
    target = old + dp
    target[:, 0] = np.clip(target[:, 0], w.bounds[0], w.bounds[2])
    target[:, 1] = np.clip(target[:, 1], w.bounds[1], w.bounds[3])
    target[:, 2] = np.clip(target[:, 2], w.h_min, w.h_max)
    target = w._push_up(target)
    too_tall = target[:, 2] > w.h_max
    moved = np.any(target[:, :2] != old[:, :2], axis=1) & ~too_tall
    detour = too_tall.copy()
    hm = w.heightmap
    if moved.any():
        a_, b_ = old[moved], target[moved]
        k = int(np.ceil(np.linalg.norm(b_[:, :2] - a_[:, :2], axis=1).max() / hm.res)) + 1
        clear = _legs_numpy(hm.h, hm.x0, hm.y0, hm.res, a_, b_, k)
        detour[np.flatnonzero(moved)[~clear]] = True
    flown = np.linalg.norm(target - old, axis=1)
    refused = np.zeros(w.n_uavs, dtype=bool)
    for i in np.flatnonzero(detour):
        k = int(np.ceil(np.linalg.norm(target[i, :2] - old[i, :2]) / hm.res)) + 1
        f = np.linspace(0.0, 1.0, k)[:, None]
        roof = _roof_numpy(hm.h, hm.x0, hm.y0, hm.res, old[i, :2] * (1.0 - f) + target[i, :2] * f).max()
        zc = max(min(target[i, 2], w.h_max), roof + clearance, w.h_min)
        if zc > w.h_max:
            refused[i], detour[i] = True, False
            stay = old[i:i + 1].copy()
            stay[0, 2] = np.clip(target[i, 2], w.h_min, w.h_max)
            target[i] = w._push_up(stay)[0]
            flown[i] = abs(target[i, 2] - old[i, 2])
            continue
        vertical = abs(zc - old[i, 2])
        d = target[i, :2] - old[i, :2]
        dist = np.linalg.norm(d)
        go = min(dist, max(0.0, reach - vertical))
        target[i, :2] = old[i, :2] + (d * (go / dist) if dist > 0 else 0.0)
        target[i, 2] = zc
        flown[i] = vertical + go
    return target, refused, detour, flown


def test_fly_matches_the_numpy_move(tiny_scenario):
    from twin.planning import planning_config
    from twin.planning.world import UavWorld

    w = UavWorld(tiny_scenario, planning_config(episode_steps=3), "train")
    rng = np.random.default_rng(8)
    w.reset(rng)
    detours = 0
    for step in range(400):
        acts = rng.uniform(-1.5, 1.5, (w.n_uavs, 3))
        if step % 7 == 0:
            acts[0, 1] = np.nan
        if step % 11 == 0:  # fly low, into the buildings' way
            w.pos[:, 2] = w.h_min
        want_pos, want_refused, want_detour, want_flown = _move_numpy(w, acts)
        old = w.pos.copy()
        move = w.move(acts)
        assert np.allclose(w.pos, want_pos, rtol=0, atol=1e-9), step
        assert np.array_equal(move.blocked, want_refused) and np.array_equal(move.detoured, want_detour), step
        assert np.allclose(move.flown_m, want_flown, rtol=0, atol=1e-9), step
        assert np.all(move.flown_m <= w.v_max * w.dt_s + 1e-9) and np.allclose(move.dp, w.pos - old)
        # the pose reached is above the roof under it (the raster is conservative)
        assert np.all(w.heightmap.roof(w.pos[:, :2]) < w.pos[:, 2])
        detours += int(move.detoured.sum())
    assert detours > 0


def test_a_detour_is_never_free(tiny_scenario):
    """A UAV low among the roofs that is asked to move horizontally climbs and moves: it leaves
    its x, y (or spends its reach climbing), and Phi_energy sees the path it flew."""
    from twin.planning import planning_config
    from twin.planning.reward import phi_energy
    from twin.planning.world import UavWorld

    w = UavWorld(tiny_scenario, planning_config(episode_steps=3), "train")
    rng = np.random.default_rng(1)
    seen = 0
    for _ in range(300):
        w.reset(rng)
        w.pos[:, 2] = w.h_min
        move = w.move(np.tile([1.0, 1.0, -1.0], (w.n_uavs, 1)))
        for i in np.flatnonzero(move.detoured):
            seen += 1
            assert move.flown_m[i] > 0
            assert phi_energy(move.flown_m[i:i + 1], w.v_max, w.dt_s) < 1.0
    assert seen > 0
