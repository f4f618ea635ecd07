"""The city: road network, buildings and their mesh."""

from twin.city.model import City

__all__ = ["City"]
