"""``bdlab``: the command line.

    bdlab run --task ant-omni --algo me --budget demo --seed 0 --out runs/demo
    bdlab run --resume runs/demo           # continue from its checkpoint
    bdlab rerun runs/demo --out runs/again # the same config again, from scratch

Every flag is checked before any compute; a bad one gets one message naming
the value and what is allowed, and exit code 2, and so does a run folder that
cannot be used (in use by another process, holding another run's files, or
with a damaged config.json, manifest.json or checkpoint). A run stopped by
SIGINT or SIGTERM writes a checkpoint and exits with 130; a run that fails
(non-finite numbers, evaluation workers that keep dying, a disk that is full)
records "failed" in its manifest, says why and how to go on in one line, and
exits with 1.
"""

from __future__ import annotations

import argparse
import re
import sys
from datetime import datetime
from pathlib import Path

from bdlab.config import (
    ALGORITHMS,
    ARCHIVES,
    BUDGETS,
    GREEDY_SLOTS,
    PG_SETTINGS,
    SCHEDULES,
    ConfigError,
    RLConfig,
    RunConfig,
    field_docs,
    make_config,
)
from bdlab.io import RunFolderError


class _Parser(argparse.ArgumentParser):
    """argparse, but a bad input gets one line (and --help stays one flag away),
    and a negative number in scientific notation (``-1e3``) is a value, not a
    flag (argparse's own test knows only ``-4`` and ``-.5``)."""

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self._negative_number_matcher = NEGATIVE_NUMBER

    def error(self, message):
        self.exit(2, f"{self.prog}: error: {message} (see '{self.prog} --help')\n")


NEGATIVE_NUMBER = re.compile(r"^-(\d+\.?\d*|\.\d+)([eE][-+]?\d+)?$")
"""What reads as a negative number, not a flag: -4, -4., -.5, -1e3, -2.5E-3."""


def _folder(text: str) -> Path:
    """A folder argument: any path but the empty one (which would mean '.')."""
    if not text.strip():
        raise argparse.ArgumentTypeError("an empty path is not a folder; name one")
    return Path(text)


