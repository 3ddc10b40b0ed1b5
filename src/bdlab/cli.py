"""``bdlab``: the command line.

    bdlab run --task ant-omni --algo me --budget demo --seed 0 --out runs/demo

Every flag is checked before any compute; a bad one gets one message naming
the value and what is allowed, and exit code 2.
"""

from __future__ import annotations

import argparse
import sys
from datetime import datetime
from pathlib import Path

from bdlab.config import (
    ALGORITHMS,
    ARCHIVES,
    BUDGETS,
    PG_SETTINGS,
    ConfigError,
    RLConfig,
    RunConfig,
    field_docs,
    make_config,
)
from bdlab.io import RunFolderError


class _Parser(argparse.ArgumentParser):
    """argparse, but a bad input gets one line (and --help stays one flag away)."""

    def error(self, message):
        self.exit(2, f"{self.prog}: error: {message} (see '{self.prog} --help')\n")


def _parser() -> argparse.ArgumentParser:
    from bdlab.tasks import TASKS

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
        "--task", default="ant-omni", choices=sorted(TASKS), help=docs["task"]
    )
    run.add_argument("--algo", default="me", choices=ALGORITHMS, help=docs["algo"])
    run.add_argument(
        "--budget",
        default="demo",
        choices=list(BUDGETS),
        help="budget preset: "
        + ", ".join(
            f"{b.name} ({b.evaluations} evals, {b.n_cells} cells)"
            for b in BUDGETS.values()
        ),
    )
    run.add_argument("--seed", type=int, default=0, help=docs["seed"])
    run.add_argument(
        "--out",
        type=Path,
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
        "--greedy-actors", type=int, metavar="M", help=docs["greedy_actors"]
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
    run.add_argument("--workers", type=int, help=docs["workers"])
    run.add_argument("--no-progress", action="store_true", help="no progress bar")
    return parser


def _run(args, parser) -> int:
    from bdlab.algorithms import Driver

    bounds = None
    if args.descriptor_bounds is not None:
        values = args.descriptor_bounds
        if len(values) % 2:
            parser.error(
                f"--descriptor-bounds {values} must be LOW HIGH pairs "
                "(an even number of values)"
            )
        bounds = tuple(zip(values[0::2], values[1::2], strict=True))
    rl = {"critic_steps": args.critic_steps, "length_scale": args.length_scale}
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
            greedy_actors=args.greedy_actors,
            rl=rl,
            workers=args.workers,
            progress=not args.no_progress,
        )
        out = args.out
        if out is None:
            stamp = datetime.now().strftime("%Y%m%d-%H%M%S")
            out = (
                Path("runs")
                / f"{args.task}_{args.algo}_{args.budget}_s{args.seed}_{stamp}"
            )
        driver = Driver(config, out)
    except (ConfigError, RunFolderError) as err:
        parser.error(str(err))
    driver.run()
    last = driver.rows[-1]
    print(f"run folder: {driver.folder}")
    print(
        f"evaluations {last['evaluations']}, coverage {last['coverage_frac']:.3f} "
        f"({last['filled_cells']} cells), QD-score {last['qd_score']:.6g}, "
        f"max fitness {last['max_fitness']:.6g}"
    )
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = _parser()
    args = parser.parse_args(argv)
    sub = parser._subparsers._group_actions[0].choices[args.command]
    if args.command == "run":
        return _run(args, sub)
    return 2  # pragma: no cover - argparse rejects unknown commands


if __name__ == "__main__":
    sys.exit(main())
