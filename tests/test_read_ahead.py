"""hil.log.ahead: blocks read by a forked child come back as they were read, errors as this process would raise
them, and the child neither outlives an early stop nor runs ahead of the pipe."""

from __future__ import annotations

import multiprocessing
import os
import time
from collections.abc import Iterator

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from hil.log.ahead import decode_block, encode_block, read_ahead
from hil.log.errors import BadLogError, LogError

FIELDS = ("cycle", "theta_l")


def _blocks(n: int, rows: int = 37) -> Iterator[dict[str, np.ndarray]]:
    rng = np.random.default_rng(3)
    for i in range(n):
        yield {"cycle": np.arange(i * rows, (i + 1) * rows, dtype=np.int64), "theta_l": rng.normal(size=rows),
               "other": np.zeros(rows)}


@settings(max_examples=100, deadline=None)
@given(st.integers(0, 300).flatmap(lambda n: st.tuples(
    hnp.arrays(np.int64, n), hnp.arrays(np.float64, n, elements=st.floats(allow_nan=True, allow_infinity=True))
    | hnp.arrays(np.dtype("<f4"), n))))
def test_a_block_round_trips_bit_for_bit(cols: tuple[np.ndarray, np.ndarray]) -> None:
    block = dict(zip(FIELDS, cols, strict=True))
    frame = encode_block(block, FIELDS)
    back = decode_block(cols[0].shape[0], frame[13:], FIELDS)  # after the frame's head: kind u8, rows u32, length u64
    for f, a in block.items():
        assert back[f].dtype == a.dtype and back[f].tobytes() == a.tobytes()


def test_the_childs_blocks_are_the_blocks_read_here() -> None:
    got = list(read_ahead(lambda: _blocks(50), FIELDS, "test log"))
    want = [{f: b[f] for f in FIELDS} for b in _blocks(50)]
    assert len(got) == len(want) == 50
    for g, w in zip(got, want, strict=True):
        assert set(g) == set(FIELDS)
        for f in FIELDS:
            assert g[f].dtype == w[f].dtype and g[f].tobytes() == w[f].tobytes()
    assert not multiprocessing.active_children()


def _failing(exc: Exception) -> Iterator[dict[str, np.ndarray]]:
    yield from _blocks(3)
    raise exc


def test_a_bad_log_raises_here_after_the_blocks_before_it() -> None:
    it = read_ahead(lambda: _failing(BadLogError("truth.mcap: corrupt chunk at 1234")), FIELDS, "truth log")
    assert len([next(it) for _ in range(3)]) == 3
    with pytest.raises(BadLogError, match=r"^truth.mcap: corrupt chunk at 1234$"):
        next(it)


def test_any_other_error_in_the_child_is_a_log_error_naming_the_log() -> None:
    with pytest.raises(LogError, match=r"truth log x.mcap: reading it failed: KeyError: 'theta_l'"):
        list(read_ahead(lambda: _failing(KeyError("theta_l")), FIELDS, "truth log x.mcap"))


def _dying() -> Iterator[dict[str, np.ndarray]]:
    yield from _blocks(2)
    os._exit(7)


def test_a_child_that_dies_is_an_error_not_a_short_log() -> None:
    with pytest.raises(LogError, match=r"truth log: the process reading it ended early \(exit code 7\)"):
        list(read_ahead(_dying, FIELDS, "truth log"))


def _endless(counter: multiprocessing.sharedctypes.Synchronized) -> Iterator[dict[str, np.ndarray]]:
    rows = 8192  # 128 KiB a block
    while True:
        with counter.get_lock():
            counter.value += 1
        yield {"cycle": np.zeros(rows, dtype=np.int64), "theta_l": np.zeros(rows)}


def test_the_child_runs_ahead_by_the_pipe_only_and_stops_with_the_reader() -> None:
    counter = multiprocessing.get_context("fork").Value("l", 0)
    it = read_ahead(lambda: _endless(counter), FIELDS, "test log")
    next(it)
    time.sleep(1.0)  # the child fills the pipe and its buffer, then waits: it does not produce without bound
    ahead = counter.value
    # 1 MiB of pipe + 1 MiB buffered on each side = 24 blocks of 128 KiB, and one in the making
    assert 2 <= ahead <= 26
    it.close()
    assert not multiprocessing.active_children()


def test_without_fork_the_blocks_are_read_here(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(multiprocessing, "get_all_start_methods", lambda: ["spawn"])
    got = list(read_ahead(lambda: _blocks(5), FIELDS, "test log"))
    assert [g["cycle"].tolist() for g in got] == [b["cycle"].tolist() for b in _blocks(5)]
    assert all(set(g) == set(FIELDS) for g in got)
    with pytest.raises(BadLogError, match="corrupt"):
        list(read_ahead(lambda: _failing(BadLogError("x.mcap: corrupt chunk")), FIELDS, "test log"))


def test_the_side_messages_the_child_collects_are_added_here_once() -> None:
    """column_blocks fills ``side`` (e.g. /hil/events) as it reads: the child's copy comes back after the blocks,
    without what the mapping held before."""
    side: dict[str, list[bytes]] = {"/hil/events": [b"before"]}

    def blocks() -> Iterator[dict[str, np.ndarray]]:
        for i, b in enumerate(_blocks(4)):
            side["/hil/events"].append(b'{"n":%d}' % i)
            side.setdefault("/other", []).append(bytes([i]) * 3)
            yield b

    got = list(read_ahead(blocks, FIELDS, "test log", side))
    assert len(got) == 4
    assert side == {"/hil/events": [b"before", b'{"n":0}', b'{"n":1}', b'{"n":2}', b'{"n":3}'],
                    "/other": [b"\x00" * 3, b"\x01" * 3, b"\x02" * 3, b"\x03" * 3]}
