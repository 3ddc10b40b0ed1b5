"""Watch the behaviours: an elite's episode as frames, a GIF, a strip of elites.

:func:`rollout` rebuilds an elite's policy from a run folder (its
``config.json`` and the genomes of ``archive_final.npz``, or of another
``archive_*.npz`` snapshot) and replays its episode with rendering on:

* on a deterministic task (``point-omni``, ``ant-omni``) that is the episode
  the run evaluated, bit for bit: the replayed fitness and descriptor equal the
  archive's (``tests/test_render.py`` checks it);
* on a stochastic task (``walker``, ``ant``, ``halfcheetah``, ``hopper``) the
  archive does not record which reset seed gave an elite its cell, so the
  replay is the first re-evaluation rollout of that cell (the seed tree's
  ``reevaluation`` stream, as :mod:`bdlab.reevaluation`): the elite's
  behaviour on one fresh draw of its initial joints, whose fitness may differ
  from the recorded best draw. Both are written on the frames.

A results-only copy made by ``bdlab slim`` has no genomes in its snapshots,
but keeps those of the elites :func:`select_cells` shows for ``cells=4`` (its
``elites_shown.npz``, see :func:`bdlab.slim.keep_shown`): those render as
from the full run, and only those.

The episode's actions are computed as evaluation computes them (one policy's
matrix products on the locomotion tasks, the batched ones on ``point-omni``),
and rendering only reads the simulation, so nothing of the episode changes.

:func:`select_cells` picks the elites to show (``"best"``, ``N`` elites that
are each the best of one of N distant regions of the archive, or cell ids),
:func:`annotate` writes fitness, descriptor and what the descriptor means
under a frame, :func:`write_gif` encodes frames with Pillow,
:func:`render_run` does all of it for ``bdlab render``, and :func:`strip`
draws an episode as one still row of frames (the reports' elites,
:func:`bdlab.ablation.figures.write_elite_strips`).
"""

from __future__ import annotations

import dataclasses
import math
import os
import zipfile
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from bdlab.archive import Archive
from bdlab.io import RunFolderError, read_json_object
from bdlab.policy import PolicyShape, policy_shape_for
from bdlab.reevaluation import reevaluation_seeds
from bdlab.slim import SHOWN, read_shown
from bdlab.tasks import Task, make_env

if TYPE_CHECKING:
    from bdlab.algorithms import Algorithm
    from bdlab.config import RunConfig

GIF_FPS = 15
"""Frame rate a GIF aims at (browsers slow GIFs of more than 50 frames/s)."""
FONT_SIZE = 11
"""Pixel size of the text written under the frames."""


class RenderError(ValueError):
    """A run folder, archive or cell choice that cannot be rendered."""


@dataclasses.dataclass
class Rollout:
    """One elite's rendered episode."""

    task: Task
    cell: int
    frames: np.ndarray
    """``(n_frames, height, width, 3)`` uint8: the state after reset and after
    every ``every``-th step, and the last step's."""
    frame_steps: np.ndarray
    """``(n_frames,)`` the env step each frame shows (0: after reset)."""
    fitness: float
    """The replayed episode's fitness (its rewards' sum)."""
    descriptor: np.ndarray
    """``(d,)`` the replayed episode's descriptor, normalised to [0, 1]."""
    recorded_fitness: float
    """The fitness the archive holds for this cell."""
    recorded_descriptor: np.ndarray
    """``(d,)`` the descriptor the archive holds for this cell."""
    steps: int
    """Env steps the episode ran."""
    seed: int
    """The episode's reset seed."""


