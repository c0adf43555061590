"""The one learning-curve plot (``plots.learning_curve``): what each panel draws."""

import numpy as np

from mars_jax.evaluate import plots


def test_learning_curve_draws_each_panel_and_skips_missing_values(monkeypatch, tmp_path):
    figures = []
    monkeypatch.setattr(plots, "_write", lambda fig, path: figures.append(fig) or path)
    rows = [
        {"env_steps": 1000 * i, "ret": float(i), "loss": 2.0 * i, "aux": 1.0, "val": 0.5 if i % 2 else None}
        for i in range(6)
    ]
    panels = [("ret", "return"), ("loss", "loss", "aux"), ("val", "validation")]
    plots.learning_curve(rows, panels, tmp_path / "c.png", "t", x_scale=1e3, ncols=2, markers=("val",))
    (fig,) = figures
    ax_ret, ax_loss, ax_val, spare = fig.axes
    np.testing.assert_array_equal(ax_ret.lines[0].get_xdata(), np.arange(6.0))
    np.testing.assert_array_equal(ax_ret.lines[0].get_ydata(), np.arange(6.0))
    solid, dotted = ax_loss.lines
    np.testing.assert_array_equal(solid.get_ydata(), 2.0 * np.arange(6))
    assert dotted.get_linestyle() == ":" and solid.get_linestyle() == "-"
    np.testing.assert_array_equal(ax_val.lines[0].get_xdata(), [1.0, 3.0, 5.0])  # None skipped
    assert ax_val.lines[0].get_marker() == "o" and ax_ret.lines[0].get_marker() in ("None", None, "")
    assert not spare.axison  # the grid's unused cell is blank
    assert plots.learning_curve([], panels, tmp_path / "none.png", "t") is None
