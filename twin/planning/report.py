"""The Performance Comparison table (markdown + CSV) and Fig. 3 (PNGs) from run folders.

Per run: the table row comes from ``evaluation.json`` when ``twin evaluate`` wrote one (held-out
windows), else from the final 10 % of the training episodes in ``metrics.jsonl`` (the ``source``
column says which). Fig. 3: (a) episode-wise throughput, raw (faint) and smoothed (moving
average over 5 % of the episodes); (b) box plots of the throughput over the final 200 episodes
or the final 10 %, whichever is fewer, with each run's IQR in its label; (c) a radar chart of
throughput, URLLC CR, eMBB CR, Jain's index and energy efficiency, each divided by the best run
(energy: best = lowest, scored min / value).
"""

from __future__ import annotations

import csv
import io
import json
from pathlib import Path
from typing import Any

import numpy as np

from twin.atomic import write_atomic, write_bytes
from twin.errors import TwinError

COLUMNS = (("throughput_mbps", "Throughput (Mbps)"), ("urllc_cr", "URLLC CR (%)"), ("embb_cr", "eMBB CR (%)"),
           ("energy_kj", "Energy (kJ)"), ("jain", "Jain's index"), ("coverage_gap", "Coverage gap (%)"))
NAMES = {"maddpg-pis": "MADDPG-PIS (proposed)", "maddpg-fa": "MADDPG-FA", "maddpg-bo": "MADDPG+BO", "sac": "SAC", "maddpg": "MADDPG",
         "kmeans": "k-means centroids"}


