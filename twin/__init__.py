"""twin: an urban digital twin for multi-UAV millimetre-wave networks."""

from twin.version import __version__


def load_scenario(name_or_path, **kwargs):  # noqa: ANN001, ANN201 - re-exported, documented there
    """Load a scenario by name or path (building it when missing); see twin.scenario.load_scenario."""
    from twin.scenario import load_scenario as _load

    return _load(name_or_path, **kwargs)


__all__ = ["__version__", "load_scenario"]