def _parser() -> argparse.ArgumentParser:
    from bdlab.tasks import SIMULATORS, TASKS

    docs = field_docs(RunConfig)
    parser = _Parser(prog="bdlab", description=__doc__.split("\n")[0])
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)
    run = sub.add_parser(
        "run",
        help="run one algorithm on one task into a run folder",
        description="Run one (config, seed) into a run folder: config.json, "
        "manifest.json, metrics.csv, archive_<evals>.npz snapshots, archive.png.",
    )
    run.add_argument(
        "--resume",
        type=_folder,
        metavar="FOLDER",
        help="continue the run in FOLDER from its newest checkpoint (only "
        "--workers, --no-progress and --strict-version may be given with it); "
        "warns when the code (commit, dirty tree, lock file) or the machine "
        "(CPU model, torch's CPU capability) differ from the run's",
    )
    run.add_argument(
        "--strict-version",
        action="store_true",
        help="with --resume: refuse, instead of warning, when the commit, "
        "dirty tree or lock file differ from the run's",
    )
    run.add_argument(
        "--task", choices=sorted(TASKS), help=docs["task"] + " Default: ant-omni."
    )
    run.add_argument("--algo", choices=ALGORITHMS, help=docs["algo"] + " Default: me.")
    run.add_argument(
        "--budget",
        choices=list(BUDGETS),
        help="budget preset: "
        + ", ".join(
            f"{b.name} ({b.evaluations} evals, {b.n_cells} cells)"
            for b in BUDGETS.values()
        )
        + " (default: demo)",
    )
    run.add_argument("--seed", type=int, help=docs["seed"] + " Default: 0.")
    run.add_argument(
        "--out",
        type=_folder,
        default=None,
        help="run folder to create (default: runs/<task>_<algo>_<budget>"
        "_s<seed>_<time>); refused if it already holds a run",
    )
    run.add_argument("--evaluations", type=int, help="override: " + docs["evaluations"])
    run.add_argument("--batch-size", type=int, help="override: " + docs["batch_size"])
    run.add_argument(
        "--initial-population", type=int, help="override: " + docs["initial_population"]
    )
    run.add_argument(
        "--cells", type=int, dest="n_cells", help="override: " + docs["n_cells"]
    )
    run.add_argument("--archive", choices=ARCHIVES, help=docs["archive"])
    run.add_argument(
        "--descriptor-bounds",
        type=float,
        nargs="+",
        metavar="X",
        help="raw descriptor bounds as LOW HIGH per dimension, e.g. "
        "'-3 3 -3 3' for ant-omni (default: the task's)",
    )
    run.add_argument(
        "--simulator", choices=SIMULATORS, help=docs["simulator"] + " Default: fast."
    )
    run.add_argument(
        "--greedy-actors", type=int, metavar="M", help=docs["greedy_actors"]
    )
    run.add_argument(
        "--greedy-slots",
        choices=GREEDY_SLOTS,
        help=docs["greedy_slots"] + " Default: shared.",
    )
    run.add_argument(
        "--schedule", choices=SCHEDULES, help=docs["schedule"] + " Default: sync."
    )
    rl_docs = field_docs(RLConfig)
    run.add_argument(
        "--pg-settings",
        choices=list(PG_SETTINGS),
        help="PG variation preset (steps, learning rate): "
        + ", ".join(f"{k} {v}" for k, v in PG_SETTINGS.items())
        + " (default: pga22, the thesis's)",
    )
    run.add_argument(
        "--critic-steps", type=int, help="override: " + rl_docs["critic_steps"]
    )
    run.add_argument(
        "--length-scale", type=float, help="override: " + rl_docs["length_scale"]
    )
    run.add_argument(
        "--reward-offset",
        type=float,
        metavar="C",
        help="override: " + rl_docs["reward_offset"],
    )
    run.add_argument("--device", help=rl_docs["device"] + " Default: cpu.")
    run.add_argument(
        "--checkpoint-every",
        type=int,
        metavar="G",
        help=docs["checkpoint_every"] + " Default: 10.",
    )
    run.add_argument("--workers", type=int, help=docs["workers"])
    _executor_flags(run, "evaluations")
    run.add_argument("--no-progress", action="store_true", help="no progress bar")
    ablate = sub.add_parser(
        "ablate",
        help="run an ablation file's runs (papermill) and write its report",
        description="Run every (arm, task, seed) of an ablation file with "
        "notebooks/run_experiment (skipping finished runs, copying identical "
        "finished runs of other ablations, resuming interrupted ones), then notebooks/ablation_report into a new "
        "reports/<ablation>/<date>_<sha>[-dirty]_<tasks>_<budget>/ folder.",
    )
    ablate.add_argument(
        "file", type=Path, help="an ablation file, e.g. ablations/greedy_actors.toml"
    )
    ablate.add_argument(
        "--budget", choices=list(BUDGETS), help="override the file's budget"
    )
    ablate.add_argument(
        "--task",
        action="append",
        choices=sorted(TASKS),
        help="override the file's tasks (repeatable)",
    )
    ablate.add_argument(
        "--seeds", type=int, metavar="N", help="use seeds 0..N-1 instead of the file's"
    )
    ablate.add_argument(
        "--jobs", type=int, default=1, help="runs at a time (default 1)"
    )
    ablate.add_argument(
        "--workers", type=int, help="evaluation workers per run (default: cores / jobs)"
    )
    ablate.add_argument(
        "--runs-dir", type=Path, default=Path("runs/ablations"), help="where runs go"
    )
    ablate.add_argument(
        "--reports-dir",
        type=Path,
        default=Path("runs/reports"),
        help="where the report and its index.md go (default: runs/reports, "
        "outside the tracked tree; the committed reports are written with "
        "--reports-dir reports)",
    )
    _executor_flags(ablate, "whole runs")
    rerun = sub.add_parser(
        "rerun",
        help="run a run folder's config again into a new folder",
        description="Run the config.json of SOURCE again, from scratch, into "
        "--out: the same seed and settings give the same metrics and archive. "
        "Warns when the code or the lock file differ from SOURCE's manifest.",
    )
    rerun.add_argument("source", type=_folder, help="a run folder")
    rerun.add_argument("--out", type=_folder, required=True, help="the new run folder")
    rerun.add_argument(
        "--strict-version",
        action="store_true",
        help="refuse, instead of warning, when the commit, dirty tree or lock "
        "file differ from SOURCE's",
    )
    rerun.add_argument("--workers", type=int, help=docs["workers"])
    rerun.add_argument("--no-progress", action="store_true", help="no progress bar")
    return parser


