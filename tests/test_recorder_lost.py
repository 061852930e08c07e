"""The recorder's end-of-recording line per per-sample topic that lost samples."""

from __future__ import annotations

from nfodd_bringup.recorder_node import RecorderNode


def _recorder(first, counts, received):
    rec = RecorderNode.__new__(RecorderNode)  # only the counters lost_lines reads
    rec.topics = [f"/t{i}" for i in range(len(first))]
    rec.first, rec.counts, rec.received = list(first), list(counts), list(received)
    return rec


def test_one_line_per_topic_that_lost_samples():
    rec = _recorder(first=[0, None, 5, 3], counts=[10, 0, 9, 8], received=[10, 0, 2, 5])
    assert rec.lost_lines() == ["/t2 lost 2 of 4 samples (5-8): holes in the bag"]


def test_no_line_without_losses():
    assert _recorder(first=[0, 7], counts=[4, 9], received=[4, 2]).lost_lines() == []