@dataclasses.dataclass(frozen=True)
class _Source:
    task: Task
    shape: PolicyShape
    archive: Archive
    run_seed: int
    home: str
    """The run folder (or ``"the archive"``), for messages."""
    kept: dict[int, np.ndarray] | None = None
    """A results-only copy's kept genomes by cell; None: the archive's."""

    def check_kept(self, cells: list[int]) -> None:
        """Refuse, in one message, the cells whose policies a results-only
        copy did not keep."""
        missing = [c for c in cells if self.kept is not None and c not in self.kept]
        if missing:
            which = "cell" if len(missing) == 1 else "cells"
            raise RenderError(
                f"{self.home} is a results-only copy (made by `bdlab slim`): "
                f"it keeps the policies of cells {_short(list(self.kept))} only "
                f"({SHOWN}), not of {which} {_short(missing)}. Render one of "
                f"those, or rebuild every genome with `bdlab rerun {self.home} "
                "--out NEW_FOLDER` (the same config and seed give the same "
                "archive)"
            )

    def genome(self, cell: int) -> np.ndarray:
        self.check_kept([cell])
        return self.archive.genomes[cell] if self.kept is None else self.kept[cell]


def _config_from(path: Path):
    from bdlab.config import ConfigError, RunConfig
    from bdlab.tasks import TaskError

    try:
        config = RunConfig.from_dict(
            read_json_object(path / "config.json", "the run's config")
        )
        config.task_spec()
    except (RunFolderError, ConfigError, TaskError, TypeError) as err:
        raise RenderError(f"{path}: {err}") from None
    return config


def _source(
    run_or_archive: str | os.PathLike | Archive | Algorithm,
    config: RunConfig | None = None,
) -> _Source:
    """Task, policy shape, archive (with genomes) and run seed of a run
    folder, an ``archive_*.npz`` in one, an algorithm (``.archive`` and
    ``.config``) or an :class:`Archive` with its ``config``; of a
    results-only copy, the genomes it kept."""
    kept = None
    if isinstance(run_or_archive, Archive) or hasattr(run_or_archive, "archive"):
        archive = getattr(run_or_archive, "archive", run_or_archive)
        config = config or getattr(run_or_archive, "config", None)
        if config is None:
            raise RenderError(
                "rendering an Archive needs its run's config: rollout(archive, "
                "cell, config=RunConfig(...))"
            )
        where = home = "the archive"
    else:
        folder, npz = _archive_file(Path(run_or_archive))
        config = config or _config_from(folder)
        archive, kept = _load_archive(folder, npz)
        where, home = str(npz), str(folder)
    task = config.task_spec()
    if archive.descriptor_dim != task.descriptor_dim:
        raise RenderError(
            f"{where} has {archive.descriptor_dim}-D cells but task {task.name!r} "
            f"has {task.descriptor_dim}-D descriptors"
        )
    shape = policy_shape_for(task, config.policy_hidden)
    if archive.genome_dim != shape.n_params:
        raise RenderError(
            f"{where} holds genomes of {archive.genome_dim} numbers, but the "
            f"config's policy {shape.layer_sizes} has {shape.n_params}"
        )
    return _Source(task, shape, archive, int(config.seed), home, kept)


def _archive_file(path: Path) -> tuple[Path, Path]:
    """The run folder and the archive file of ``path``: a run folder (its
    ``archive_final.npz``) or one of its ``archive_*.npz`` snapshots."""
    if path.suffix == ".npz":
        folder, npz = path.parent, path
    else:
        folder, npz = path, path / "archive_final.npz"
    if not npz.is_file():
        raise RenderError(
            f"{npz} does not exist: render needs a finished run's folder "
            "(or one of its archive_*.npz snapshots)"
        )
    return folder, npz


def _load_archive(
    folder: Path, npz: Path
) -> tuple[Archive, dict[int, np.ndarray] | None]:
    """The archive of ``npz`` in run ``folder`` and, of a results-only copy,
    the genomes it kept (by cell; refused when it kept none)."""
    try:
        archive = Archive.load(npz)
    except (OSError, KeyError, ValueError, zipfile.BadZipFile) as err:
        raise RenderError(f"{npz} cannot be read as an archive: {err}") from None
    kept = _kept(folder, npz, archive) if archive.results_only else None
    if archive.results_only and kept is None:
        raise RenderError(
            f"{folder} is a results-only copy (made by `bdlab slim`): "
            f"{npz.name} holds no genomes, so there is no policy to roll "
            "out. Render the run it was copied from, or rebuild the "
            f"genomes by running it again: `bdlab rerun {folder} --out "
            "NEW_FOLDER` (the same config and seed give the same archive), "
            "then render NEW_FOLDER"
        )
    return archive, kept


