"""``lmdpgn demo --profile NAME`` (``make demo PROFILE=NAME``): the main job end to end.

On the embedded default it starts the router and every service of the table
(services/mesh/table.py) in the background, then for each workspace trains the place classifiers,
the NNQL teacher, collects the distillation data set (``lmdpgn distill``) and trains the student
MLP, scores every planner through ``eval/{ws}/score`` on the same seeded test episodes, prints
the paper's Table I for our workspaces, writes the report (``runs/<timestamp>/``, services/
evaluate/report.py) and stops every service it started, also on Ctrl-C or SIGTERM.

- Each stage prints one line with its time. Training stages call, in this process, the jobs that
  ``lmdpgn train``, ``embed`` and ``distill`` call (their configs go to the log,
  ``{run_dir}/logs/demo.log``, which holds every log line; the console shows warnings only, all
  with ``-v``).
- Artefacts that exist and match are reused: classifiers of the profile's backbone and image
  size, a finished teacher trained on the classifier now on disk (``teacher_matches``), a
  data set newer than its teacher with the profile's episodes (a shorter one is resumed), a
  student newer than its data set and chosen by its selection record, each made with the run's
  ``--train-seed``. Anything else is retrained. A data set older than its teacher (or made with
  another LMD classifier or seed) is moved aside (``samples.stale-<time>.npz``), never deleted.
  Every artefact is written atomically, so a stage cut short by Ctrl-C leaves the last finished one in place.
- A profile's artefacts live in its own data folder (``data``, ``data/quick``, ``data/paper``):
  the quick profile never overwrites the default's models.
- ``--workspace FILE.yaml`` (a map of one's own, docs/own_map.md) is checked before anything
  starts and then goes by the file's stem, as a shipped workspace by its name: the simulator hosts
  the file, the other services learn the map from it, and the artefacts are
  ``models/<stem>/``, ``kd/<stem>/``.
- The first ``record_episodes`` (3) test episodes of every planner and workspace are recorded by
  the evaluator (``ScoreRequest.record``) and copied into ``runs/<timestamp>/recordings/``, one
  MCAP file per planner and workspace for Foxglove (docs/foxglove/README.md); the report lists
  them. ``--record-episodes 0`` records none.
- The demo refuses to start when a process of its plan already runs from its run folder (a
  ``make up`` mesh there serves another data folder): ``make down`` first, or give it its own
  ``--run-dir``, ``--connect`` and ``--prefix``.
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import logging
import signal
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

from services.core.configs import whole_number
from services.student.selection import Candidate

log = logging.getLogger("lmdpgn." + __name__.removeprefix("services."))

TEST_STEP_LIMIT = 50
"""steps per test episode (the paper's)"""
PICTURE_STARTS = 3
"""starts drawn per workspace in the report's trajectory pictures"""
RECORDED_EPISODES = 3
"""test episodes recorded per planner and workspace by default (Options.record_episodes)"""
CORE_PLANNERS = ("random", "teacher", "student:mlp", "oracle")
"""scored on every workspace, in the order of the report's columns"""


@dataclass(frozen=True)
class Profile:
    """What one demo run trains and scores."""

    name: str
    """the profile's name (``--profile``)"""
    about: str
    """one line for the console"""
    workspaces: tuple[str, ...]
    """the workspaces to train and score on"""
    test_episodes: int
    """test episodes per planner and workspace (50 steps each, the same starts for every planner)"""
    data_dir: str
    """the profile's own folder of models, data sets and training runs"""
    fpv_backbone: str = "small"
    """the first-person classifier: "small" (CPU) or "vgg16" (the paper's)"""
    fpv_size: int = 64
    """side of the first-person images, pixels, for the classifier, the teacher, the transfer module
    and the evaluation alike"""
    fpv_overrides: tuple[tuple[str, object], ...] = ()
    """fields of the first-person classifier's config (services/embedding/train_fpv.py Config) the profile sets"""
    lmd_overrides: tuple[tuple[str, object], ...] = ()
    """fields of the local map classifier's config (services/embedding/train_lmd.py Config) the profile sets"""
    teacher_overrides: tuple[tuple[str, object], ...] = ()
    """fields of the teacher's config (services/teacher/train.py Config) the profile sets"""
    distill_episodes: int = 1024
    """episodes the transfer module rolls out (``lmdpgn distill --episodes``)"""
    student_overrides: tuple[tuple[str, object], ...] = ()
    """fields of the student's training config (services/student/train.py Config) the profile sets"""
    student_candidates: int = 3
    """student seeds trained per workspace; the one with the highest success on the selection starts
    is served (services/student/selection.py)"""
    selection_episodes: int = 200
    """episodes on the selection starts (training starts, never a test seed) per student seed"""
    invariance_places: int = 200
    """places of the invariance measurement of the local map descriptor (0: skip it)"""
    wants_gpu: bool = False
    """says so when no GPU is present"""


PROFILES: dict[str, Profile] = {
    "default": Profile(
        "default", "the three built-in workspaces, the trainers' own defaults, 200 test episodes",
        workspaces=("apartment", "office", "house"), test_episodes=200, data_dir="data"),
    "quick": Profile(
        "quick", "one workspace, tiny budgets (a smoke run: the numbers mean nothing), 50 test episodes",
        workspaces=("apartment",), test_episodes=50, data_dir="data/quick",
        fpv_overrides=(("epochs", 1), ("per_class", 2), ("val_per_class", 1)),
        lmd_overrides=(("epochs", 3), ("per_class", 40), ("val_per_class", 4)), teacher_overrides=(("episodes", 1024),),
        distill_episodes=128, student_overrides=(("epochs", 3),), student_candidates=2, selection_episodes=20,
        invariance_places=0),
    "paper": Profile(
        "paper", "the paper's setting: VGG16 on 224 x 224 first-person images, more episodes (hours without a GPU)",
        workspaces=("apartment", "office", "house"), test_episodes=500, data_dir="data/paper", fpv_backbone="vgg16",
        fpv_size=224, distill_episodes=4096, wants_gpu=True),
}


@dataclass
class Options:
    """One demo run: a profile and where things go."""

    profile: Profile
    workspaces: tuple[str, ...] = ()
    """default: the profile's"""
    episodes: int = 0
    """test episodes; 0: the profile's"""
    seed: int = 0
    """seed of the test episodes"""
    train_seed: int = 0
    """seed of every trainer: classifiers, teacher, transfer module and the student seeds (S * 100 + i)"""
    data_dir: str = ""
    """default: the profile's"""
    run_dir: str = "run"
    """pid files and logs of the services it starts"""
    runs_dir: str = "runs"
    """reports go to {runs_dir}/<timestamp>/, {runs_dir}/latest links the newest"""
    planners: tuple[str, ...] = ()
    """planners scored besides random, teacher, student:mlp and oracle (e.g. a foreign student:NAME)"""
    robots: tuple[str, ...] = ()
    """robot profiles (``lmdpgn sim robots``) on which random, teacher, student and oracle are scored
    again, nothing retrained; the report gains one table per profile"""
    keep: bool = False
    """leave the services running"""
    verbose: bool = False
    """every log line on the console too"""
    start_timeout_s: float = 180.0
    """seconds for the mesh to come up"""
    record_episodes: int = RECORDED_EPISODES
    """the first test episodes of every planner and workspace recorded for Foxglove (MCAP, one message per
    step: docs/foxglove/README.md) into {runs_dir}/<timestamp>/recordings/; 0 records none"""

    def __post_init__(self):
        self.workspaces = tuple(self.workspaces or self.profile.workspaces)
        self.episodes = int(self.episodes or self.profile.test_episodes)
        self.data_dir = self.data_dir or self.profile.data_dir


_seed = whole_number(0, 2**63 - 1)


def add_arguments(p: argparse.ArgumentParser, robot_type=str) -> None:
    """The ``demo`` subcommand's flags (the mesh flags are the CLI's); ``robot_type`` checks a ``--robot``
    name (the CLI's ``robot_name``)."""
    p.add_argument("--profile", choices=sorted(PROFILES), default="default",
                   help="; ".join(f"{name}: {prof.about}" for name, prof in PROFILES.items()))
    p.add_argument("--workspace", nargs="+", help="workspaces to train and score (default: the profile's)")
    p.add_argument("--episodes", type=int, default=0, help="test episodes per planner (default: the profile's)")
    p.add_argument("--seed", type=_seed, default=0, help="seed of the test episodes (default 0)")
    p.add_argument("--train-seed", type=_seed, default=0, metavar="S",
                   help="seed of every trainer (classifiers, teacher, transfer module; student seeds S*100+i), so that one "
                        "command varies them all (default 0); give each seed its own --data-dir")
    p.add_argument("--planner", nargs="+", default=[], metavar="P", help="more planners to score, e.g. student:NAME of a "
                   "foreign student already on the mesh")
    p.add_argument("--robot", nargs="+", default=[], metavar="NAME", type=robot_type,
                   help="robot profiles (`lmdpgn sim robots`) to score random, teacher, student and oracle on as well, "
                        "nothing retrained: one more table per profile in the report")
    p.add_argument("--data-dir", help="models, data sets and training runs (default: the profile's, data or data/PROFILE)")
    p.add_argument("--run-dir", default="run", help="pid files and logs of the services (default run)")
    p.add_argument("--runs-dir", default="runs", help="reports: RUNS/<timestamp>/ and RUNS/latest (default runs)")
    p.add_argument("--keep", action="store_true", help="leave the mesh running")
    p.add_argument("--record-episodes", type=whole_number(0, 32), default=RECORDED_EPISODES, metavar="K",
                   help=f"record the first K test episodes of every planner and workspace for Foxglove into the report's "
                        f"recordings/ folder (default {RECORDED_EPISODES}; 0: none)")


def options_from_args(a: argparse.Namespace) -> Options:
    return Options(profile=PROFILES[a.profile], workspaces=tuple(a.workspace or ()), episodes=a.episodes, seed=a.seed,
                   train_seed=a.train_seed,
                   data_dir=a.data_dir or "", run_dir=a.run_dir, runs_dir=a.runs_dir, planners=tuple(a.planner),
                   robots=tuple(r for r in getattr(a, "robot", []) if r != "paper"),
                   keep=a.keep, verbose=bool(getattr(a, "verbose", False)),
                   record_episodes=getattr(a, "record_episodes", RECORDED_EPISODES))


class DemoError(RuntimeError):
    """A stage failed: one sentence naming it."""


class Interrupted(KeyboardInterrupt):
    """A stage stopped early on SIGINT or SIGTERM (its checkpoint is kept)."""


@dataclass
class Stages:
    """One console line per stage, with its time; kept for the report."""

    t0: float = field(default_factory=time.monotonic)
    done: list[tuple[str, float, str]] = field(default_factory=list)

    def line(self, name: str, seconds: float, detail: str = "") -> None:
        self.done.append((name, seconds, detail))
        print(f"{seconds:7.1f} s  {name:<28} {detail}".rstrip(), flush=True)

    @contextlib.contextmanager
    def stage(self, name: str):
        """``with stages.stage(name) as say: ...; say(detail)`` prints the line when the block ends."""
        t = time.monotonic()
        detail = [""]
        try:
            yield lambda text: detail.__setitem__(0, text)
        except KeyboardInterrupt:
            self.line(name, time.monotonic() - t, "interrupted")
            raise
        except Exception:
            self.line(name, time.monotonic() - t, "FAILED")
            raise
        self.line(name, time.monotonic() - t, detail[0])


# -- stages --------------------------------------------------------------------------------------

@dataclass
class Workspace:
    """Where the artefacts of one workspace are, and what the demo found or made."""

    name: str
    data_dir: str
    curves: list[Path] = field(default_factory=list)

    def path(self, *parts: str) -> Path:
        return Path(self.data_dir, *parts)

    @property
    def teacher(self) -> Path:
        from services.teacher.train import teacher_path

        return teacher_path(self.data_dir, self.name)

    @property
    def samples(self) -> Path:
        from services.distill.store import store_path

        return store_path(self.data_dir, self.name)

    @property
    def student(self) -> Path:
        from services.student.train import student_path

        return student_path(self.data_dir, self.name, "mlp")

    def curve(self, run_name: str | None) -> None:
        if run_name:
            self.curves.append(self.path("runs", run_name, "curve.png"))


def _newer(a: Path, b: Path) -> bool:
    """``a`` was written after ``b`` (both exist)."""
    return a.stat().st_mtime_ns >= b.stat().st_mtime_ns


def embedding_matches(profile: Profile, ws: Workspace, train_seed: int = 0) -> tuple[bool, bool]:
    """Whether each classifier, (first-person, local map), loads and was trained as this demo would
    train it: with ``train_seed``, the first-person one of the profile's backbone and image size,
    the local-map one with the trainer's frame bins and the cells the trainer would pick (an LMD
    of another layout is retrained; the first-person one, and with it the teacher, is kept)."""
    from services.embedding import train_lmd
    from services.embedding.artefacts import ArtefactError, artefact_path, load_artefact

    try:
        fpv = load_artefact(artefact_path(ws.path("models"), ws.name, "fpv"), ws.name, "fpv")
    except (ArtefactError, FileNotFoundError, OSError):
        return False, False
    fpv_ok = (fpv.meta.get("backbone") == profile.fpv_backbone and int(fpv.meta.get("input_size", 0)) == profile.fpv_size
              and fpv.meta.get("seed", 0) == train_seed)
    try:
        lmd = load_artefact(artefact_path(ws.path("models"), ws.name, "lmd"), ws.name, "lmd")
    except (ArtefactError, FileNotFoundError, OSError):
        return fpv_ok, False
    config = dataclasses.replace(train_lmd.Config(workspace=ws.name), **dict(profile.lmd_overrides))
    lmd_ok = (int(lmd.meta.get("frame_bins", 1)) == config.frame_bins and lmd.meta.get("seed", 0) == train_seed
              and lmd.grid == train_lmd.lmd_grid(config, fpv.grid))
    return fpv_ok, lmd_ok


def teacher_config(profile: Profile, ws: Workspace, train_seed: int = 0):
    """The teacher's training config of this profile, workspace and seed."""
    from services.teacher import train as teacher_train

    return dataclasses.replace(teacher_train.Config(workspace=ws.name, data_dir=ws.data_dir, seed=train_seed,
                                                    fpv_size=profile.fpv_size), **dict(profile.teacher_overrides))


def teacher_matches(profile: Profile, ws: Workspace, train_seed: int = 0) -> bool:
    """A finished teacher exists, trained on the FPV embedding on disk now and with the settings this
    demo would train it with (seed, budget, starts near the goal, NNQL), so that a changed default
    retrains it; where files went and how often it checkpointed do not count."""
    from services.embedding.artefacts import ArtefactError, artefact_path, load_artefact
    from services.sim.workspaces import load_workspace
    from services.teacher import train as teacher_train
    from services.teacher.nnql import NNQL, NNQLError

    try:
        _, meta = NNQL.load(ws.teacher)
        fpv = load_artefact(artefact_path(ws.path("models"), ws.name, "fpv"), ws.name, "fpv")
    except (NNQLError, ArtefactError, FileNotFoundError, OSError):
        return False
    config = teacher_config(profile, ws, train_seed)
    # the budget counts as the episodes it gives this workspace: a new cap it is under does not retrain it
    ignored = {"workspace", *teacher_train.RESUME_MAY_CHANGE, *teacher_train.BUDGET_FIELDS}
    want = {k: v for k, v in dataclasses.asdict(config).items() if k not in ignored}
    saved = meta.get("config", {})
    episodes = teacher_train.planned_episodes(config, load_workspace(ws.name).free_area_m2())
    return (bool(meta.get("finished")) and meta.get("embedding_model") == fpv.meta.get("run_name")
            and int(meta.get("planned_episodes", -1)) == episodes
            and all(saved.get(k, teacher_train.ABSENT_MEANT.get(k)) == v for k, v in want.items()))


def lmd_run(ws: Workspace) -> str | None:
    """The run name of the LMD classifier on disk, or None."""
    from services.embedding.artefacts import ArtefactError, artefact_path, load_artefact

    try:
        return load_artefact(artefact_path(ws.path("models"), ws.name, "lmd"), ws.name, "lmd").meta.get("run_name")
    except (ArtefactError, FileNotFoundError, OSError):
        return None


def teacher_run(ws: Workspace) -> str | None:
    from services.teacher.nnql import NNQL, NNQLError

    try:
        return NNQL.load(ws.teacher)[1].get("run_name")
    except (NNQLError, OSError):
        return None


def kd_state(profile: Profile, ws: Workspace, train_seed: int = 0) -> str:
    """``missing``, ``stale`` (older than its teacher, collected with another seed, or its
    descriptors made by another LMD classifier than the one on disk), ``short`` (fewer episodes than the profile's: ``lmdpgn
    distill`` goes on with it) or ``fresh``."""
    from services.distill.store import KdStore, StoreError

    if not ws.samples.is_file():
        return "missing"
    if not ws.teacher.is_file() or not _newer(ws.samples, ws.teacher):
        return "stale"
    try:
        meta = KdStore.open(ws.data_dir, ws.name).meta
        episodes = int(meta.get("episodes", 0))
    except (StoreError, OSError, ValueError):
        return "stale"
    if meta.get("lmd_model") != lmd_run(ws) or meta.get("seed", 0) != train_seed:
        return "stale"
    return "fresh" if episodes >= profile.distill_episodes else "short"


def student_run(ws: Workspace) -> str | None:
    """The run name of a student that loads, is newer than its data set and is the one its
    selection record chose (a file left by an interrupted choice is not), else None."""
    from services.student import selection
    from services.student.train import StudentError, load_student

    if not (ws.student.is_file() and ws.samples.is_file() and _newer(ws.student, ws.samples)):
        return None
    try:
        run = load_student(ws.student, ws.name)[1].get("run_name")
    except (StudentError, OSError):
        return None
    return run if run and run == selection.chosen_run(ws.student) else None


def choose_student(profile: Profile, ws: Workspace, session, cfg, train_seed: int) -> tuple[list[Candidate], Candidate]:
    """Train the profile's student seeds on the workspace's data set, drive each through
    ``eval/{ws}/score`` on the selection starts (never a test seed), serve the best: (tried, chosen).

    Each seed's weights are kept as ``student-mlp.seed-{seed}.pt``; the chosen one is copied to
    ``student-mlp.pt`` (the student service reloads it) and the choice written beside it.
    """
    from protocol import keys
    from protocol.evaluate import ScoreRequest
    from services.core.seeds import selection_seed
    from services.mesh.runtime import ask
    from services.student import jobs as student_jobs
    from services.student import selection
    from services.student import train as student_train

    data = student_jobs.fetch_dataset(session, ws.name, merged=True, prefix=cfg.prefix)
    meta = {"dataset": {"merged": True, "samples": len(data["ids"]), "raw_samples": int(data["merged"].sum())}}
    starts = selection_seed(train_seed)
    tried = []
    for seed in selection.candidate_seeds(train_seed, profile.student_candidates):
        config = dataclasses.replace(student_train.Config(workspace=ws.name, name="mlp", seed=seed, data_dir=ws.data_dir),
                                     **dict(profile.student_overrides))
        result = student_train.train(config, data["lmd"], data["target"], data["safe"], meta=meta)
        kept = selection.copy_atomic(ws.student, selection.candidate_path(ws.student, seed))
        run = Path(result["run_dir"]).name
        reply = ask(session, keys.EVAL_SCORE, ScoreRequest(planner="student:mlp", episodes=profile.selection_episodes,
                                                           seed=starts, step_limit=TEST_STEP_LIMIT, fpv_size=profile.fpv_size),
                    timeout=3600.0, prefix=cfg.prefix, workspace=ws.name)
        tried.append(selection.Candidate(seed=seed, run_name=run, success_rate=reply.success_rate, spl=reply.spl,
                                         path=str(kept)))
        log.info("student seed %d of %s: success %.3f, SPL %.3f on %d selection starts (seed %d)", seed, ws.name,
                 reply.success_rate, reply.spl, profile.selection_episodes, starts)
    chosen = selection.best(tried)
    if chosen is not tried[-1]:
        selection.copy_atomic(chosen.path, ws.student)
    selection.write_record(ws.student, tried, chosen, starts, profile.selection_episodes)
    return tried, chosen


def _job(result: dict, what: str) -> dict:
    """A job's result, or Interrupted when a signal stopped it (its checkpoint is kept)."""
    if result.get("interrupted"):
        raise Interrupted(f"{what} stopped early; its checkpoint is kept")
    return result


def train_workspace(profile: Profile, ws: Workspace, stages: Stages, session, cfg, train_seed: int = 0) -> None:
    """Embedding, invariance, teacher, data set, student of one workspace: reused or (re)trained,
    each by its job on the mesh (the functions ``lmdpgn train``, ``embed`` and ``distill`` call)."""
    from services.distill import collect, rollouts
    from services.embedding import jobs as embedding_jobs
    from services.embedding import train_fpv, train_lmd
    from services.mesh.retry import ServiceLost
    from services.teacher import jobs as teacher_jobs

    where = dict(workspace=ws.name, data_dir=ws.data_dir, seed=train_seed)
    try:
        with stages.stage(f"{ws.name}: embedding") as say:
            fpv_ok, lmd_ok = embedding_matches(profile, ws, train_seed)
            if fpv_ok and lmd_ok:
                say(f"reused {ws.path('models', ws.name)}/{{fpv,lmd}}.pt")
            else:
                fpv = dataclasses.replace(train_fpv.Config(**where, backbone=profile.fpv_backbone, image_size=profile.fpv_size),
                                          **dict(profile.fpv_overrides))
                lmd = dataclasses.replace(train_lmd.Config(**where), **dict(profile.lmd_overrides))
                only = "lmd" if fpv_ok else None
                log.info("training the classifiers of %s (%s): %s, %s", ws.name, only or "both", fpv, lmd)
                r = embedding_jobs.train_embedding(session, fpv, lmd, cfg.prefix, only=only)
                fpv_part = (f"reused {ws.path('models', ws.name)}/fpv.pt" if fpv_ok
                            else f"trained: FPV top-1 {r['fpv_top1']:.3f} (cell {r['fpv_cell_top1']:.3f})")
                say(f"{fpv_part}, LMD top-1 {r['lmd_top1']:.3f}")
        if profile.invariance_places:
            with stages.stage(f"{ws.name}: invariance") as say:
                r = embedding_jobs.invariance(session, ws.name, profile.invariance_places, noise=False, prefix=cfg.prefix)
                say(f"phi agrees across 12 headings at {100 * r['agree_rate']:.1f}% of {r['places']} places")
        with stages.stage(f"{ws.name}: teacher") as say:
            if teacher_matches(profile, ws, train_seed):
                say(f"reused {ws.teacher} (trained on the classifier on disk)")
            else:
                config = teacher_config(profile, ws, train_seed)
                log.info("training the teacher of %s: %s", ws.name, config)
                r = _job(teacher_jobs.train_teacher(session, config, cfg.prefix, show_progress=False),
                         f"the teacher of {ws.name}")
                say(f"trained: {r['episodes']} episodes, {r['centres']} centres")
            ws.curve(teacher_run(ws))
        with stages.stage(f"{ws.name}: distill") as say:
            state = kd_state(profile, ws, train_seed)
            if state == "fresh":
                say(f"reused {ws.samples}")
            else:
                if state == "stale":
                    aside = ws.samples.with_name(f"samples.stale-{int(time.time())}.npz")
                    ws.samples.rename(aside)
                    log.info("the data set of %s is older than its teacher or its LMD classifier: moved to %s", ws.name, aside)
                config = rollouts.Config(**where, episodes=profile.distill_episodes, fpv_size=profile.fpv_size)
                log.info("collecting the data set of %s: %s", ws.name, config)
                r = _job(collect.run_collection(session, config, cfg.prefix, show_progress=False), f"the transfer module of {ws.name}")
                say(f"{r['raw_samples']} samples ({r['merged_samples']} merged) from {r['episodes']} episodes"
                    + (" (the stale one moved aside)" if state == "stale" else ""))
    except ServiceLost as exc:
        raise DemoError(f"{ws.name}: {exc}; every finished artefact stays, run the demo again to go on") from None
    with stages.stage(f"{ws.name}: student") as say:
        run = student_run(ws)
        if run:
            say(f"reused {ws.student}")
        else:
            tried, chosen = choose_student(profile, ws, session, cfg, train_seed)
            run = chosen.run_name
            rates = " / ".join(f"{100 * c.success_rate:.1f}" for c in tried)
            say(f"seed {chosen.seed} of {', '.join(str(c.seed) for c in tried)} chosen by success on "
                f"{profile.selection_episodes} training starts ({rates}%)")
        ws.curve(run)


def score(session, cfg, opts: Options, workspace: str, planner: str, stages: Stages,
          robot: str = "paper") -> tuple[dict, list, str | None]:
    """One planner through ``eval/{ws}/score``: (the ``eval --json`` entry, its first trajectories, the
    path of its recording on the evaluator's host or None). Another robot than the paper's adds
    ``robot`` and ``starts_redrawn`` to the entry and records nothing."""
    from protocol import keys
    from protocol.evaluate import ScoreRequest
    from services.evaluate.episodes import JSON_FIELDS
    from services.mesh.runtime import ask

    other = robot != "paper"
    with stages.stage(f"{workspace}: score {planner}" + (f" on {robot}" if other else "")) as say:
        req = ScoreRequest(planner=planner, episodes=opts.episodes, seed=opts.seed, step_limit=TEST_STEP_LIMIT,
                           fpv_size=opts.profile.fpv_size, trajectories=0 if other else PICTURE_STARTS,
                           record=0 if other else opts.record_episodes, robot=robot)
        reply = ask(session, keys.EVAL_SCORE, req, timeout=3600.0, prefix=cfg.prefix, workspace=workspace)
        entry = {**reply.model_dump(mode="json", exclude={"trajectories"}), "step_limit": TEST_STEP_LIMIT}
        entry = {k: entry[k] for k in JSON_FIELDS + (("robot", "starts_redrawn") if other else ())}
        lo, hi = entry["success_ci95"]
        say(f"success {100 * entry['success_rate']:5.1f}% [{100 * lo:.1f}, {100 * hi:.1f}]  SPL {entry['spl']:.3f}  "
            f"({entry['episodes']} episodes)")
    return entry, [t.to_numpy() for t in reply.trajectories or []], reply.recording


def keep_recordings(run: Path, recordings: dict[tuple[str, str], str | None]) -> list[str]:
    """Copy the evaluator's recordings into ``{run}/recordings/<workspace>__<planner>.mcap`` and list
    them at the end of ``{run}/report.md``; the lines listed. One that is not on this host (a mesh
    joined with --connect) is listed where the evaluator wrote it."""
    import shutil

    from services.record.recorder import recording_name

    lines = []
    for (ws, planner), path in recordings.items():
        if path is None:
            lines.append(f"- {ws}, {planner}: not recorded (the evaluator's log says why)")
        elif Path(path).is_file():
            dst = run / "recordings" / recording_name(ws, planner)
            dst.parent.mkdir(exist_ok=True)
            shutil.copyfile(path, dst)
            lines.append(f"- {ws}, {planner}: [{dst.relative_to(run).as_posix()}]({dst.relative_to(run).as_posix()})")
        else:
            lines.append(f"- {ws}, {planner}: `{path}` on the evaluator's host")
    if lines:
        with open(run / "report.md", "a") as f:
            f.write("\n".join(["", "## Recordings (Foxglove)", "",
                                "The first test episodes of each planner, one MCAP file per planner and workspace: open one in "
                                "Foxglove with the layout docs/foxglove/layout.json (docs/foxglove/README.md).", "", *lines, ""]))
    return lines


# -- the run -------------------------------------------------------------------------------------

def _logging(run_dir: Path, verbose: bool) -> logging.Handler:
    """Every log line to ``{run_dir}/logs/demo.log``; the console keeps warnings (all with -v)."""
    (run_dir / "logs").mkdir(parents=True, exist_ok=True)
    handler = logging.FileHandler(run_dir / "logs" / "demo.log")
    handler.setFormatter(logging.Formatter("%(asctime)s %(levelname)s %(name)s: %(message)s"))
    root = logging.getLogger()
    root.addHandler(handler)
    root.setLevel(logging.DEBUG if verbose else logging.INFO)
    for h in root.handlers:
        if h is not handler and isinstance(h, logging.StreamHandler) and not isinstance(h, logging.FileHandler):
            h.setLevel(logging.DEBUG if verbose else logging.WARNING)
    return handler


def _gpu_line(profile: Profile) -> str | None:
    if not profile.wants_gpu:
        return None
    import torch

    if torch.cuda.is_available():
        return "a GPU is present, but the trainers run on the CPU: this profile takes hours"
    return "no GPU: the paper profile trains VGG16 on 224 x 224 images on the CPU, which takes many hours; going on"


def _named(given, names) -> str:
    """``small_house (tests/data/workspaces/small_house.yaml), apartment``: each workspace by the
    name it is trained and reported under, with the file it came from."""
    return ", ".join(n if n == str(g) else f"{n} ({g})" for g, n in zip(given, names))


def _raise_interrupt(signum, frame):
    raise KeyboardInterrupt(f"signal {signum}")


def main(cfg, opts: Options) -> int:
    """Run the demo; 0 when every stage finished, 1 when one failed, 130 when interrupted."""
    from services.mesh import processes
    from services.mesh.config import open_session
    from services.mesh.runtime import NoReply, RemoteError
    from services.sim.workspaces import hosted_names

    profile = opts.profile
    run_dir = Path(opts.run_dir)
    ws_names = hosted_names(list(opts.workspaces))  # a bad workspace file: one sentence (exit 2), before anything starts
    handler = _logging(run_dir, opts.verbose)
    plan = processes.default_services(list(opts.workspaces), opts.data_dir)
    names = ["router"] + [n for n, _, _ in plan]
    busy = processes.running(run_dir, names)
    if busy:
        print(f"lmdpgn demo: {', '.join(busy)} already run from {run_dir}/ (perhaps `make up`, serving another data folder): "
              "stop them with `make down`, or give the demo its own --run-dir, --connect and --prefix", file=sys.stderr)
        return 2
    if tuple(opts.workspaces) == profile.workspaces:
        print(f"demo, profile {profile.name}: {profile.about}", flush=True)
        where = f"workspaces {' '.join(ws_names)}; "
    else:  # the profile's line names its own workspaces
        print(f"demo, profile {profile.name}: workspaces {_named(opts.workspaces, ws_names)}", flush=True)
        where = ""
    print(f"{where}data in {opts.data_dir}/; reports in {opts.runs_dir}/; logs in {run_dir}/logs/", flush=True)
    stages = Stages()
    previous_term = signal.signal(signal.SIGTERM, _raise_interrupt)
    # a process started in the background by a non-interactive shell inherits SIGINT ignored, and Python
    # then leaves it so: the demo takes Ctrl-C itself, wherever it was started from
    previous_sigint = signal.signal(signal.SIGINT, _raise_interrupt)
    started = False
    code = 0
    try:
        if (gpu := _gpu_line(profile)) is not None:
            print(gpu, flush=True)
        with stages.stage("mesh up") as say:
            started = True
            processes.up(cfg, list(opts.workspaces), timeout=opts.start_timeout_s, run_dir=run_dir, services=plan)
            say(", ".join(names))
        spaces = [Workspace(w, opts.data_dir) for w in ws_names]
        entries, trajectories, maps, recordings = [], {}, {}, {}
        session = open_session(cfg)
        try:
            for ws in spaces:
                train_workspace(profile, ws, stages, session, cfg, opts.train_seed)
            from protocol import keys
            from protocol.sim import InfoRequest
            from services.evaluate.pictures import MapView
            from services.mesh.runtime import ask

            for ws in spaces:
                maps[ws.name] = MapView.from_info(ask(session, keys.SIM_INFO, InfoRequest(), timeout=30.0, prefix=cfg.prefix,
                                                      workspace=ws.name))
                for planner in CORE_PLANNERS + tuple(p for p in opts.planners if p not in CORE_PLANNERS):
                    try:
                        entry, traj, recording = score(session, cfg, opts, ws.name, planner, stages)
                    except (NoReply, RemoteError) as exc:
                        if planner in CORE_PLANNERS:
                            raise DemoError(f"scoring {planner} on {ws.name}: {exc}") from None
                        stages.line(f"{ws.name}: score {planner}", 0.0, f"not scored: {exc}")
                        continue
                    entries.append(entry)
                    trajectories[(ws.name, planner)] = traj
                    if opts.record_episodes:
                        recordings[(ws.name, planner)] = recording
                for robot in opts.robots:
                    for planner in CORE_PLANNERS:
                        try:
                            entries.append(score(session, cfg, opts, ws.name, planner, stages, robot)[0])
                        except (NoReply, RemoteError) as exc:
                            raise DemoError(f"scoring {planner} on {ws.name} with robot {robot}: {exc}") from None
        finally:
            session.close()
        from services.evaluate import report

        with stages.stage("report") as say:
            out = report.write_report(opts.runs_dir, entries, maps=maps, trajectories=trajectories,
                                      curves=[c for ws in spaces for c in ws.curves], stages=stages.done,
                                      about={"profile": profile.name, "seed": opts.seed, "train_seed": opts.train_seed,
                                             "episodes": opts.episodes, "step_limit": TEST_STEP_LIMIT,
                                             "data_dir": opts.data_dir})
            kept = keep_recordings(out, recordings)
            say(f"{out / 'report.md'} ({Path(opts.runs_dir) / 'latest'} links it)"
                + (f"; {len(kept)} recordings in {out / 'recordings'}/" if kept else ""))
        print("\n" + report.table_i_markdown(entries), flush=True)
    except KeyboardInterrupt as exc:
        print(f"\ninterrupted ({exc or 'Ctrl-C'}): every finished artefact is kept; run the demo again to go on", flush=True)
        code = 130
    except (DemoError, NoReply, RemoteError) as exc:
        print(f"lmdpgn demo: {exc}", file=sys.stderr, flush=True)
        code = 1
    finally:
        if started and not opts.keep:
            previous_int = signal.signal(signal.SIGINT, signal.SIG_IGN)  # a second Ctrl-C must not leave services behind
            try:
                t = time.monotonic()
                stopped = processes.down(run_dir, names=names)
                stages.line("mesh down", time.monotonic() - t, ", ".join(stopped))
            finally:
                signal.signal(signal.SIGINT, previous_int)
        elif started:
            how = "`lmdpgn down`" if run_dir == Path("run") else f"SIGTERM to the pids in {run_dir}/*.pid"
            print(f"mesh left running (--keep): stop it with {how}", flush=True)
        signal.signal(signal.SIGTERM, previous_term)
        signal.signal(signal.SIGINT, previous_sigint)
        print(f"{time.monotonic() - stages.t0:7.1f} s  total", flush=True)
        logging.getLogger().removeHandler(handler)
        handler.close()
    return code


__all__ = ["PROFILES", "Profile", "Options", "main", "add_arguments", "options_from_args"]
