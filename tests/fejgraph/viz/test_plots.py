"""Plots draw the data they are given (lines, bands, bars, labels), on axes and as whole figures, write
non-empty PNGs, and keep no pyplot state."""
import subprocess
import sys

import matplotlib
import numpy as np
import pytest
from matplotlib.container import BarContainer
from matplotlib.figure import Figure

from fejgraph.metrics import RunRecord, chi2_band, summarize_runs
from fejgraph.viz import (figure_consistency, figure_grouped_bars, figure_nees_components, figure_trajectories,
                          plot_nees_on_axes)

matplotlib.use("Agg")


def _pose(yaw, p):
    c, s = np.cos(yaw), np.sin(yaw)
    T = np.eye(4)
    T[:3, :3] = [[c, -s, 0], [s, c, 0], [0, 0, 1]]
    T[:3, 3] = p
    return T


def _records(rng, n_runs=4, n=40, err_scale=1.0, P_scale=1.0):
    """Poses on a circle; estimates off by a small yaw and position error, P diagonal."""
    t = 0.1 * np.arange(n)
    out = []
    for _ in range(n_runs):
        T_true = np.stack([_pose(tk, [4 * np.cos(tk), 4 * np.sin(tk), 1.0]) for tk in t])
        T_est = np.stack([_pose(tk + err_scale * 0.01 * rng.normal(),
                                T_true[k, :3, 3] + err_scale * 0.05 * rng.normal(size=3)) for k, tk in enumerate(t)])
        P = np.tile(np.diag([1e-4] * 3 + [2.5e-3] * 3), (n, 1, 1)) / P_scale
        out.append(RunRecord(t, T_true, T_est, P, rng.uniform(1, 2, n)))
    return out


@pytest.fixture(scope="module")
def summaries():
    rng = np.random.default_rng(0)
    return {"batch": summarize_runs(_records(rng)), "fej": summarize_runs(_records(rng)),
            "standard": summarize_runs(_records(rng, err_scale=3.0, P_scale=50.0))}


def _nonempty_png(path):
    data = path.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 10_000


def _lines(ax) -> dict:
    return {ln.get_label(): ln for ln in ax.get_lines()}


def _check_nees_axes(ax, t, series: dict, dof: int, n_runs: int):
    """One line per variant with the given data, the dof line and the chi-square band of ``n_runs`` runs."""
    lines = _lines(ax)
    for name, y in series.items():
        np.testing.assert_array_equal(lines[name.upper()].get_xdata(), t)
        np.testing.assert_array_equal(lines[name.upper()].get_ydata(), y)
    np.testing.assert_array_equal(lines[f"dof = {dof}"].get_ydata(), [dof, dof])
    (band,) = [p for p in ax.patches if "band" in p.get_label()]
    assert f"({n_runs} runs)" in band.get_label()
    ys = band.get_path().transformed(band.get_patch_transform()).vertices[:, 1] if hasattr(band, "get_patch_transform") \
        else band.get_xy()[:, 1]
    np.testing.assert_allclose([ys.min(), ys.max()], chi2_band(dof, n_runs, 0.95), rtol=1e-12)
    assert len(ax.get_lines()) == len(series) + 1


