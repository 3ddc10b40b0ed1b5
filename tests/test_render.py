"""Rendering: frames that change no number, replays of elites, GIFs."""

from __future__ import annotations

import dataclasses
import hashlib
import json
import shutil
import warnings
import zipfile
from types import SimpleNamespace

import gymnasium
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env
from PIL import Image, ImageSequence

import bdlab  # noqa: F401  (registers the gymnasium ids)
from bdlab import render
from bdlab.archive import Archive, CVTArchive
from bdlab.cli import main
from bdlab.config import RunConfig, make_config
from bdlab.policy import policy_shape_for
from bdlab.reevaluation import ARRAYS, reevaluate
from bdlab.runner import Runner
from bdlab.slim import KEPT, SHOWN
from bdlab.tasks import TASKS, get_task, make_env


def _episode(task, genome, render_mode, seed=1):
    """A whole episode of ``genome``; with rendering, a frame after every step."""
    shape = policy_shape_for(task)
    env = make_env(task, render_mode, width=32, height=24)
    obs, _ = env.reset(seed=seed)
    observations, rewards, frames = [obs], [], []
    done = False
    while not done:
        obs, reward, terminated, truncated, info = env.step(
            shape.act(genome, obs).astype(np.float32)
        )
        observations.append(obs)
        rewards.append(reward)
        frames.append(env.render())
        done = terminated or truncated
    env.close()
    return np.stack(observations), np.array(rewards), info, frames


@pytest.mark.parametrize(
    "name, simulator",
    [("point-omni", "fast"), ("walker", "fast"), ("ant-omni", "fast"),
     ("walker", "reference")],
)  # fmt: skip
def test_a_rendered_episode_equals_an_unrendered_one_bit_for_bit(name, simulator):
    task = get_task(name, simulator=simulator)
    if name == "ant-omni":  # a shorter episode: the same steps, less time
        task = dataclasses.replace(task, episode_length=150)
    genome = policy_shape_for(task).init(1, np.random.default_rng(3))[0]
    obs, rewards, info, frames = _episode(task, genome, None)
    r_obs, r_rewards, r_info, r_frames = _episode(task, genome, "rgb_array")
    assert all(f is None for f in frames)
    assert all(f.shape == (24, 32, 3) and f.dtype == np.uint8 for f in r_frames)
    assert len({f.tobytes() for f in r_frames}) > 1  # the picture moves
    assert np.array_equal(obs, r_obs) and np.array_equal(rewards, r_rewards)
    assert info["fitness"] == r_info["fitness"]
    assert np.array_equal(info["descriptor"], r_info["descriptor"])


@pytest.mark.parametrize("name", sorted(TASKS))
def test_every_registered_id_renders_and_passes_the_env_checker(name):
    task = get_task(name)
    env = gymnasium.make(task.gym_id, render_mode="rgb_array")
    assert env.spec.max_episode_steps == task.episode_length
    assert env.unwrapped.metadata["render_modes"] == ["rgb_array"]
    assert env.unwrapped.metadata["render_fps"] > 0
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(env.unwrapped)
    # the only complaint: observations are unbounded, as the tasks define them
    assert all("infinity" in str(w.message) for w in caught), caught
    env.reset(seed=0)
    env.step(env.action_space.sample())
    frame = env.render()
    width, height = (240, 240) if task.vectorised else (240, 180)
    assert frame.shape == (height, width, 3) and frame.dtype == np.uint8
    assert frame.std() > 0
    env.close()


def test_only_rgb_array_rendering_is_offered():
    for name in ("point-omni", "walker"):
        with pytest.raises(ValueError, match="rgb_array"):
            make_env(name, "human")
    env = make_env("ant-omni", "rgb_array")
    with pytest.raises(RuntimeError, match="reset"):
        env.render()


def test_the_point_env_equals_the_batched_simulation_bit_for_bit(rng):
    from bdlab.tasks import point

    task = get_task("point-omni")
    shape = policy_shape_for(task)
    genomes = shape.init(4, rng)
    batch = point.simulate(lambda obs: shape.act_batch(genomes, obs), 4, task)
    env = make_env(task)
    for i, genome in enumerate(genomes):
        obs, _ = env.reset(seed=0)
        done = False
        while not done:
            action = shape.act_batch(genome[None], obs[None])[0]
            obs, _, _, done, info = env.step(action)
        assert info["fitness"] == batch["fitness"][i]
        assert np.array_equal(info["descriptor"], batch["descriptors"][i])


# ---------------------------------------------------------------- run folders


def _run(folder, task, evaluations):
    config = make_config(
        "smoke", task=task, algo="me", seed=0, evaluations=evaluations,
        initial_population=evaluations // 2, batch_size=evaluations // 4,
        n_cells=16, workers=1, progress=False,
    )  # fmt: skip
    Runner(config, folder).run()
    return folder


