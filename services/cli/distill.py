"""``lmdpgn distill``: collect the transfer module's data set through the mesh."""

from __future__ import annotations

import sys

from services.cli.common import (
    UsageError,
    add_data_dir,
    add_json,
    add_workspace,
    check_served,
    mesh_args,
    mesh_config,
    mesh_session,
    print_result,
)


def run_distill(a):
    from services.core.configs import config_from_args
    from services.distill import collect, rollouts

    config = config_from_args(rollouts.Config, a, "", workspace=a.workspace, data_dir=a.data_dir)
    from services.mesh.retry import ServiceLost
    from services.mesh.runtime import alive

    try:
        student = rollouts.behaviour_student(config.behaviour)
    except ValueError as exc:
        raise UsageError(f"--{exc}") from None
    with mesh_session(a) as session:
        check_served(session, mesh_config(a).prefix, a.workspace)
        if student is not None and ("student", student) not in alive(session, mesh_config(a).prefix, "student", timeout=2.0):
            raise UsageError(f"--behaviour: no student {student!r} is served; start it with `lmdpgn serve student --name "
                             f"{student}` (or `make up` for mlp)")
        try:
            r = collect.run_collection(session, config, mesh_config(a).prefix, show_progress=not a.json)
        except ServiceLost as exc:
            from services.distill.store import KdStore

            kept = KdStore.open(config.data_dir, config.workspace)
            print(f"lmdpgn: {exc}; the {int(kept.meta.get('rounds', 0))} finished rounds ({len(kept)} samples) stay in "
                  f"{config.path}: run the same command again to go on", file=sys.stderr)
            return 1
    if r["interrupted"]:
        print(f"lmdpgn: stopped after {r['episodes']} episodes; run the same command again to go on", file=sys.stderr)
    fields = ("workspace", "raw_samples", "merged_samples", "teacher_queries", "seconds", "episodes", "path")
    code = print_result(a, {k: r[k] for k in fields},
                   f"{a.workspace}: {r['raw_samples']} raw samples, {r['merged_samples']} merged, {r['teacher_queries']} teacher "
                   f"queries, {r['episodes']} episodes, {r['seconds']:.0f} s -> {r['path']}")
    return 3 if r["interrupted"] else code


def add(sub, full: bool) -> None:
    """``full``: with the collection's config flags."""
    s = sub.add_parser("distill", help="collect distillation samples: teacher ranks and local map descriptors")
    add_workspace(s, "the workspace to collect in (sim, teacher and embedding on the mesh)")
    add_data_dir(s, "kd/{workspace}/samples.npz goes here (default data)")
    add_json(s)
    if full:
        from services.core.configs import add_config_args
        from services.distill import rollouts as distill_rollouts

        add_config_args(s.add_argument_group("collection (services/distill/rollouts.py Config)"), distill_rollouts.Config,
                        skip=("workspace", "data_dir"))
    mesh_args(s)
    s.set_defaults(fn=run_distill)
