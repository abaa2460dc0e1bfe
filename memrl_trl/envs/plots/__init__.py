"""Each family's own figures, one module per family (:mod:`~memrl_trl.envs.plots.grid`,
:mod:`~memrl_trl.envs.plots.point`).

The env's ``plot_run`` (:class:`~memrl_trl.envs.family.SupportsFigures`) imports its module when it is called, so
importing an env never imports matplotlib. The figures every run gets whatever its family (return against the inner
step k and over meta-iterations) and the drawing helpers these modules share are in :mod:`memrl_trl.plotting`.
This package imports nothing itself.
"""