def _kept(folder: Path, npz: Path, archive: Archive) -> dict[int, np.ndarray] | None:
    """The genomes a results-only copy kept (``elites_shown.npz``), by cell;
    None when it has none. They belong to the final archive's elites, so a
    snapshot of another moment is refused."""
    try:
        shown = read_shown(folder)
    except RunFolderError as err:
        raise RenderError(str(err)) from None
    if shown is None:
        return None
    cells = [int(c) for c in shown["cells"]]
    if npz.name != "archive_final.npz":
        raise RenderError(
            f"{npz} is a results-only snapshot; {folder}'s {SHOWN} keeps the "
            f"policies of the final archive's cells {_short(cells)}: render "
            f"{folder} (its archive_final.npz)"
        )
    if (
        shown["genomes"].shape != (len(cells), archive.genome_dim)
        or not all(0 <= c < archive.n_cells for c in cells)
        or not archive.filled[cells].all()
        or not np.array_equal(shown["fitness"], archive.fitness[cells])
        or not np.array_equal(shown["descriptors"], archive.descriptors[cells])
    ):
        raise RenderError(
            f"{folder / SHOWN} does not match {npz.name}: its cells "
            f"{_short(cells)} hold other elites (or genomes of another size)"
        )
    return dict(zip(cells, shown["genomes"], strict=True))


def episode_seed(run_seed: int, cell: int, rollout: int = 0) -> int:
    """The reset seed of an elite's replay.

    Args:
        run_seed: the run's seed (``config.seed``).
        cell: the elite's cell.
        rollout: which re-evaluation rollout of the cell.

    Returns:
        The seed of re-evaluation rollout ``rollout`` of ``cell``
        (:func:`bdlab.reevaluation.reevaluation_seeds`); on a deterministic
        task the episode does not depend on it.
    """
    return int(reevaluation_seeds(run_seed, [cell], rollout + 1)[0, rollout])


def default_every(task: Task) -> int:
    """Env steps between two frames so that a GIF plays at about
    :data:`GIF_FPS` frames per second of real time.

    Args:
        task: the task (its simulator's time step).

    Returns:
        At least 1: 1 on point-omni, 4 on the pybullet tasks.
    """
    return max(1, round(_task_fps(task) / GIF_FPS))


def _task_fps(task: Task) -> float:
    from bdlab.tasks.point import DT as POINT_DT

    if task.vectorised:
        return 1.0 / POINT_DT
    from bdlab.tasks.bullet import DT

    return 1.0 / DT


def rollout(
    run_or_archive: str | os.PathLike | Archive | Algorithm | _Source,
    cell: int,
    *,
    every: int | None = None,
    width: int | None = None,
    height: int | None = None,
    config: RunConfig | None = None,
    rollout_index: int = 0,
) -> Rollout:
    """Replay the elite of ``cell`` with rendering on (see the module docstring).

    Args:
        run_or_archive: a run folder (its ``archive_final.npz``), one of its
            ``archive_*.npz`` snapshots, an algorithm object (``.archive`` and
            ``.config``, as in the notebooks) or an :class:`Archive` given
            with ``config``.
        cell: a filled cell of the archive.
        every: env steps between frames (default :func:`default_every`); the
            state after reset and the last step are always drawn.
        width: frame width in pixels (default: the env's, 240).
        height: frame height in pixels (default: the env's, 180 on pybullet
            tasks, 240 on point-omni).
        config: the run's ``RunConfig`` (read from the folder when not given).
        rollout_index: which re-evaluation seed to replay on a stochastic task.

    Returns:
        The :class:`Rollout`: frames ``(n_frames, height, width, 3)``, the
        replayed fitness and descriptor, and the recorded ones.

    Raises:
        RenderError: the folder is no finished run, its archive has no
            genomes (a ``bdlab slim`` copy without ``elites_shown.npz``),
            ``cell`` is empty, or ``cell`` is not one a ``bdlab slim`` copy
            kept the policy of.
    """
    source = run_or_archive
    if not isinstance(source, _Source):
        source = _source(run_or_archive, config)
    task, archive = source.task, source.archive
    cell = _check_cell(archive, cell)
    every = _frame_interval(task, every)
    act = _policy(task, source.shape, source.genome(cell))
    seed = episode_seed(source.run_seed, cell, rollout_index)
    frames, frame_steps, info, t = _play(task, act, seed, every, width, height)
    return Rollout(
        task=task,
        cell=cell,
        frames=np.stack(frames),
        frame_steps=np.array(frame_steps),
        fitness=float(info["fitness"]),
        descriptor=np.asarray(info["descriptor"], dtype=np.float64),
        recorded_fitness=float(archive.fitness[cell]),
        recorded_descriptor=archive.descriptors[cell].copy(),
        steps=t,
        seed=seed,
    )


