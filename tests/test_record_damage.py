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


def test_worker_processes_read_past_the_damage_as_one_reader_does(records, tmp_path, monkeypatch):
    from jtservo.figures import replay

    _, bad = records
    monkeypatch.setattr(replay, "PARALLEL_FROM", 1)
    here: list[int] = []
    there: list[int] = []
    a = replay.plot_record(bad, tmp_path / "here", damaged=here, workers=1)
    b = replay.plot_record(bad, tmp_path / "there", damaged=there, workers=2)
    assert here and sorted(there) == sorted(here)
    assert [f.name for f in a] == [f.name for f in b]


def test_chunks_split_here_hold_the_mcap_library_s_messages(records):
    import io

    from mcap.records import Chunk, Message
    from mcap.stream_reader import StreamReader, breakup_chunk

    from jtservo.record.reader import chunk_messages

    good, _ = records
    data = good.read_bytes()
    stream = StreamReader(io.BytesIO(data), emit_chunks=True)
    chunks = [r for r in stream.records if isinstance(r, Chunk)]
    assert len(chunks) > 1
    for c in chunks:
        theirs = [m for m in breakup_chunk(c, validate_crc=True) if isinstance(m, Message)]
        assert chunk_messages(c) == theirs
    # A chunk whose CRC is off is refused (as damage: the readers' _DAMAGE), and so is
    # one whose last record runs past its end.
    from dataclasses import replace

    from mcap.exceptions import McapError

    from jtservo.record.reader import _DAMAGE

    with pytest.raises(_DAMAGE):
        chunk_messages(replace(chunks[0], uncompressed_crc=chunks[0].uncompressed_crc ^ 1))
    raw = chunks[0].data
    plain = replace(chunks[0], compression="", uncompressed_crc=0)
    import zstandard

    body = zstandard.decompress(raw, chunks[0].uncompressed_size)
    with pytest.raises(McapError, match="past the chunk's end"):
        chunk_messages(replace(plain, data=body[:-3], uncompressed_size=len(body) - 3))


def test_a_topic_read_by_the_message_indexes_is_the_library_s_read(records):
    from mcap.reader import make_reader

    good, _ = records
    with RunReader(good) as r, open(good, "rb") as f:
        theirs = make_reader(f)
        for topic in ("/truth/tool", "/run/segment", "/rcs/servo_command"):
            mine = [m.data for _, _, m in r._raw_messages([topic])]
            ref = [m.data for _, _, m in theirs.iter_messages(topics=[topic])]
            assert mine == ref and mine, topic
