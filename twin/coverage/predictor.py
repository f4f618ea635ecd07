"""LSTM-MDN mobility predictor (paper Sec. III-E) with streaming inference.

Input at each decision step: the user's last H velocity samples (the store's SUMO samples, oldest
first, H = ``coverage.history``), flattened to 2H numbers and divided by ``VEL_SCALE``. A 2-layer
LSTM (hidden 128) carries the user's longer past in its state from one decision step to the next;
an MDN head gives K components (softmax weights, linear means, exp-positive diagonal standard
deviations plus a floor) for the displacement over the decision interval Delta t. Means are
offsets from anchors: the constant-velocity guess v_t Delta t and, with K >= 4, for the last two
components a quarter turn to the left and to the right at the same speed (``anchor_matrices``).
Without turn anchors the K means stay within a metre or two of each other (the velocity history
alone rarely says that a turn is coming), so no mode covers a turn.

Streaming: :class:`StreamingPredictor` keeps every user's (h, c) and advances it once per
decision step, all users of the step in one call (numpy float32, the same arithmetic as
``torch.nn.LSTM``; tested against it). A user seen for the first time starts from the zero
state, exactly as in training, where each sequence starts at the user's first decision step.

Short history (a user present for fewer than H samples): the missing oldest samples are filled
with the user's first velocity sample (it is assumed to have moved that way before it appeared);
training sees the same padding, and :func:`features` reports which users were padded.

Checkpoints (``torch.save`` of plain dicts/lists/tensors, read back with ``weights_only=True``)
hold the model's sizes, the scenario's config hash and name, the train/validation/test split by
user id and the training metrics; a checkpoint for another H, K or scenario is refused.
"""

from __future__ import annotations

import io
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from twin.atomic import write_bytes
from twin.coverage.proposals import GaussianMixture
from twin.errors import TwinError

VEL_SCALE = 10.0
"""Input velocities are divided by this [m/s]."""
SIGMA_MIN_M = 0.1
"""Floor on every component's standard deviation [m] (SUMO users stand exactly still)."""
FORMAT = "twin-lstm-mdn-3"
CHECKPOINT_NAME = "predictor.pt"
"""A scenario's trained LSTM-MDN: ``<bundle>/predictor.pt`` (what ``twin train-predictor`` writes)."""
TURNS = 2
TURN_MIN_K = 4
"""With K >= TURN_MIN_K components the last TURNS are anchored at a quarter turn to the left and to
the right at the same speed (half the way straight, half at right angles: displacement
0.5 (I + R(+-90 deg)) v Delta t); the others, and all of a smaller K, at constant velocity."""


def anchor_matrices(k: int) -> np.ndarray:
    """(K, 2, 2) float32 A_j: component j's mean is A_j v Delta t plus its learned offset."""
    rot = np.array([[0.0, -1.0], [1.0, 0.0]])
    mats = [np.eye(2)] * k
    if k >= TURN_MIN_K:
        mats[-2], mats[-1] = 0.5 * (np.eye(2) + rot), 0.5 * (np.eye(2) - rot)
    return np.stack(mats).astype(np.float32) if k else np.zeros((0, 2, 2), np.float32)


