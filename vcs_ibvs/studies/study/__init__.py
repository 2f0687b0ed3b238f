"""
The closed-loop study of issue 23: the four laws under dynamics, noise, latency and errors.

``design`` (the tables, their trials and presets), ``start_poses`` (start poses by damped
least-squares IK), ``harness`` (one trial on :mod:`vcs_ibvs.sim.closed_loop`), ``metrics`` (a
trial's figures from its log), ``stats`` (Wilson intervals, McNemar's exact test),
``summary`` (summary.csv and pairs.csv from trials.csv) and ``runner`` (the command line
``vcs_ibvs_study`` on Dask). docs/study.md describes the design.
"""
