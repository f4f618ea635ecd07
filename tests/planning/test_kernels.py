"""The compiled world loops give exactly the answers of the numpy forms they replaced."""

import numpy as np

from twin.planning.kernels import legs_clear, roof_heights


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
    a = np.c_[rng.uniform(-20, 180, (400, 2)), rng.uniform(0, 70, 400)]
    b = a + np.c_[rng.uniform(-30, 30, (400, 2)), rng.uniform(-10, 10, 400)]
    for k in (1, 2, 17, 40):
        got = legs_clear(h, x0, y0, res, a, b, k)
        assert np.array_equal(got, _legs_numpy(h, x0, y0, res, a, b, k)), k
    assert 0 < legs_clear(h, x0, y0, res, a, b, 40).mean() < 1