class MDN(nn.Module):
    """2-layer LSTM + MDN head.

    Args:
        history: H, velocity samples per input (input size 2H).
        components: K mixture components.
        hidden: LSTM hidden size.
        layers: LSTM layers.
        disp_scale: displacement unit [m] (outputs are in units of disp_scale).
    """

    def __init__(self, history: int, components: int, hidden: int = 128, layers: int = 2,
                 disp_scale: float = 10.0) -> None:
        super().__init__()
        self.history, self.components, self.hidden, self.layers = history, components, hidden, layers
        self.disp_scale = float(disp_scale)
        self.lstm = nn.LSTM(2 * history, hidden, layers, batch_first=True)
        self.head = nn.Linear(hidden, 5 * components)
        self.register_buffer("anchors", torch.as_tensor(anchor_matrices(components)), persistent=False)
        with torch.no_grad():  # constant-velocity components: spreads 3..10 m, means 3 m apart on a
            # circle (a symmetric start never splits); turn components at their anchors, spreads 4 m
            self.head.weight.mul_(0.1)
            self.head.bias.zero_()
            k = components
            turns = TURNS if k >= TURN_MIN_K else 0
            ks = k - turns
            spread = torch.full((1,), 5.0) if ks == 1 else torch.logspace(math.log10(3.0), 1.0, ks)
            spread = torch.cat([spread, torch.full((turns,), 4.0)])
            self.head.bias[3 * k:] = torch.log(spread / self.disp_scale).repeat_interleave(2)
            if ks > 1:
                ang = 2 * math.pi * torch.arange(ks) / ks + math.pi / 4
                off = 3.0 / self.disp_scale * torch.stack([ang.cos(), ang.sin()], 1)
                self.head.bias[k:k + 2 * ks] = off.flatten()

    def forward(self, x: torch.Tensor, interval_s: float,
                state: tuple[torch.Tensor, torch.Tensor] | None = None) -> tuple[torch.Tensor, ...]:
        """x (B, T, 2H) scaled velocities -> logits (B, T, K), mu (B, T, K, 2), sigma (B, T, K, 2)
        in units of ``disp_scale``, and the LSTM state."""
        y, st = self.lstm(x, state)
        return (*self.split(self.head(y), x, interval_s), st)

    def split(self, out: torch.Tensor, x: torch.Tensor, interval_s: float) -> tuple[torch.Tensor, ...]:
        k = self.components
        logits = out[..., :k]
        cv = x[..., -2:] * (VEL_SCALE * interval_s / self.disp_scale)
        mu = out[..., k:3 * k].unflatten(-1, (k, 2)) + torch.einsum("kab,...b->...ka", self.anchors, cv)
        sigma = torch.exp(out[..., 3 * k:].unflatten(-1, (k, 2)).clamp(-12.0, 8.0)) + SIGMA_MIN_M / self.disp_scale
        return logits, mu, sigma


