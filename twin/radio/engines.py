"""The LoS engines by name: ``make_los(city, "embree" | "exact")``."""

from __future__ import annotations

from typing import Any, Literal, overload

from twin.city.model import City
from twin.errors import TwinError
from twin.radio.embree import EmbreeLos
from twin.radio.los import LosEngine
from twin.radio.shadows import ShadowLos

ENGINES = ("embree", "exact")
"""The names :func:`make_los` knows: Embree on the mesh, exact shadows on the prisms."""


@overload
def make_los(city: City, engine: Literal["embree"] = "embree", **kwargs: Any) -> EmbreeLos: ...
@overload
def make_los(city: City, engine: Literal["exact"], **kwargs: Any) -> ShadowLos: ...
@overload
def make_los(city: City, engine: str, **kwargs: Any) -> LosEngine: ...


def make_los(city: City, engine: str = "embree", **kwargs: Any) -> LosEngine:
    """The LoS engine ``engine`` ("embree" | "exact") for a City (or any object with ``mesh``,
    ``footprints``, ``heights`` and ``bounds``); ``kwargs`` go to the engine's constructor."""
    if engine == "embree":
        return EmbreeLos(city.mesh, **kwargs)
    if engine == "exact":
        return ShadowLos(city.footprints, city.heights, city.bounds, **kwargs)
    raise TwinError(f"unknown LoS engine {engine!r}; use 'embree' or 'exact'")