def rollouts(
    run_or_archive: str | os.PathLike | Archive | Algorithm | _Source,
    cells: Sequence[int],
    *,
    every: int | None = None,
    width: int | None = None,
    height: int | None = None,
    config: RunConfig | None = None,
) -> list[Rollout]:
    """:func:`rollout` of several cells, the run read once.

    Args:
        run_or_archive: as :func:`rollout`'s.
        cells: filled cells; of a results-only copy, cells it kept.
        every: env steps between frames (as :func:`rollout`'s).
        width: frame width in pixels (as :func:`rollout`'s).
        height: frame height in pixels (as :func:`rollout`'s).
        config: the run's ``RunConfig`` (as :func:`rollout`'s).

    Returns:
        One :class:`Rollout` per cell, in order.

    Raises:
        RenderError: as :func:`rollout`; the cells a results-only copy did
            not keep are named all at once, before any is played.
    """
    source = run_or_archive
    if not isinstance(source, _Source):
        source = _source(run_or_archive, config)
    source.check_kept(list(cells))
    return [rollout(source, c, every=every, width=width, height=height) for c in cells]


def _frame_interval(task: Task, every: int | None) -> int:
    """Env steps between two frames: ``every``, or :func:`default_every`'s
    when None; refused below 1."""
    every = default_every(task) if every is None else int(every)
    if every < 1:
        raise RenderError(f"every = {every} must be at least 1 (env steps per frame)")
    return every


def _policy(
    task: Task, shape: PolicyShape, genome: np.ndarray
) -> Callable[[np.ndarray], np.ndarray]:
    """The elite's action function, computed as evaluation computes it."""
    if task.vectorised:  # evaluation steps a batch: the batched products
        return lambda obs: shape.act_batch(genome[None], obs[None])[0]
    return lambda obs: shape.act(genome, obs)


def _play(
    task: Task,
    act: Callable[[np.ndarray], np.ndarray],
    seed: int,
    every: int,
    width: int | None,
    height: int | None,
) -> tuple[list[np.ndarray], list[int], dict, int]:
    """One rendered episode of ``act`` from ``seed`` on a new env of ``task``
    (frames ``width`` x ``height``, None: the env's): the frames (after
    reset, every ``every`` steps and at the end), their steps, the last info
    and the number of steps."""
    size = {k: int(v) for k, v in (("width", width), ("height", height)) if v}
    env = make_env(task, "rgb_array", **size)
    try:
        obs, _ = env.reset(seed=seed)
        frames, frame_steps = [env.render()], [0]
        t, done = 0, False
        while not done:
            action = act(obs).astype(np.float32)
            obs, _, terminated, truncated, info = env.step(action)
            t += 1
            done = terminated or truncated
            if t % every == 0 or done:
                frames.append(env.render())
                frame_steps.append(t)
    finally:
        env.close()
    return frames, frame_steps, info, t


