"""The report's figures (bdlab.ablation.figures)."""

from bdlab.ablation.figures import plot_arm_curves, plot_operators


def test_a_flat_metric_says_so_instead_of_drawing_noise():
    def texts(step):  # point-omni's max fitness: 99.996 to 100 in every arm
        rows = [
            {"arm": arm, "task": "t", "seed": s, "evaluations": float(g),
             "max_fitness": 100.0 - step * (s + g + i)}
            for i, arm in enumerate(("a", "b")) for s in range(3) for g in range(10)
        ]  # fmt: skip
        fig = plot_arm_curves(rows, "t", metrics=("max_fitness",))
        assert fig.axes[0].get_ylabel() == "max fitness"
        return [t.get_text() for t in fig.axes[0].texts]

    flat = texts(4e-3 / 13)  # a spread of 0.004
    assert flat and flat[0].startswith("all arms at 100 (within 0.01)")
    assert texts(0.5 / 13) == []  # a spread of 0.5 is drawn


def test_operator_figure_shows_injected_actors_only_where_there_are_some(error_rows):
    fig = plot_operators(error_rows, "t")
    labels = [t.get_text() for t in fig.axes[0].get_legend().get_texts()]
    assert labels == ["ga", "ai"]
