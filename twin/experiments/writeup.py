"""EXPERIMENTS.md from a finished grid: means with 95% confidence intervals, the ablation, figures."""

from __future__ import annotations

import json
import math
from collections import defaultdict
from pathlib import Path
from typing import Any

import numpy as np

from twin.errors import TwinError
from twin.experiments.grid import ABLATION, METHODS, PLANNERS

METRICS = (  # (key, column title, decimals)
    ("throughput_mbps", "Throughput (Mbps)", 1),
    ("urllc_cr", "URLLC CR (%)", 1),
    ("urllc_cr_continuous", "URLLC CR continuous (%)", 1),
    ("embb_cr", "eMBB CR (%)", 1),
    ("energy_kj", "Energy (kJ)", 1),
    ("jain", "Jain's index", 3),
    ("coverage_gap", "Coverage gap (%)", 2),
)

PAPER = {  # the paper's Performance Comparison table (Table II)
    "maddpg-pis": (3127.85, 74.1, 61.7, 116.1, 0.71),
    "maddpg-bo": (2906.49, 64.0, 59.8, 123.6, 0.61),
    "sac": (2724.62, 63.8, 51.5, 130.3, 0.59),
    "maddpg": (2563.03, 55.2, 51.5, 92.1, 0.52),
}
PAPER_ABLATION = {  # Table III: throughput, URLLC CR, Var x 1e-5, latency ms
    "PIS alpha=0.6, N=100": (3097, 72, 5.2, 0.57),
    "PIS alpha=0.9, N=100": (2219, 50.6, 29.8, 0.42),
    "PIS alpha=0.3, N=100": (2376, 52.8, 19.1, 0.64),
    "Uniform N=1000": (2998, 68.1, 4.8, 11),
}


def mean_ci(values: list[float]) -> tuple[float, float]:
    """Mean and the half-width of its 95% Student-t confidence interval (nan for one value)."""
    x = np.asarray(values, dtype=float)
    if len(x) == 0:
        return math.nan, math.nan
    if len(x) == 1:
        return float(x[0]), math.nan
    from scipy.stats import t

    return float(x.mean()), float(t.ppf(0.975, len(x) - 1) * x.std(ddof=1) / math.sqrt(len(x)))


def fmt(m: float, h: float, d: int) -> str:
    if math.isnan(m):
        return "–"
    return f"{m:.{d}f}" if math.isnan(h) else f"{m:.{d}f} ± {h:.{d}f}"


def load_results(out: Path) -> list[dict[str, Any]]:
    """Every finished run's result.json; TwinError naming one that is not a result."""
    out_rows = []
    for p in sorted((out / "runs").glob("*/result.json")):
        try:
            r = json.loads(p.read_text())
            if not isinstance(r, dict) or not isinstance(r.get("job"), dict) or not isinstance(r.get("metrics"), dict):
                raise ValueError("not a run result")
        except ValueError as e:
            raise TwinError(f"{p}: damaged ({str(e)[:60]}); delete its run folder and resume the grid to run it "
                            "again") from None
        out_rows.append(r)
    return out_rows


def figure_runs(results: list[dict[str, Any]], out: Path, scenario: str) -> tuple[list[Path], list[str]]:
    """Fig. 3's runs: seed 0 of every learner and k-means on ``scenario``'s comparison (in the
    tables' order), as run folders under ``out`` and their legend names. The scenario comes from
    each job, not from the folder name (``manhattan`` is a prefix of ``manhattan-sparse``); the
    other planners play one episode, a point on Fig. 3 (a) and (b)."""
    from twin.planning.report import NAMES

    picked = {r["job"]["algo"]: r["id"] for r in results
              if r["job"]["group"] == "comparison" and r["job"]["scenario"] == scenario and r["job"]["seed"] == 0
              and (r["job"]["algo"] not in PLANNERS or r["job"]["algo"] == "kmeans")}
    algos = [a for a in METHODS if a in picked]
    return [out / "runs" / picked[a] / "train" for a in algos], [NAMES.get(a, a) for a in algos]


def comparison_table(results: list[dict[str, Any]], scenario: str) -> tuple[str, dict[str, dict[str, tuple]]]:
    rows: dict[str, dict[str, list[float]]] = defaultdict(lambda: defaultdict(list))
    for r in results:
        j = r["job"]
        if j["group"] == "comparison" and j["scenario"] == scenario:
            for key, _, _ in METRICS:
                rows[j["algo"]][key].append(r["metrics"][key])
    lines = ["| Method | seeds | " + " | ".join(t for _, t, _ in METRICS) + " |",
             "|---|---|" + "---|" * len(METRICS)]
    summary: dict[str, dict[str, tuple]] = {}
    for algo in METHODS:
        if algo not in rows:
            continue
        cells, summary[algo] = [], {}
        for key, _, d in METRICS:
            m, h = mean_ci(rows[algo][key])
            summary[algo][key] = (m, h)
            cells.append(fmt(m, h, d))
        lines.append(f"| {algo} | {len(rows[algo]['jain'])} | " + " | ".join(cells) + " |")
    return "\n".join(lines), summary


def ablation_table(results: list[dict[str, Any]], scenario: str, estimator: dict[str, dict] | None) -> str:
    rows: dict[str, dict[str, list[float]]] = defaultdict(lambda: defaultdict(list))
    for r in results:
        j = r["job"]
        if j["scenario"] != scenario or j["algo"] != "maddpg-pis":
            continue
        label = j["label"] or ABLATION[0][0]
        if j["group"] == "comparison" or j["group"] == "ablation":
            for key in ("throughput_mbps", "urllc_cr"):
                rows[label][key].append(r["metrics"][key])
    lines = ["| Configuration | Throughput (Mbps) | URLLC CR (%) | Var(P_f) (x1e-5) | Latency per user (us) | "
             "paper: thr / CR / Var / ms |", "|---|---|---|---|---|---|"]
    for label, _, _ in ABLATION:
        if label not in rows:
            continue
        thr, cr = mean_ci(rows[label]["throughput_mbps"]), mean_ci(rows[label]["urllc_cr"])
        est = (estimator or {}).get(label, {})
        var = est.get("variance")
        lat = est.get("latency_us_per_user")
        p = PAPER_ABLATION[label]
        lines.append(f"| {label} | {fmt(*thr, 1)} | {fmt(*cr, 1)} | "
                     f"{'–' if var is None else f'{var * 1e5:.2f}'} | {'–' if lat is None else f'{lat:.1f}'} | "
                     f"{p[0]} / {p[1]} / {p[2]} / {p[3]} |")
    return "\n".join(lines)


def paper_rows() -> str:
    lines = ["| Method (paper) | Throughput (Mbps) | URLLC CR (%) | eMBB CR (%) | Energy (kJ) | Jain's index |",
             "|---|---|---|---|---|---|"]
    for algo, v in PAPER.items():
        lines.append(f"| {algo} | " + " | ".join(str(x) for x in v) + " |")
    return "\n".join(lines)