def _check_cell(archive: Archive, cell) -> int:
    if isinstance(cell, bool) or not isinstance(cell, (int, np.integer)):
        raise RenderError(f"cell {cell!r} must be a cell index (an integer)")
    cell = int(cell)
    if not 0 <= cell < archive.n_cells or not archive.filled[cell]:
        filled = np.flatnonzero(archive.filled)
        raise RenderError(
            f"cell {cell} holds no elite; the archive's {len(filled)} filled "
            f"cells are {_short(filled)}"
        )
    return cell


def _short(cells: np.ndarray, n: int = 12) -> str:
    text = ", ".join(str(c) for c in cells[:n])
    return text + (", ..." if len(cells) > n else "")


# ------------------------------------------------------------------ which elites


def select_cells(
    archive: Archive,
    cells: str | int | Sequence[int] = "best",
    among: Sequence[int] | None = None,
) -> list[int]:
    """The cells to show.

    Args:
        archive: an archive with at least one elite.
        cells: ``"best"`` (the fittest elite), an int ``N`` (N regions of the
            archive: N filled cells spread out by farthest-point sampling of
            the centroids from the fittest one, each filled cell joining the
            nearest of them; the fittest elite of each region, fittest region
            first), or a list of cell ids.
        among: ``"best"`` and ``N`` choose among these cells only (default:
            every filled cell), e.g. those whose policies a results-only copy
            kept; cell ids are taken as given.

    Returns:
        Cell indices, without repeats.

    Raises:
        RenderError: the archive is empty, N < 1, or a cell holds no elite.
    """
    filled = np.flatnonzero(archive.filled)
    if among is not None:
        filled = np.intersect1d(filled, np.asarray(among, dtype=np.int64))
    if len(filled) == 0:
        raise RenderError("the archive is empty: there is no elite to show")
    fitness = archive.fitness[filled]
    if isinstance(cells, str):
        if cells != "best":
            raise RenderError(f"cells={cells!r}: give 'best', a number N or cell ids")
        return [int(filled[np.argmax(fitness)])]
    if isinstance(cells, (int, np.integer)) and not isinstance(cells, bool):
        return _regions(archive.centroids[filled], filled, fitness, int(cells))
    chosen = [_check_cell(archive, c) for c in cells]
    if not chosen:
        raise RenderError("no cells given")
    return list(dict.fromkeys(chosen))


def _regions(points, filled, fitness, n: int) -> list[int]:
    if n < 1:
        raise RenderError(f"cells = {n}: show at least 1 elite")
    n = min(n, len(filled))
    seeds = [int(np.argmax(fitness))]
    distance = np.linalg.norm(points - points[seeds[0]], axis=1)
    for _ in range(n - 1):
        seeds.append(int(np.argmax(distance)))
        distance = np.minimum(
            distance, np.linalg.norm(points - points[seeds[-1]], axis=1)
        )
    to_seed = np.linalg.norm(points[:, None, :] - points[seeds][None], axis=2)
    region = np.argmin(to_seed, axis=1)
    best = [
        int(np.flatnonzero(region == r)[np.argmax(fitness[region == r])])
        for r in range(n)
    ]
    best.sort(key=lambda i: -fitness[i])
    return [int(filled[i]) for i in best]


def parse_cells(values: list[str]) -> str | int | list[int]:
    """What ``bdlab render --cells`` asks for.

    Args:
        values: the flag's words: ``["best"]`` (also for none), ``["N"]``
            (N regions), or two or more cell ids; ``cell:ID`` names one id
            (``["cell:17"]``).

    Returns:
        ``"best"``, an int N or a list of cell ids, for :func:`select_cells`.

    Raises:
        RenderError: a word that is none of these.
    """
    values = list(values) or ["best"]
    if values == ["best"]:
        return "best"
    ids = [v.removeprefix("cell:") for v in values]
    if not all(v.isdigit() for v in ids):
        raise RenderError(
            f"--cells {' '.join(values)}: give 'best', a number N, cell ids "
            "(two or more) or cell:ID"
        )
    if len(values) == 1 and not values[0].startswith("cell:"):
        return int(values[0])
    return [int(v) for v in ids]


