"""The notebooks' generation loops (bdlab.runner.generations): they end with
the budget, number the generations, and draw one bar over the evaluations."""

from bdlab.algorithms import Algorithm
from bdlab.config import make_config
from bdlab.runner import generations


def test_generations_run_to_the_budget_and_draw_one_bar(capsys):
    config = make_config("smoke", task="point-omni", algo="me", progress=True)
    algorithm = Algorithm(config)
    numbers = []
    for number in generations(algorithm, desc="smoke"):
        numbers.append(number)
        algorithm.step()
    algorithm.close()
    assert algorithm.finished and algorithm.evaluations == config.evaluations
    assert numbers == list(range(len(algorithm.rows)))  # 0 (the population), 1, ...
    bar = capsys.readouterr().err
    assert "smoke: 100%" in bar and f"{config.evaluations}/{config.evaluations}" in bar


def test_a_finished_algorithm_loops_no_more_and_a_quiet_one_draws_nothing(capsys):
    config = make_config("smoke", task="point-omni", algo="me", progress=False)
    algorithm = Algorithm(config)
    for _ in generations(algorithm):
        algorithm.step()
    assert list(generations(algorithm)) == []
    algorithm.close()
    assert capsys.readouterr().err == ""
