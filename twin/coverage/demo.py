"""`twin demo` stage: verify the URLLC users of one decision step with PIS against the exact P_f."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from twin.atomic import write_atomic
from twin.coverage.cases import decision_steps
from twin.coverage.predictor import load_predictor
from twin.coverage.verify import checkpoint_path, run_verify


def demo_stage(scenario: Any, out_dir: Path, quick: bool) -> dict:
    """Train the predictor when the bundle has none, verify one step (fleet UAVs and each user's
    own nearby UAVs) with PIS, uniform MC and exact, and draw two figures into ``out_dir``."""
    scn = scenario
    path = checkpoint_path(scn)
    trained = False
    if not path.is_file():
        from twin.coverage.train import train_predictor

        pred, _ = train_predictor(scn, epochs=1 if quick else 5, hidden=32 if quick else 128)
        if quick:
            path = Path(out_dir) / "predictor-quick.pt"  # a quick model never lands in the bundle
        pred.save(path)
        trained = True
    load_predictor(path, scenario=scn, hint=scn.config.name)
    step = min(10, len(decision_steps(scn)) - 1)
    for method in ("pis", "uniform"):  # the first call compiles the loops: time warm ones, as a planner runs them
        run_verify(scn, method=method, step=step, uavs="near", checkpoint=path, compare=False)
    res = {}
    for method in ("pis", "uniform", "exact"):
        res[method] = run_verify(scn, method=method, step=step, uavs="near", checkpoint=path,
                                 compare=method != "exact")
    p = {k: np.array([r["p_fail"] for r in v["users"]]) for k, v in res.items()}
    figs = _figures(scn, res, p, Path(out_dir))
    s = res["pis"]["summary"]
    return {"step": step, "cases": s["users"], "predictor": str(path) + (" (trained now)" if trained else ""),
            "pis_mean_abs_error": float(np.abs(p["pis"] - p["exact"]).mean()),
            "uniform_mean_abs_error": float(np.abs(p["uniform"] - p["exact"]).mean()),
            "pis_qu_agreement": s.get("qu_agreement"), "uniform_qu_agreement": res["uniform"]["summary"].get("qu_agreement"),
            "pis_latency_us_per_user": s["latency_us_per_user"],
            "uniform_latency_us_per_user": res["uniform"]["summary"]["latency_us_per_user"],
            "covered_exact": res["exact"]["summary"]["covered"], "figures": ", ".join(figs)}


def _figures(scn: Any, res: dict, p: dict, out: Path) -> list[str]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import shapely

    out.mkdir(parents=True, exist_ok=True)
    names = []
    fig, ax = plt.subplots(figsize=(4.5, 4.5))
    se = np.array([r["std_err"] for r in res["pis"]["users"]])
    ax.errorbar(p["exact"], p["pis"], yerr=2 * se, fmt="o", ms=3, label="PIS N=100 (±2 SE)")
    ax.plot(p["exact"], p["uniform"], "x", ms=4, label="uniform N=100")
    ax.plot([0, 1], [0, 1], "k:", lw=1)
    ax.set_xlabel("exact P_f")
    ax.set_ylabel("estimate")
    ax.legend(fontsize=8)
    fig.tight_layout()
    write_atomic(out / "coverage_pis_vs_exact.png", lambda f: fig.savefig(f, dpi=120, format="png"))
    plt.close(fig)
    names.append("coverage_pis_vs_exact.png")
    # one user's mobility disc, the UAV's shadow and the exact NLoS share
    rows = res["exact"]["users"]
    i = int(np.argmax([0 < r["p_fail"] < 1 for r in rows])) if rows else 0
    if rows:
        r = rows[i]
        c, rad = np.array(r["center_m"]), r["radius_m"]
        shadow = scn.los_engine("exact").shadow(np.array(r["uav_m"]), r["user_height_m"])
        box = shapely.box(*(c - 2 * rad), *(c + 2 * rad))
        fig, ax = plt.subplots(figsize=(4.5, 4.5))
        for g in getattr(shapely.intersection(shadow, box), "geoms", [shapely.intersection(shadow, box)]):
            if isinstance(g, shapely.Polygon) and not g.is_empty:
                ax.fill(*g.exterior.xy, color="0.7", lw=0)
        t = np.linspace(0, 2 * np.pi, 200)
        ax.plot(c[0] + rad * np.cos(t), c[1] + rad * np.sin(t), "b-", lw=1)
        ax.plot(*c, "b.", ms=6)
        ax.set_aspect("equal")
        ax.set_title(f"user {r['user']}: exact P_f = {r['p_fail']:.3g}", fontsize=9)
        fig.tight_layout()
        write_atomic(out / "coverage_disc_shadow.png", lambda f: fig.savefig(f, dpi=120, format="png"))
        plt.close(fig)
        names.append("coverage_disc_shadow.png")
    return names
