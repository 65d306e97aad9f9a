"""The run's records in fixed memory (diagram/spool.py): every row back in order, across
blocks written to the file, with one block in memory."""

import numpy as np
import pytest

from sewb_drake.diagram.profiling import TickProfiler
from sewb_drake.diagram.spool import Spool


def test_rows_come_back_in_order_across_spilled_blocks():
    spool = Spool(3, block_rows=4)
    rows = np.arange(3 * 11, dtype=float).reshape(11, 3)
    for row in rows:
        spool.append(row.tolist())
    assert len(spool) == 11
    np.testing.assert_array_equal(spool.array(), rows)
    np.testing.assert_array_equal(np.array(spool), rows)
    assert [len(b) for b in spool.blocks()] == [4, 4, 3]
    np.testing.assert_array_equal(np.vstack(list(spool)), rows)
    spool.append([1.0, 2.0, 3.0])  # after reading, appending goes on
    np.testing.assert_array_equal(spool.array()[-1], [1.0, 2.0, 3.0])
    assert len(spool.array()) == 12


def test_the_last_row_stays_in_memory_and_can_be_completed():
    spool = Spool(2, block_rows=2)
    for k in range(4):  # the block is full after the 2nd and 4th: not yet written
        spool.append([k, 0.0])
        spool.last()[1] = 10.0 * k
    np.testing.assert_array_equal(spool.array()[:, 1], [0.0, 10.0, 20.0, 30.0])


def test_memory_holds_one_block():
    spool = Spool(50, block_rows=1000)
    for k in range(20_000):
        spool.append([float(k)] * 50)
    assert spool._block.nbytes == 50 * 1000 * 8  # the rest is in the file
    assert spool.array()[-1, 0] == 19_999.0


def test_an_empty_spool_and_bad_sizes():
    assert Spool(4).array().shape == (0, 4)
    with pytest.raises(IndexError):
        Spool(1).last()
    with pytest.raises(ValueError, match="columns=0"):
        Spool(0)


def test_the_profiler_keeps_every_tick_across_blocks():
    profiler = TickProfiler()
    n = 20_000  # more than a block
    for k in range(n):
        t = 0.002 * k
        profiler.begin(t)
        profiler.lap("distances")
        profiler.end()
        profiler.add_task(t, 7)
    assert len(profiler) == n and len(profiler.times) == n
    assert np.all(profiler.laps["task"] == 7)
    assert len(profiler.totals_ns()) == n
