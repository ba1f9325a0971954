"""The review's timing figure: an empty panel says "no ... data" inside its own frame, with
no axis labels or ticks for its text to run into (the latency panel's note used to overlap its
y label)."""

from __future__ import annotations

import matplotlib
import matplotlib.pyplot as plt
import pytest

from wblc_hil.services.analysis.figures import _timing_figure
from wblc_hil.services.analysis.runlog import RunData

matplotlib.use("Agg")  # as figures() does


class KeepFigure:
    """pyplot, except that close() keeps the figure for the test to look at."""

    def __init__(self):
        self.figs = []

    def __getattr__(self, name):
        return getattr(plt, name)

    def close(self, fig):
        self.figs.append(fig)


def _run_data(latency: bool, timing: bool = True, joints: bool = True) -> RunData:
    d = RunData()
    for k in range(200):
        t = k / 1500
        if timing:
            d.timing.add(t, us=(300.0 + k % 7, 80.0, 150.0, 30.0, 900.0 if latency else 0.0))
        if joints:
            d.joint.add(t, q=[0.0] * 6, motor_q=[0.0] * 6, tau=[0.0] * 6)
    d.loop = {"ticks": 200, "misses": 0, "commands": 200, "overruns": 0,
                    "latency_us": {"p50": 4270.0, "p99": 7646.0, "max": 18428.0},
                    "jitter_p99_us": 0.0}  # fmt: skip
    return d


def _draw(d: RunData, tmp_path):
    keep = KeepFigure()
    assert _timing_figure(keep, tmp_path, d, {}) == "timing.png"
    assert (tmp_path / "timing.png").stat().st_size > 0
    fig = keep.figs[0]
    fig.canvas.draw()
    return fig, fig.axes


def _check_empty(fig, ax, what: str) -> None:
    texts = [t for t in ax.texts if t.get_text()]
    assert texts[0].get_text() == f"no {what} data"
    assert not ax.get_xlabel() and not ax.get_ylabel()
    assert not ax.get_xticks().size and not ax.get_yticks().size
    r = fig.canvas.get_renderer()
    frame = ax.get_window_extent(r)
    for t in texts:  # inside its own frame, clear of every other panel
        bb = t.get_window_extent(r)
        assert frame.x0 <= bb.x0 and bb.x1 <= frame.x1 and frame.y0 <= bb.y0 and bb.y1 <= frame.y1
        for other in fig.axes:
            if other is not ax:
                assert not bb.overlaps(other.get_tightbbox(r))


def test_empty_latency_panel_says_so_inside_its_frame(tmp_path):
    fig, axs = _draw(_run_data(latency=False), tmp_path)
    lat = axs[2]
    assert lat.get_title() == "loop latency (sensor -> command)"
    _check_empty(fig, lat, "latency")
    assert "p50 4270 us" in lat.texts[1].get_text()  # the boards' view, still reported
    for ax in (axs[0], axs[1], axs[3]):  # the panels with data keep their labels
        assert ax.get_xlabel() and ax.get_ylabel() and not ax.texts
    plt.close(fig)


def test_latency_panel_with_data_is_a_plot(tmp_path):
    fig, axs = _draw(_run_data(latency=True), tmp_path)
    assert axs[2].lines and axs[2].get_ylabel() == "us" and not axs[2].texts
    plt.close(fig)


@pytest.mark.parametrize("timing,joints", [(False, True), (False, False)])
def test_every_empty_panel_says_so(tmp_path, timing, joints):
    fig, axs = _draw(_run_data(latency=False, timing=timing, joints=joints), tmp_path)
    _check_empty(fig, axs[0], "wblc timing")
    _check_empty(fig, axs[1], "wblc timing")
    _check_empty(fig, axs[2], "latency")
    if not joints:
        _check_empty(fig, axs[3], "joint state")
    plt.close(fig)
