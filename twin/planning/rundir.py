"""The files of one training run: run.json, metrics.jsonl, checkpoints (see twin.planning.train)."""

from __future__ import annotations

import json
import os
import pickle
import zipfile
from pathlib import Path
from typing import Any

import torch

from twin.errors import TwinError
from twin.planning.buffer import ReplayBuffer

FORMAT = 1
KEEP_CHECKPOINTS = 3


class RunDir:
    """The files of one run (module doc)."""

    def __init__(self, out: str | Path) -> None:
        self.root = Path(out)
        self.run_json = self.root / "run.json"
        self.metrics = self.root / "metrics.jsonl"
        self.ckpts = self.root / "checkpoints"

    def read_run(self) -> dict[str, Any]:
        try:
            return json.loads(self.run_json.read_text())
        except FileNotFoundError:
            raise TwinError(f"{self.root}: no run here (run.json is missing); train one with 'twin train'") from None
        except (OSError, ValueError) as e:
            raise TwinError(f"{self.run_json}: unreadable ({e}); restore it or start a new run") from None

    def write_json(self, path: Path, obj: Any) -> None:
        tmp = path.with_name(path.name + ".tmp")
        tmp.write_text(json.dumps(obj, indent=2))
        os.replace(tmp, path)

    def checkpoints(self) -> list[tuple[int, Path]]:
        """(episode, path) of every checkpoint, oldest first."""
        out = []
        for p in self.ckpts.glob("ckpt-*.pt"):
            try:
                out.append((int(p.stem.split("-")[1]), p))
            except (IndexError, ValueError):
                continue
        return sorted(out)

    def read_metrics(self) -> list[dict[str, Any]]:
        if not self.metrics.is_file():
            return []
        rows = []
        for line in self.metrics.read_text().splitlines():
            try:
                rows.append(json.loads(line))
            except ValueError:
                break  # a torn last line from a kill
        return rows

    def truncate_metrics(self, episodes: int) -> None:
        """Keep the records of episodes 1..episodes (what the checkpoint has seen)."""
        rows = [r for r in self.read_metrics() if r.get("episode", 0) <= episodes]
        tmp = self.metrics.with_name(self.metrics.name + ".tmp")
        tmp.write_text("".join(json.dumps(r) + "\n" for r in rows))
        os.replace(tmp, self.metrics)

    def append_metrics(self, record: dict[str, Any]) -> None:
        with open(self.metrics, "a") as f:
            f.write(json.dumps(record) + "\n")
            f.flush()

    def save_checkpoint(self, episode: int, payload: dict[str, Any], buffer: ReplayBuffer | None) -> Path:
        self.ckpts.mkdir(parents=True, exist_ok=True)
        if buffer is not None:
            bpath = self.ckpts / f"buffer-{episode:06d}.npz"
            buffer.save(bpath)
            payload["buffer"] = bpath.name
        path = self.ckpts / f"ckpt-{episode:06d}.pt"
        tmp = path.with_name(path.name + ".tmp")
        with open(tmp, "wb") as f:
            torch.save(payload, f)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
        keep = self.checkpoints()[-KEEP_CHECKPOINTS:]
        for _, p in self.checkpoints()[:-KEEP_CHECKPOINTS]:
            p.unlink(missing_ok=True)
        wanted = {f"buffer-{e:06d}.npz" for e, _ in keep[-1:]}
        for b in self.ckpts.glob("buffer-*.npz"):
            if b.name not in wanted:
                b.unlink(missing_ok=True)
        return path

    def load_checkpoint(self, path: Path) -> dict[str, Any]:
        """A checkpoint's payload, loaded with ``weights_only=True``; TwinError when damaged."""
        try:
            payload = torch.load(path, map_location="cpu", weights_only=True)
        except (OSError, RuntimeError, EOFError, ValueError, KeyError, TypeError, AttributeError,
                pickle.UnpicklingError, zipfile.BadZipFile) as e:
            first = str(e).splitlines()[0] if str(e) else type(e).__name__
            raise TwinError(f"{path}: damaged or foreign checkpoint ({first[:120]}); delete it to resume "
                            "from the previous one") from None
        if not isinstance(payload, dict) or payload.get("format") != FORMAT:
            raise TwinError(f"{path}: not a twin planning checkpoint; delete it to resume from the previous one")
        return payload

    def latest(self) -> tuple[int, Path] | None:
        c = self.checkpoints()
        return c[-1] if c else None