# ------------------------------------------------------------------ pictures


def _font():
    from PIL import ImageFont

    return ImageFont.load_default(size=FONT_SIZE)


def _wrap(draw, text: str, font, width: int) -> list[str]:
    """``text`` cut at spaces into lines of at most ``width`` pixels."""
    lines, line = [], ""
    for word in text.split(" "):
        candidate = f"{line} {word}".strip()
        if line and draw.textlength(candidate, font=font) > width:
            lines.append(line)
            line = word
        else:
            line = candidate
    return lines + [line]


def caption(result: Rollout, step: int) -> list[str]:
    """The text written under a frame.

    Args:
        result: the rollout the frame belongs to.
        step: the env step the frame shows.

    Returns:
        Lines: task, cell and step; the replayed fitness (and the archive's
        when they differ); the descriptor in raw units; what it measures.
    """
    task = result.task
    where = f"step {step}/{task.episode_length}"
    if step == result.steps < task.episode_length:
        where = f"fell at step {step}"
    return [f"{task.name} · cell {result.cell} · {where}", *_facts(result)]


def _facts(result: Rollout) -> list[str]:
    """The replayed fitness (and the archive's when they differ), the
    descriptor in raw units and what it measures."""
    task = result.task
    fitness = f"fitness {result.fitness:.1f}"
    if result.fitness != result.recorded_fitness:  # a stochastic task's other draw
        fitness += f" (archive: {result.recorded_fitness:.1f}, another start)"
    return [
        fitness,
        task.describe_descriptor(result.descriptor),
        f"({task.descriptor_meaning})" if task.descriptor_meaning else "",
    ]


LINE_HEIGHT = FONT_SIZE + 3
"""Pixels per line of text under a frame."""


def _wrapped(lines: list[str], width: int) -> list[str]:
    from PIL import Image, ImageDraw

    scratch = ImageDraw.Draw(Image.new("RGB", (1, 1)))
    font = _font()
    return [
        part for line in lines if line for part in _wrap(scratch, line, font, width - 6)
    ]


def annotate(
    frame: np.ndarray, lines: list[str], band: int | None = None
) -> np.ndarray:
    """A frame with text in a white band under it.

    Args:
        frame: ``(h, w, 3)`` uint8.
        lines: the text, each line wrapped to the frame's width.
        band: the band's height in pixels (default: what the text needs), so
            that the frames of one animation keep one size.

    Returns:
        ``(h + band, w, 3)`` uint8.
    """
    from PIL import Image, ImageDraw

    h, w = frame.shape[:2]
    wrapped = _wrapped(lines, w)
    band = len(wrapped) * LINE_HEIGHT + 6 if band is None else band
    image = Image.new("RGB", (w, h + band), "white")
    image.paste(Image.fromarray(frame), (0, 0))
    draw = ImageDraw.Draw(image)
    font = _font()
    for i, line in enumerate(wrapped):
        draw.text((3, h + 3 + i * LINE_HEIGHT), line, fill="black", font=font)
    return np.asarray(image)


def annotated_frames(result: Rollout) -> np.ndarray:
    """Every frame of a rollout with its :func:`caption`.

    Args:
        result: a rollout with frames ``(n_frames, h, w, 3)``.

    Returns:
        ``(n_frames, h + band, w, 3)`` uint8, one band height for all (the
        longest caption's).
    """
    captions = [caption(result, step) for step in result.frame_steps]
    width = result.frames.shape[2]
    band = max(len(_wrapped(c, width)) for c in captions) * LINE_HEIGHT + 6
    return np.stack([
        annotate(frame, lines, band)
        for frame, lines in zip(result.frames, captions, strict=True)
    ])  # fmt: skip


