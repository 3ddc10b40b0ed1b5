"""The arithmetic and parsing of benchmarks/bench_profile.py and bench_throughput.py
(not their timings)."""

from __future__ import annotations

import importlib.util
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

BENCHMARKS = Path(__file__).resolve().parents[1] / "benchmarks"


def _load(name: str):
    spec = importlib.util.spec_from_file_location(name, BENCHMARKS / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


profile = _load("bench_profile")
throughput = _load("bench_throughput")


def test_stat_ticks_count_fields_after_the_command_name():
    # pid (comm) state ppid ... utime (14) stime (15): a name with spaces and ')'
    fields = ["S"] + [str(i) for i in range(4, 14)] + ["1234", "56"] + ["0"] * 30
    line = "4242 (odd ) name) " + " ".join(fields)
    assert profile.parse_stat_ticks(line) == 1234 + 56


def test_machine_busy_seconds_leave_out_idle_and_iowait():
    tick = profile.TICK
    text = f"cpu  {tick} {2 * tick} {3 * tick} {1000 * tick} {50 * tick} 0 {tick} {tick} 0 0\ncpu0 1 2 3"
    assert profile.machine_busy_seconds(text) == pytest.approx(1 + 2 + 3 + 1 + 1)


def test_worker_split_shares_the_episode_cpu_as_the_wall_time_went():
    stats = {"physics": 2.0, "policy": 1.0, "env": 5.0, "episodes": 8.0, "cpu": 4.0}
    split = profile.worker_split(stats)
    assert split == pytest.approx(
        {"physics": 1.0, "policy": 0.5, "env": 1.5, "episode loop": 1.0}
    )
    assert sum(split.values()) == pytest.approx(stats["cpu"])
    assert set(profile.worker_split({**stats, "episodes": 0.0}).values()) == {0.0}


def test_account_and_target_share():
    parts = {key: 1.0 for _, keys in profile.GROUPS for key in keys}
    assert len(parts) == 11
    shares = profile.account(parts, cores=2, wall=10.0)
    assert shares["idle"] == pytest.approx(20.0 - 11.0)
    assert profile.target_share(shares) == pytest.approx((9.0 + 2.0) / 20.0)


def test_quiet_wall_puts_the_phases_one_after_another():
    parts = {key: 0.0 for _, keys in profile.GROUPS for key in keys}
    parts.update(
        {"critic + greedy actors": 2.0, "PG variation": 4.0, "IPC, driver": 1.0}
    )
    # evaluation: the busiest worker (10) beats the spread (10 + 7 + 1) / 2 = 9
    assert profile.quiet_wall(parts, [10.0, 7.0], 2) == pytest.approx(2 + 2 + 10)
    # balanced workers: the spread, driver's IPC included, is longer
    assert profile.quiet_wall(parts, [9.0, 9.0], 2) == pytest.approx(2 + 2 + 9.5)


def test_ledger_charges_each_call_without_the_wrapped_calls_inside(monkeypatch):
    clock = iter([0.0, 1.0, 4.0, 6.0, 10.0, 10.5])
    monkeypatch.setattr(profile.time, "thread_time", lambda: next(clock))
    ledger = profile.Ledger()
    inner = ledger.wrap(lambda: None, "inner")
    outer = ledger.wrap(lambda: inner(), "outer")
    outer()  # outer 0..6, inner 1..4
    inner()  # 10..10.5
    assert ledger.cpu == {"inner": 3.5, "outer": 3.0}


def test_categories_take_the_differences_of_two_snapshots():
    worker = {"physics": 1.0, "policy": 0.5, "env": 2.0, "episodes": 3.0, "cpu": 3.0,
              "chunks": 4, "process": 3.5}  # fmt: skip
    later = {**worker, "physics": 3.0, "env": 6.0, "episodes": 9.0, "cpu": 9.0,
             "process": 9.75, "policy": 1.5}  # fmt: skip
    ledger = {"critic + greedy actors": 1.0, "IPC, driver": 0.25}
    before = ({7: worker}, {"main": 1.0, "pool": 0.5}, ledger, 10.0, 100.0)
    after = (
        {7: later},
        {"main": 3.0, "pool": 0.75},
        {**ledger, "critic + greedy actors": 3.0, "PG variation": 1.0},
        14.5,
        200.0,
    )
    parts = profile.categories(before, after)
    assert parts["physics"] == pytest.approx(2.0)
    assert parts["policy"] == pytest.approx(1.0)
    assert parts["env"] == pytest.approx(2.0)  # env 4 less physics 2
    assert parts["episode loop"] == pytest.approx(1.0)
    assert parts["IPC, workers"] == pytest.approx(0.25)  # 6.25 process, 6 inside
    assert parts["critic + greedy actors"] == pytest.approx(2.0)
    assert parts["PG variation"] == pytest.approx(1.0)
    assert parts["IPC, driver"] == pytest.approx(0.0 + 0.25)
    # the driver's 4.5 s: 3 in the ledger, 0.25 in the pool's threads
    assert parts["driver, other"] == pytest.approx(4.5 - 3.0 - 0.25)


def test_fingerprint_ignores_timings_only():
    archive = SimpleNamespace(
        genomes=np.zeros((2, 3), np.float32), fitness=np.array([1.0, -np.inf]),
        descriptors=np.array([[0.5], [np.nan]]),
    )  # fmt: skip
    row = {"generation": 0, "wall_time_s": 1.0, "time_critic_s": 2.0, "qd_score": 3.5}
    base = throughput.fingerprint([row], archive)
    slower = {**row, "wall_time_s": 9.0, "time_critic_s": 7.0}
    assert throughput.fingerprint([slower], archive) == base
    assert throughput.fingerprint([{**row, "qd_score": 3.25}], archive) != base
    archive.fitness[0] = 1.5
    assert throughput.fingerprint([row], archive) != base
    assert throughput.timing("time_evaluation_s") and not throughput.timing("env_steps")


def test_identical_medians_and_verdict():
    runs = {
        "old": [{"hash": "a", "run_s": 10.0}, {"hash": "a", "run_s": 12.0}],
        "new sync": [{"hash": "a", "run_s": 6.0}, {"hash": "a", "run_s": 7.0}],
        "new pipelined": [{"hash": "b", "run_s": 5.0}],
    }
    assert throughput.identical(runs)
    assert not throughput.identical({**runs, "new sync": [{"hash": "c"}]})
    med = throughput.medians(runs, ("run_s",))
    assert med["old"]["run_s"] == 11.0 and med["new sync"]["run_s"] == 6.5
    assert throughput.verdict(0.65, 0.65) == "met"
    assert throughput.verdict(0.66, 0.65) == "NOT met"


def test_the_children_measure_reproducibly():
    spec = {"kind": "run", "task": "point-omni", "algo": "me", "budget": "smoke",
            "evaluations": 60, "workers": 1, "schedule": "sync"}  # fmt: skip
    first, second = throughput.measure_run(spec), throughput.measure_run(spec)
    assert first["hash"] == second["hash"]
    assert (
        first["env_steps"] == second["env_steps"] == 60 * 100
    )  # point-omni: 100 steps
    generations = throughput.measure_generations({**spec, "generations": 2})
    assert generations["hash"] == first["hash"]  # the same 20 + 2 x 20 evaluations
    assert generations["env_steps"] == 20 * 100 and generations["batch"] == 20


def test_the_every_core_code_is_sync_with_torch_on_every_core():
    spec = {"task": "point-omni", "algo": "bd-pga", "budget": "smoke", "workers": 1,
            "rl": {"reward_offset": 0.0}}  # fmt: skip
    threaded = throughput._config({**spec, "schedule": "sync-threads"})
    plain = throughput._config({**spec, "schedule": "sync"})
    assert threaded.schedule == plain.schedule == "sync"
    assert threaded.rl.torch_threads == throughput.CORES and plain.rl.torch_threads == 1
    assert threaded.rl.reward_offset == 0.0 and spec["rl"] == {"reward_offset": 0.0}


def test_threaded_lines_compare_the_every_core_code_with_old():
    name = throughput.THREADED[0]
    runs = {"old": [{"hash": "a", "run_s": 10.0}], name: [{"hash": "a", "run_s": 6.0}]}
    med = throughput.medians(runs, ("run_s",))
    (line,) = throughput.threaded_lines(med, runs, "run_s", 0.65, "7676d5f")
    assert "0.60x" in line and "met" in line and "NOT" not in line
    assert line.endswith("bit-identical to 7676d5f: yes")
    runs[name] = [{"hash": "b", "run_s": 7.0}]
    (line,) = throughput.threaded_lines(throughput.medians(runs, ("run_s",)), runs,
                                        "run_s", 0.65, "7676d5f")  # fmt: skip
    assert "NOT met" in line and line.endswith("yes") is False
    assert throughput.threaded_lines({"old": {}}, runs, "run_s", 0.65, "x") == []
    (line,) = throughput.threaded_lines(med, {**runs, name: [{"hash": "a"}]}, "run_s",
                                        None, "x")  # fmt: skip
    assert "target" not in line and line.endswith("yes")
