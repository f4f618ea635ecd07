"""The files of one training run: run.json, metrics.jsonl, checkpoints (see twin.planning.train).

One writer per folder: a trainer holds ``run.lock`` (an advisory ``flock`` on a file holding its
pid) for as long as it writes. The kernel drops the lock when its process ends however it ends,
so a lock left behind by a killed process is stale and simply taken over.

``metrics.jsonl`` is appended one whole line per ``write`` call. A line torn by a kill or a full
disk costs that line only: readers skip it (and say so), and a resume rewrites the file from the
intact records the checkpoint has seen.
"""

from __future__ import annotations

import errno
import fcntl
import io
import json
import logging
import os
import re
from pathlib import Path
from typing import Any

import torch

from twin.atomic import append_whole, write_bytes
from twin.config import SEED_MAX, to_dict
from twin.errors import TwinError, clipped, shown
from twin.planning.buffer import Replay
from twin.planning.journal import DEMOS, Journal
from twin.planning.journal import NAME as JOURNAL

log = logging.getLogger(__name__)

FORMAT = 3
"""The run format: run.json's ``format`` and every checkpoint's. 3: the learners' keys in the
sub-tables of ``[planning]``. A format-2 folder (the same keys, flat) is read: its configs are
nested on reading (:func:`upgrade_planning`); a folder of format 1 records keys that no longer
exist and is refused."""
READS = (2, 3)
RENAMED = {"sac_alpha_lr": "sac.alpha_lr", "sac_alpha_init": "sac.alpha_init",
           "sac_target_entropy": "sac.target_entropy", "bo_trials": "bo.trials", "bo_episodes": "bo.episodes",
           "bo_eval_episodes": "bo.eval_episodes"}
"""Format 2's names of the keys that format 3 renames in their sub-table."""


def upgrade_planning(flat: dict[str, Any]) -> dict[str, Any]:
    """A format-2 ``[planning]`` dict (one flat table) in format 3's nested form."""
    from twin.planning import nest

    return nest({RENAMED.get(k, k): v for k, v in flat.items()}, "run.json")
KEEP_CHECKPOINTS = 3
LOCK_NAME = "run.lock"
# run.json keys every twin run has, with their types; then the keys a run may have, with theirs
RUN_KEYS = {"format": int, "algo": str, "seed": int, "scenario": str, "config": dict}
RUN_OPTIONAL: dict[str, type | tuple[type, ...]] = {
    "scenario_ref": str, "scenario_hash": str, "episodes": int, "scenario_config": dict, "scenario_defaults": dict,
    "created_unix": (int, float)}
# checkpoint payload keys and types (``due`` and ``buffer`` may be absent)
CKPT_KEYS: dict[str, type | tuple[type, ...]] = {
    "algo": str, "seed": int, "episode": int, "total_steps": int, "n_agents": int, "obs_dim": int, "state_dim": int,
    "config": dict, "agent": dict, "weights": dict}
CKPT_OPTIONAL: dict[str, type | tuple[type, ...]] = {"due": int, "journal": int, "demos": int, "buffer": str}
"""``journal``: the transitions the replay's ring had taken (its journal); ``demos``: those its
demonstrations had (theirs, with a teacher); ``buffer``: the ``.npz`` of the buffer that
checkpoints written before the journal name instead."""
BUFFER_NAME = re.compile(r"^buffer-\d{6}\.npz$")