def strip(
    result: Rollout, frames: int = 4, size: int | None = None, title: str = ""
) -> np.ndarray:
    """One elite's episode as a still picture: a row of frames, each with its
    step, above a caption (``title``, task, cell, how long the episode ran,
    fitness, descriptor and what it measures).

    Args:
        result: a rollout with frames ``(n_frames, h, w, 3)``.
        frames: how many of its frames to show, spread evenly from the first
            (after reset) to the last (fewer when it has fewer).
        size: each frame's width and height in pixels, resized from the
            rollout's with Pillow's Lanczos filter (default: as rendered).
        title: a first line of the caption (none when empty).

    Returns:
        ``(H, k * size, 3)`` uint8 for the ``k`` frames shown; ``H`` is the
        frame, its step's line and the wrapped caption.
    """
    from PIL import Image

    n = min(max(1, int(frames)), len(result.frames))
    picks = np.linspace(0, len(result.frames) - 1, n).round().astype(int)
    tiles = []
    for i in picks:
        frame = result.frames[i]
        if size is not None and frame.shape[:2] != (size, size):
            resized = Image.fromarray(frame).resize((size, size), Image.LANCZOS)
            frame = np.asarray(resized)
        tiles.append(annotate(frame, [f"step {result.frame_steps[i]}"]))
    task = result.task
    ran = f"{result.steps} steps"
    if result.steps < task.episode_length:
        ran = f"fell at step {result.steps} of {task.episode_length}"
    head = f"{task.name} · cell {result.cell} · {ran}"
    return annotate(np.concatenate(tiles, axis=1), [title, head, *_facts(result)])


def stack(pictures: list[np.ndarray]) -> np.ndarray:
    """Pictures one above the other, left-aligned, white where one is narrower.

    Args:
        pictures: ``[(h_i, w_i, 3), ...]`` uint8.

    Returns:
        ``(sum h_i, max w_i, 3)`` uint8.
    """
    width = max(p.shape[1] for p in pictures)
    pad = [((0, 0), (0, width - p.shape[1]), (0, 0)) for p in pictures]
    return np.concatenate(
        [np.pad(p, w, constant_values=255) for p, w in zip(pictures, pad, strict=True)]
    )


def tile(animations: list[np.ndarray], columns: int | None = None) -> np.ndarray:
    """Several animations side by side, in rows of ``columns``.

    Args:
        animations: ``[(n_i, h, w, 3), ...]`` uint8, one frame size; a
            shorter one holds its last frame (an episode that ended early).
        columns: animations per row (default: all of them, at most 4).

    Returns:
        ``(max n_i, rows * h, columns * w, 3)`` uint8, white where no tile is.

    Raises:
        RenderError: the frame sizes differ.
    """
    n = len(animations)
    columns = min(n, 4) if columns is None else max(1, min(int(columns), n))
    rows = math.ceil(n / columns)
    length = max(len(a) for a in animations)
    h, w = animations[0].shape[1:3]
    if any(a.shape[1:] != (h, w, 3) for a in animations):
        raise RenderError("animations to tile must share one frame size")
    grid = np.full((length, rows * h, columns * w, 3), 255, np.uint8)
    for k, frames in enumerate(animations):
        r, c = divmod(k, columns)
        held = np.concatenate([frames, np.repeat(frames[-1:], length - len(frames), 0)])
        grid[:, r * h : (r + 1) * h, c * w : (c + 1) * w] = held
    return grid


def write_gif(
    frames: np.ndarray, path: str | os.PathLike, fps: float = GIF_FPS
) -> Path:
    """Encode frames as a looping GIF with Pillow.

    Args:
        frames: ``(n, h, w, 3)`` uint8.
        path: where to write; must end in ``.gif`` (its folder is created).
        fps: frames per second (GIF stores whole hundredths of a second per
            frame; at most 50).

    Returns:
        ``path``, as a Path.

    Raises:
        RenderError: ``path`` does not end in ``.gif``.
    """
    from PIL import Image

    path = Path(path)
    if path.suffix.lower() != ".gif":
        raise RenderError(f"{path}: only .gif animations are written (Pillow)")
    path.parent.mkdir(parents=True, exist_ok=True)
    images = [Image.fromarray(np.asarray(f, dtype=np.uint8)) for f in frames]
    duration = 10 * max(2, round(100 / fps))  # milliseconds, whole centiseconds
    images[0].save(
        path, save_all=True, append_images=images[1:], duration=duration, loop=0
    )
    return path


