"""What the viz commands accept besides a scenario name: run folders (with a policy) and .rrd files."""

from __future__ import annotations

from pathlib import Path

from twin.errors import TwinError

RRD_MAGIC = b"RRF2"


def check_rrd(path: str | Path) -> Path:
    """``path`` as an existing, readable .rrd file; TwinError naming the problem otherwise."""
    p = Path(path)
    if not p.is_file():
        raise TwinError(f"{p}: no such recording; check the path or make one with 'twin record NAME --out {p.name}'")
    with p.open("rb") as fh:
        head = fh.read(4)
    if head != RRD_MAGIC:
        raise TwinError(f"{p}: not a rerun recording (corrupt or another format); record it again with 'twin record'")
    return p


def rrd_hint(path: Path) -> str:
    """How to open a recording in Rerun."""
    return (f"{path} is a Rerun recording: open it with 'rerun {path}' (the rerun-sdk's viewer, 0.41), "
            f"or in a browser with 'rerun {path} --web-viewer'; check it with 'rerun rrd verify {path}'")


def check_run_dir(path: str | Path) -> Path:
    """``path`` as a run folder of ``twin train`` holding a policy; TwinError naming the problem otherwise."""
    p = Path(path)
    if not p.exists():
        raise TwinError(f"{p}: no such run folder; give a folder written by 'twin train' or a scenario name")
    if not p.is_dir():
        raise TwinError(f"{p}: not a run folder; give a folder written by 'twin train' or a scenario name")
    if not (p / "run.json").is_file():
        raise TwinError(f"{p}: not a run folder (no run.json); give a folder written by 'twin train'")
    if not any((p / "checkpoints").glob("ckpt-*.pt")):
        raise TwinError(f"{p}: this run folder holds no policy (no checkpoints/ckpt-*.pt); train it with "
                        "'twin train ... --resume' or drop --policy to use the k-means UAVs")
    from twin.planning.rundir import RunDir

    RunDir(p).read_run()  # another tool's run.json is refused here, before anything is built
    return p


def run_scenario_name(run_dir: Path) -> str | None:
    """The scenario a run folder was trained on, as its run.json says."""
    import json

    for name in ("run.json",):
        f = run_dir / name
        if f.is_file():
            try:
                d = json.loads(f.read_text())
            except ValueError:
                raise TwinError(f"{f}: damaged run file; retrain with 'twin train'") from None
            s = d.get("scenario") if isinstance(d, dict) else None
            if isinstance(s, dict):
                s = s.get("name")
            if isinstance(s, str):
                return s
    return None
