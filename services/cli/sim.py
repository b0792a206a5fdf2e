"""``lmdpgn sim list``, ``sim robots`` and ``sim show``: the workspaces, the robot profiles, and a picture of one."""

from __future__ import annotations

from services.cli.common import SEED, UsageError, check_out, floats


def run_sim(a):
    from services.sim.workspaces import list_workspaces, load_workspace

    if a.sim_cmd == "list":
        for name, kind in list_workspaces():
            print(f"{name}\t{kind}")
        return 0
    if a.sim_cmd == "robots":
        from services.sim.robot import load_robot, robot_names

        for name in robot_names():
            print(f"{name}\t{load_robot(name).summary()}")
        return 0
    from services.sim import show

    check_out(a.out)
    ws = load_workspace(a.workspace)
    if a.pose:
        pose = floats(a.pose, 3, "--pose takes x,y,psi (metres, metres, degrees), e.g. --pose 1.5,2.0,90")
        problem = show.pose_problem(ws, pose)
        if problem:
            raise UsageError(f"--pose {a.pose}: {problem}")
    else:
        pose = show.default_pose(ws, a.seed)
    show.write_png(a.out, show.show(ws, pose))
    print(f"wrote {a.out}")
    return 0


def add(sub) -> None:
    s = sub.add_parser("sim", help="simulator tools")
    simsub = s.add_subparsers(dest="sim_cmd", required=True)
    simsub.add_parser("list", help="built-in and shipped workspaces: name TAB builtin|map")
    simsub.add_parser("robots", help="shipped robot profiles (services/sim/robots): name TAB body, motion, camera, local map")
    t = simsub.add_parser("show", help="a picture: map, first-person view and local map side by side")
    t.add_argument("--workspace", required=True, help="a workspace name (`lmdpgn sim list`) or a workspace YAML file")
    t.add_argument("--pose", help="x,y,psi in metres, metres, degrees, world frame; the robot must fit there "
                   "(default: a random start)")
    t.add_argument("--seed", type=SEED, default=0, help="seed of the random start without --pose (default 0, 0..2^63-1)")
    t.add_argument("--out", required=True, help="the PNG file to write (its folder must exist)")
    s.set_defaults(fn=run_sim)
