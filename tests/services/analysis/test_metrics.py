"""metrics.sample_stride: the frame-task checks sample about every 10 ms of ground truth,
whatever rate the log carries it at."""

from __future__ import annotations

import numpy as np

from wblc_hil.services.analysis.metrics import sample_stride


def test_the_stride_follows_the_truth_rate():
    assert sample_stride(np.arange(2000) * 1e-3) == 10  # Talos, lockstep: every tick at 1 kHz
    assert sample_stride(np.arange(500) * 4e-3) == 2  # real time: truth at 250 Hz
    assert sample_stride(np.arange(100) * 0.02) == 1  # sparser than 10 ms: every sample
    assert sample_stride(np.array([0.5])) == 1
