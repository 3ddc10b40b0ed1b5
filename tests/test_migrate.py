"""bdlab.migrate: files an older bdlab wrote, from the committed reports and
runs, read as the code before the migrate module read them."""

import copy
import csv
import json
import math
from pathlib import Path

import pytest

from bdlab import migrate
from bdlab.config import RunConfig
from bdlab.manifest import recorded_cpu_s
from bdlab.metrics import CONDITIONED_OPERATORS, TARGETED, learning_columns

ROOT = Path(__file__).resolve().parents[1]
RUNS = ROOT / "reports" / "run-results"
OLD_REPORT = ROOT / "reports" / "contrastive_only" / "2026-12-12_25fc6fd_ant-omni_demo"
"""A report of 2026-12-12: its metrics.csv predates the conditioned actor's
and the descriptor-error columns, its headline.json keeps arms in a dict."""

ADDED_SINCE = {  # fields a config.json of 2026-12-12 (before the reward policy) lacked
    "": ("simulator", "greedy_kind", "schedule", "greedy_slots"),
    "rl": ("reward_clip", "device", "negatives", "injection_share", "actor_rollouts"),
}


def _old_config(path: Path) -> dict:
    """A committed run's config.json as a bdlab before one reward policy
    wrote it: no rl.reward_clip, rl.reward_offset None, no newer fields."""
    data = json.loads(path.read_text())
    old = {k: v for k, v in data.items() if k not in ADDED_SINCE[""]}
    old["rl"] = {k: v for k, v in data["rl"].items() if k not in ADDED_SINCE["rl"]}
    old["rl"]["reward_offset"] = None
    return old


@pytest.mark.parametrize(
    ("run", "offset"),
    [
        # values the code before bdlab.migrate gave (RunConfig.from_dict at 7676d5f)
        ("tasks/walker/small/bd-pga-1/s0", 1.413),  # contrastive: the task's offset
        ("successors/point-omni/small/pga-me/s0", 0.0),  # TD3: raw rewards
    ],
)
def test_a_config_before_one_reward_policy_reads_as_it_ran(run, offset):
    old = _old_config(RUNS / run / "config.json")
    before = copy.deepcopy(old)
    upgraded = migrate.config(old)
    assert old == before  # what was read is not changed
    assert upgraded["rl"]["reward_clip"] is False
    assert upgraded["rl"]["reward_offset"] == offset
    config = RunConfig.from_dict(old)
    assert (config.rl.reward_clip, config.rl.reward_offset) == (False, offset)
    assert config.critic_reward_offset() == offset
    assert config.simulator == "fast" and config.rl.device == "cpu"  # defaults


def test_a_current_config_comes_back_unchanged():
    for path in sorted(RUNS.glob("*/*/*/*/s0/config.json"))[:20]:
        data = json.loads(path.read_text())
        assert migrate.config(data) is data
        assert (
            RunConfig.from_dict(data).to_dict()
            == RunConfig.from_dict(json.loads(path.read_text())).to_dict()
        )


def test_an_old_reward_policy_config_with_its_own_offset_keeps_it():
    old = _old_config(RUNS / "tasks/walker/small/bd-pga-1/s0/config.json")
    old["rl"]["reward_offset"] = 2.5
    assert migrate.config(old)["rl"] == {**old["rl"], "reward_clip": False}


def _same(a, b) -> bool:
    """Equal, NaN included, keys in the same order."""
    return json.dumps(a) == json.dumps(b)


def _old_rows() -> list[dict]:
    with open(OLD_REPORT / "metrics.csv", newline="") as f:
        return list(csv.DictReader(f))


def test_a_metrics_row_before_the_conditioned_actor_gets_todays_columns():
    rows = _old_rows()
    assert "ai_candidates" not in rows[0] and "pg_descriptor_error" not in rows[0]
    row = rows[0]
    counts = [f"{op}_{w}" for op in CONDITIONED_OPERATORS
              for w in ("candidates", "new_cells", "improvements")]  # fmt: skip
    errors = [f"{op}_descriptor_error" for op in TARGETED]
    full = migrate.metrics_row(row)
    assert list(full) == [*row, *counts, *errors]
    assert [full[c] for c in counts] == [0] * 6
    assert all(math.isnan(full[c]) for c in errors)
    assert list(migrate.metrics_row(row, errors=False)) == [*row, *counts]
    assert "ai_candidates" not in row  # not changed in place


def test_todays_metrics_row_comes_back_equal():
    with open(RUNS / "successors/point-omni/small/dcrl-me/s0/metrics.csv") as f:
        row = next(csv.DictReader(f))
    assert "ai_candidates" in row and "dc_descriptor_error" in row
    assert migrate.metrics_row(row) == row
    assert list(migrate.metrics_row(row)) == list(row)