class RunDir:
    """The files of one run (module doc)."""

    def __init__(self, out: str | Path) -> None:
        self.root = Path(out)
        self.run_json = self.root / "run.json"
        self.metrics = self.root / "metrics.jsonl"
        self.ckpts = self.root / "checkpoints"
        self.lock_path = self.root / LOCK_NAME
        self.journal = Journal(self.ckpts / JOURNAL)
        self.demo_journal = Journal(self.ckpts / DEMOS)
        self._lock_fd: int | None = None
        self.torn_lines: list[int] = []  # 1-based numbers of the lines the last read_metrics skipped

    # ------------------------------------------------------------------ the one writer
    def lock(self) -> None:
        """Become the folder's only writer (creating the folder); TwinError naming the holder when
        another live process writes it."""
        if self._lock_fd is not None:
            return
        if self.root.exists() and not self.root.is_dir():
            raise TwinError(f"--out {self.root}: is a file, not a folder; choose another --out")
        try:
            self.root.mkdir(parents=True, exist_ok=True)
        except OSError as e:
            raise TwinError(f"--out {self.root}: cannot create the run folder ({e.strerror}); choose a writable "
                            "--out") from None
        for _ in range(10):
            try:
                fd = os.open(self.lock_path, os.O_RDWR | os.O_CREAT, 0o644)
            except OSError as e:
                raise TwinError(f"--out {self.root}: cannot write in the run folder ({e.strerror}); choose a "
                                "writable --out") from None
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except OSError as e:
                holder = _read_pid(fd)
                os.close(fd)
                if e.errno in (errno.EWOULDBLOCK, errno.EAGAIN, errno.EACCES):
                    who = f"process {holder}" if holder else "another process"
                    raise TwinError(f"{self.root} is being written by {who} (lock {self.lock_path}); wait for it to "
                                    "finish or stop it, or choose another --out") from None
                raise TwinError(f"{self.lock_path}: cannot lock the run folder ({e.strerror}); put the run on a "
                                "local disk") from None
            # the file may have been removed by its last holder between open and flock: lock the one in place
            try:
                same = os.path.samestat(os.fstat(fd), os.stat(self.lock_path))
            except FileNotFoundError:
                same = False
            if not same:
                os.close(fd)
                continue
            stale = _read_pid(fd)
            if stale and stale != os.getpid():
                log.debug("%s: taking over the stale lock of process %s", self.lock_path, stale)
            os.ftruncate(fd, 0)
            os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
            self._lock_fd = fd
            self._remove_temporaries()
            return
        raise TwinError(f"{self.lock_path}: the lock keeps changing hands; try again")

    def _remove_temporaries(self) -> None:
        """Remove the temporary files of a run's writes that a killed writer left (only the lock holder
        writes here, so every one is stale): ``.NAME.PID.tmp`` of the run's own files, and the older
        ``NAME.tmp`` / ``NAME.tmp.npz``. A folder that holds no run is left alone."""
        if not self.run_json.is_file():
            return
        ours = re.compile(r"^\.?(run\.json|metrics\.jsonl|bo\.json|fit\.json|evaluation[\w-]*\.json|ckpt-\d+\.pt"
                          r"|buffer-\d+\.npz|buffer\.journal|demos\.journal)(\.\d+\.tmp|\.tmp|\.tmp\.npz)$")
        for folder in (self.root, self.ckpts):
            for p in folder.glob("*tmp*"):
                if ours.match(p.name) and p.is_file() and not p.is_symlink():
                    log.debug("%s: removing a stale temporary file", p)
                    p.unlink(missing_ok=True)

    def unlock(self) -> None:
        """Stop being the writer (the lock file goes with it)."""
        if self._lock_fd is None:
            return
        try:
            self.lock_path.unlink(missing_ok=True)
        except OSError:
            pass
        os.close(self._lock_fd)
        self._lock_fd = None

    @property
    def locked(self) -> bool:
        return self._lock_fd is not None

    def holder(self) -> int | None:
        """The pid of a live process writing this folder, or None."""
        try:
            fd = os.open(self.lock_path, os.O_RDONLY)
        except OSError:
            return None
        try:
            try:
                fcntl.flock(fd, fcntl.LOCK_SH | fcntl.LOCK_NB)
            except OSError:
                return _read_pid(fd) or -1
            fcntl.flock(fd, fcntl.LOCK_UN)
            return None
        finally:
            os.close(fd)

    # ------------------------------------------------------------------ run.json
    def read_run(self) -> dict[str, Any]:
        """run.json, checked to be a twin training run's; TwinError naming the problem otherwise."""
        try:
            run = json.loads(self.run_json.read_text(encoding="utf-8"))
        except FileNotFoundError:
            raise TwinError(f"{self.root}: no run here (run.json is missing); train one with 'twin train'") from None
        except IsADirectoryError:
            raise TwinError(f"{self.run_json}: is a folder, not a twin run; point at a folder written by "
                            "'twin train'") from None
        except (OSError, ValueError) as e:
            raise TwinError(f"{self.run_json}: unreadable ({str(e)[:120]}); restore it or start a new run") from None
        if not isinstance(run, dict):
            raise TwinError(f"{self.run_json}: not a twin training run (not a JSON object); point at a folder "
                            "written by 'twin train'")
        for key, typ in RUN_KEYS.items():
            v = run.get(key)
            if not isinstance(v, typ) or isinstance(v, bool):
                what = f"no {key!r}" if key not in run else f"{key} = {str(v)[:40]!r}"
                raise TwinError(f"{self.run_json}: not a twin training run ({what}); point at a folder written by "
                                "'twin train'")
        if run["format"] < READS[0]:
            ref = run.get("scenario_ref") if isinstance(run.get("scenario_ref"), str) else run["scenario"]
            eps = run.get("episodes") if isinstance(run.get("episodes"), int) else "N"
            raise TwinError(f"run folder {self.root} was written by an older twin (run format {run['format']}, this "
                            f"twin reads {FORMAT}); retrain it with 'twin train {clipped(ref, 80)} --algo "
                            f"{clipped(run['algo'], 30)} --seed {run['seed']} --episodes {eps} --out NEW_FOLDER'")
        if run["format"] not in READS:
            raise TwinError(f"{self.run_json}: run format {run['format']} (this twin reads {FORMAT}); read it with the "
                            "twin that wrote it, or train it again with this one")
        if run["format"] == 2:
            run = self._upgrade(run)
        bad = _bad_field(run, RUN_OPTIONAL, optional=True)
        if bad is None and not 0 <= run["seed"] <= SEED_MAX:
            bad = "seed"
        if bad is None and "episodes" in run and run["episodes"] < 1:
            bad = "episodes"
        if bad is not None:
            raise TwinError(f"{self.run_json}: not a twin training run ({bad} = {shown(run.get(bad), 40)}); point at a "
                            "folder written by 'twin train'")
        return run

    def _upgrade(self, run: dict[str, Any]) -> dict[str, Any]:
        """A format-2 run.json in format 3's form (its configs nested); the file is rewritten as such
        when the run is resumed."""
        run = {**run, "format": FORMAT}
        try:
            run["config"] = upgrade_planning(run["config"])
            for key in ("scenario_config", "scenario_defaults"):
                if isinstance(run.get(key), dict) and isinstance(run[key].get("planning"), dict):
                    run[key] = {**run[key], "planning": upgrade_planning(run[key]["planning"])}
        except TwinError as e:
            raise TwinError(f"{self.run_json}: a format-2 config this twin cannot read ({e}); train it again with "
                            "this twin") from None
        return run

    def check_world(self, run: dict[str, Any], scfg: Any) -> None:
        """Refuse to go on with ``run`` in a world other than the one it was trained in: every key of
        the scenario's config (network ... planning, whatever fields the config classes have) and the
        bundle hash (which also covers the files the scenario reads)."""
        stored = run.get("scenario_config")
        if not isinstance(stored, dict) or not isinstance(run.get("scenario_hash"), str):
            raise TwinError(f"{self.run_json}: holds no scenario_config or scenario_hash to check the world against; "
                            "start a new run in another --out")
        then_defaults = run.get("scenario_defaults")
        now_defaults = plain_config(type(scfg)())
        for key, was, now in config_differences(stored, plain_config(scfg), now_defaults):
            by_code = isinstance(then_defaults, dict) and _lookup(then_defaults, key) == was \
                and _lookup(now_defaults, key) == now
            if key.startswith("planning.") and (by_code or not isinstance(then_defaults, dict)):
                continue  # twin's default moved, not the file; the run keeps its own planning config
            why = " (twin's default changed)" if by_code else ""
            raise TwinError(f"{self.root} was trained with {key} = {shown(was)}, the scenario now has {shown(now)}{why}; "
                            f"resume on the config it was trained with (set {key} = {shown(was)}) or start a new run "
                            "in another --out")
        if run.get("scenario_hash") != scfg.build_hash():
            raise TwinError(f"{self.root} was trained on scenario {shown(run['scenario'])} with bundle "
                            f"{shown(run.get('scenario_hash'), 40)}, which now builds as {scfg.build_hash()} (its input files "
                            "changed); resume on the scenario it was trained with or start a new run in another --out")

    def write_json(self, path: Path, obj: Any) -> None:
        write_bytes(path, json.dumps(obj, indent=2).encode())

    def checkpoints(self) -> list[tuple[int, Path]]:
        """(episode, path) of every checkpoint, oldest first."""
        out = []
        for p in self.ckpts.glob("ckpt-*.pt"):
            try:
                out.append((int(p.stem.split("-")[1]), p))
            except (IndexError, ValueError):
                continue
        return sorted(out)

    # ------------------------------------------------------------------ metrics.jsonl
    def read_metrics(self) -> list[dict[str, Any]]:
        """The intact episode records in file order; torn or foreign lines are skipped (their numbers
        in ``torn_lines``)."""
        self.torn_lines = []
        if not self.metrics.is_file():
            return []
        rows = []
        with open(self.metrics, "rb") as f:
            for i, raw in enumerate(f, 1):
                row = _record(raw)
                torn = row is None
                if torn:  # a torn prefix, then (on the same line) the record written after it
                    row = _record_after_torn_prefix(raw)
                if row is not None:
                    rows.append(row)
                if torn and raw.strip():
                    self.torn_lines.append(i)
        if self.torn_lines:
            log.warning("%s: skipped damaged line%s %s", self.metrics, "s" * (len(self.torn_lines) > 1),
                        ", ".join(map(str, self.torn_lines[:10])))
        return rows

    def truncate_metrics(self, episodes: int) -> None:
        """Rewrite metrics.jsonl as the intact records of episodes 1..episodes (what the checkpoint has
        seen), one per episode, in order. Records after the checkpoint are dropped with a warning:
        those episodes are trained again, deterministically."""
        rows = self.read_metrics()
        keep: dict[int, dict[str, Any]] = {}
        later = sorted({r["episode"] for r in rows if r["episode"] > episodes})
        for r in rows:
            if r["episode"] <= episodes:
                keep.setdefault(r["episode"], r)
        missing = [e for e in range(1, episodes + 1) if e not in keep]
        if len(missing) > len(self.torn_lines):  # more than torn lines can have cost: not this run's metrics
            raise TwinError(f"{self.metrics}: holds {episodes - len(missing)} of the {episodes} episode records the "
                            f"last checkpoint has trained ({len(self.torn_lines)} lines torn); restore the run's "
                            "metrics.jsonl or delete the checkpoints to train it again")
        if later:
            log.warning("%s: episode%s %s come after the last checkpoint (episode %d) and are trained again",
                        self.metrics, "s" * (len(later) > 1), _span_text(later), episodes)
        if missing:
            log.warning("%s: the record%s of episode%s %s %s lost (damaged); the run goes on from episode %d",
                        self.metrics, "s" * (len(missing) > 1), "s" * (len(missing) > 1), _span_text(missing),
                        "are" if len(missing) > 1 else "is", episodes + 1)
        text = "".join(json.dumps(keep[e]) + "\n" for e in sorted(keep))
        if self.metrics.is_file() and self.metrics.read_bytes() == text.encode():
            return
        write_bytes(self.metrics, text.encode())

    def append_metrics(self, record: dict[str, Any]) -> None:
        """Append one record as one whole line, in one write (after a newline if the file ends torn)."""
        line = (json.dumps(record) + "\n").encode()
        append_whole(self.metrics, lambda size: b"\n" + line if size and _last_byte(self.metrics, size) != b"\n"
                     else line, create=True)

    def save_checkpoint(self, episode: int, payload: dict[str, Any], buffer: Replay | None) -> Path:
        """Write checkpoint ``episode``: the replay's new transitions onto the journals first, then
        the payload naming how many each holds; the last ``KEEP_CHECKPOINTS`` stay."""
        self.ckpts.mkdir(parents=True, exist_ok=True)
        if buffer is not None:
            payload["journal"] = self.journal.append(buffer.online)
            if buffer.demos is not None:
                payload["demos"] = self.demo_journal.append(buffer.demos)
        path = self.ckpts / f"ckpt-{episode:06d}.pt"
        blob = io.BytesIO()  # torch's own writer reports a full disk as a RuntimeError without the path
        torch.save(payload, blob)
        write_bytes(path, blob.getvalue())
        for _, p in self.checkpoints()[:-KEEP_CHECKPOINTS]:
            p.unlink(missing_ok=True)
        for b in self.ckpts.glob("buffer-*.npz"):  # a buffer of the format before the journal, now superseded
            b.unlink(missing_ok=True)
        return path

    def load_checkpoint(self, path: Path) -> dict[str, Any]:
        """A checkpoint's payload, loaded with ``weights_only=True``; TwinError when damaged."""
        try:
            payload = torch.load(path, map_location="cpu", weights_only=True)
        except MemoryError:
            raise TwinError(f"{path}: damaged or foreign checkpoint (it asks for more memory than there is); "
                            "delete it to resume from the previous one") from None
        except Exception as e:  # noqa: BLE001 - whatever a damaged file makes torch raise, it is the same problem
            first = str(e).splitlines()[0] if str(e) else type(e).__name__
            raise TwinError(f"{path}: damaged or foreign checkpoint ({first[:120]}); delete it to resume "
                            "from the previous one") from None
        if not isinstance(payload, dict) or payload.get("format") not in READS:
            raise TwinError(f"{path}: not a twin planning checkpoint; delete it to resume from the previous one")
        bad = _bad_field(payload, CKPT_KEYS) or _bad_field(payload, CKPT_OPTIONAL, optional=True)
        if bad is None:
            named = next((e for e, p in self.checkpoints() if p == path), payload["episode"])
            checks = {"episode": payload["episode"] == named and payload["episode"] >= 0,
                      "total_steps": payload["total_steps"] >= 0, "due": payload.get("due", 0) >= 0,
                      "n_agents": payload["n_agents"] >= 1, "obs_dim": payload["obs_dim"] >= 1,
                      "state_dim": payload["state_dim"] >= 1,
                      "journal": payload.get("journal", 0) >= 0, "demos": payload.get("demos", 0) >= 0,
                      "buffer": BUFFER_NAME.match(payload.get("buffer", "buffer-000000.npz")) is not None}
            bad = next((k for k, ok in checks.items() if not ok), None)
        if bad is not None:
            raise TwinError(f"{path}: damaged or foreign checkpoint ({bad} = {shown(payload.get(bad), 40)}); delete it "
                            "to resume from the previous one")
        return payload

    def latest(self) -> tuple[int, Path] | None:
        c = self.checkpoints()
        return c[-1] if c else None


