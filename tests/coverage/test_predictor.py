"""The LSTM-MDN: multimodality, streaming = sequence, checkpoints, short histories."""

from __future__ import annotations

import math
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
import torch

from twin.coverage.predictor import MDN, Predictor, StreamingPredictor, features, load_predictor, mdn_nll
from twin.errors import TwinError

torch.set_num_threads(1)


def _fork_data(n: int, rng: np.random.Generator) -> tuple[torch.Tensor, torch.Tensor]:
    """Users walking +x at 1.2 m/s reach a corner after 3 m and turn left or right (50/50)."""
    x = np.zeros((n, 1, 8), np.float32)
    x[:, 0, 0::2] = 0.12  # 1.2 m/s along x, scaled by VEL_SCALE
    side = rng.choice([-1.0, 1.0], n)
    y = np.stack([np.full(n, 3.0), side * 8.0], 1) + 0.3 * rng.standard_normal((n, 2))
    return torch.as_tensor(x), torch.as_tensor(y[:, None, :].astype(np.float32))


def _train(k: int, x: torch.Tensor, y: torch.Tensor, steps: int = 250) -> MDN:
    torch.manual_seed(0)
    m = MDN(4, k, hidden=16, disp_scale=10.0)
    opt = torch.optim.Adam(m.parameters(), lr=5e-3)
    for _ in range(steps):
        lg, mu, sg, _ = m(x, 10.0)
        loss = mdn_nll(lg, mu, sg, y / 10.0).mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
    return m


def test_mdn_learns_a_fork_better_than_one_gaussian() -> None:
    rng = np.random.default_rng(0)
    x, y = _fork_data(256, rng)
    xt, yt = _fork_data(256, rng)
    nll = {}
    for k in (1, 2):
        m = _train(k, x, y)
        with torch.no_grad():
            lg, mu, sg, _ = m(xt, 10.0)
            nll[k] = float(mdn_nll(lg, mu, sg, yt / 10.0).mean()) + 2 * math.log(10.0)
            if k == 2:
                means = np.sort(mu[:, 0, :, 1].numpy().mean(0) * 10.0)
    assert nll[2] < nll[1] - 1.0, nll
    assert means[0] < -6 and means[1] > 6  # one component per branch (at y = -8 and +8)


def _predictor(h: int = 4, k: int = 2) -> Predictor:
    torch.manual_seed(1)
    return Predictor(MDN(h, k, hidden=16, disp_scale=10.0), {"interval_s": 10.0, "config_hash": "abc",
                                                            "scenario": "s"})


def test_streaming_step_equals_torch_sequence() -> None:
    p = _predictor()
    x = np.random.default_rng(0).normal(0, 0.1, (5, 6, 8)).astype(np.float32)
    ref = p.sequence(x)
    h = np.zeros((2, 5, 16), np.float32)
    c = np.zeros_like(h)
    for t in range(6):
        got, h, c = p.step_numpy(x[:, t], h, c)
        assert np.allclose(got.weights, ref[t].weights, atol=1e-5)
        assert np.allclose(got.means, ref[t].means, atol=1e-4)
        assert np.allclose(got.sigmas, ref[t].sigmas, atol=1e-4)


class _Store:
    """A tiny stand-in for TrajectoryStore.velocity_history: user u moves at (u + 1, 0) m/s from step u."""

    first_step = np.array([0, 1, 2])

    def velocity_history(self, users: np.ndarray, step: int, h: int) -> tuple[np.ndarray, np.ndarray]:
        out = np.zeros((len(users), h, 2), np.float32)
        cnt = np.zeros(len(users), np.int64)
        for i, u in enumerate(users):
            k = min(h, max(0, step - self.first_step[u] + 1))
            out[i, h - k:, 0] = u + 1.0
            cnt[i] = k
        return out, cnt


def test_sequences_skip_a_users_gap() -> None:
    """A user who leaves and comes back (braunschweig has them) has no target across the gap; a
    NaN target once made every training loss NaN."""
    from twin.coverage.train import build_sequences
    from twin.traffic.store import TrajectoryStore

    t = np.arange(30) * 1.0
    xy = np.stack([t, np.zeros(30)], -1)[:, None, :].astype(np.float32).repeat(2, 1)
    xy[10:15, 0] = np.nan  # user 0 is away at steps 10-14
    vel = np.where(np.isnan(xy), np.nan, np.float32(1.0))
    store = TrajectoryStore.from_dense(t, np.array(["a", "b"]), np.zeros(2, np.int8), np.zeros(2, np.int8), xy, vel,
                                       np.zeros((30, 2), np.float32))
    seq = build_sequences(store, np.array([0, 1]), 4, 5, [0])
    assert np.isfinite(seq.y[seq.valid]).all() and np.isfinite(seq.x).all()
    k = int(np.flatnonzero(seq.user == 0)[0])
    steps = seq.step[k][seq.valid[k]].tolist()
    assert steps == [0, 15, 20] and np.allclose(seq.y[k][seq.valid[k]], [[5, 0]] * 3)  # 5 and 10 straddle the gap
    assert seq.valid[seq.user == 1].sum() == 5  # the other user: 0, 5, ..., 20 (25 + 5 is past the end)


def test_short_history_is_padded_with_the_first_sample() -> None:
    x, short = features(_Store(), np.array([0, 2]), 3, 4)
    assert short.tolist() == [False, True]
    assert np.allclose(x[1, 0::2], 0.3)  # all four samples = the first one (3 m/s / VEL_SCALE)


def test_streaming_warm_equals_replay() -> None:
    p = _predictor()
    st = _Store()
    a = StreamingPredictor(p, 3, 1)
    for k in range(0, 5):
        users = np.array([u for u in range(3) if st.first_step[u] <= k])
        pa, _ = a.advance(st, k, users)
    b = StreamingPredictor(p, 3, 1)
    pb, _ = b.warm(st, 4, np.array([0, 1, 2]))
    assert np.allclose(pa.means, pb.means, atol=1e-5)


