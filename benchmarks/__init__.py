"""Measurements of lmd-pgn, run from the repository's root as modules:

- ``benchmarks.timings``: the timing scripts (``bench_*``), every one run by ``make bench``; each
  prints its numbers beside a baseline measured in the same run.
- ``benchmarks.experiments``: the longer measurements run by hand whose results the docs quote
  (``measure_*``, ``ablate_teacher``, ``compare_ppo``, ``table_i_seeds``); each writes its
  results page (``--out``, default ``docs/results/{name}.md``).
- ``benchmarks.harness``: what they share (free ports, a mesh in child processes, timing loops,
  percentiles, ratios); ``benchmarks.page``: the results page of an experiment.

    python -m benchmarks.timings.bench_mesh --n 2000
    python -m benchmarks.experiments.measure_oracle apartment --episodes 500
"""