def _bad_field(d: dict[str, Any], types: dict[str, type | tuple[type, ...]], optional: bool = False) -> str | None:
    """The first key of ``types`` whose value in ``d`` has another type (bools are not numbers); a
    missing key counts unless ``optional``."""
    for key, typ in types.items():
        if key not in d and optional:
            continue
        v = d.get(key)
        if not isinstance(v, typ) or isinstance(v, bool):
            return key
    return None


def _record(raw: bytes) -> dict[str, Any] | None:
    """One metrics line as an episode record (a JSON object with an ``episode`` >= 1), else None."""
    try:
        row = json.loads(raw)
    except ValueError:
        return None
    ep = row.get("episode") if isinstance(row, dict) else None
    return row if isinstance(ep, int) and not isinstance(ep, bool) and ep >= 1 else None


def _record_after_torn_prefix(raw: bytes) -> dict[str, Any] | None:
    """The last whole record on a line that starts with a torn one (a write cut short, then the next
    record appended after it): the bytes from the last ``{"episode"`` that parse to the line's end."""
    at = raw.rfind(b'{"episode"')
    while at > 0:
        row = _record(raw[at:])
        if row is not None:
            return row
        at = raw.rfind(b'{"episode"', 0, at)
    return None


def _read_pid(fd: int) -> int | None:
    try:
        text = os.pread(fd, 32, 0).decode("ascii", "replace").strip()
        return int(text) if text.isdigit() else None
    except OSError:
        return None


