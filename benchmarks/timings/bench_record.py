"""What recording costs: an evaluation with its episodes recorded to MCAP against the same without.

A router, a simulator and an oracle (``lmdpgn serve sim|oracle --workspace apartment``) as
processes on a free loopback port, and this process as the evaluator: ``evaluate``
(services/evaluate/episodes.py) scores ``--episodes`` test episodes of ``--steps`` steps, once
with ``recorder=None`` (the default: nothing is recorded, nothing rendered) and once with an
``EpisodeRecorder`` (services/record/recorder.py) recording every one of them. Rounds alternate
off and on with the same seed, and their records are checked equal (recording changes no
result). Planners: ``random`` and ``oracle``, which see no images, so that each recorded step also
asks ``sim/{ws}/render`` for both (first-person 64 x 64 and local map 51 x 51): the dearest case.
A student, which sees its local maps, pays for one kind only. Printed: milliseconds per
episode-step off and on, and their ratio, per planner, and the recording's bytes per step.

Measured here (2 cores shared with other work, load 3.5-4.6): every episode recorded, about 1.2-1.5 ms
per recorded step, 2.0 x off for random (0.8-1.4 ms per step without) and 1.3 x for the oracle;
the first 3 of 32 recorded, 1.2 x and 1.1 x. Most of it is the simulator rendering both images.

    python -m benchmarks.timings.bench_record [--episodes 8] [--steps 50] [--rounds 4] [--recorded K]
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

from benchmarks import harness

WS = "apartment"
PREFIX = "benchrecord"


def one(session, planner_name: str, episodes: int, steps: int, seed: int, recording: Path | None, info,
        recorded: int | None = None) -> tuple[int, float, list]:
    """One evaluation, the first ``recorded`` episodes (all: None) recorded to ``recording``:
    (episode-steps, seconds, records)."""
    from services.evaluate.episodes import OraclePlanner, RandomPlanner, evaluate
    from services.record.recorder import EpisodeRecorder

    planner = RandomPlanner(seed=seed) if planner_name == "random" else OraclePlanner(session, WS, PREFIX)
    recorder = EpisodeRecorder(recording, info, episodes=recorded or episodes) if recording is not None else None
    t0 = time.perf_counter()
    try:
        _, records = evaluate(session, WS, planner, episodes, seed, steps, PREFIX, recorder=recorder)
    finally:
        if recorder is not None:
            recorder.close()
    return sum(r["steps"] for r in records), time.perf_counter() - t0, records


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], allow_abbrev=False)
    ap.add_argument("--episodes", type=int, default=8, help="test episodes per evaluation, all recorded when on (default 8)")
    ap.add_argument("--steps", type=int, default=50, help="step limit (default 50, the paper's)")
    ap.add_argument("--recorded", type=int, default=0, help="episodes recorded when on, the first ones (default 0: all; the "
                    "demo records 3 of 200)")
    ap.add_argument("--rounds", type=int, default=4, help="evaluations per planner and setting, interleaved (default 4)")
    a = ap.parse_args()

    from protocol import keys
    from protocol.sim import InfoRequest
    from services.mesh.runtime import ask

    same = True
    with harness.mesh_processes([WS], ["sim", "oracle"], prefix=PREFIX) as mesh, mesh.session(["sim", "oracle"]) as client, \
            tempfile.TemporaryDirectory() as tmp:
        info = ask(client, keys.SIM_INFO, InfoRequest(include_grid=True), timeout=30.0, prefix=PREFIX, workspace=WS)
        rows, sizes = [], []
        for planner in ("random", "oracle"):
            one(client, planner, 2, 3, 0, Path(tmp) / "warm.mcap", info)  # warm-up: imports, caches, the first connections
            totals = {False: [0, 0.0], True: [0, 0.0]}
            for r in range(a.rounds):  # interleaved, so that the shared machine's load hits both alike
                records = {}
                for on in (False, True) if r % 2 == 0 else (True, False):
                    path = Path(tmp) / f"{planner}-{r}.mcap" if on else None
                    n, seconds, records[on] = one(client, planner, a.episodes, a.steps, 100 + r, path, info, a.recorded)
                    totals[on][0] += n
                    totals[on][1] += seconds
                    if on:
                        sizes.append(path.stat().st_size / sum(rec["steps"] for rec in records[on][:a.recorded or a.episodes]))
                same = same and records[False] == records[True]
            off, on = (totals[k][1] / totals[k][0] * harness.MS for k in (False, True))
            rows.append((planner, off, on))
    which = f"the first {a.recorded}" if a.recorded and a.recorded < a.episodes else "every one"
    print(f"evaluate on {WS}: {a.episodes} episodes x at most {a.steps} steps, {a.rounds} rounds per setting interleaved, {which} "
          f"recorded when on; {os.cpu_count()} CPU cores, load average {os.getloadavg()[0]:.1f}")
    for planner, off, on in rows:
        print(f"{planner}:")
        harness.print_against([("recording off", off), ("recording on", on)], "ms/step", lower_is_better=True, digits=2)
        print(f"  per step: recording on costs {harness.ratio(on, off):.2f} x off (+{on - off:.2f} ms)")
    print(f"recording: {sum(sizes) / len(sizes) / 1024:.1f} KiB per recorded step (zstd; raw 64 px FPV and 51 px local map)")
    print(f"records equal with recording on and off: {same}")
    return 0 if same else 1


if __name__ == "__main__":
    sys.exit(main())