def _scn(h: int = 4, k: int = 2, hash_: str = "abc") -> SimpleNamespace:
    cfg = SimpleNamespace(name="s", coverage=SimpleNamespace(history=h, components=k),
                          uavs=SimpleNamespace(decision_interval_s=10.0))
    return SimpleNamespace(config=cfg, manifest={"config_hash": hash_})


def test_checkpoint_roundtrip_and_mismatches(tmp_path: Path) -> None:
    p = _predictor()
    path = tmp_path / "pred.pt"
    p.save(path)
    q = load_predictor(path, scenario=_scn())
    x = np.zeros((1, 8), np.float32)
    h = np.zeros((2, 1, 16), np.float32)
    assert np.allclose(p.step_numpy(x, h, h)[0].means, q.step_numpy(x, h, h)[0].means)
    for scn, frag in ((_scn(h=8), "H=4"), (_scn(k=3), "K=2"), (_scn(hash_="zzz"), "trained on scenario")):
        with pytest.raises(TwinError, match=frag):
            load_predictor(path, scenario=scn)
    with pytest.raises(TwinError, match="no predictor checkpoint"):
        load_predictor(tmp_path / "missing.pt")
    (tmp_path / "bad.pt").write_bytes(b"not a checkpoint")
    with pytest.raises(TwinError, match="unreadable predictor checkpoint"):
        load_predictor(tmp_path / "bad.pt")
    assert not list(tmp_path.glob(".*.tmp"))  # the atomic write left nothing behind


def test_fused_step_is_the_plain_lstm_step() -> None:
    """The half-scaled sigmoid-gate weights, the bias folded into the matmul and the reused
    buffers give the plain concatenate-and-matmul step to float32 rounding, for any batch size,
    the same bits on every call, and the BLAS thread count is restored. Bit for bit only where
    the BLAS sums the folded bias in the same order as the separate add (it does on some CPUs; on
    an AMD EPYC host's OpenBLAS kernels the two differ by up to one ulp, 1.2e-7)."""
    from twin.coverage import predictor as pm

    p = _predictor()
    sd = {k: v.detach().numpy().astype(np.float32) for k, v in p.model.state_dict().items()}
    rng = np.random.default_rng(2)
    for m in (3, 70, 5, 1, 30):  # growing and shrinking the buffers
        x = rng.normal(0, 0.1, (m, 8)).astype(np.float32)
        h = rng.normal(0, 0.5, (2, m, 16)).astype(np.float32)
        c = rng.normal(0, 0.5, (2, m, 16)).astype(np.float32)
        got, h2, c2 = p.step_numpy(x, h, c)
        again = p.step_numpy(x, h, c)
        assert np.array_equal(again[1], h2) and np.array_equal(again[2], c2)
        assert np.array_equal(again[0].means, got.means)
        inp, hid = x, 16
        for k in range(2):
            w = np.ascontiguousarray(np.concatenate([sd[f"lstm.weight_ih_l{k}"], sd[f"lstm.weight_hh_l{k}"]], 1).T)
            g = np.concatenate([inp, h[k]], 1) @ w + (sd[f"lstm.bias_ih_l{k}"] + sd[f"lstm.bias_hh_l{k}"])
            t = np.tanh(g[:, :2 * hid] * np.float32(0.5)) * np.float32(0.5) + np.float32(0.5)
            o = np.tanh(g[:, 3 * hid:] * np.float32(0.5)) * np.float32(0.5) + np.float32(0.5)
            ck = t[:, hid:] * c[k] + t[:, :hid] * np.tanh(g[:, 2 * hid:3 * hid])
            inp = o * np.tanh(ck)
            np.testing.assert_allclose(c2[k], ck, rtol=0, atol=4e-7)
            np.testing.assert_allclose(h2[k], inp, rtol=0, atol=4e-7)
            inp = h2[k]  # the next layer from the fused step's own output, so errors do not compound
        want = p._params(inp @ np.ascontiguousarray(sd["head.weight"].T) + sd["head.bias"], x)
        np.testing.assert_allclose(got.means, want.means, rtol=1e-5, atol=1e-6)
        np.testing.assert_allclose(got.sigmas, want.sigmas, rtol=1e-5, atol=1e-6)
    blas = pm._BLAS[0] if pm._BLAS else None
    if blas is not None:
        before = blas[0]()
        with pm._one_blas_thread():
            assert blas[0]() == 1
        assert blas[0]() == before


def test_turn_components_are_anchored_left_and_right() -> None:
    torch.manual_seed(0)
    for k, want in ((3, [[100.0, 0.0]] * 3), (5, [[100.0, 0.0]] * 3 + [[50.0, 50.0], [50.0, -50.0]])):
        model = MDN(4, k, hidden=8)
        with torch.no_grad():
            model.head.weight.zero_()
            model.head.bias[k:3 * k] = 0.0  # no learned offsets: the means are the anchors
        x = np.zeros((1, 1, 8), np.float32)
        x[0, 0, -2:] = [1.0, 0.0]  # 10 m/s east
        with torch.no_grad():
            _, mu, _, _ = model(torch.as_tensor(x), 10.0)
        got = mu[0, 0].numpy() * model.disp_scale
        assert np.allclose(got, want, atol=1e-4)
        pred = Predictor(model, {"interval_s": 10.0, "stride": 10})
        zero = np.zeros((2, 1, 8), np.float32)
        params, _, _ = pred.step_numpy(x[:, 0], zero, zero.copy())
        assert np.allclose(params.means[0], got, atol=1e-4)
