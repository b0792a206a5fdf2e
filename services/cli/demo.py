"""``lmdpgn demo``: the main job end to end (services/demo.py)."""

from __future__ import annotations

from services.cli.common import mesh_args, mesh_config, robot_name


def run_demo(a):
    """The main job end to end on the embedded default: services/demo.py."""
    from services import demo

    return demo.main(mesh_config(a), demo.options_from_args(a))


def add(sub, full: bool) -> None:
    """``full``: with the demo's own flags (services/demo.py imports what it trains with)."""
    s = sub.add_parser("demo", help="the main job end to end on the embedded mesh: train, distil, evaluate, report")
    if full:
        from services import demo

        demo.add_arguments(s, robot_type=robot_name)
    mesh_args(s)
    s.set_defaults(fn=run_demo)