@pytest.fixture(scope="module")
def point_run(tmp_path_factory):
    return _run(tmp_path_factory.mktemp("point") / "run", "point-omni", 40)


@pytest.fixture(scope="module")
def ant_run(tmp_path_factory):
    return _run(tmp_path_factory.mktemp("ant") / "run", "ant-omni", 4)


def _gif_frames(path):
    with Image.open(path) as gif:
        return [f.convert("RGB") for f in ImageSequence.Iterator(gif)], gif.info


@pytest.mark.slow  # an ant-omni run of its own (the quick suite renders point-omni below)
@pytest.mark.parametrize(
    "which, every, n_frames", [("point", 5, 21), ("ant", 50, None)]
)
def test_a_gif_of_the_best_elite_replays_the_recorded_episode(
    which, every, n_frames, point_run, ant_run, tmp_path
):
    run = point_run if which == "point" else ant_run
    archive = Archive.load(run / "archive_final.npz")
    (best,) = render.select_cells(archive, "best")
    result = render.rollout(run, best, every=every, width=96, height=96)
    # deterministic tasks: the replay is the evaluated episode, bit for bit
    assert result.fitness == archive.fitness[best] == np.max(archive.elite_fitness())
    assert np.array_equal(result.descriptor, archive.descriptors[best])
    expected = n_frames or 1 + result.steps // every + bool(result.steps % every)
    assert result.frames.shape == (expected, 96, 96, 3)
    assert result.frame_steps[0] == 0 and result.frame_steps[-1] == result.steps

    gif = render.render_run(
        run, "best", tmp_path / "best.gif", every=every, width=96, height=96
    )
    frames, info = _gif_frames(gif)
    assert len(frames) == expected
    band = frames[0].size[1] - 96
    assert frames[0].size == (96, 96 + band) and band > 0  # the caption under it
    # one frame per `every` env steps, in real time (to GIF's 10 ms)
    real_ms = 1000 * every / render._task_fps(result.task)
    assert abs(info["duration"] - real_ms) <= 5


def test_a_stochastic_elite_replays_its_first_reevaluation_rollout(tmp_path):
    run = _run(tmp_path / "walker", "walker", 4)
    reevaluate(run, rollouts=1)
    with np.load(run / ARRAYS) as arrays:
        cells, fitness = arrays["cells"], arrays["fitness"]
        descriptors = arrays["descriptors"]
    result = render.rollout(run, int(cells[0]), every=1000, width=32, height=24)
    assert result.fitness == fitness[0, 0]
    assert np.array_equal(result.descriptor, descriptors[0, 0])
    assert (
        result.recorded_fitness
        == Archive.load(run / "archive_final.npz").fitness[cells[0]]
    )


def test_a_notebooks_archive_renders_as_its_run_folder(point_run):
    config = RunConfig.from_dict(json.loads((point_run / "config.json").read_text()))
    archive = Archive.load(point_run / "archive_final.npz")
    (best,) = render.select_cells(archive, "best")
    from_folder = render.rollout(point_run, best, every=50, width=32, height=32)
    held = SimpleNamespace(archive=archive, config=config)  # as an Algorithm
    for source, kw in ((archive, {"config": config}), (held, {})):
        result = render.rollout(source, best, every=50, width=32, height=32, **kw)
        assert result.fitness == from_folder.fitness
        assert np.array_equal(result.frames, from_folder.frames)
    with pytest.raises(render.RenderError, match="needs its run's config"):
        render.rollout(archive, best)


def test_a_strip_of_distant_elites_is_one_gif_of_tiles(point_run, tmp_path):
    archive = Archive.load(point_run / "archive_final.npz")
    cells = render.select_cells(archive, 3)
    assert len(cells) == 3 and cells[0] == render.select_cells(archive, "best")[0]
    gif = render.render_run(
        point_run, 3, tmp_path / "three.gif", every=10, width=64, height=64
    )
    frames, _ = _gif_frames(gif)
    assert len(frames) == 11 and frames[0].size[0] == 3 * 64
    # the tiles show three different episodes
    last = np.asarray(frames[-1])[:64]
    tiles = [last[:, 64 * k : 64 * (k + 1)] for k in range(3)]
    assert len({t.tobytes() for t in tiles}) == 3


def test_a_slimmed_run_says_its_genomes_are_missing_and_how_to_get_them(
    point_run, tmp_path
):
    # what `bdlab slim` writes: the config, and snapshots without genomes
    slim = tmp_path / "slim"
    slim.mkdir()
    shutil.copy(point_run / "config.json", slim)
    archive = Archive.load(point_run / "archive_final.npz")
    archive.save(slim / "archive_final.npz", genomes=False)
    with pytest.raises(render.RenderError) as err:
        render.rollout(slim, 0)
    message = str(err.value)
    assert "results-only" in message and "no genomes" in message
    assert f"bdlab rerun {slim} --out" in message
    with pytest.raises(render.RenderError, match="no genomes"):
        render.render_run(slim, "best", tmp_path / "x.gif")


