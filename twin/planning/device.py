"""Where a learner's networks train (``planning.training.device``).

``cpu`` is the default: the figures in docs/EXPERIMENTS.md are CPU runs, and CUDA's kernels do not
give CPU's numbers bit for bit, so the same seed gives the same run only on the same kind of
device. ``auto`` takes CUDA when torch sees a GPU, else the CPU; ``cuda`` insists on one. The
random streams (exploration, minibatch indices, target noise) stay on the CPU generators either
way, and checkpoints load on any device.
"""

from __future__ import annotations

import torch

from twin.errors import TwinError

DEVICES = ("cpu", "cuda", "auto")


def resolve(name: str) -> torch.device:
    """The torch device that ``planning.training.device = name`` means on this machine."""
    if name == "cpu" or (name == "auto" and not torch.cuda.is_available()):
        return torch.device("cpu")
    if name in ("cuda", "auto"):
        if not torch.cuda.is_available():
            raise TwinError(f"planning.training.device = cuda but torch {torch.__version__} sees no CUDA GPU here; "
                            "use --set device=auto (CUDA when present) or device=cpu")
        return torch.device("cuda")
    raise TwinError(f"planning.training.device = {name!r} is not a device; use one of {', '.join(DEVICES)}")


__all__ = ["DEVICES", "resolve"]