def _last_byte(path: Path, size: int) -> bytes:
    with open(path, "rb") as f:
        f.seek(size - 1)
        return f.read(1)


def _span_text(episodes: list[int]) -> str:
    if len(episodes) > 2 and episodes[-1] - episodes[0] == len(episodes) - 1:
        return f"{episodes[0]}-{episodes[-1]}"
    return ", ".join(map(str, episodes[:10])) + (" ..." if len(episodes) > 10 else "")


def plain_config(cfg: Any) -> dict[str, Any]:
    """A config dataclass as it reads back from run.json (plain JSON data, internal fields dropped)."""
    return json.loads(json.dumps(to_dict(cfg)))


def config_differences(stored: dict[str, Any], now: dict[str, Any], defaults: dict[str, Any],
                       prefix: str = "") -> list[tuple[str, Any, Any]]:
    """Every key (dotted, in field order) whose value differs between a run's stored config and the
    config now, as (key, stored value, value now). A key the stored config lacks (a field added
    since) counts as its default; a key only the stored one has is skipped."""
    out = []
    for key, value in now.items():
        name = f"{prefix}{key}"
        dflt = defaults.get(key) if isinstance(defaults, dict) else None
        was = stored.get(key, dflt)
        if isinstance(value, dict) and isinstance(was, dict):
            out += config_differences(was, value, dflt if isinstance(dflt, dict) else {}, f"{name}.")
        elif was != value:
            out.append((name, was, value))
    return out


def _lookup(d: Any, dotted: str) -> Any:
    for part in dotted.split("."):
        d = d.get(part) if isinstance(d, dict) else None
    return d
