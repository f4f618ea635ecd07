"""Visualisation sinks: rerun recordings (.rrd) and a viser web viewer.

The core never imports this package. :mod:`twin.viz.episode` turns a scenario (and a pilot for
the UAVs) into frames; :mod:`twin.viz.recorder` writes them to a .rrd; :mod:`twin.viz.viewer`
serves them in a browser. rerun and viser are imported only when a sink is used.
"""

from twin.viz.episode import CentroidPilot, Episode, Frame, Verification, run_episode

__all__ = ["CentroidPilot", "Episode", "Frame", "Verification", "run_episode"]