def render_run(
    run: str | os.PathLike,
    cells: str | int | Sequence[int] = "best",
    out: str | os.PathLike | None = None,
    *,
    every: int | None = None,
    width: int | None = None,
    height: int | None = None,
    columns: int | None = None,
) -> Path:
    """Roll the chosen elites of a run out and write them as one GIF.

    Args:
        run: a run folder (or one of its ``archive_*.npz`` snapshots).
        cells: which elites (see :func:`select_cells`); of a results-only
            copy, ``"best"`` and ``N`` choose among the elites it kept the
            policies of (``N`` at least their number: all of them).
        out: the ``.gif`` to write (default ``<run folder's name>_<cells>.gif``
            in the current folder).
        every: env steps per frame (default :func:`default_every`).
        width: frame width in pixels (default the env's).
        height: frame height in pixels (default the env's).
        columns: elites per row of the grid (default: up to 4).

    Returns:
        The path of the GIF written.

    Raises:
        RenderError: see :func:`rollout` and :func:`select_cells`.
    """
    source = _source(run)
    among = None if source.kept is None else list(source.kept)
    chosen = select_cells(source.archive, cells, among)
    results = rollouts(source, chosen, every=every, width=width, height=height)
    animations = [annotated_frames(r) for r in results]
    band = max(a.shape[1] for a in animations)
    animations = [_pad_height(a, band) for a in animations]
    if out is None:
        folder = Path(run) if Path(run).suffix != ".npz" else Path(run).parent
        name = cells if isinstance(cells, (str, int)) else "_".join(map(str, chosen))
        out = Path(f"{folder.resolve().name}_{name}.gif")
    step_every = default_every(source.task) if every is None else every
    return write_gif(
        tile(animations, columns), out, _task_fps(source.task) / step_every
    )


def _pad_height(frames: np.ndarray, height: int) -> np.ndarray:
    pad = height - frames.shape[1]
    if pad == 0:
        return frames
    return np.pad(frames, ((0, 0), (0, pad), (0, 0), (0, 0)), constant_values=255)


def show_elites(
    run, cells: Sequence[int], frames: int = 4, size: int = 160, every: int = 4
) -> list[Rollout]:
    """Replay each cell's elite in a notebook: ``frames`` frames of each in a
    row (a matplotlib figure), a line of its fitness and descriptor, then all
    the episodes side by side as one inline GIF.

    Args:
        run: what :func:`rollout` replays from (a run folder or an object
            with ``archive``, ``task`` and the run's config).
        cells: the cells whose elites to replay.
        frames: how many frames of each episode the figure shows.
        size: each frame's width and height, in pixels.
        every: a frame every ``every`` env steps.

    Returns:
        The rollouts, one per cell, in order.
    """
    import tempfile

    import matplotlib.pyplot as plt
    from IPython.display import Image, display

    plays = [rollout(run, c, every=every, width=size, height=size) for c in cells]
    fig, axes = plt.subplots(
        len(plays), frames, figsize=(2.2 * frames, 2.4 * len(plays)), squeeze=False
    )
    for row, play in zip(axes, plays, strict=True):
        picks = np.linspace(0, len(play.frames) - 1, frames).round().astype(int)
        for ax, i in zip(row, picks, strict=True):
            ax.imshow(play.frames[i])
            ax.set_axis_off()
            ax.set_title(f"cell {play.cell}, step {play.frame_steps[i]}", fontsize=8)
        where = play.task.describe_descriptor(play.descriptor)
        print(f"cell {play.cell}: fitness {play.fitness:.1f}, {where}")
    fig.tight_layout()
    plt.show()
    with tempfile.TemporaryDirectory() as folder:
        animation = tile([annotated_frames(p) for p in plays])
        gif = write_gif(animation, Path(folder) / "elites.gif")
        display(Image(data=gif.read_bytes(), format="gif"))
    return plays
