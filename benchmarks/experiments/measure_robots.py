"""The same student and teacher on other robots: every robot profile, every workspace, through the
running mesh (`lmdpgn up --data-dir DIR` of a finished demo), by hand:

    python -m benchmarks.experiments.measure_robots --data-dir data [--workspace apartment office house]
        [--robot paper wide_diff_drive ...] [--episodes 200] [--test-seed 0]

For each workspace and robot profile (``lmdpgn sim robots``) it scores random, the NNQL teacher,
the MLP student and the oracle through ``eval/{ws}/score`` with ``ScoreRequest.robot``: the same
seeded test starts (a start where the body does not fit is drawn again, counted), the robot's own
body, motion and sensors, and the oracle planning for that body. Nothing is retrained: the
artefacts under ``DIR/models`` are hashed before and after, and the page says whether they are
unchanged. Targets (issue 20): the student >= 90 % (or within 5 points of its body's oracle where
that oracle is below 95 %) and within 5 points of its own success on ``paper``.
"""

from __future__ import annotations

import argparse
import hashlib
import json
from pathlib import Path

from benchmarks import page
from protocol import keys
from protocol.evaluate import ScoreRequest
from services.mesh.config import MeshConfig, open_session
from services.mesh.runtime import ask

TITLE = "One student, other robots"
PLANNERS = ("random", "teacher", "student:mlp", "oracle")
ROBOTS = ("paper", "wide_diff_drive", "small_holonomic", "lidar_270", "fov_270", "map_101px", "slam_noisy", "low_camera")


def artefact_hashes(data_dir: Path) -> dict[str, str]:
    """blake2b of every file under ``data_dir/models`` (the trained artefacts)."""
    out = {}
    for p in sorted((data_dir / "models").rglob("*")):
        if p.is_file():
            out[str(p.relative_to(data_dir))] = hashlib.blake2b(p.read_bytes(), digest_size=16).hexdigest()
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], allow_abbrev=False)
    ap.add_argument("--data-dir", type=Path, default=Path("data"), help="the mesh's data folder (its artefacts are hashed)")
    ap.add_argument("--workspace", nargs="+", default=["apartment", "office", "house"])
    ap.add_argument("--robot", nargs="+", default=list(ROBOTS))
    ap.add_argument("--planner", nargs="+", default=list(PLANNERS))
    ap.add_argument("--episodes", type=int, default=200, help="test episodes (default 200)")
    ap.add_argument("--test-seed", type=int, default=0, help="seed of the test starts (default 0, Table I's)")
    ap.add_argument("--json", type=Path, help="also write every score here")
    page.add_out_option(ap, "robots")
    a = ap.parse_args()
    cfg = MeshConfig.from_env()
    before = artefact_hashes(a.data_dir)
    rows = []
    with open_session(cfg) as session, page.results_page(a.out, TITLE, "benchmarks.experiments.measure_robots") as out:
        for ws in a.workspace:
            for robot in a.robot:
                for planner in a.planner:
                    req = ScoreRequest(planner=planner, episodes=a.episodes, seed=a.test_seed, robot=robot)
                    r = ask(session, keys.EVAL_SCORE, req, timeout=3600.0, prefix=cfg.prefix, workspace=ws)
                    rows.append({"workspace": ws, "robot": robot, "planner": planner, "success": 100 * r.success_rate,
                                 "spl": r.spl, "final_m": r.mean_final_distance_m, "collisions": r.collisions_per_episode,
                                 "redrawn": r.starts_redrawn})
                    print(f"{ws:<10} {robot:<16} {planner:<12} success {100 * r.success_rate:5.1f}%  SPL {r.spl:.3f}  "
                          f"final {r.mean_final_distance_m:.2f} m  collisions/ep {r.collisions_per_episode:.2f}  "
                          f"starts redrawn {r.starts_redrawn}", flush=True)
        after = artefact_hashes(a.data_dir)
        out.markdown(tables(rows, a))
        same = before == after and bool(before)
        out.markdown(f"Artefacts under `{a.data_dir}/models`: {len(before)} files, "
                      f"{'unchanged (blake2b before and after)' if same else 'CHANGED or absent'}.\n")
    if a.json:
        a.json.write_text(json.dumps(rows, indent=1))
    return 0


def _get(rows, ws, robot, planner):
    for r in rows:
        if (r["workspace"], r["robot"], r["planner"]) == (ws, robot, planner):
            return r
    return None


def tables(rows: list[dict], a: argparse.Namespace) -> str:
    """One table per robot profile, then the targets per workspace and profile."""
    out = []
    for robot in a.robot:
        out += [f"## {robot}", "", "| workspace | random % | teacher % | student % | oracle % | teacher SPL | student SPL | "
                "oracle SPL | starts redrawn |", "|---|---:|---:|---:|---:|---:|---:|---:|---:|"]
        for ws in a.workspace:
            c = {p: _get(rows, ws, robot, p) for p in a.planner}

            def cell(p, k, fmt):
                return fmt.format(c[p][k]) if c.get(p) else "-"
            redrawn = next((c[p]["redrawn"] for p in a.planner if c.get(p)), 0)
            out.append(f"| {ws} | {cell('random', 'success', '{:.1f}')} | {cell('teacher', 'success', '{:.1f}')} | "
                       f"{cell('student:mlp', 'success', '{:.1f}')} | {cell('oracle', 'success', '{:.1f}')} | "
                       f"{cell('teacher', 'spl', '{:.3f}')} | {cell('student:mlp', 'spl', '{:.3f}')} | "
                       f"{cell('oracle', 'spl', '{:.3f}')} | {redrawn} |")
        out.append("")
    out += ["## Targets", "", "Student >= 90 % (or within 5 points of its body's oracle where that oracle is below 95 %), "
            "and within 5 points of its success on `paper`; teacher beside it.", "",
            "| workspace | robot | student % | paper student % | oracle % | teacher % (paper teacher %) | met |",
            "|---|---|---:|---:|---:|---:|---|"]
    for ws in a.workspace:
        paper_s = _get(rows, ws, "paper", "student:mlp")
        paper_t = _get(rows, ws, "paper", "teacher")
        for robot in a.robot:
            s, o, t = (_get(rows, ws, robot, p) for p in ("student:mlp", "oracle", "teacher"))
            if not (s and o and paper_s):
                continue
            floor = 90.0 if o["success"] >= 95.0 else o["success"] - 5.0
            met = s["success"] >= floor and s["success"] >= paper_s["success"] - 5.0
            tt = f"{t['success']:.1f} ({paper_t['success']:.1f})" if t and paper_t else "-"
            out.append(f"| {ws} | {robot} | {s['success']:.1f} | {paper_s['success']:.1f} | {o['success']:.1f} | {tt} | "
                       f"{'yes' if met else 'no'} |")
    return "\n".join(out) + "\n"


if __name__ == "__main__":
    raise SystemExit(main())
