"""Plots of rollouts (matplotlib, Agg renderer, no display).

* :mod:`nsrl.viz.data` — a recorded rollout as NumPy arrays (no matplotlib import);
* :mod:`nsrl.viz.scene` — :func:`~nsrl.viz.scene.plot_scene`, the picture of a rollout:
  the env's own scene where one exists, else states and actions against time;
* :mod:`nsrl.viz.car` — the car scene of thesis Figure 1-1;
* :mod:`nsrl.viz.actions` — actions against time, coloured by mode (thesis Figure 6-13);
* :mod:`nsrl.viz.timeseries` — the generic state-and-action plot;
* :mod:`nsrl.viz.figures` — colours, figure creation and saving shared by the plots.

This package module imports nothing, so importing :mod:`nsrl.viz.data` stays cheap.
"""
