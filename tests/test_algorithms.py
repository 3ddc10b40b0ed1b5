import csv
import dataclasses
import json

import numpy as np
import pytest

from bdlab import nets
from bdlab.algorithms import Algorithm, Split, make_archive, offspring_split
from bdlab.archive import Archive
from bdlab.config import ConfigError, make_config
from bdlab.io import read_metrics
from bdlab.metrics import OPERATORS
from bdlab.runner import run
from bdlab.tasks import get_task


def test_map_elites_on_point_omni_raises_qd_score_and_coverage():
    config = make_config(
        "smoke",
        task="point-omni",
        evaluations=1500,
        batch_size=100,
        initial_population=100,
        n_cells=256,
        cvt_samples=20_000,
        progress=False,
    )
    driver = run(config).algorithm
    first, last = driver.rows[0], driver.rows[-1]
    assert last["evaluations"] == 1500
    assert last["coverage_frac"] > first["coverage_frac"] + 0.1
    assert last["qd_score"] > 1.3 * first["qd_score"]
    # the budget unit is an evaluation, and every one is accounted to an operator
    total = sum(last[f"{op}_candidates"] for op in OPERATORS)
    assert total == config.batch_size
    ga = sum(r["ga_new_cells"] + r["ga_improvements"] for r in driver.rows)
    assert ga > 0


def test_same_seed_same_run_other_seed_other_run():
    config = make_config("smoke", task="point-omni", evaluations=300, progress=False)

    def signature(cfg):
        d = run(cfg).algorithm
        drop = {"wall_time_s", "time_evaluation_s", "time_critic_s", "time_variation_s"}
        same = lambda v: "nan" if v != v else v  # noqa: E731  (NaN == NaN here)
        return [
            {k: same(v) for k, v in r.items() if k not in drop} for r in d.rows
        ], d.archive

    rows_a, arch_a = signature(config)
    rows_b, arch_b = signature(config)
    assert rows_a == rows_b
    np.testing.assert_array_equal(arch_a.genomes, arch_b.genomes)
    rows_c, _ = signature(
        make_config("smoke", task="point-omni", evaluations=300, seed=1, progress=False)
    )
    assert rows_c != rows_a