def test_an_empty_cell_or_a_missing_run_is_refused(point_run, tmp_path):
    archive = Archive.load(point_run / "archive_final.npz")
    empty = int(np.flatnonzero(~archive.filled)[0])
    with pytest.raises(render.RenderError, match=f"cell {empty} holds no elite"):
        render.rollout(point_run, empty)
    with pytest.raises(render.RenderError, match="archive_final.npz does not exist"):
        render.rollout(tmp_path, 0)


def test_regions_take_the_best_elite_of_each_far_apart_part_of_the_archive():
    archive = CVTArchive(np.array([[0.1, 0.1], [0.2, 0.1], [0.9, 0.9], [0.8, 0.9]]), 1)
    archive.add(
        genomes=np.zeros((4, 1)),
        descriptors=archive.centroids,
        fitness=np.array([1.0, 5.0, 2.0, 3.0]),
    )
    assert render.select_cells(archive, "best") == [1]
    assert render.select_cells(archive, 2) == [1, 3]  # one per corner, fittest first
    assert render.select_cells(archive, 9) == [1, 3, 2, 0]  # at most every elite
    assert render.select_cells(archive, [2, 0, 2]) == [2, 0]
    with pytest.raises(render.RenderError, match="at least 1"):
        render.select_cells(archive, 0)


def test_cells_arguments_of_the_command_line():
    assert render.parse_cells([]) == "best"
    assert render.parse_cells(["best"]) == "best"
    assert render.parse_cells(["3"]) == 3
    assert render.parse_cells(["3", "17"]) == [3, 17]
    assert render.parse_cells(["cell:17"]) == [17]
    with pytest.raises(render.RenderError, match="give 'best'"):
        render.parse_cells(["worst"])


def test_descriptors_are_written_with_their_names_and_units():
    ant = get_task("ant-omni")
    assert ant.describe_descriptor(np.array([0.75, 0.5])) == "x = 2.00 m, y = 0.00 m"
    walker = get_task("walker")
    assert walker.describe_descriptor(np.array([0.25, 1.0])) == (
        "foot = 0.25, foot_left = 1.00"
    )
    for task in TASKS.values():
        assert task.descriptor_meaning
        assert len(task.descriptor_units) == task.descriptor_dim


# ---------------------------------------------------------------- slimmed runs


def _slim(run, dest):
    """``bdlab slim RUN DEST``: the run's results-only copy."""
    assert main(["slim", str(run), str(dest)]) == 0
    return dest


def _members(npz):
    """An ``.npz``'s arrays as the bytes of its members (zip dates aside)."""
    with zipfile.ZipFile(npz) as z:
        return {name: z.read(name) for name in z.namelist()}


def test_slim_keeps_the_shown_elites_policies_and_changes_nothing_else(
    point_run, tmp_path
):
    slim = _slim(point_run, tmp_path / "slim")
    archive = Archive.load(point_run / "archive_final.npz")
    cells = render.select_cells(archive, 4)
    assert len(cells) == 4
    with np.load(slim / SHOWN) as shown:
        assert shown["cells"].tolist() == cells
        assert shown["genomes"].dtype == np.float32
        assert np.array_equal(shown["genomes"], archive.genomes[cells])
        assert np.array_equal(shown["fitness"], archive.fitness[cells])
        assert np.array_equal(shown["descriptors"], archive.descriptors[cells])
    manifest = json.loads((slim / "manifest.json").read_text())
    record = manifest["slimmed"].pop("elites_shown")
    assert record == {
        "cells": cells,
        "file": SHOWN,
        "sha256": hashlib.sha256((slim / SHOWN).read_bytes()).hexdigest(),
    }
    # the rest is what slim wrote before it kept any policy
    full = json.loads((point_run / "manifest.json").read_text())
    full["slimmed"] = {
        "archive_final_sha256": hashlib.sha256(
            (point_run / "archive_final.npz").read_bytes()
        ).hexdigest()
    }
    assert manifest == full
    snapshots = sorted(p.name for p in point_run.glob("archive_*.npz"))
    kept = [name for name in KEPT if (point_run / name).is_file()]
    assert sorted(p.name for p in slim.iterdir()) == sorted(
        [*kept, *snapshots, "manifest.json", SHOWN]
    )
    for name in kept:
        assert (slim / name).read_bytes() == (point_run / name).read_bytes()
    for name in snapshots:
        Archive.load(point_run / name).save(tmp_path / name, genomes=False)
        assert _members(slim / name) == _members(tmp_path / name)


