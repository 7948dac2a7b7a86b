"""Evaluation: the localization and wall-follower benches, the loop bench and the plots of runs.

Imperative shells around the pure localizer (processes, clocks, progress, figures); nothing the onboard
loop needs on a robot.
"""