def _executor_flags(parser, what: str) -> None:
    from bdlab.executors import EXECUTORS

    parser.add_argument(
        "--executor",
        choices=EXECUTORS,
        default="local",
        help=f"where {what} run: 'local' (default) or 'dask' (a Dask cluster)",
    )
    parser.add_argument(
        "--scheduler",
        metavar="ADDRESS",
        help="with --executor dask: the scheduler, e.g. tcp://10.0.0.5:8786 "
        "(default: a local Dask cluster, one worker process per core)",
    )


def _client(args, parser):
    """The Dask client the flags ask for (None for local execution)."""
    if args.executor == "local":
        if args.scheduler:
            parser.error("--scheduler needs --executor dask")
        return None
    from bdlab.executors import ExecutorError, dask_client

    try:
        return dask_client(args.scheduler)
    except ExecutorError as err:
        parser.error(str(err))


CONFIG_FLAGS = (
    "task", "algo", "budget", "seed", "out", "evaluations", "batch_size",
    "initial_population", "n_cells", "archive", "descriptor_bounds",
    "greedy_actors", "greedy_slots", "schedule", "pg_settings", "critic_steps",
    "length_scale", "reward_offset", "checkpoint_every", "simulator", "device",
)  # fmt: skip


def _execute(make_runner, parser) -> int:
    """Build the runner (bad input: exit 2), run it, and report the outcome."""
    from bdlab.checkpoint import CheckpointError
    from bdlab.critic import NonFiniteError
    from bdlab.evaluation import EvaluationError
    from bdlab.runner import RunInterrupted

    try:
        runner = make_runner()
    except (ConfigError, RunFolderError, CheckpointError) as err:
        parser.error(str(err))
    except OSError as err:
        return _fail(f"cannot write the run folder: {err}")
    try:
        runner.run()
    except RunInterrupted as err:
        print(f"bdlab: {err}", file=sys.stderr)
        return 130
    except KeyboardInterrupt:
        print(
            f"bdlab: interrupted at once (a second SIGINT); resume from the last "
            f"checkpoint with: bdlab run --resume {runner.folder}",
            file=sys.stderr,
        )
        return 130
    except (NonFiniteError, EvaluationError) as err:
        return _fail(str(err))
    except OSError as err:
        return _fail(f"cannot write to {runner.folder}: {err}{runner.failure_note}")
    last = runner.algorithm.rows[-1]
    print(f"run folder: {runner.folder}")
    print(
        f"evaluations {last['evaluations']}, coverage {last['coverage_frac']:.3f} "
        f"({last['filled_cells']} cells), QD-score {last['qd_score']:.6g}, "
        f"max fitness {last['max_fitness']:.6g}"
    )
    return 0


def _fail(message: str) -> int:
    print(f"bdlab: error: {message}", file=sys.stderr)
    return 1


def _run(args, parser) -> int:
    from bdlab.runner import Runner

    if args.resume is not None:
        given = [f for f in CONFIG_FLAGS if getattr(args, f) is not None]
        if given:
            flags = ", ".join("--" + f.replace("_", "-") for f in given)
            parser.error(
                f"--resume continues a run as it was configured; {flags} cannot "
                "be given with it (only --workers, --no-progress and "
                "--strict-version)"
            )
        return _execute(
            lambda: Runner.resume(
                args.resume,
                workers=args.workers,
                progress=not args.no_progress,
                strict_version=args.strict_version,
            ),
            parser,
        )
    if args.strict_version:
        parser.error("--strict-version applies to --resume only")
    args.task = args.task or "ant-omni"
    args.algo = args.algo or "me"
    args.budget = args.budget or "demo"
    args.seed = 0 if args.seed is None else args.seed
    bounds = None
    if args.descriptor_bounds is not None:
        values = args.descriptor_bounds
        if len(values) % 2:
            parser.error(
                f"--descriptor-bounds {values} must be LOW HIGH pairs "
                "(an even number of values)"
            )
        bounds = tuple(zip(values[0::2], values[1::2], strict=True))
    rl = {
        "critic_steps": args.critic_steps,
        "length_scale": args.length_scale,
        "reward_offset": args.reward_offset,
        "device": args.device,
    }
    if args.pg_settings is not None:
        rl["pg_steps"], rl["pg_lr"] = PG_SETTINGS[args.pg_settings]
    try:
        config = make_config(
            args.budget,
            task=args.task,
            algo=args.algo,
            seed=args.seed,
            evaluations=args.evaluations,
            batch_size=args.batch_size,
            initial_population=args.initial_population,
            n_cells=args.n_cells,
            archive=args.archive,
            descriptor_bounds=bounds,
            simulator=args.simulator,
            greedy_actors=args.greedy_actors,
            greedy_slots=args.greedy_slots,
            schedule=args.schedule,
            rl=rl,
            checkpoint_every=args.checkpoint_every,
            workers=args.workers,
            progress=not args.no_progress,
        )
    except ConfigError as err:
        parser.error(str(err))
    out = args.out
    if out is None:
        stamp = datetime.now().strftime("%Y%m%d-%H%M%S")
        out = (
            Path("runs") / f"{args.task}_{args.algo}_{args.budget}_s{args.seed}_{stamp}"
        )
    client = _client(args, parser)
    if client is None:
        return _execute(lambda: Runner(config, out), parser)
    from bdlab.executors import executor_for

    with client:
        return _execute(lambda: Runner(config, out, executor_for(client)), parser)


