"""Pictures: a long study or row name fits the figure it titles."""

from __future__ import annotations

from fw.framework.report import _fitted, _plt


def test_a_long_title_is_broken_into_lines_that_fit_the_figure():
    plt = _plt()
    title = "clue-ai-steps.the-inner-folds-models-as-an-ensemble-instead-of-a-refit: mean normalised confusion (case)"
    fig, ax = plt.subplots(figsize=(6.9, 6.2))
    try:
        text = ax.set_title(_fitted(title, fig), fontsize=10)
        fig.canvas.draw()
        box = text.get_window_extent()
        assert "\n" in text.get_text() and text.get_text().replace("\n", " ") == title
        assert box.x0 >= 0 and box.x1 <= fig.get_figwidth() * fig.dpi
        short = ax.set_title(_fitted("uci-lp1: confusion", fig), fontsize=10)
        assert short.get_text() == "uci-lp1: confusion"
    finally:
        plt.close(fig)
