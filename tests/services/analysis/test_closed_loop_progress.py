"""The closed loop's progress line says there is no landing yet instead of 'nan'."""

from __future__ import annotations

from wblc_hil.services.analysis.closed_loop import progress_line


def test_before_the_first_landing():
    line = progress_line(1.0, "lift", 0, 0.905, 0.0, [], [1357.0])
    assert "nan" not in line
    assert line == (
        "t=  1.0s phase=lift                   steps=  0 z=0.905 drift=0.000m "
        "land_p50=- (no landing yet) ctrl=1357us"
    )
    assert "ctrl=-" in progress_line(0.0, "initial_hold", 0, 0.9, 0.0, [], [])


def test_after_landings():
    line = progress_line(5.0, "swing", 4, 0.9, 0.02, [0.004, 0.006, 0.008, 0.03], [300.0])
    assert "land_p50=7.0mm (n=4)" in line and "steps=  4" in line