def test_figure_consistency_and_components(tmp_path, summaries):
    fig = figure_consistency(tmp_path / "nees.png", summaries, title="toy")
    _nonempty_png(tmp_path / "nees.png")
    assert len(fig.axes) == 3 and fig.texts[0].get_text() == "toy"
    ax = fig.axes[0]
    assert ax.get_yscale() == "log"                       # STANDARD is ~100x the others
    assert "NEES" in ax.get_ylabel() and "[deg]" in fig.axes[1].get_ylabel() and "[m]" in fig.axes[2].get_ylabel()
    assert fig.axes[2].get_xlabel() == "time [s]"
    labels = [t.get_text() for t in ax.get_legend().get_texts()]
    assert {"BATCH", "FEJ", "STANDARD"} <= set(labels) and any("band" in s for s in labels)
    t = summaries["fej"]["t"]
    _check_nees_axes(ax, t, {k: s["nees_t"] for k, s in summaries.items()}, 6, 4)
    for axis, key in ((fig.axes[1], "rmse_rot_deg_t"), (fig.axes[2], "rmse_pos_m_t")):
        lines = _lines(axis)
        assert set(lines) == {"BATCH", "FEJ", "STANDARD"}
        for k, s in summaries.items():
            np.testing.assert_array_equal(lines[k.upper()].get_ydata(), s[key])
    fig = figure_nees_components(tmp_path / "nees_split.png", summaries)
    _nonempty_png(tmp_path / "nees_split.png")
    assert [a.get_ylabel() for a in fig.axes] == ["orientation NEES (3 dof)", "position NEES (3 dof)"]
    _check_nees_axes(fig.axes[0], t, {k: s["nees_rot_t"] for k, s in summaries.items()}, 3, 4)
    _check_nees_axes(fig.axes[1], t, {k: s["nees_pos_t"] for k, s in summaries.items()}, 3, 4)
    assert fig.axes[0].get_legend() is not None and fig.axes[1].get_legend() is None


def test_plot_nees_on_given_axes_linear_when_close(summaries):
    fig = Figure()
    ax = fig.add_subplot()
    two = {k: summaries[k] for k in ("batch", "fej")}
    series = {k: s["nees_t"] for k, s in two.items()}
    plot_nees_on_axes(ax, two["batch"]["t"], series, dof=6, n_runs=4)
    assert ax.get_yscale() == "linear"                                  # the two variants differ by < 30x
    _check_nees_axes(ax, two["batch"]["t"], series, 6, 4)               # their lines, the dof line, the band
    assert [t.get_text() for t in ax.get_legend().get_texts()][:2] == ["BATCH", "FEJ"]


def test_trajectories_and_grouped_bars(tmp_path, summaries):
    recs = _records(np.random.default_rng(1), n_runs=1)
    L = np.random.default_rng(2).uniform(-6, 6, (50, 3))
    fig = figure_trajectories(tmp_path / "traj.png", recs[0].T_true, {"fej": recs[0].T_est}, landmarks=L)
    _nonempty_png(tmp_path / "traj.png")
    top, side = fig.axes
    assert (top.get_title(), side.get_title()) == ("top view", "side view")
    assert (top.get_ylabel(), side.get_ylabel(), side.get_xlabel()) == ("y [m]", "z [m]", "x [m]")
    for ax, j in ((top, 1), (side, 2)):                   # x-y from above, x-z from the side
        lines = _lines(ax)
        assert set(lines) == {"truth", "FEJ"}
        for name, T in (("truth", recs[0].T_true), ("FEJ", recs[0].T_est)):
            np.testing.assert_array_equal(lines[name].get_xdata(), T[:, 0, 3])
            np.testing.assert_array_equal(lines[name].get_ydata(), T[:, j, 3])
        np.testing.assert_array_equal(ax.collections[0].get_offsets(), L[:, [0, j]])
    groups = ["KEEP", "DROP", "MARG", "CKLAM"]
    panels = {"ANEES": {"FEJ": [6.1, 6.3, 5.9, 6.0], "no FEJ": [40.0, 25.0, 30.0, np.nan]},
              "RMSE position [m]": {"FEJ": [0.1, 0.12, 0.1, 0.11], "no FEJ": [0.3, 0.2, 0.25, 0.2]}}
    fig = figure_grouped_bars(tmp_path / "bars.png", groups, panels,
                              errors={"ANEES": {"FEJ": [0.5] * 4, "no FEJ": [5.0] * 4}},
                              log={"ANEES": True}, ref_lines={"ANEES": 6.0})
    _nonempty_png(tmp_path / "bars.png")
    for ax, (ylabel, series) in zip(fig.axes, panels.items()):
        assert ax.get_ylabel() == ylabel and [t.get_text() for t in ax.get_xticklabels()] == groups
        bars = [c for c in ax.containers if isinstance(c, BarContainer)]
        assert [c.get_label() for c in bars] == list(series)              # one bar container per series
        for c, vals in zip(bars, series.values()):
            np.testing.assert_array_equal([b.get_height() for b in c.patches], vals)   # NaN: a gap
            x = [b.get_x() + b.get_width() / 2 for b in c.patches]
            np.testing.assert_allclose(np.round(x), np.arange(len(groups)))          # centred on its group
    anees, rmse = fig.axes
    assert anees.get_yscale() == "log" and rmse.get_yscale() == "linear"
    assert [ln.get_ydata()[0] for ln in anees.get_lines() if ln.get_linestyle() == "--"] == [6.0]
    assert all(c.errorbar is not None for c in anees.containers if isinstance(c, BarContainer))
    assert not any(isinstance(c, BarContainer) and c.errorbar is not None for c in rmse.containers)
    assert anees.get_legend() is not None and rmse.get_legend() is None


