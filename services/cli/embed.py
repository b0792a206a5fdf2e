"""``lmdpgn embed invariance``: how still the served local map descriptor's frame holds."""

from __future__ import annotations

from services.cli.common import SEED, add_json, add_workspace, check_served, int_range, mesh_args, mesh_config, mesh_session, print_result

EMBED_MAX_PLACES = 5000
"""--places at most: 12 renders each, and a render request carries at most 4096 poses"""


def run_embed(a):
    from services.embedding import jobs

    with mesh_session(a) as session:
        check_served(session, mesh_config(a).prefix, a.workspace)
        r = jobs.invariance(session, a.workspace, a.places, a.noise, a.seed, mesh_config(a).prefix)
    def line(name: str, m: dict) -> str:
        return (f"{name}: phi agrees across 12 headings at {100 * m['agree_rate']:.1f}% of {m['places']} places "
                f"(mean |phi error| {m['mean_abs_phi_error_deg']:.1f} deg); the canonical axis stays within 15 deg over "
                f"{100 * m['move_0_25_within_15']:.1f}% of 0.25 m moves (median {m['move_0_25_median_deg']:.1f} deg) "
                f"and {100 * m['move_0_5_within_15']:.1f}% of 0.5 m moves")

    return print_result(a, r, f"{a.workspace}, noise {'on' if a.noise else 'off'}\n  " + line(f"served LMD ({r['model']})", r)
                   + "\n  " + line("baseline, the paper's entropy", r["baseline"]))


def add(sub) -> None:
    s = sub.add_parser("embed", help="embedding measurements")
    s.add_argument("what", choices=["invariance"], help="invariance: phi over 12 headings and under small moves, of the "
                   "served LMD (embed/{ws}/lmd) beside the paper's entropy criterion")
    add_workspace(s, "a workspace a simulator and the embedding service serve")
    s.add_argument("--places", type=int_range(1, EMBED_MAX_PLACES), default=200,
                   help=f"random places to measure at (default 200, 1..{EMBED_MAX_PLACES})")
    s.add_argument("--noise", action="store_true", help="with the simulator's SLAM noise on the local maps")
    s.add_argument("--seed", type=SEED, default=0, help="seed of the places (default 0, 0..2^63-1)")
    add_json(s)
    mesh_args(s)
    s.set_defaults(fn=run_embed)
