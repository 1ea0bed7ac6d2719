"""SAE J211/1 channel frequency class (CFC) filtering for users who bring raw signals.

The J211/1 filter is a 4-pole phaseless Butterworth low-pass: a 2-pole Butterworth with corner
2.0775·CFC applied forward and then backward. Together the two passes are −3 dB at
1.667·CFC (e.g. 100 Hz for CFC 60) and flat within the J211 passband up to CFC. The design here
is ``scipy.signal.butter(2, 2.0775·CFC, fs=fs)`` (bilinear transform with pre-warping, so the
digital corner equals the analogue one) run forward and backward.

End padding is explicit: before filtering, each end is extended by ``pad_s`` seconds (default:
the longer of 10 ms and 10 corner periods) with the signal reflected about its end value
("odd" reflection: keeps the end value and slope, so a constant or a ramp passes unchanged);
the padding is removed afterwards. ``pad="even"`` mirrors without inversion, ``pad="constant"``
repeats the end values.
"""

from __future__ import annotations

import math

import numpy as np
from scipy import signal

from neckreflex.errors import InputError

CFC_CLASSES = (60, 180, 600, 1000)
CORNER_FACTOR = 2.0775  # single-pass 2-pole corner / CFC (J211/1 Appendix C)
MINUS3DB_FACTOR = 1.667  # -3 dB point of the forward-backward filter / CFC


def cfc_coefficients(cfc: float, fs: float) -> tuple[np.ndarray, np.ndarray]:
    """(b, a) of the 2-pole Butterworth pass for channel class ``cfc`` at sampling rate ``fs`` (Hz)."""
    if not (isinstance(cfc, (int, float)) and math.isfinite(cfc) and cfc > 0):
        raise InputError(f"CFC must be a positive number of Hz, got {cfc!r}")
    if not (isinstance(fs, (int, float)) and math.isfinite(fs) and fs > 0):
        raise InputError(f"sampling rate must be a positive number of Hz, got {fs!r}")
    if CORNER_FACTOR * cfc >= fs / 2:
        raise InputError(f"CFC {cfc:g} needs a sampling rate above {2 * CORNER_FACTOR * cfc:.0f} Hz "
                         f"(corner {CORNER_FACTOR * cfc:.0f} Hz), got {fs:g} Hz")
    b, a = signal.butter(2, CORNER_FACTOR * cfc, btype="low", fs=fs)
    return b, a


def _pad(x: np.ndarray, n: int, mode: str) -> np.ndarray:
    if n == 0:
        return x
    head, tail = x[1:n + 1][::-1], x[-n - 1:-1][::-1]
    if mode == "odd":
        head, tail = 2 * x[0] - head, 2 * x[-1] - tail
    elif mode == "constant":
        head, tail = np.repeat(x[:1], n, axis=0), np.repeat(x[-1:], n, axis=0)
    elif mode != "even":
        raise InputError(f"pad must be 'odd', 'even' or 'constant', got {mode!r}")
    return np.concatenate([head, x, tail], axis=0)


def cfc_filter(x, fs: float, cfc: float, *, pad: str = "odd", pad_s: float | None = None) -> np.ndarray:
    """Filter ``x`` (samples along axis 0, sampled at ``fs`` Hz) with SAE J211/1 class ``cfc``."""
    x = np.asarray(x, dtype=float)
    if x.ndim == 0 or x.shape[0] < 3:
        raise InputError("need at least 3 samples to filter")
    if not np.all(np.isfinite(x)):
        raise InputError("signal contains non-finite values")
    b, a = cfc_coefficients(cfc, fs)
    if pad_s is None:
        pad_s = max(0.010, 10.0 / (CORNER_FACTOR * cfc))
    n = int(min(round(pad_s * fs), x.shape[0] - 2))
    xp = _pad(x, n, pad)
    y = signal.lfilter(b, a, xp, axis=0)
    y = signal.lfilter(b, a, y[::-1], axis=0)[::-1]
    return y[n:n + x.shape[0]]


__all__ = ["cfc_filter", "cfc_coefficients", "CFC_CLASSES", "CORNER_FACTOR", "MINUS3DB_FACTOR"]