def mdn_nll(logits: torch.Tensor, mu: torch.Tensor, sigma: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """(...) negative log density of target (..., 2) under the mixture (same units as the inputs)."""
    d = (target[..., None, :] - mu) / sigma
    logn = -0.5 * (d * d).sum(-1) - torch.log(sigma).sum(-1) - math.log(2 * math.pi)
    return -torch.logsumexp(torch.log_softmax(logits, -1) + logn, -1)


@dataclass(frozen=True)
class MixtureParams:
    """Predicted displacement mixtures over Delta t, world frame: weights (m, K), means (m, K, 2)
    [m], sigmas (m, K, 2) [m]."""

    weights: np.ndarray
    means: np.ndarray
    sigmas: np.ndarray

    def proposal(self, centers: np.ndarray) -> GaussianMixture:
        """The mixture of end positions centers (m, 2) + displacement, as a proposal."""
        return GaussianMixture(self.weights, np.asarray(centers, np.float64)[:, None, :] + self.means, self.sigmas)


def features(store: Any, users: np.ndarray, step: int, history: int) -> tuple[np.ndarray, np.ndarray]:
    """(m, 2H) float32 scaled inputs at store step ``step`` and (m,) bool "history was padded"."""
    hist, count = store.velocity_history(users, step, history)
    short = count < history
    if short.any():
        first = np.clip(history - count, 0, history - 1)
        fill = hist[np.arange(len(users)), first]  # the earliest real sample
        pad = np.arange(history)[None, :] < (history - count)[:, None]
        hist = np.where(pad[..., None], fill[:, None, :], hist)
    return (hist.reshape(len(users), -1) / VEL_SCALE).astype(np.float32), short


def _openblas() -> tuple[Any, Any] | None:
    """(get_num_threads, set_num_threads) of the OpenBLAS that numpy has loaded, or None."""
    import ctypes

    try:
        with open("/proc/self/maps") as f:
            libs = {line.split()[-1] for line in f if "openblas" in line.lower() and ".so" in line}
    except OSError:
        return None
    for path in sorted(libs, key=lambda p: ("numpy" not in p, p)):  # numpy's own first (scipy brings another)
        try:
            lib = ctypes.CDLL(path)
        except OSError:
            continue
        for pre, suf in (("scipy_openblas", "64_"), ("scipy_openblas", ""), ("openblas", "64_"), ("openblas", "")):
            get = getattr(lib, f"{pre}_get_num_threads{suf}", None)
            put = getattr(lib, f"{pre}_set_num_threads{suf}", None)
            if get is not None and put is not None:
                get.restype, get.argtypes = ctypes.c_int, []
                put.restype, put.argtypes = None, [ctypes.c_int]
                return get, put
    return None


_BLAS: list = []


class _one_blas_thread:  # noqa: N801 - used as a context manager
    """Run the block on one OpenBLAS thread, then restore the thread count (a no-op where
    numpy's BLAS is not an OpenBLAS found at run time)."""

    __slots__ = ("prev",)

    def __enter__(self) -> None:
        if not _BLAS:
            _BLAS.append(_openblas())
        fns = _BLAS[0]
        self.prev = 1
        if fns is not None:
            self.prev = fns[0]()
            if self.prev != 1:
                fns[1](1)

    def __exit__(self, *exc: object) -> None:
        if self.prev != 1:
            _BLAS[0][1](self.prev)


class Predictor:
    """A trained MDN with its metadata (sizes, scenario, split, metrics)."""

    def __init__(self, model: MDN, meta: dict) -> None:
        self.model = model.eval()
        self.meta = meta
        self.history, self.components = model.history, model.components
        self.interval_s = float(meta["interval_s"])
        sd = {k: v.detach().numpy().astype(np.float32) for k, v in model.state_dict().items()}
        # fused per-layer weights for the numpy step: gates = [x, h, 1] @ W (the bias is W's last
        # row), columns reordered from torch's (i, f, g, o) to (i, f, o, g) so the three sigmoid
        # gates are one block, and those columns halved, exactly (a power of two): sigmoid(v) =
        # tanh(v / 2) / 2 + 1 / 2 then needs no pass for the v / 2
        hid = model.hidden
        order = np.r_[0:2 * hid, 3 * hid:4 * hid, 2 * hid:3 * hid]
        half = np.where(np.arange(4 * hid) < 3 * hid, 0.5, 1.0).astype(np.float32)
        self._w = [np.ascontiguousarray(np.concatenate([
            sd[f"lstm.weight_ih_l{k}"], sd[f"lstm.weight_hh_l{k}"],
            (sd[f"lstm.bias_ih_l{k}"] + sd[f"lstm.bias_hh_l{k}"])[:, None]], 1)[order].T * half)
            for k in range(model.layers)]
        self._hw, self._hb = np.ascontiguousarray(sd["head.weight"].T), sd["head.bias"]
        self._anchors = anchor_matrices(model.components).astype(np.float64)

    # ------------------------------------------------------------------ inference
    def step_numpy(self, x: np.ndarray, h: np.ndarray, c: np.ndarray, *,
                   head: bool = True) -> tuple[MixtureParams | None, np.ndarray, np.ndarray]:
        """One LSTM step for m users: x (m, 2H) float32, h and c (layers, m, hidden) -> the
        mixtures (None with ``head=False``: the state alone, for replays) and the new (h, c).

        One fused [x, h, 1] @ W matmul per layer into reused buffers, on one BLAS thread (at a
        batch of ~30 users, handing the matmul to OpenBLAS's thread pool costs more than it
        saves, and far more when the cores are shared: see docs/COVERAGE.md). The buffers belong
        to the Predictor: one thread at a time per Predictor."""
        hid, m = self.model.hidden, len(x)
        xh, gates = self._buffers(m)
        h2, c2 = np.empty_like(h), np.empty_like(c)
        xh[0][:, :x.shape[1]] = x
        with _one_blas_thread():
            for k in range(self.model.layers):
                a = xh[k]
                a[:, -1 - hid:-1] = h[k]
                g = np.matmul(a, self._w[k], out=gates)  # (i, f, o, g), bias included
                sg = g[:, :3 * hid]  # i, f, o (already v / 2): sigmoid
                np.tanh(sg, out=sg)
                sg *= np.float32(0.5)
                sg += np.float32(0.5)
                gg = g[:, 3 * hid:]
                np.tanh(gg, out=gg)
                ck = c2[k]
                np.multiply(g[:, hid:2 * hid], c[k], out=ck)
                gg *= g[:, :hid]
                ck += gg
                hk = h2[k]
                np.tanh(ck, out=hk)
                hk *= g[:, 2 * hid:3 * hid]
                if k + 1 < self.model.layers:
                    xh[k + 1][:, :hid] = hk
            if not head:
                return None, h2, c2
            out = h2[-1] @ self._hw
        out += self._hb
        return self._params(out, x), h2, c2

    def _buffers(self, m: int) -> tuple[list[np.ndarray], np.ndarray]:
        """([x, h, 1] inputs per layer (m, in + hidden + 1), gates (m, 4 hidden)) float32, reused."""
        cap = self.__dict__.get("_cap", 0)
        if cap < m:
            cap = max(m, 64, 2 * cap)
            hid = self.model.hidden
            self._xh_all = [np.empty((cap, w.shape[0]), np.float32) for w in self._w]
            for buf in self._xh_all:
                buf[:, -1] = 1.0  # the bias row's input
            self._g_all = np.empty((cap, 4 * hid), np.float32)
            self._cap = cap
        return [b[:m] for b in self._xh_all], self._g_all[:m]

    def _params(self, out: np.ndarray, x: np.ndarray) -> MixtureParams:
        k, s = self.components, self.model.disp_scale
        o = out.astype(np.float64)
        lg = o[:, :k]
        w = np.exp(lg - lg.max(1, keepdims=True))
        w /= w.sum(1, keepdims=True)
        cv = x[:, -2:].astype(np.float64)
        cv *= VEL_SCALE * self.interval_s
        mu = o[:, k:3 * k].reshape(-1, k, 2)
        mu *= s
        mu += np.einsum("kab,mb->mka", self._anchors, cv)
        sig = np.minimum(np.maximum(o[:, 3 * k:], -12.0), 8.0).reshape(-1, k, 2)
        np.exp(sig, out=sig)
        sig *= s
        sig += SIGMA_MIN_M
        return MixtureParams(w, mu, sig)

    @torch.no_grad()
    def sequence(self, x: np.ndarray) -> list[MixtureParams]:
        """Torch reference: x (m, T, 2H) from the zero state -> one MixtureParams per step."""
        lg, mu, sg, _ = self.model(torch.as_tensor(x), self.interval_s)
        s = self.model.disp_scale
        w = torch.softmax(lg, -1).double().numpy()
        return [MixtureParams(w[:, t], mu[:, t].double().numpy() * s, sg[:, t].double().numpy() * s)
                for t in range(x.shape[1])]

    # ------------------------------------------------------------------ disk
    def save(self, path: Path) -> None:
        """Write atomically (a temporary file renamed into place)."""
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        blob = {"format": FORMAT, "meta": self.meta,
                "sizes": {"history": self.history, "components": self.components, "hidden": self.model.hidden,
                          "layers": self.model.layers, "disp_scale": self.model.disp_scale},
                "state_dict": {k: v.detach().clone() for k, v in self.model.state_dict().items()}}
        data = io.BytesIO()  # torch's own writer reports a full disk as a RuntimeError without the path
        torch.save(blob, data)
        write_bytes(path, data.getvalue())


def load_predictor(path: str | Path, *, scenario: Any = None, hint: str = "NAME") -> Predictor:
    """Read a checkpoint; with ``scenario``, refuse one for another scenario bundle, H or K."""
    p = Path(path)
    fix = f"run 'twin train-predictor {hint}'"
    if not p.is_file():
        raise TwinError(f"no predictor checkpoint at {p}; {fix} first (or pass --checkpoint PATH)")
    try:
        blob = torch.load(p, weights_only=True, map_location="cpu")
        if not isinstance(blob, dict) or blob.get("format") != FORMAT:
            raise ValueError("not a twin LSTM-MDN checkpoint")
        sz, meta = blob["sizes"], blob["meta"]
        bounds = {"history": (1, 1000), "components": (1, 64), "hidden": (1, 4096), "layers": (1, 8)}
        for key, (lo, hi) in bounds.items():  # a forged size would ask torch for any amount of memory
            if isinstance(sz[key], bool) or not isinstance(sz[key], int) or not lo <= sz[key] <= hi:
                raise ValueError(f"sizes.{key} = {str(sz[key])[:40]} is not a whole number in {lo}..{hi}")
        if not isinstance(meta, dict) or not math.isfinite(float(sz["disp_scale"])) or float(sz["disp_scale"]) <= 0:
            raise ValueError("meta or sizes.disp_scale out of range")
        model = MDN(int(sz["history"]), int(sz["components"]), int(sz["hidden"]), int(sz["layers"]),
                    float(sz["disp_scale"]))
        model.load_state_dict(blob["state_dict"])
    except Exception as e:  # noqa: BLE001 - any unreadable file is the same user-facing problem
        msg = str(e).splitlines()[0][:120] if str(e) else type(e).__name__
        raise TwinError(f"{p}: unreadable predictor checkpoint ({msg}); {fix} --force") from None
    if scenario is not None:
        cov = scenario.config.coverage
        want = scenario.manifest.get("config_hash")
        if meta.get("config_hash") != want:
            raise TwinError(f"{p} was trained on scenario {meta.get('scenario')!r} (bundle {meta.get('config_hash')}), "
                            f"not {scenario.config.name!r} ({want}); {fix} --force")
        if model.history != cov.history or model.components != cov.components:
            raise TwinError(f"{p} has H={model.history}, K={model.components} but the config says "
                            f"coverage.history={cov.history}, coverage.components={cov.components}; {fix} --force")
        if abs(float(meta.get("interval_s", -1)) - scenario.config.uavs.decision_interval_s) > 1e-9:
            raise TwinError(f"{p} predicts over {meta.get('interval_s')} s but uavs.decision_interval_s = "
                            f"{scenario.config.uavs.decision_interval_s}; {fix} --force")
    return Predictor(model, meta)


def checkpoint_file(scenario: Any) -> Path:
    """``<bundle>/predictor.pt``: where a scenario's trained LSTM-MDN lives."""
    return Path(scenario.folder) / CHECKPOINT_NAME


def train_if_missing(name: str, cache: str | None = None, *, seconds: str | None = None,
                     announce: Any = None, **env: str) -> Path:
    """``<bundle>/predictor.pt`` of scenario ``name``; when the bundle has none, ``twin
    train-predictor NAME`` trains it first in a child process (``--seconds`` when given; ``env``:
    extra environment for the child), after ``announce(message)`` when given. The bundle is found
    from the scenario file, not loaded, so the caller does not hold its traffic."""
    import subprocess

    from twin import child
    from twin.config import load_config
    from twin.scenario import bundle_path, resolve

    path = bundle_path(load_config(resolve(name)), cache) / CHECKPOINT_NAME
    if path.is_file():
        return path
    if announce is not None:
        announce(f"training the LSTM-MDN of {name} (twin train-predictor {name}) into {path}")
    cmd = child.python("-m", "twin.cli", "train-predictor", name, "--json", *(["--seconds", seconds] if seconds else []),
                       *(["--cache-dir", cache] if cache else []))
    r = subprocess.run(cmd, capture_output=True, text=True, check=False, env=child.env(**env),
                       preexec_fn=child.die_with_parent())
    if r.returncode != 0:
        raise TwinError(f"training the LSTM-MDN of {name} failed: {(r.stderr.strip().splitlines() or ['?'])[-1]}; "
                        f"see 'twin train-predictor {name}'")
    return path


def auto_predictor(path: str | Path, scenario: Any, hint: str = "NAME") -> tuple[Predictor | None, str | None]:
    """The rule every q_pred user follows: (the LSTM-MDN, None) when the checkpoint at ``path``
    loads for ``scenario``, else (None, a one-line notice) and the caller uses the
    constant-velocity q_pred (:func:`twin.coverage.proposals.constant_velocity`)."""
    p = Path(path)
    if not p.is_file():
        return None, (f"no trained predictor for {hint} ({p}): q_pred is constant velocity; "
                      f"'twin train-predictor {hint}' trains the LSTM-MDN")
    try:
        return load_predictor(p, scenario=scenario, hint=hint), None
    except TwinError as e:
        return None, f"{e} (q_pred is constant velocity meanwhile)"


class StreamingPredictor:
    """Per-user LSTM state for a whole store, advanced once per decision step.

    Args:
        predictor: the trained model.
        n_users: U, the store's user count (state is indexed by store column).
        stride: store steps per decision step.
    """

    def __init__(self, predictor: Predictor, n_users: int, stride: int) -> None:
        self.predictor, self.stride = predictor, int(stride)
        shape = (predictor.model.layers, n_users, predictor.model.hidden)
        self.h = np.zeros(shape, np.float32)
        self.c = np.zeros(shape, np.float32)
        self.last = np.full(n_users, -(10**9), np.int64)

    def advance(self, store: Any, step: int, users: np.ndarray, *,
                head: bool = True) -> tuple[MixtureParams | None, np.ndarray]:
        """Advance ``users`` (m,) store columns to store step ``step``; returns their mixtures (None
        with ``head=False``) and the (m,) "history padded" flags. A user not advanced at the
        previous decision step starts from the zero state."""
        users = np.asarray(users, np.int64)
        x, short = features(store, users, step, self.predictor.history)
        fresh = self.last[users] != step - self.stride
        h, c = self.h[:, users], self.c[:, users]
        h[:, fresh] = 0.0
        c[:, fresh] = 0.0
        params, h, c = self.predictor.step_numpy(x, h, c, head=head)
        self.h[:, users], self.c[:, users], self.last[users] = h, c, step
        return params, short

    def warm(self, store: Any, step: int, users: np.ndarray) -> tuple[MixtureParams, np.ndarray]:
        """Replay every decision step of ``users`` from their first one up to ``step`` (one
        batched call per decision step) and return the mixtures at ``step``."""
        users = np.asarray(users, np.int64)
        first = store.first_step[users]
        start = step - self.stride * ((step - first) // self.stride)  # first decision step of each user
        out = None
        for k in range(int(start.min()) if len(users) else step, step + 1, self.stride):
            sel = users[start <= k]
            out = self.advance(store, k, sel, head=k == step)  # mixtures at ``step`` only
        return out if out is not None else self.advance(store, step, users)
