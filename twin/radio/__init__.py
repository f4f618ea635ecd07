"""Radio: line of sight on the city (Embree and exact shadows), the 73 GHz channel, association.

The names below load their module on first use, so that importing one radio module (the LoS
engines, for a scenario) does not compile the channel's loops.
"""

from importlib import import_module
from typing import Any

_EXPORTS = {
    "Association": "twin.radio.association",
    "associate": "twin.radio.association",
    "Channel": "twin.radio.channel",
    "EmbreeLos": "twin.radio.embree",
    "ENGINES": "twin.radio.engines",
    "make_los": "twin.radio.engines",
    "EPS_M": "twin.radio.los",
    "LosEngine": "twin.radio.los",
    "ShadowLos": "twin.radio.shadows",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str) -> Any:
    if name in _EXPORTS:
        return getattr(import_module(_EXPORTS[name]), name)
    raise AttributeError(f"module 'twin.radio' has no attribute {name!r}")