@pytest.mark.slow
def test_smoke_map_elites_on_walker_writes_a_well_formed_run_folder(tmp_path):
    out = tmp_path / "walker"
    config = make_config("smoke", task="walker", workers=2, progress=False)
    driver = run(config, out).algorithm
    with open(out / "metrics.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == len(driver.rows) >= 3
    header = list(rows[0])
    for column in (
        "generation",
        "evaluations",
        "env_steps",
        "wall_time_s",
        "coverage_frac",
        "filled_cells",
        "qd_score",
        "qd_score_offset",
        "max_fitness",
        "mean_fitness",
        "median_fitness",
        "ga_candidates",
        "ga_new_cells",
        "ga_improvements",
        "pg_candidates",
        "greedy_candidates",
    ):
        assert column in header
    m = read_metrics(out / "metrics.csv")
    assert m["evaluations"][-1] == config.evaluations
    assert np.all(np.diff(m["evaluations"]) > 0) and np.all(np.diff(m["env_steps"]) > 0)
    assert np.all(np.diff(m["filled_cells"]) >= 0)
    np.testing.assert_array_equal(m["generation"], np.arange(len(rows)))
    assert np.all((m["coverage_frac"] > 0) & (m["coverage_frac"] <= 1))
    np.testing.assert_allclose(
        m["qd_score_offset"], m["qd_score"] + m["filled_cells"] * 1413.0, rtol=1e-9
    )
    assert (out / "archive.png").stat().st_size > 1000
    # peak memory: each worker's own (not inflated by the parent it forked from)
    peak = json.loads((out / "manifest.json").read_text())["peak_memory_mb"]
    assert 50 < peak["main"] and 20 < peak["largest_worker"] < peak["main"]
    final = Archive.load(out / "archive_final.npz")
    assert final.filled_cells == m["filled_cells"][-1]
    assert final.fitness[final.filled].sum() == pytest.approx(m["qd_score"][-1])
    assert sorted(p.name for p in out.glob("archive_*.npz")) == sorted(
        ["archive_final.npz", "archive_20.npz", "archive_40.npz", "archive_60.npz"]
    )
    # the final archive is the last snapshot, stored once (a hard link)
    assert (out / "archive_final.npz").samefile(out / "archive_60.npz")
    assert not (out / "archive_final.npz").samefile(out / "archive_40.npz")
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["status"] == "finished" and manifest["workers"] == 2
    assert json.loads((out / "config.json").read_text())["task"] == "walker"


def test_a_finished_run_is_finished():
    driver = Algorithm(make_config("smoke", task="point-omni", progress=False))
    while not driver.finished:
        driver.step()
    with pytest.raises(RuntimeError, match="budget is spent"):
        driver.step()


# ------------------------------------------------------------ the PGA-ME family

from bdlab.algorithms import nearest_empty_cells  # noqa: E402
from bdlab.config import ALGORITHMS  # noqa: E402


def test_offspring_split_follows_pga_me():
    pga = make_config("small", task="point-omni", algo="pga-me")
    assert offspring_split(pga, 100) == (1, 49, 50, 0, 0)  # 1 greedy + 49 GA + 50 PG
    many = make_config("small", task="point-omni", algo="bd-pga", greedy_actors=16)
    assert offspring_split(many, 100) == (16, 42, 42, 0, 0)
    assert offspring_split(make_config("small", algo="me"), 100) == (0, 100, 0, 0, 0)
    assert sum(offspring_split(pga, 7)) == 7  # the budget's last, short batch


_SPEC = {"ai": "injection", "dc": "actor_rollouts"}  # operator -> its spec switch


def _algorithm_config(algo, task="point-omni", **extra):
    m = 3 if algo.startswith("bd-") else 1
    return make_config(
        "smoke", task=task, algo=algo, greedy_actors=m, progress=False, **extra
    )


# Small critics (a tenth of a smoke run's cost) for the tests of bookkeeping,
# repeatability and schedules, which no network size changes; the shipped
# sizes run in the fast suite too (the notebooks, test_slim, test_resume) and
# in the slow tests below.
SMALL_RL = {"critic_hidden": (32, 32), "critic_batch": 32, "pg_batch": 32}


def _small_config(algo, **extra):
    return _algorithm_config(algo, rl={**SMALL_RL, **extra.pop("rl", {})}, **extra)


@pytest.mark.parametrize("algo", ALGORITHMS)
def test_every_algorithm_runs_on_point_omni(algo, tmp_path):
    config = _small_config(algo)
    driver = run(config, tmp_path / algo).algorithm
    m = read_metrics(tmp_path / algo / "metrics.csv")
    assert m["evaluations"][-1] == config.evaluations
    # every generation's evaluations split among the operators as offspring_split says
    for n, *counts in zip(
        np.diff(m["evaluations"]), *(m[f"{op}_candidates"][1:] for op in Split._fields),
        strict=True,
    ):  # fmt: skip
        assert tuple(counts) == offspring_split(config, int(n))
    # a generation's targeted offspring report how far they landed from their target
    targeted = config.spec.descriptor_aware
    assert np.isfinite(m["pg_descriptor_error"][1:]).all() == targeted
    if config.actor_kind() == "conditioned":
        assert m["greedy_candidates"].sum() == 0
        op = "ai" if config.spec.injection else "dc"
        assert m[f"{op}_candidates"].sum() > 0
        assert np.isfinite(m[f"{op}_descriptor_error"][1:]).any()
    if op_never := [o for o in ("ai", "dc") if not getattr(config.spec, _SPEC[o])]:
        assert all(m[f"{o}_candidates"].sum() == 0 for o in op_never)
    if config.spec.critic is None:
        assert driver.buffer is None and np.isnan(m["critic_loss"]).all()
    else:
        # every evaluated transition entered the buffer, greedy actors' included
        assert driver.buffer.added == m["env_steps"][-1]
        assert np.isnan(m["critic_loss"][0])  # generation 0 trains nothing
        for column in ("critic_loss", "mean_q", "actor_loss"):
            assert np.isfinite(m[column][1:]).all()


def test_pg_offspring_enter_the_archive():
    """PG and greedy offspring are real candidates: some of them enter the archive."""
    config = make_config(
        "smoke",
        task="point-omni",
        algo="bd-pga",
        evaluations=420,
        batch_size=100,
        initial_population=20,
        n_cells=64,
        rl={**SMALL_RL, "critic_steps": 50, "pg_steps": 10},
        progress=False,
    )
    rows = run(config).algorithm.rows
    pg = sum(r["pg_new_cells"] + r["pg_improvements"] for r in rows)
    assert pg > 0


def test_every_critic_gets_the_same_reward_offset():
    """One reward policy: every algorithm that trains a critic stores rewards
    with the task's offset (ant-omni +3.0) unless the config names another."""
    offsets = {
        algo: Algorithm(
            make_config("smoke", task="ant-omni", algo=algo, workers=1)
        ).buffer.reward_offset
        for algo in ("pga-me", "bd-input", "bd-pga", "bd-pga-explore")
    }
    assert offsets == dict.fromkeys(offsets, 3.0)
    for algo in ("pga-me", "bd-pga"):
        explicit = make_config(
            "smoke", task="ant-omni", algo=algo, workers=1, rl={"reward_offset": 0.0}
        )
        assert Algorithm(explicit).buffer.reward_offset == 0.0
    assert make_config("smoke", task="ant-omni", algo="me").critic_reward_offset() == 0


@pytest.mark.parametrize(
    ("slots", "m", "split"),
    [
        ("shared", 1, (1, 49, 50)),
        ("shared", 16, (16, 42, 42)),
        ("extra", 1, (1, 49, 50)),
        ("extra", 16, (16, 49, 50)),
        ("extra", 4, (4, 49, 50)),
    ],
)
def test_greedy_slots_split_a_full_generation(slots, m, split):
    config = make_config(
        "demo", task="point-omni", algo="bd-pga", greedy_actors=m, greedy_slots=slots
    )
    assert offspring_split(config, config.generation_size())[:3] == split


def test_extra_greedy_slots_spend_the_budget_exactly():
    """'extra' generations are larger, and the last one is cut to the budget."""
    config = make_config(
        "smoke",
        task="point-omni",
        algo="bd-pga",
        greedy_actors=4,
        greedy_slots="extra",
        evaluations=70,
        rl=SMALL_RL,
        progress=False,
    )
    rows = run(config).algorithm.rows
    assert [r["evaluations"] for r in rows] == [20, 43, 66, 70]
    assert [r["greedy_candidates"] for r in rows] == [0, 4, 4, 4]
    assert [r["ga_candidates"] + r["pg_candidates"] for r in rows] == [0, 19, 19, 0]


def test_shared_greedy_slots_must_fit_the_batch():
    with pytest.raises(ConfigError, match="greedy_slots = 'extra'"):
        make_config("smoke", task="point-omni", algo="bd-pga", greedy_actors=20)
    config = make_config(
        "smoke", task="point-omni", algo="bd-pga", greedy_actors=20,
        greedy_slots="extra",
    )  # fmt: skip
    assert config.generation_size() == 39


def test_bd_pga_conditions_pg_offspring_on_their_parents_descriptors():
    driver = Algorithm(_small_config("bd-pga"))
    driver.step()
    parents = np.flatnonzero(driver.archive.filled)[:5]
    np.testing.assert_array_equal(
        driver.pg_goals(parents), driver.archive.descriptors[parents]
    )
    assert Algorithm(_small_config("pga-me")).pg_goals(parents) is None


def test_explore_offspring_aim_at_the_nearest_empty_cell():
    driver = Algorithm(_small_config("bd-pga-explore"))
    driver.step()
    archive = driver.archive
    parents = np.flatnonzero(archive.filled)[:4]
    goals = driver.pg_goals(parents)
    k = round(driver.config.rl.explore_share * len(parents))
    assert k == 2
    np.testing.assert_array_equal(goals[k:], archive.descriptors[parents[k:]])
    empty = archive.centroids[~archive.filled]
    for goal, parent in zip(goals[:k], parents[:k], strict=True):
        assert any((goal == e).all() for e in empty)
        d = np.linalg.norm(empty - archive.descriptors[parent], axis=1)
        assert np.linalg.norm(goal - archive.descriptors[parent]) == pytest.approx(
            d.min()
        )


def test_nearest_empty_cell_of_a_full_archive_is_the_descriptor_itself():
    archive = make_archive(make_config("smoke", task="point-omni"), 4)
    archive.filled[:] = True
    d = np.array([[0.2, 0.3]])
    np.testing.assert_array_equal(nearest_empty_cells(archive, d), d)


@pytest.mark.slow
@pytest.mark.parametrize("algo", [a for a in ALGORITHMS if a != "me"])
def test_every_critic_algorithm_runs_on_walker(algo, tmp_path):
    config = _algorithm_config(algo, task="walker", workers=2)
    driver = run(config, tmp_path / algo).algorithm
    m = read_metrics(tmp_path / algo / "metrics.csv")
    assert m["evaluations"][-1] == config.evaluations
    assert driver.buffer.added == m["env_steps"][-1]
    assert np.isfinite(m["critic_loss"][1:]).all()
    assert (tmp_path / algo / "archive_final.npz").exists()


@pytest.mark.slow
@pytest.mark.parametrize("task", ["halfcheetah", "hopper"])
@pytest.mark.parametrize("algo", ["bd-pga", "dcg-me", "dcrl-me"])
def test_descriptor_aware_algorithms_run_on_the_new_tasks(algo, task, tmp_path):
    """halfcheetah (2-D, never terminates) and hopper (a 1-D descriptor: the
    critic's goal, the greedy actors' targets and the conditioned actor's input
    are one number)."""
    config = _algorithm_config(algo, task=task, workers=2)
    driver = run(config, tmp_path / algo).algorithm
    m = read_metrics(tmp_path / algo / "metrics.csv")
    assert m["evaluations"][-1] == config.evaluations
    assert np.isfinite(m["critic_loss"][1:]).all()
    assert np.isfinite(m["pg_descriptor_error"][1:]).all()
    assert driver.archive.descriptor_dim == get_task(task).descriptor_dim
    assert (tmp_path / algo / "archive.png").exists()


@pytest.mark.parametrize("algo", ALGORITHMS)
def test_every_algorithm_repeats_exactly_from_the_same_seed(algo):
    drop = {"wall_time_s", "time_evaluation_s", "time_critic_s", "time_variation_s"}

    def rows(seed):
        driver = run(_small_config(algo, seed=seed)).algorithm
        return [
            {k: v for k, v in r.items() if k not in drop} for r in driver.rows
        ], driver

    a, da = rows(0)
    b, db = rows(0)
    np.testing.assert_equal(a, b)  # NaN-aware
    np.testing.assert_array_equal(da.archive.genomes, db.archive.genomes)
    if da.learner is not None:
        np.testing.assert_array_equal(
            nets.to_genomes(da.learner.greedy.params),
            nets.to_genomes(db.learner.greedy.params),
        )
    c, _ = rows(1)
    assert c[-1]["qd_score"] != a[-1]["qd_score"]


@pytest.mark.slow
@pytest.mark.parametrize("algo", ["me", "bd-pga"])
def test_walker_runs_are_identical_with_one_or_two_workers(algo):
    drop = {"wall_time_s", "time_evaluation_s", "time_critic_s", "time_variation_s"}
    runs = [
        run(_algorithm_config(algo, task="walker", workers=w)).algorithm for w in (1, 2)
    ]
    a, b = (
        [{k: v for k, v in r.items() if k not in drop} for r in d.rows] for d in runs
    )
    np.testing.assert_equal(list(a), list(b))
    np.testing.assert_array_equal(runs[0].archive.genomes, runs[1].archive.genomes)


# ------------------------------------------------------------------ schedules


@pytest.mark.parametrize("schedule", ["sync", "pipelined"])
def test_point_omni_runs_are_identical_on_one_or_two_cores(schedule, monkeypatch):
    """Two cores split the PG offspring over two threads (and, pipelined, train
    the next critic on a third): not one number changes."""
    import bdlab.algorithms

    drop = {"wall_time_s", "time_evaluation_s", "time_critic_s", "time_variation_s"}
    splits = []
    pg_variation = bdlab.algorithms.pg_variation

    def recording(*args):
        splits.append((args[6] is not None, args[7]))  # (a pool, threads)
        return pg_variation(*args)

    monkeypatch.setattr(bdlab.algorithms, "pg_variation", recording)
    runs = []
    for w in (1, 2):
        splits.clear()
        runs.append(
            run(_small_config("bd-pga", workers=w, schedule=schedule)).algorithm
        )
        assert splits and set(splits) == {(w > 1, w)}  # 2 cores: 2 threads
    a, b = (
        [{k: v for k, v in r.items() if k not in drop} for r in d.rows] for d in runs
    )
    np.testing.assert_equal(list(a), list(b))
    np.testing.assert_array_equal(runs[0].archive.genomes, runs[1].archive.genomes)
    np.testing.assert_array_equal(
        runs[0].learner.greedy.genomes(), runs[1].learner.greedy.genomes()
    )


def _learner_state(driver):
    state = driver.learner.state_dict()
    return [t.numpy() for key in ("critic", "greedy") for t in state[key]]


def test_the_pipelined_critic_is_one_generation_stale():
    """Pipelined generation 1 is sync's (both train on generation 0's
    transitions first); after it the critic for generation 2 has trained on the
    same buffer, without generation 1's transitions, with generation 2's
    random stream, and it makes generation 2's offspring."""

    config = _small_config("bd-pga", workers=1)
    config = dataclasses.replace(  # generation 3 is not the last
        config, evaluations=config.initial_population + 4 * config.batch_size
    )
    sync = Algorithm(config)
    pipelined = Algorithm(dataclasses.replace(config, schedule="pipelined"))
    sync.step()
    pipelined.step()
    expected = sync.ask()  # trains for generation 1 on generation 0's transitions
    offspring = pipelined.ask()  # the same, and starts generation 2's
    np.testing.assert_array_equal(offspring.genomes, expected.genomes)
    assert pipelined.pipeline.training is not None
    assert pipelined.pipeline.trained_for == 1
    pipelined.tell(offspring, pipelined.evaluate(offspring.genomes, 1))
    assert pipelined.pipeline.training is None
    assert pipelined.pipeline.trained_for == 2
    sync._train(2)  # on the buffer without generation 1's transitions
    for a, b in zip(_learner_state(sync), _learner_state(pipelined), strict=True):
        np.testing.assert_array_equal(a, b)
    # generation 2 comes from that critic, while generation 3's trains on
    critic = pipelined.learner.critic
    before = [p.clone() for p in critic.params]
    offspring = pipelined.ask()
    assert pipelined.pipeline.training is not None
    with pytest.raises(RuntimeError, match=r"train_critic\(\) again before tell\(\)"):
        pipelined.train_critic(2)  # two trainings at once would race
    pipelined.tell(offspring, pipelined.evaluate(offspring.genomes, 2))
    assert any((p != q).any() for p, q in zip(before, critic.params, strict=True))
    sync.close()
    pipelined.close()


@pytest.mark.parametrize("schedule", ["sync", "pipelined"])
def test_ask_twice_without_tell_is_refused_and_trains_nothing(schedule):
    """As pyribs refuses it: a second ask() would train the critic again (sync)
    or race two trainings (pipelined). The refusal changes no state, and the
    pending offspring can still be told."""
    driver = Algorithm(_small_config("bd-pga", schedule=schedule, workers=1))
    first = driver.ask()  # generation 0
    with pytest.raises(RuntimeError, match=r"ask\(\) was called twice without tell"):
        driver.ask()
    driver.tell(first, driver.evaluate(first.genomes, 0))
    offspring = driver.ask()  # generation 1: trains the critic
    assert driver.pending is offspring
    training = driver.pipeline.training  # pipelined: generation 2's, in flight
    if training is not None:
        training.result()  # it trains the learner read below: let it finish
    state = _learner_state(driver)
    with pytest.raises(RuntimeError, match="generation 1's offspring are pending"):
        driver.ask()
    assert driver.pipeline.training is training  # no second training started
    for a, b in zip(state, _learner_state(driver), strict=True):
        np.testing.assert_array_equal(a, b)
    row = driver.tell(offspring, driver.evaluate(offspring.genomes, 1))
    assert row["generation"] == 1 and driver.pending is None
    driver.close()


@pytest.mark.parametrize("schedule", ["sync", "pipelined"])
def test_tell_without_ask_is_refused(schedule):
    driver = Algorithm(_small_config("bd-pga", schedule=schedule, workers=1))
    population = driver.initial_population()  # a line, not an ask()
    results = driver.evaluate(population.genomes, 0)
    with pytest.raises(RuntimeError, match=r"tell\(\) was called without ask\(\)"):
        driver.tell(population, results)
    assert driver.generation == -1 and driver.archive.filled_cells == 0
    asked = driver.ask()
    with pytest.raises(ValueError, match="not the last ask"):
        driver.tell(population, results)  # other offspring than the pending
    driver.tell(asked, results)  # the same genomes: the same episodes
    with pytest.raises(RuntimeError, match=r"tell\(\) was called without ask\(\)"):
        driver.tell(asked, results)  # told once already
    assert driver.generation == 0 and len(driver.rows) == 1
    driver.close()


def test_a_failed_evaluation_leaves_the_offspring_pending():
    """step() after a failed evaluation is refused (it would train the critic
    again); evaluating and telling the pending offspring goes on."""
    from bdlab.evaluation import EvaluationError

    driver = Algorithm(_small_config("pga-me", workers=1))
    driver.step()
    evaluator = driver.evaluator

    def hung(*args, **kwargs):
        raise EvaluationError("the workers hung")

    driver.evaluator = hung
    with pytest.raises(EvaluationError, match="generation 1: the workers hung"):
        driver.step()
    pending = driver.pending
    assert pending is not None and pending.generation == 1
    with pytest.raises(RuntimeError, match="ask\\(\\) was called twice"):
        driver.step()
    driver.evaluator = evaluator
    results = driver.evaluate(pending.genomes, pending.generation)
    assert driver.tell(pending, results)["generation"] == 1
    driver.close()


def test_elapsed_seconds_grow_and_survive_a_checkpoint():
    driver = Algorithm(_algorithm_config("me", workers=1))
    driver.step()
    before = driver.elapsed_s
    assert 0 < before <= driver.elapsed_s
    state = driver.state_dict()
    again = Algorithm(driver.config)
    again.load_state_dict(state)
    assert again.elapsed_s >= state["elapsed_s"] >= before
    assert again.pending is None and again.pipeline.training is None
    driver.close()
    again.close()


def test_pipelined_runs_repeat_and_differ_from_sync():
    drop = {"wall_time_s", "time_evaluation_s", "time_critic_s", "time_variation_s"}

    def final(schedule):
        # 80 evaluations: at the smoke budget's 60 a small critic's generation
        # 2 ends in the same archive on both schedules
        config = _small_config("pga-me", schedule=schedule, evaluations=80)
        d = run(config).algorithm
        return [{k: v for k, v in r.items() if k not in drop} for r in d.rows]

    a, b = final("pipelined"), final("pipelined")
    np.testing.assert_equal(a, b)
    assert a[-1]["qd_score"] != final("sync")[-1]["qd_score"]


def test_an_unknown_schedule_is_refused():
    with pytest.raises(
        ConfigError,
        match=r"schedule = 'async' is not known; choose one of \['sync', 'pipelined'\]",
    ):
        make_config("smoke", schedule="async")


@pytest.mark.slow
def test_dcrl_me_beats_pga_me_on_point_omni_at_the_teach_budget():
    """Issue 16's check on a budget CI affords (2 000 evaluations, 100 critic
    steps, 10 PG steps, seed 0; about a minute). Measured on seeds 0, 1, 2
    (Intel Xeon, 2026-12-13): pga-me 9 423 / 9 920 / 10 831, dcrl-me 16 597 /
    15 562 / 15 529 (1.4-1.8x), dcg-me 15 787 / 16 066 / 15 168, bd-pga
    18 950 / 17 433 / 17 542. One seed, one budget, point-omni: a smoke test of
    the claim, not the successors ablation's answer."""
    scores = {
        algo: run(
            make_config("teach", task="point-omni", algo=algo, progress=False)
        ).algorithm.rows[-1]["qd_score"]
        for algo in ("pga-me", "dcrl-me")
    }
    assert scores["dcrl-me"] > 1.3 * scores["pga-me"], scores
