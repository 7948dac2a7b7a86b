"""Evaluation: the localization and wall-follower benches, the loop bench, the plots of runs, the tuning
studies (``tuning``, optuna) and where the runs execute (``cluster``: local processes or a Dask cluster).

Imperative shells around the pure localizer (processes, clusters, databases, clocks, progress, figures);
nothing the onboard loop needs on a robot.
"""
