"""The timing scripts, all run by ``make bench``: ``python -m benchmarks.timings.bench_NAME``.

Each prints its numbers only (the development machine is shared and noisy: nothing is asserted but
a script's own checks), beside a baseline measured in the same run where there is one to compare
with; the mesh benchmarks start their own mesh on a free loopback port (benchmarks/harness.py).
"""
