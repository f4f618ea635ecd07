"""Visualisation sinks: rerun recordings (.rrd) and a viser web viewer.

The core never imports this package. :mod:`twin.viz.episode` turns the planning env's trace
(:mod:`twin.planning.rollout`) into frames; :mod:`twin.viz.recorder` writes them to a .rrd;
:mod:`twin.viz.viewer` serves them in a browser. rerun and viser are imported only when a sink is
used.
"""

from twin.viz.episode import Episode, Frame, Verification, episode_of, run_episode

__all__ = ["Episode", "Frame", "Verification", "episode_of", "run_episode"]
