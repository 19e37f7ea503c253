"""The paper's figures carry the data they claim: each plotted line has enough finite points with a non-zero range
and equals the run's log (a figure that plots zeros, or nothing, fails here, not in a reader's eyes)."""

import matplotlib

matplotlib.use("Agg")

import numpy as np  # noqa: E402
import pytest  # noqa: E402

from quadsil_common import figures  # noqa: E402
from quadsil_lab.closed_loop import run_case  # noqa: E402


def test_moving_mean_against_closed_forms():
    t = np.arange(0.0, 10.0, 0.02)
    tm, ym = figures.moving_mean(t, np.full(t.size, 3.0), 1.0)
    np.testing.assert_allclose(ym, 3.0)  # a constant stays itself
    assert len(ym) == t.size - 50 + 1  # 50 samples per 1 s window, full windows only
    tm, ym = figures.moving_mean(t, 2.0 * t + 1.0, 1.0)
    # a line averaged over a centred window is the line at the window's centre (even w: half a sample late)
    np.testing.assert_allclose(ym, 2.0 * (tm + 0.01) + 1.0, atol=1e-9)
    assert figures.moving_mean(t[:10], t[:10], 1.0)[1].size == 0  # shorter than one window: nothing


def test_moving_mean_leaves_missing_samples_out():
    """A NaN (a record lost from a recording) is left out of the windows it falls in, not spread over them."""
    t = np.arange(0.0, 4.0, 0.02)
    y = 2.0 * t + 1.0
    gap = y.copy()
    gap[100] = np.nan
    _, ym = figures.moving_mean(t, gap, 1.0)
    _, full = figures.moving_mean(t, y, 1.0)
    hit = np.arange(ym.size)[(np.arange(ym.size) <= 100) & (np.arange(ym.size) + 49 >= 100)]  # windows with it
    assert hit.size == 50
    mask = np.ones(ym.size, dtype=bool)
    mask[hit] = False
    np.testing.assert_allclose(ym[mask], full[mask], rtol=1e-12)  # the same means (summed, then divided)
    for k in hit:  # the mean of the other 49 samples of the window
        np.testing.assert_allclose(ym[k], (full[k] * 50 - y[100]) / 49, rtol=1e-12)
    _, none = figures.moving_mean(t, np.full(t.size, np.nan), 1.0)
    assert none.size == t.size - 49 and np.isnan(none).all()


@pytest.fixture(scope="module")
def captured(tmp_path_factory):
    """paper_figures over a short adaptive + PID flight, the figures kept open instead of only saved."""
    runs = [run_case("case2", kind, "default", "paper", duration_s=8.0, seed=2) for kind in ("adaptive", "pid")]
    kept = {}
    saver = figures.save_figure

    def keep(fig, path):
        kept[path.name] = fig
        return saver(fig, path)

    mp = pytest.MonkeyPatch()
    mp.setattr(figures, "save_figure", keep)
    try:
        paths = figures.paper_figures(runs, tmp_path_factory.mktemp("figs"), "test")
    finally:
        mp.undo()
    assert len(paths) == 5 and all(p.stat().st_size > 0 for p in paths)
    return runs, kept


def _lines(fig, axis: int):
    return {ln.get_label(): (np.asarray(ln.get_xdata()), np.asarray(ln.get_ydata())) for ln in fig.axes[axis].lines}


def test_estimates_figure_plots_eta_hat_and_zeta_hat_against_their_truth(captured):
    runs, kept = captured
    adaptive = runs[0]
    fig = kept["fig13_case2_estimates_test.png"]
    for axis, est, true, sym in ((0, "eta_hat", "eta_true", "η"), (1, "zeta_hat", "zeta_true", "ζ")):
        lines = _lines(fig, axis)
        assert len(lines) == 6  # the adaptive run only: three estimates, three true means (the PID has none)
        for i, c in enumerate("xyz"):
            x, y = lines[f"{sym}̂_{c}"]
            np.testing.assert_array_equal(x, adaptive.log["t_s"])
            np.testing.assert_array_equal(y, adaptive.log[est][:, i])
            tx, ty = lines[f"{sym}_{c} (true, 1 s mean)"]
            want_t, want_y = figures.moving_mean(adaptive.log["t_s"], adaptive.log[true][:, i], 1.0)
            np.testing.assert_array_equal(tx, want_t)
            np.testing.assert_array_equal(ty, want_y)
            for data in (y, ty):
                assert data.size >= 300 and np.isfinite(data).all() and np.ptp(data) > 0.0


def test_every_tracking_figure_line_has_data_matching_the_log(captured):
    runs, kept = captured
    pos = kept["fig11_case2_pos_err_test.png"]
    for axis in range(3):
        lines = list(pos.axes[axis].lines)
        assert len(lines) == 2  # adaptive and PID
        for ln, r in zip(lines, runs, strict=True):
            up = np.array([1.0, 1.0, -1.0])[axis]  # the figure's z axis is up
            want = (r.log["p"][:, axis] - r.log["p_d"][:, axis]) * up
            np.testing.assert_allclose(np.asarray(ln.get_ydata()), want, atol=1e-12)
            assert np.ptp(want) > 0.0 and np.isfinite(want).all()
    thrust = kept["fig14_case2_thrust_torque_test.png"]
    for ln, r in zip(thrust.axes[0].lines, runs, strict=True):
        np.testing.assert_array_equal(np.asarray(ln.get_ydata()), r.log["thrust_n"])
        assert np.ptp(r.log["thrust_n"]) > 0.0
