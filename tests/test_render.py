"""Rendering: frames that change no number, replays of elites, GIFs."""

from __future__ import annotations

import dataclasses
import json
import shutil
import warnings
from types import SimpleNamespace

import gymnasium
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env
from PIL import Image, ImageSequence

import bdlab  # noqa: F401  (registers the gymnasium ids)
from bdlab import render
from bdlab.archive import Archive, CVTArchive
from bdlab.config import RunConfig, make_config
from bdlab.policy import policy_shape_for
from bdlab.reevaluation import ARRAYS, reevaluate
from bdlab.runner import Runner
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
    archive.add(np.zeros((4, 1)), archive.centroids, np.array([1.0, 5.0, 2.0, 3.0]))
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
