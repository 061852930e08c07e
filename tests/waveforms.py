"""Synthetic test signals shared by the metrics and analysis tests (not a test module)."""

import numpy as np

TS = 1e-4  # s, the sample period the signals are built on


def t_axis(seconds):
    return np.arange(int(round(seconds / TS))) * TS


def play(x, r):
    """Play (backlash) operator of half-width r, initial output 0."""
    y = np.empty_like(x)
    yp = 0.0
    for i, xi in enumerate(x):
        yp = min(max(yp, xi - r), xi + r)
        y[i] = yp
    return y
