"""The Figure-3-style servo timing diagram and the around-the-loop histogram, from a real
lockstep trace of the seed configuration."""

from __future__ import annotations

import pytest

from jtservo.figures.timing import around_the_loop_histogram, timing_diagram
from jtservo.rcs.trace import Trace
from jtservo.robot import k1607
from jtservo.servo.command import ServoCommand
from jtservo.servo.gains import FREE_SPACE
from jtservo.spatial import quat_from_matrix
from jtservo.system import LockstepSystem, SystemConfig

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


@pytest.fixture(scope="module")
def trace() -> Trace:
    s = LockstepSystem(SystemConfig.load("seed"))
    m = k1607.nominal(True)
    p, R = m.pose(k1607.spec().ready_q)
    s.command(ServoCommand.cartesian(p, quat_from_matrix(R), FREE_SPACE))
    s.run(0.2)
    return s.trace


def _is_png(path) -> bool:
    data = path.read_bytes()
    return data[:8] == PNG_MAGIC and 20_000 < len(data) < 5_000_000


def test_timing_diagram_writes_a_png(trace, tmp_path):
    out = timing_diagram(trace, tmp_path / "fig3.png", t0_s=0.1)
    assert out == tmp_path / "fig3.png"
    assert _is_png(out)


def test_timing_diagram_accepts_a_str_path_and_title(trace, tmp_path):
    out = timing_diagram(
        trace, str(tmp_path / "fig3b.png"), t0_s=0.15, window_s=0.02, title="seed allocation"
    )
    assert _is_png(out)


def test_timing_diagram_rejects_an_empty_window(trace, tmp_path):
    with pytest.raises(ValueError, match="no trace events in the window"):
        timing_diagram(trace, tmp_path / "empty.png", t0_s=5.0)
    assert not (tmp_path / "empty.png").exists()


def test_timing_diagram_rejects_a_non_positive_window(trace, tmp_path):
    with pytest.raises(ValueError, match="window_s must be a positive"):
        timing_diagram(trace, tmp_path / "bad.png", t0_s=0.1, window_s=0.0)


def test_around_the_loop_histogram_writes_a_png(trace, tmp_path):
    out = around_the_loop_histogram(trace, tmp_path / "atl.png", since_s=0.05)
    assert _is_png(out)


def test_around_the_loop_histogram_rejects_no_data(tmp_path):
    with pytest.raises(ValueError, match="no around-the-loop times"):
        around_the_loop_histogram(Trace(), tmp_path / "atl.png")
