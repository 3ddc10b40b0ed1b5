"""Budget presets: their numbers, and the snapshots each one saves."""

import json

from bdlab.ablation import job_config, load_ablation
from bdlab.config import BUDGETS, make_config
from bdlab.runner import Runner


def test_large_is_the_paper_settings_at_a_tenth_of_the_evaluations():
    large, paper = BUDGETS["large"], BUDGETS["paper"]
    assert large.evaluations == 100_000 == paper.evaluations // 10
    for name in ("batch_size", "initial_population", "n_cells", "cvt_samples",
                 "critic_steps", "pg_steps"):  # fmt: skip
        assert getattr(large, name) == getattr(paper, name), name
    config = make_config("large", task="ant-omni", algo="pga-me")
    assert config.snapshots == (0.1, 0.2, 0.5, 1.0)
    assert make_config("small").snapshots == (0.1, 0.5, 1.0)


def test_a_budgets_snapshots_are_the_archives_a_run_saves(tmp_path):
    """The `large` fractions, on a run cut down to 100 evaluations: archives
    at 10, 20, 50 and 100 (1e4, 2e4, 5e4 and 1e5 at the preset's size)."""
    config = make_config(
        "large", task="point-omni", evaluations=100, batch_size=10,
        initial_population=10, n_cells=16, cvt_samples=1_000, workers=1,
        progress=False,
    )  # fmt: skip
    Runner(config, tmp_path / "run").run()
    saved = sorted(p.name for p in (tmp_path / "run").glob("archive_*.npz"))
    assert saved == ["archive_10.npz", "archive_100.npz", "archive_20.npz",
                     "archive_50.npz", "archive_final.npz"]  # fmt: skip
    written = json.loads((tmp_path / "run" / "config.json").read_text())
    assert written["snapshots"] == [0.1, 0.2, 0.5, 1.0]


def test_thesis_1e5_runs_three_seeds_of_its_arms_at_large():
    ablation = load_ablation("ablations/thesis_1e5.toml")
    configs = {(job.arm.name, job.seed): job_config(job) for job in ablation.jobs()}
    assert sorted({seed for _, seed in configs}) == [0, 1, 2]
    assert {config.evaluations for config in configs.values()} == {100_000}
    raw, default = configs["pga-me-raw", 0], configs["pga-me", 0]
    assert (raw.rl.reward_offset, raw.rl.reward_clip) == (0.0, False)
    assert default.rl.reward_offset is None and default.rl.reward_clip
    assert configs["bd-pga-1", 0].algo == "bd-pga"
    assert configs["bd-pga-1", 0].greedy_actors == 1
    assert ablation.baseline == "pga-me"
