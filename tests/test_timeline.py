"""The run's schedule (sim/timeline.py) against schedules worked out by hand, and the Loading
protocol's check (no MuJoCo)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from neckreflex.sim.loading import (
    Loading,
    LoadingBase,
    TorsoPulse,
    TransverseGravity,
    UprightGravity,
    check_loading,
)
from neckreflex.sim.timeline import Timeline, arming_step, timeline

DT = 5e-4


def _pulse(t0=0.0, t1=0.04, duration=0.2, omega=False):
    """Zero acceleration up to t1 (s), a ramp to -30 m/s² at t1 + 10 ms, zero at the end."""
    t = np.array([t0, t1, t1 + 0.01, duration])
    a = np.array([[0, 0, 0], [0, 0, 0], [-30.0, 0, 0], [0, 0, 0]])
    return TorsoPulse(t, a, gravity=(0.0, 0.0, 0.0), omega=np.zeros_like(a) if omega else None)


def test_head_drop_of_0p4_s_with_a_support_phase():
    # 0.4 s / 0.5 ms = 800 steps; 0.2 s of support = 400 steps; a sample every 1 ms = 2 steps
    tl = timeline(DT, 0.4, TransverseGravity(0.0), support_s=0.2, record_dt_s=1e-3)
    assert (tl.n_steps, tl.n_support, tl.stride) == (800, 400, 2)
    assert tl.support_s == pytest.approx(0.2) and tl.support_start_s == pytest.approx(-0.2)
    assert tl.n_samples == 401  # k = 0, 2, ..., 800
    np.testing.assert_array_equal(tl.sample_steps(), np.arange(0, 801, 2))
    times = tl.sample_times()
    assert times[0] == 0.0 and times[1] == 0.001 and times[-1] == 0.4 and times[250] == 0.25
    # the support is released at t = 0: MLF armed by the onset reset, never by a step
    assert tl.arm_k == 0 and tl.armed_at_onset and tl.arm_step is None and tl.mlf_arming_time_s == 0.0
    # one field, set once: one table row, read at every step
    assert tl.constant and not tl.rotating and tl.field_rows == 1
    assert tl.field_row(800) == 0
    np.testing.assert_array_equal(tl.field_row(np.array([0, 2, 4])), [0, 0, 0])
    assert tl.is_sample(0) and tl.is_sample(400) and not tl.is_sample(401)


def test_non_integer_duration_over_dt_rounds_to_whole_steps():
    # 33.37 ms / 0.5 ms = 66.74 -> 67 steps; 3.7 ms -> 7.4 -> 7 support steps (3.5 ms simulated);
    # 1.6 ms -> 3.2 -> a sample every 3 steps: k = 0, 3, ..., 66 (23 samples, the last at 33 ms)
    tl = timeline(DT, 0.03337, TransverseGravity(120.0), support_s=0.0037, record_dt_s=1.6e-3)
    assert (tl.n_steps, tl.n_support, tl.stride, tl.n_samples) == (67, 7, 3, 23)
    assert tl.support_s == pytest.approx(0.0035)
    assert tl.sample_steps()[-1] == 66 and tl.sample_times()[-1] == 0.033
    assert tl.time(67) == 67 * DT


def test_stride_above_one_and_samples_between_two_steps():
    tl = timeline(DT, 0.01, TransverseGravity(0.0), record_dt_s=1.5e-3)  # 20 steps, stride 3
    assert (tl.n_steps, tl.stride, tl.n_samples) == (20, 3, 7)
    np.testing.assert_array_equal(tl.sample_steps(), [0, 3, 6, 9, 12, 15, 18])
    np.testing.assert_array_equal(tl.sample_steps(after=4, through=14), [6, 9, 12])
    np.testing.assert_array_equal(tl.sample_steps(after=6, through=9), [9])  # after: excluded, through: included
    assert tl.sample_steps(after=18, through=20).size == 0
    assert [tl.samples_through(k) for k in (0, 2, 3, 17, 18, 20)] == [1, 1, 2, 6, 7, 7]
    assert [tl.sample_step(r) for r in (0, 1, 6)] == [0, 3, 18]
    np.testing.assert_array_equal(tl.sample_times(), [0.0, 0.0015, 0.003, 0.0045, 0.006, 0.0075, 0.009])


def test_recording_interval_below_dt_records_every_step():
    tl = timeline(DT, 0.002, TransverseGravity(0.0), record_dt_s=1e-4)
    assert tl.stride == 1 and tl.n_samples == 5


def test_pulse_arms_mlf_at_the_first_step_at_or_after_its_onset():
    # onset 40 ms = step 80 exactly (0.04 / 5e-4 is 80 up to round-off)
    tl = timeline(DT, 0.1, _pulse(t1=0.04), record_dt_s=1e-3)
    assert tl.arm_k == 80 and not tl.armed_at_onset and tl.arm_step == 80 and tl.mlf_arming_time_s == 0.04
    assert not tl.constant and tl.field_rows == 201 and tl.field_row(37) == 37
    # onset 40.13 ms: between steps 80 and 81, armed at 81 (40.5 ms)
    tl = timeline(DT, 0.1, _pulse(t1=0.04013))
    assert tl.arm_k == 81 and tl.mlf_arming_time_s == 0.0405
    # an onset after the run's end: never armed within the run
    tl = timeline(DT, 0.03, _pulse(t1=0.04))
    assert tl.arm_k == 80 and tl.arm_step is None and tl.mlf_arming_time_s is None
    # a record that starts before t = 0 and moves from its first sample: armed at onset
    tl = timeline(DT, 0.05, _pulse(t0=-0.02, t1=-0.01))
    assert tl.arm_k == 0 and tl.armed_at_onset and tl.mlf_arming_time_s == 0.0


def test_static_gravity_never_arms_mlf():
    tl = timeline(DT, 0.05, UprightGravity(), support_s=0.01)
    assert tl.arm_k is None and not tl.armed_at_onset and tl.arm_step is None and tl.mlf_arming_time_s is None


def test_arming_step_rule():
    assert arming_step(None, DT) is None
    assert arming_step(0.0, DT) == 0 and arming_step(-1.0, DT) == 0
    assert arming_step(0.001, DT) == 2  # exactly a step: that step
    assert arming_step(0.00101, DT) == 3  # just after: the next one
    with pytest.raises(ValueError, match="dynamic_onset_s must be finite or None"):
        arming_step(math.inf, DT)


def test_turning_t1_reads_its_frame_table():
    tl = timeline(DT, 0.1, _pulse(omega=True))
    assert tl.rotating and not tl.constant and tl.field_rows == 201


def test_bad_durations_and_onsets():
    with pytest.raises(ValueError, match="duration_s must be > 0"):
        timeline(DT, 0.0, TransverseGravity(0.0))
    with pytest.raises(ValueError, match="duration_s must be > 0"):
        timeline(DT, math.nan, TransverseGravity(0.0))
    with pytest.raises(ValueError, match="support_s must be >= 0"):
        timeline(DT, 0.1, TransverseGravity(0.0), support_s=-1e-3)

    class Never(LoadingBase):
        dynamic_onset_s = math.nan

        def field(self, t):
            return np.zeros(3)

    with pytest.raises(ValueError, match="dynamic_onset_s must be finite or None, got nan"):
        timeline(DT, 0.1, Never())


def test_timeline_is_a_frozen_value():
    tl = timeline(DT, 0.1, TransverseGravity(0.0))
    assert tl == Timeline(dt=DT, n_steps=200, n_support=0, stride=2, arm_k=0, constant=True, rotating=False)
    with pytest.raises(AttributeError):
        tl.n_steps = 3


# --- the Loading protocol ---------------------------------------------------------------------

def test_packaged_loadings_conform():
    for loading in (TransverseGravity(30.0), UprightGravity(), _pulse(), _pulse(omega=True)):
        check_loading(loading)
        assert isinstance(loading, Loading) and isinstance(loading, LoadingBase)
    assert not TransverseGravity(0.0).rotating and not UprightGravity().rotating


def test_loading_base_gives_the_defaults():
    class Ramp(LoadingBase):
        def field(self, t):
            return np.array([10.0 * t, 0.0, 9.81])

    r = Ramp()
    check_loading(r)
    tl = timeline(DT, 0.01, r)
    assert tl.arm_k == 0 and not tl.constant and not tl.rotating  # dynamic from t = 0, changing field
    assert r.tone_field is None
    np.testing.assert_array_equal(r.field_table(4, DT), [[10.0 * k * DT, 0.0, 9.81] for k in range(5)])
    with pytest.raises(ValueError, match="T1 does not turn"):
        r.frame_table(4, DT)


def test_a_loading_lacking_members_fails_with_one_message_naming_them():
    class FieldOnly:
        def field(self, t):
            return np.zeros(3)

    with pytest.raises(TypeError) as err:
        timeline(DT, 0.1, FieldOnly())
    msg = str(err.value)
    assert "'FieldOnly'" in msg and "LoadingBase" in msg
    lacks = msg.split("lacks ")[1].split(" (")[0]
    assert lacks == "field_table, frame_table, constant, rotating, dynamic_onset_s, tone_field"

    class NotCallable(LoadingBase):
        field = np.zeros(3)

    with pytest.raises(TypeError, match="lacks field "):
        check_loading(NotCallable())