def _load(run: Path, label: str | None = None) -> dict[str, Any]:
    from twin.planning.train import RunDir

    rd = RunDir(run)
    info = rd.read_run()
    rows = rd.read_metrics()
    if not rows:
        raise TwinError(f"{run}: metrics.jsonl has no episode yet; train the run first")
    ev = run / "evaluation.json"
    if ev.is_file():
        try:
            summary, source = json.loads(ev.read_text()), "evaluation"
            if not isinstance(summary, dict) or any(
                    k in summary and (isinstance(summary[k], bool) or not isinstance(summary[k], (int, float)))
                    for k, _ in COLUMNS):
                raise ValueError("not an evaluation summary")
        except ValueError:
            raise TwinError(f"{ev}: damaged; run 'twin evaluate {run}' again") from None
    else:
        tail = rows[-max(1, len(rows) // 10):]
        summary = {k: float(np.mean([r[k] for r in tail])) for k, _ in COLUMNS if k in tail[0]}
        source = f"training, last {len(tail)} episodes"
    if label is None:  # the method, and the folder where its name says more than the method's
        algo = info.get("algo", run.name)
        label = NAMES.get(algo, algo) + ("" if run.name == algo else f" [{run.name}]")
    return {"run": run, "label": label, "rows": rows, "summary": summary, "source": source}


def tail_count(n: int) -> int:
    """Episodes in the box plots: the final 200 or the final 10 %, whichever is fewer (at least 1)."""
    return max(1, min(200, n // 10))


def _episodes(n: int) -> str:
    return f"{n} episode" if n == 1 else f"{n} episodes"


def box_title(counts: list[int]) -> str:
    """Fig. 3 (b)'s title: what each box is over (each run's final 200 episodes or final 10 %)."""
    if len(set(counts)) == 1:
        return f"(b) Throughput over each run's final {_episodes(counts[0])}"
    return "(b) Throughput over each run's final 10 % of episodes\n(at most 200; the count under each box)"


def report(runs: list[str | Path], out: str | Path, labels: list[str] | None = None) -> list[Path]:
    """Write performance.md, performance.csv and the three Fig. 3 PNGs into ``out``; returns the paths.
    ``labels`` name the runs in the table and the legends (default: the method and the folder's name)."""
    if not runs:
        raise TwinError("no run folder to report on; give at least one")
    if labels is not None and len(labels) != len(runs):
        raise TwinError(f"{len(labels)} labels for {len(runs)} runs; give one label per run")
    data = [_load(Path(r), label) for r, label in zip(runs, labels or [None] * len(runs))]
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    files = [_table(data, out), out / "performance.csv", *_figures(data, out)]
    return files


def _table(data: list[dict[str, Any]], out: Path) -> Path:
    head = ["Method", *(t for _, t in COLUMNS), "IQR (Mbps)", "Episodes", "Source"]
    body = []
    for d in data:
        thr = np.array([r["throughput_mbps"] for r in d["rows"]][-tail_count(len(d["rows"])):])
        iqr = float(np.percentile(thr, 75) - np.percentile(thr, 25))
        vals = [d["summary"].get(k) for k, _ in COLUMNS]
        body.append([d["label"], *("" if v is None else f"{v:.4g}" if k != "jain" else f"{v:.3f}"
                                   for (k, _), v in zip(COLUMNS, vals)), f"{iqr:.4g}", str(len(d["rows"])),
                     d["source"]])
    text = io.StringIO(newline="")
    w = csv.writer(text)
    w.writerow(head)
    w.writerows(body)
    write_bytes(out / "performance.csv", text.getvalue().encode())
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    lines += ["| " + " | ".join(row) + " |" for row in body]
    md = out / "performance.md"
    write_bytes(md, ("# Performance Comparison\n\n" + "\n".join(lines) + "\n").encode())
    return md


def _smooth(x: np.ndarray, window: int) -> np.ndarray:
    if window <= 1 or len(x) < window:
        return x
    c = np.cumsum(np.r_[0.0, x])
    head = c[1:window] / np.arange(1, window)
    return np.r_[head, (c[window:] - c[:-window]) / window]


def _figures(data: list[dict[str, Any]], out: Path) -> list[Path]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    paths = []
    # (a) episode-wise throughput
    fig, ax = plt.subplots(figsize=(6.4, 4.0))
    for i, d in enumerate(data):
        thr = np.array([r["throughput_mbps"] for r in d["rows"]])
        ep = np.array([r["episode"] for r in d["rows"]])
        c = colors[i % len(colors)]
        ax.plot(ep, thr, color=c, alpha=0.25, linewidth=0.8)
        ax.plot(ep, _smooth(thr, max(1, len(thr) // 20)), color=c, linewidth=1.8, label=d["label"])
    ax.set(xlabel="episode", ylabel="throughput (Mbps)", title="(a) Episode-wise throughput")
    ax.legend(fontsize=7)
    fig.tight_layout()
    paths.append(out / "fig3a_throughput.png")
    write_atomic(paths[-1], lambda f: fig.savefig(f, dpi=120, format="png"))
    plt.close(fig)
    # (b) box plots of the final episodes
    fig, ax = plt.subplots(figsize=(6.4, 4.0))
    tails, labels = [], []
    for d in data:
        thr = np.array([r["throughput_mbps"] for r in d["rows"]])
        t = thr[-tail_count(len(thr)):]
        iqr = float(np.percentile(t, 75) - np.percentile(t, 25))
        tails.append(t)
        labels.append(f"{d['label']}\n{_episodes(len(t))}, IQR {iqr:.1f}")
    ax.boxplot(tails, tick_labels=labels)
    ax.tick_params(axis="x", labelsize=6)
    ax.set_ylabel("throughput (Mbps)")
    ax.set_title(box_title([len(t) for t in tails]), fontsize=10)
    fig.tight_layout()
    paths.append(out / "fig3b_boxplot.png")
    write_atomic(paths[-1], lambda f: fig.savefig(f, dpi=120, format="png"))
    plt.close(fig)
    # (c) normalised radar chart
    keys = ["throughput_mbps", "urllc_cr", "embb_cr", "jain", "energy_kj"]
    names = ["throughput", "URLLC CR", "eMBB CR", "Jain", "energy eff."]
    vals = np.array([[float(d["summary"].get(k, 0.0)) for k in keys] for d in data])
    norm = np.zeros_like(vals)
    for j, k in enumerate(keys):
        col = vals[:, j]
        if k == "energy_kj":
            pos = col[col > 0]
            norm[:, j] = pos.min() / np.where(col > 0, col, np.inf) if len(pos) else 0.0
        else:
            norm[:, j] = col / col.max() if col.max() > 0 else 0.0
    angles = np.linspace(0, 2 * np.pi, len(keys), endpoint=False)
    fig = plt.figure(figsize=(5.0, 5.0))
    ax = fig.add_subplot(polar=True)
    for i, d in enumerate(data):
        r = np.r_[norm[i], norm[i][:1]]
        a = np.r_[angles, angles[:1]]
        ax.plot(a, r, color=colors[i % len(colors)], label=d["label"])
        ax.fill(a, r, color=colors[i % len(colors)], alpha=0.1)
    ax.set_xticks(angles, names)
    ax.set_ylim(0, 1.0)
    ax.set_title("(c) Normalised performance")
    ax.legend(fontsize=6, loc="lower right", bbox_to_anchor=(1.15, -0.1))
    fig.tight_layout()
    paths.append(out / "fig3c_radar.png")
    write_atomic(paths[-1], lambda f: fig.savefig(f, dpi=120, format="png"))
    plt.close(fig)
    return paths
