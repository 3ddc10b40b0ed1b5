"""The host calibration (bdlab.calibration): what it measures, that a run
records it at its start and end without changing its results, and which runs'
CPU seconds it puts on one scale."""

import json
import math

import numpy as np
import pytest
import torch

import bdlab.runner as runner_module
from bdlab import calibration, migrate
from bdlab.archive import Archive
from bdlab.calibration import (
    PREDATES,
    TOLERANCE,
    calibrate,
    comparable,
    compare_runs,
    host_speed,
    run_host,
)
from bdlab.config import make_config
from bdlab.io import read_metrics
from bdlab.manifest import CALIBRATION_ENV, measure_host
from bdlab.runner import Runner, run

TIMINGS = ("wall_time_s", "time_evaluation_s", "time_critic_s", "time_variation_s")


def test_the_calibration_measures_both_parts_and_leaves_torch_and_the_rngs_alone():
    torch.set_num_threads(2)
    torch_state = torch.get_rng_state()
    numpy_state = np.random.get_state()[1].copy()
    out = calibrate()
    assert torch.get_num_threads() == 2
    assert torch.equal(torch.get_rng_state(), torch_state)
    assert np.array_equal(np.random.get_state()[1], numpy_state)
    for part in ("simulator_s", "matmul_s", "speed"):
        assert math.isfinite(out[part]) and out[part] > 0, part
    assert out["speed"] == pytest.approx(calibration.speed(out), rel=1e-3)
    assert out["torch_threads"] == 1 and out["cpu_model"] == calibration.cpu_model()


def test_speed_is_the_geometric_mean_of_the_reference_over_the_measured():
    half = {k: v / 2 for k, v in calibration.REFERENCE.items()}  # twice as fast
    assert calibration.speed(half) == pytest.approx(2.0)
    mixed = dict(calibration.REFERENCE, matmul_s=calibration.REFERENCE["matmul_s"] / 4)
    assert calibration.speed(mixed) == pytest.approx(2.0)  # sqrt(1 * 4)
    assert calibration.speed({"simulator_s": 0.1}) is None


def test_the_switch_for_tests_skips_it(monkeypatch):
    monkeypatch.setenv(CALIBRATION_ENV, "0")
    assert measure_host("start") is None


def _same_results(a, b):
    x, y = read_metrics(a / "metrics.csv"), read_metrics(b / "metrics.csv")
    assert x.keys() == y.keys()
    for key in x:
        if key not in TIMINGS:
            np.testing.assert_array_equal(x[key], y[key], err_msg=key)
    p, q = Archive.load(a / "archive_final.npz"), Archive.load(b / "archive_final.npz")
    for field in ("fitness", "descriptors", "genomes", "filled"):
        np.testing.assert_array_equal(getattr(p, field), getattr(q, field))


@pytest.mark.slow  # two whole runs, one calibrated
def test_a_fresh_run_records_it_at_start_and_end_and_its_results_do_not_change(
    tmp_path, monkeypatch
):
    config = make_config("smoke", task="point-omni", algo="bd-pga", progress=False)
    monkeypatch.setenv(CALIBRATION_ENV, "0")
    run(config, tmp_path / "without")
    monkeypatch.delenv(CALIBRATION_ENV)
    run(config, tmp_path / "with")
    _same_results(tmp_path / "with", tmp_path / "without")
    recorded = json.loads((tmp_path / "with" / "manifest.json").read_text())
    assert [c["moment"] for c in recorded["calibration"]] == ["start", "end"]
    for c in recorded["calibration"]:
        assert c["speed"] > 0 and c["simulator_s"] > 0 and c["matmul_s"] > 0
    without = json.loads((tmp_path / "without" / "manifest.json").read_text())
    assert without["calibration"] is None
    assert host_speed(recorded)["whole"] and host_speed(without)["speed"] is None


def test_a_resume_adds_its_own_calibration(tmp_path, monkeypatch):
    monkeypatch.setattr(  # the wiring, not the benchmark: a stand-in
        runner_module, "measure_host", lambda moment: {"moment": moment, "speed": 1.0}
    )
    config = make_config(
        "smoke", task="point-omni", algo="me", evaluations=100, checkpoint_every=1,
        progress=False,
    )  # fmt: skip
    driver = Runner(config, tmp_path / "run")
    driver.step()
    driver.step()
    driver.close()
    Runner.resume(tmp_path / "run").run()
    recorded = json.loads((tmp_path / "run" / "manifest.json").read_text())
    assert [c["moment"] for c in recorded["calibration"]] == ["start", "resume", "end"]


def _manifest(*speeds, moments=None, cpu_s=100.0, **machine):
    moments = moments or ["start", "end"][: len(speeds)]
    return {
        "cpu_model": "AMD EPYC",
        "torch_cpu_capability": "AVX2",
        "platform": "Linux-1",
        "cpu_s": cpu_s,
        **machine,
        "calibration": [
            {"moment": m, "speed": s} for m, s in zip(moments, speeds, strict=True)
        ],
    }


def test_runs_are_comparable_when_their_hosts_speeds_agree_within_the_tolerance():
    speeds = {
        "a": host_speed(_manifest(1.0, 1.04)),
        "b": host_speed(_manifest(1.1, 1.1)),
        "c": host_speed(_manifest(1.0 * (1 + TOLERANCE) - 0.01, 1.2)),
        "fast": host_speed(_manifest(1.9, 2.0)),  # the other host of the issue
        "unsteady": host_speed(_manifest(1.0, 1.5)),
        "cut": host_speed(_manifest(1.0, moments=["resume"])),
        "old": host_speed(migrate.manifest({"cpu_s": 100.0})),
    }
    why = comparable(speeds)
    assert [k for k, w in why.items() if w is None] == ["a", "b", "c"]
    assert why["fast"].startswith("host speed 1.95, outside the comparable runs' 1.02")
    assert "changed during the run (by 50%)" in why["unsteady"]
    assert "do not cover the whole run" in why["cut"]
    assert why["old"] == PREDATES
    # of two equal groups, the slower; an empty comparison is empty
    two = comparable({"x": speeds["a"], "y": speeds["fast"]})
    assert two["x"] is None and two["y"] is not None
    assert comparable({}) == {}


def test_compare_runs_scales_the_comparable_runs_cpu_seconds_only():
    runs = compare_runs(
        {
            "a": _manifest(1.2, 1.2, cpu_s=100.0),
            "b": _manifest(1.3, 1.3, cpu_s=90.0),
            "old": {"cpu_model": "AMD EPYC", "cpu_s": 80.0},  # before calibrations
            "lost": _manifest(1.25, 1.25, cpu_s=None),
        }
    )
    assert runs["a"]["calibrated_cpu_s"] == pytest.approx(120.0)
    assert runs["b"]["calibrated_cpu_s"] == pytest.approx(117.0)
    assert (
        runs["old"]["calibrated_cpu_s"] is None and runs["old"]["why_not"] == PREDATES
    )
    assert runs["old"]["speed"] is None and runs["old"]["cpu_s"] == 80.0
    assert runs["lost"]["why_not"] == "no CPU seconds recorded"


def test_a_runs_host_names_its_machines_and_platform():
    m = _manifest(
        1.0, 1.0, resumed=[{"cpu_model": "Intel", "torch_cpu_capability": "AVX512"}]
    )
    assert run_host(m) == "AMD EPYC (AVX2) then Intel (AVX512), Linux-1"
    assert run_host({}) == "unknown"
