"""``lmdpgn ranks``: the teacher's Q values, ranks and targets at one state."""

from __future__ import annotations

import json

from services.cli.common import SEED, UsageError, add_json, add_workspace, check_served, floats, mesh_args, mesh_config, mesh_session


def run_ranks(a):
    from services.teacher import jobs

    pose = image = None
    if a.pose:
        pose = floats(a.pose, 3, "--pose takes x,y,psi (metres, metres, degrees)")
    if a.image:
        import cv2

        buf = cv2.imread(a.image, cv2.IMREAD_COLOR)
        if buf is None:
            raise UsageError(f"--image {a.image}: not a readable image file")
        image = cv2.cvtColor(buf, cv2.COLOR_BGR2RGB)
    with mesh_session(a) as session:
        if image is None:  # the state comes from the simulator
            check_served(session, mesh_config(a).prefix, a.workspace)
        r = jobs.ranks_at(session, a.workspace, mesh_config(a).prefix, pose=pose, image=image, seed=a.seed)
    if a.json:
        print(json.dumps({k: r[k] for k in ("workspace", "pose", "actions")} | {"oracle_best": r["oracle_best"]}))
        return 0
    where = "pose x %.2f m, y %.2f m, psi %.1f deg" % tuple(r["pose"]) if r["pose"] else f"image {a.image}"
    print(f"teacher ranks on {a.workspace}, {where}" + ("" if r["safe_known"] else " (no pose: every action counted safe)"))
    print(f"{'action':>6} {'turn':>6} {'safe':>5} {'Q':>8} {'rank':>5} {'target':>7}")
    for row in r["actions"]:
        turn = "theta_o" if row["turn_deg"] is None else f"{row['turn_deg']:.0f}"
        mark = "  <- oracle's best" if r["oracle_best"] == row["action"] else ""
        print(f"{row['action']:>6} {turn:>6} {'yes' if row['safe'] else 'no':>5} {row['q']:>8.3f} {row['rank'] or '-':>5} "
              f"{row['target']:>7.3f}{mark}")
    return 0


def add(sub) -> None:
    s = sub.add_parser("ranks", help="the teacher's Q values, ranks and targets at one state, asked through the mesh")
    add_workspace(s, "a workspace the teacher has a model for")
    g = s.add_mutually_exclusive_group()
    g.add_argument("--pose", help="x,y,psi in metres, metres, degrees: the view rendered there by the simulator")
    g.add_argument("--image", help="a first-person PNG to rank (every action counted safe)")
    s.add_argument("--seed", type=SEED, default=0, help="without --pose or --image: seed of the random start (default 0, 0..2^63-1)")
    add_json(s)
    mesh_args(s)
    s.set_defaults(fn=run_ranks)