def test_layering_core_without_matplotlib_viz_without_pyplot():
    code = ("import sys, fejgraph.metrics; assert 'matplotlib' not in sys.modules, 'metrics imports matplotlib'; "
            "import fejgraph.viz; assert 'matplotlib.pyplot' not in sys.modules, 'viz imports pyplot'")
    subprocess.run([sys.executable, "-c", code], check=True)


def test_coinciding_lines_found_in_draw_order():
    from fejgraph.viz.plots import coinciding_lines

    t = np.linspace(0, 10, 50)
    y = 6 + np.sin(t)
    lines = {"fej": (t, y * 1.005), "standard": (t, 3 * y), "batch": (t, y), "fixed": (t, y * 1.2)}
    assert coinciding_lines(lines) == {"fej": "batch"}          # BATCH is drawn first, FEJ lies on it
    assert coinciding_lines({"fej": (t, y), "batch": (t[:-1], y[:-1])}) == {}   # different lengths
    circle = (np.cos(t), np.sin(t))
    assert coinciding_lines({"fej": circle, "batch": (circle[0] + 0.01, circle[1])}) == {"fej": "batch"}
    assert coinciding_lines({"fej": circle, "batch": (circle[0] + 0.2, circle[1])}) == {}


def test_every_variant_stays_visible_where_lines_coincide(tmp_path, summaries):
    """FEJ equal to BATCH: FEJ drawn on top (thinner, markers) of a wide BATCH, and the figure says so."""
    same = {"fej": summaries["batch"], "standard": summaries["standard"], "batch": summaries["batch"]}
    fig = figure_consistency(tmp_path / "c.png", same)
    nees_ax, rot_ax = fig.axes[0], fig.axes[1]
    lines = {ln.get_label(): ln for ln in nees_ax.get_lines()}
    fej, batch = lines["FEJ (on BATCH)"], lines["BATCH"]
    assert fej.get_zorder() > batch.get_zorder() and batch.get_linewidth() > 2 * fej.get_linewidth()
    assert fej.get_marker() == "o" and lines["STANDARD"].get_marker() in ("None", None, "")
    labels = [t.get_text() for t in nees_ax.get_legend().get_texts()]
    assert labels[:3] == ["FEJ (on BATCH)", "STANDARD", "BATCH"]        # the caller's order
    assert any("FEJ lies on BATCH" in t.get_text() for t in rot_ax.texts)  # panels without a legend
    T_true = np.stack([_pose(a, [4 * np.cos(a), 4 * np.sin(a), 1.0]) for a in np.linspace(0, 6, 40)])
    fig = figure_trajectories(tmp_path / "tr.png", T_true, {"fej": T_true, "batch": T_true, "standard": T_true * 1.3})
    labels = [t.get_text() for t in fig.axes[0].get_legend().get_texts()]
    assert labels == ["truth", "FEJ (on BATCH)", "BATCH", "STANDARD"]
    fig = figure_consistency(tmp_path / "d.png", summaries)  # no overlap: plain labels, no notes
    assert not any(t.get_text() for t in fig.axes[1].texts)
    assert "FEJ" in [t.get_text() for t in fig.axes[0].get_legend().get_texts()]