@pytest.mark.parametrize("which", ["point", "ant"])
def test_a_slimmed_runs_kept_elites_replay_their_recorded_episodes(
    which, point_run, ant_run, tmp_path
):
    run = point_run if which == "point" else ant_run
    slim = _slim(run, tmp_path / "slim")
    archive = Archive.load(slim / "archive_final.npz")
    assert archive.results_only
    manifest = json.loads((slim / "manifest.json").read_text())
    kept = manifest["slimmed"]["elites_shown"]["cells"]
    assert render.select_cells(archive, "best") == kept[:1]
    for cell in kept if which == "point" else kept[:1]:
        result = render.rollout(slim, cell, every=1000, width=32, height=24)
        # deterministic tasks: the archive's episode, bit for bit
        assert result.fitness == archive.fitness[cell]
        assert np.array_equal(result.descriptor, archive.descriptors[cell])
        full = render.rollout(run, cell, every=1000, width=32, height=24)
        assert np.array_equal(result.frames, full.frames)


def test_a_slimmed_run_renders_its_kept_elites_and_names_them_for_another(
    point_run, tmp_path
):
    slim = _slim(point_run, tmp_path / "slim")
    kept = render.select_cells(Archive.load(point_run / "archive_final.npz"), 4)
    best = render.render_run(
        slim, "best", tmp_path / "b.gif", every=50, width=32, height=32
    )
    assert best.is_file() and len(_gif_frames(best)[0]) == 3
    gif = render.render_run(
        slim, 9, tmp_path / "all.gif", every=50, width=32, height=32
    )
    assert _gif_frames(gif)[0][0].size[0] == 4 * 32  # N = 9: the four kept
    archive = Archive.load(slim / "archive_final.npz")
    assert render.select_cells(archive, 4, among=kept) == kept
    others = archive.filled & ~np.isin(np.arange(archive.n_cells), kept)
    other = int(np.flatnonzero(others)[0])
    ids = " ".join(str(c) for c in kept)
    for call in (
        lambda: render.rollout(slim, other),
        lambda: render.render_run(slim, [kept[0], other], tmp_path / "x.gif"),
    ):
        with pytest.raises(render.RenderError) as err:
            call()
        message = str(err.value)
        assert f"keeps the policies of cells {ids.replace(' ', ', ')} only" in message
        assert f"not of cell {other}" in message and "bdlab rerun" in message
    assert not (tmp_path / "x.gif").exists()
    snapshot = min(slim.glob("archive_[0-9]*.npz"))
    with pytest.raises(
        render.RenderError, match="the final archive's cells .*: render"
    ):
        render.rollout(snapshot, kept[0])


def test_a_copy_of_a_slimmed_run_keeps_its_shown_elites(point_run, tmp_path):
    slim = _slim(point_run, tmp_path / "slim")
    again = _slim(slim, tmp_path / "again")
    assert (again / SHOWN).read_bytes() == (slim / SHOWN).read_bytes()
    records = [
        json.loads((f / "manifest.json").read_text())["slimmed"] for f in (slim, again)
    ]
    assert records[0] == records[1]
    (best,) = render.select_cells(Archive.load(again / "archive_final.npz"), "best")
    result = render.rollout(again, best, every=1000, width=32, height=24)
    assert result.fitness == result.recorded_fitness


def test_a_kept_file_that_does_not_match_the_archive_is_refused(point_run, tmp_path):
    slim = _slim(point_run, tmp_path / "slim")
    with np.load(slim / SHOWN) as shown:
        arrays = dict(shown)
    arrays["fitness"] = arrays["fitness"] + 1.0
    np.savez(slim / SHOWN, **arrays)
    with pytest.raises(render.RenderError, match="does not match archive_final"):
        render.rollout(slim, int(arrays["cells"][0]))


def test_a_strip_shows_frames_from_reset_to_the_end_above_its_caption(point_run):
    archive = Archive.load(point_run / "archive_final.npz")
    (best,) = render.select_cells(archive, "best")
    result = render.rollout(point_run, best, every=10, width=64, height=64)
    picture = render.strip(result, frames=4, size=48)
    assert picture.shape[1] == 4 * 48 and picture.dtype == np.uint8
    titled = render.strip(result, frames=4, size=48, title="the best elite")
    assert titled.shape[0] > picture.shape[0]  # one more caption line
    assert render.strip(result, frames=100).shape[1] == len(result.frames) * 64
    # the first tile is the state after reset, resized
    first = np.asarray(
        Image.fromarray(result.frames[0]).resize((48, 48), Image.LANCZOS)
    )
    assert np.array_equal(picture[:48, :48], first)
    both = render.stack([picture, titled[:, :96]])
    assert both.shape == (picture.shape[0] + titled.shape[0], 4 * 48, 3)
    assert (both[picture.shape[0] :, 96:] == 255).all()  # white beside the narrower
