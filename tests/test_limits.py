"""Upper bounds: a value that would never finish is refused before compute."""

import pytest

from bdlab.cli import main
from bdlab.config import LIMITS, ConfigError, make_config


@pytest.mark.parametrize(
    ("flag", "value", "message"),
    [
        ("--critic-steps", "1000000000000", "rl.critic_steps = 1000000000000 is more than"),
        ("--evaluations", "10000000000", "evaluations = 10000000000 is more than"),
        ("--length-scale", "1e-300", "rl.length_scale = 1e-300 must lie in [1e-4, 1e4]"),
        ("--reward-offset", "1e300", "rl.reward_offset = 1e+300 must lie in"),
    ],
)  # fmt: skip
def test_a_value_that_would_never_finish_is_refused(
    flag, value, message, tmp_path, capsys
):
    out = tmp_path / "r"
    with pytest.raises(SystemExit) as exit_:
        main(["run", "--task", "point-omni", "--budget", "smoke", flag, value,
              "--out", str(out)])  # fmt: skip
    assert exit_.value.code == 2 and message in capsys.readouterr().err
    assert not out.exists()


def test_limits_leave_the_thesis_budget_inside():
    config = make_config("paper", task="ant-omni", algo="bd-pga", greedy_actors=16)
    assert config.evaluations <= LIMITS["evaluations"]
    with pytest.raises(ConfigError, match="greedy_actors = 10001 is more than"):
        make_config("smoke", task="point-omni", algo="bd-pga", greedy_actors=10_001,
                    greedy_slots="extra")  # fmt: skip


@pytest.mark.slow
def test_a_run_notebook_options_parameter_that_is_not_json_names_itself(tmp_path):
    from papermill.exceptions import PapermillExecutionError

    from bdlab.ablation import execute_notebook

    with pytest.raises(PapermillExecutionError) as err:
        execute_notebook("run_experiment", tmp_path / "nb.ipynb",
                         {"options": "{critic_steps: 3", "out": str(tmp_path / "r")})  # fmt: skip
    assert "parameter options = '{critic_steps: 3' is not JSON" in str(err.value)
    assert not (tmp_path / "r").exists()