def test_a_checkpoint_state_before_the_pipelined_schedule_and_cpu_seconds():
    rows = [dict(r) for r in _old_rows()[:2]]
    state = {"generation": 1, "rows": rows, "archive": {}, "buffer": {}}
    stopped = {"status": "interrupted", "cpu_s": 12.5}
    upgraded = migrate.checkpoint_state(state, stopped)
    assert upgraded["pipeline"]["trained_for"] == 0
    learning = upgraded["pipeline"]["learning"]
    assert list(learning) == list(learning_columns())
    assert all(math.isnan(v) for v in learning.values())
    assert upgraded["cpu_s"] == 12.5  # only a clean stop wrote them down
    assert _same(upgraded["rows"], [migrate.metrics_row(r) for r in rows])
    assert "pipeline" not in state and "ai_candidates" not in rows[0]
    killed = {"status": "running", "cpu_s": 12.5}
    assert migrate.checkpoint_state(state, killed)["cpu_s"] is None
    assert migrate.checkpoint_state(state)["cpu_s"] is None
    # a current state's own numbers win
    now = {**upgraded, "cpu_s": 3.0, "pipeline": {"trained_for": 4, "learning": {}}}
    again = migrate.checkpoint_state(now, stopped)
    assert again["cpu_s"] == 3.0 and again["pipeline"]["trained_for"] == 4


@pytest.mark.parametrize(
    ("run", "cpu_s"),
    [  # recorded_cpu_s before bdlab.migrate, of these manifests less cpu_s_before
        ("greedy_actors/ant-omni/demo/bd-pga-8/s3", None),  # resumed after a kill
        ("greedy_actors/ant-omni/demo/bd-pga-8/s4", 956.3),  # after a clean stop
    ],
)
def test_a_manifest_of_an_older_bdlabs_resume(run, cpu_s):
    manifest = json.loads((RUNS / run / "manifest.json").read_text())
    assert all("cpu_s_before" in r for r in manifest["resumed"])
    assert "calibration" not in manifest  # it predates the host calibration
    assert migrate.manifest(manifest) == {**manifest, "calibration": None}
    assert recorded_cpu_s(manifest) == manifest["cpu_s"]
    old = copy.deepcopy(manifest)
    for record in old["resumed"]:
        del record["cpu_s_before"]
    kept = copy.deepcopy(old)
    assert migrate.manifest(old)["cpu_s"] == cpu_s
    assert recorded_cpu_s(old) == cpu_s
    assert old == kept


def test_a_resume_that_lost_its_cpu_seconds_makes_the_total_unknown():
    manifest = json.loads(
        (RUNS / "greedy_actors/ant-omni/demo/bd-pga-8/s4/manifest.json").read_text()
    )
    manifest["resumed"][0]["cpu_s_before"] = None
    assert migrate.manifest(manifest)["cpu_s"] is None


def test_a_manifest_before_the_host_calibration_reads_as_not_measured():
    path = RUNS / "tasks/walker/small/bd-pga-1/s0/manifest.json"
    manifest = json.loads(path.read_text())
    kept = copy.deepcopy(manifest)
    upgraded = migrate.manifest(manifest)
    assert upgraded == {**manifest, "calibration": None}
    assert manifest == kept  # not changed in place
    measured = {**manifest, "calibration": [{"moment": "start", "speed": 1.1}]}
    assert migrate.manifest(measured) == measured  # current: unchanged


def test_a_headline_whose_arms_were_a_dict_becomes_the_ordered_list():
    head = json.loads((OLD_REPORT / "headline.json").read_text())
    assert isinstance(head["ant-omni"], dict)
    upgraded = migrate.headline(head)
    assert upgraded["ant-omni"] == [
        {"arm": arm, **numbers} for arm, numbers in head["ant-omni"].items()
    ]
    assert [a["arm"] for a in upgraded["ant-omni"]] == ["bd-pga-1", "me", "pga-me"]
    current = {"point-omni": upgraded["ant-omni"]}
    assert migrate.headline(current) == current


def test_the_migrated_columns_are_todays_metrics_columns():
    """migrate names the columns as history fixed them; a row of today's
    code must still have them all (else a new step belongs in migrate), so
    upgrading it adds nothing."""
    from bdlab.algorithms import Algorithm
    from bdlab.config import make_config

    algorithm = Algorithm(make_config("smoke", task="point-omni", progress=False))
    row = algorithm.step()
    for column in (*migrate.CONDITIONED_COLUMNS, *migrate.DESCRIPTOR_ERROR_COLUMNS):
        assert column in row, column
    assert list(migrate.metrics_row(row)) == list(row)
