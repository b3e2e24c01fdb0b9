"""A damaged run record: a one-line error naming where; read past the damage, every
whole chunk's messages; `jtservo plot` draws what it can, and says what it skipped."""

from __future__ import annotations

import os

import pytest

from jtservo.cli import main
from jtservo.record.exceptions import RecordError
from jtservo.record.reader import RunReader


@pytest.fixture(scope="module")
def records(tmp_path_factory):
    """A move's record, and a copy with 2000 bytes overwritten in its middle."""
    out = tmp_path_factory.mktemp("move")
    assert main(["move", "--offset", "0", "0", "0.05", "--out", str(out), "--json"]) == 0
    good = out / "run.mcap"
    data = bytearray(good.read_bytes())
    mid = len(data) // 2
    data[mid : mid + 2000] = os.urandom(2000)
    bad = out / "damaged.mcap"
    bad.write_bytes(bytes(data))
    return good, bad


def test_damage_is_named_with_its_offset(records):
    _, bad = records
    with RunReader(bad) as r, pytest.raises(RecordError, match=r"chunk at byte \d+"):
        list(r.messages("/truth/tool"))


def test_read_past_the_damage_keeps_every_whole_chunk(records):
    good, bad = records
    with RunReader(good) as r:
        whole = len(list(r.messages("/truth/tool")))
    with RunReader(bad, salvage=True) as r:
        kept = len(list(r.messages("/truth/tool")))
        assert len(r.damaged) == 1
        offset = r.damaged[0]
    assert 0 < kept < whole
    assert abs(offset - os.path.getsize(bad) // 2) < 2_000_000


def test_plot_draws_what_it_can_and_fails_naming_the_damage(records, tmp_path, capsys):
    _, bad = records
    assert main(["plot", str(bad), "--out", str(tmp_path), "--json"]) == 1
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and "damaged" in err and "bytes" in err
    assert "Traceback" not in err
    assert list(tmp_path.glob("*.png"))  # the figures, without the damaged chunk
