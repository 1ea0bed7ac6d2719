"""A run's schedule: which step is what, computed once for the reference loop and the batch engine.

A run (``sim/loop.simulate``; ``sim/batch`` for many at once) walks one grid of time steps of
``dt``:

* the head-support phase, ``n_support`` steps over ``t ∈ [−n_support·dt, 0)``: the controller is
  reset at ``support_start_s = −n_support·dt``, the plant steps with the head held and the tone on;
* the loading onset, step ``k = 0`` (t = 0): the support vanishes, the controller is reset again;
* the run, steps ``k = 1 … n_steps`` (t_k = k·dt): the controller steps at every k, the plant
  steps between k and k + 1;
* the recording: a sample at every step k that is a multiple of ``stride`` (k = 0 always),
  ``n_samples`` in all, at ``sample_times`` (k·dt rounded to 1e-9 s: no binary round-off in the
  outputs);
* MLF arming (SPEC §3.2): at step ``arm_k``, the first step at or after the loading's declared
  ``dynamic_onset_s`` (``None``: never). ``arm_k == 0`` arms it with the onset reset
  (``armed_at_onset``); ``arm_step`` is the step 1 … n_steps whose controller step arms it, or
  ``None``; an onset after the run's end never arms it;
* the field table: the field acting at step k is row ``field_row(k)`` of the table the loading
  gives for the grid (row k; row 0 for a ``constant`` loading, which gives one row).

The schedule is a pure function of ``dt``, the durations, the recording interval and the
loading's declared ``dynamic_onset_s``, ``constant`` and ``rotating`` (``sim.loading.Loading``).
No MuJoCo, no plant: tests/test_timeline.py checks it against hand-computed schedules.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Timeline:
    """The step schedule of one run (see the module docstring). Build it with :func:`timeline`."""

    dt: float  #: time step, s
    n_steps: int  #: steps after onset: k = 0 … n_steps
    n_support: int  #: head-support steps before onset
    stride: int  #: a sample every ``stride`` steps
    arm_k: int | None  #: the step at which MLF is armed (0: at onset), or None (never)
    constant: bool  #: the field never changes (one table row, set once)
    rotating: bool  #: T1 turns: the field and T1's motion come from ``loading.frame_table``

    @property
    def support_s(self) -> float:
        """The support phase's length as simulated (n_support·dt), s."""
        return self.n_support * self.dt

    @property
    def support_start_s(self) -> float:
        """The time of the first controller reset, at the start of the support phase, s."""
        return -self.n_support * self.dt

    def time(self, k: int) -> float:
        """t_k = k·dt, s (the time the loop steps at)."""
        return k * self.dt

    # -- recording ---------------------------------------------------------------------------
    @property
    def n_samples(self) -> int:
        """Samples recorded: k = 0, stride, 2·stride, … ≤ n_steps."""
        return self.n_steps // self.stride + 1

    def is_sample(self, k: int) -> bool:
        """Whether step k is recorded."""
        return k % self.stride == 0

    def samples_through(self, k: int) -> int:
        """Samples with a step ≤ k (0 ≤ k ≤ n_steps)."""
        return k // self.stride + 1

    def sample_step(self, r: int) -> int:
        """The step of sample r."""
        return r * self.stride

    def sample_steps(self, after: int = -1, through: int | None = None) -> np.ndarray:
        """The steps k of the samples with ``after < k ≤ through`` (default: all of them)."""
        through = self.n_steps if through is None else through
        s = self.stride
        first = (after // s + 1) * s
        return np.arange(first, through + 1, s)

    def sample_times(self) -> np.ndarray:
        """The recorded times, s: k·dt rounded to 1e-9 s, for every sample step k."""
        return np.array([round(k * self.dt, 9) for k in range(0, self.n_steps + 1, self.stride)])

    # -- MLF arming --------------------------------------------------------------------------
    @property
    def armed_at_onset(self) -> bool:
        """MLF is armed by the onset reset (k = 0)."""
        return self.arm_k == 0

    @property
    def arm_step(self) -> int | None:
        """The step 1 … n_steps before whose controller step MLF is armed, or None."""
        return self.arm_k if self.arm_k is not None and 0 < self.arm_k <= self.n_steps else None

    @property
    def mlf_arming_time_s(self) -> float | None:
        """When MLF is armed within the run, s (``SimResult.meta``), or None."""
        return None if self.arm_k is None or self.arm_k > self.n_steps else round(self.arm_k * self.dt, 9)

    # -- the field table ---------------------------------------------------------------------
    @property
    def field_rows(self) -> int:
        """Rows of the run's field table: 1 for a constant field, else one per step."""
        return 1 if self.constant else self.n_steps + 1

    def field_row(self, k):
        """The row of the field table acting at step(s) k (an int or an array of steps)."""
        return k * 0 if self.constant else k


def arming_step(onset_s: float | None, dt: float) -> int | None:
    """The first step at or after ``onset_s`` (≥ 0; 1e-9 steps of slack for round-off), or None."""
    if onset_s is None:
        return None
    if not math.isfinite(onset_s):
        raise ValueError(f"loading dynamic_onset_s must be finite or None, got {onset_s}")
    return max(0, math.ceil(onset_s / dt - 1e-9))


def timeline(dt: float, duration_s: float, loading, *, support_s: float = 0.0,
             record_dt_s: float = 1e-3) -> Timeline:
    """The schedule of a run of ``duration_s`` after onset, a support phase of ``support_s``
    before it and a sample every ``record_dt_s`` (each rounded to whole steps of ``dt``; the
    stride is at least one step), for ``loading`` (a :class:`neckreflex.sim.loading.Loading`,
    checked here: a loading that lacks a member raises ``TypeError`` naming it)."""
    from neckreflex.sim.loading import check_loading

    dt = float(dt)
    if not (math.isfinite(duration_s) and duration_s > 0):
        raise ValueError(f"duration_s must be > 0, got {duration_s}")
    if not (math.isfinite(support_s) and support_s >= 0):
        raise ValueError(f"support_s must be >= 0, got {support_s}")
    check_loading(loading)
    rotating = bool(loading.rotating)
    return Timeline(
        dt=dt,
        n_steps=int(round(duration_s / dt)),
        n_support=int(round(support_s / dt)),
        stride=max(1, int(round(record_dt_s / dt))),
        arm_k=arming_step(loading.dynamic_onset_s, dt),
        constant=bool(loading.constant) and not rotating,
        rotating=rotating,
    )


__all__ = ["Timeline", "timeline", "arming_step"]