def _rerun(args, parser) -> int:
    import dataclasses

    from bdlab.io import read_json_object
    from bdlab.manifest import differences, manifest
    from bdlab.runner import Runner

    source = args.source
    if not (source / "config.json").is_file():
        parser.error(f"{str(source)!r} holds no run to rerun (no config.json there)")
    try:
        raw = read_json_object(source / "config.json", "the run's config")
        config = RunConfig.from_dict(raw)
        changes = {"workers": args.workers, "progress": not args.no_progress}
        config = dataclasses.replace(
            config, **{k: v for k, v in changes.items() if v is not None}
        )
    except RunFolderError as err:
        parser.error(str(err))
    except (ConfigError, TypeError, ValueError) as err:
        parser.error(f"{source / 'config.json'} is not a bdlab config: {err}")
    recorded = {}
    if (source / "manifest.json").exists():
        try:
            recorded = read_json_object(source / "manifest.json", "the run's manifest")
        except RunFolderError as err:
            parser.error(f"{err}; cannot compare the code and machine versions")
    else:
        print(
            f"bdlab: warning: {source} has no manifest.json: the code and "
            "machine it ran on are unknown; results may differ",
            file=sys.stderr,
        )
    here = manifest(config.to_dict(), config.n_workers())
    code, machine = differences(recorded, here, str(source))
    if code and args.strict_version:
        parser.error(f"--strict-version: {'; '.join(code)}")
    for line in code + machine:
        print(f"bdlab: warning: {line}", file=sys.stderr)
    return _execute(lambda: Runner(config, args.out), parser)


def _ablate(args, parser) -> int:
    from bdlab.ablation import (
        AblationError,
        AblationInterrupted,
        load_ablation,
        run_ablation,
    )

    if args.jobs < 1:
        parser.error(f"--jobs {args.jobs} must be >= 1")
    if args.workers is not None and args.workers < 1:
        parser.error(f"--workers {args.workers} must be >= 1")
    if args.seeds is not None and args.seeds < 1:
        parser.error(f"--seeds {args.seeds} must be >= 1")
    try:
        ablation = load_ablation(args.file).with_overrides(
            budget=args.budget,
            tasks=args.task,
            seeds=None if args.seeds is None else range(args.seeds),
        )
        from bdlab.ablation import job_state

        for job in ablation.jobs():  # a folder of another run is refused up front
            job_state(job, args.runs_dir)
    except AblationError as err:
        parser.error(str(err))
    client = _client(args, parser)
    executor = None
    if client is not None:
        from bdlab.executors import executor_for

        executor = executor_for(client)
    try:
        run_ablation(
            ablation,
            args.runs_dir,
            args.reports_dir,
            jobs=args.jobs,
            workers=args.workers,
            executor=executor,
        )
    except AblationInterrupted as err:
        print(f"bdlab: {err}", file=sys.stderr)
        return 130
    except KeyboardInterrupt:
        print(
            "bdlab: interrupted; run the same command again to continue",
            file=sys.stderr,
        )
        return 130
    except RuntimeError as err:
        return _fail(str(err))
    finally:
        if client is not None:
            client.close()
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = _parser()
    args = parser.parse_args(argv)
    sub = parser._subparsers._group_actions[0].choices[args.command]
    if args.command == "run":
        return _run(args, sub)
    if args.command == "rerun":
        return _rerun(args, sub)
    if args.command == "ablate":
        return _ablate(args, sub)
    return 2  # pragma: no cover - argparse rejects unknown commands


if __name__ == "__main__":
    sys.exit(main())
