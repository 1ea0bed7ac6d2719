"""ISO/TS 18571 rating through objective-rating-metrics: identity, a known shift, resampling."""

from __future__ import annotations

import json

import numpy as np
import pytest
from typer.testing import CliRunner

from neckreflex.cli import app

ORM = pytest.importorskip("objective_rating_metrics.rating")
runner = CliRunner()
FS = 10_000.0


def pulse(t, t0=0.08):
    return 30.0 * np.exp(-0.5 * ((t - t0) / 0.02) ** 2) - 8.0 * np.exp(-0.5 * ((t - t0 - 0.06) / 0.02) ** 2)


def write(path, t, y, name="head_dxp_mm"):
    np.savetxt(path, np.column_stack([t, y]), delimiter=",", header=f"time_s,{name}", comments="", fmt="%.17g")
    return path


def rate_json(tmp_path, a, b, *extra):
    j = tmp_path / "r.json"
    r = runner.invoke(app, ["rate", str(a), str(b), "--json", str(j), *extra])
    assert r.exit_code == 0, r.output
    return json.loads(j.read_text()), r.output


def test_a_curve_against_itself_rates_one(tmp_path):
    t = np.arange(2001) / FS
    a = write(tmp_path / "a.csv", t, pulse(t))
    s, out = rate_json(tmp_path, a, a)
    for k in ("corridor", "phase", "magnitude", "slope", "overall"):
        assert s[k] == 1.0, k
    assert "overall    1.000" in out


def test_a_shifted_copy_rates_lower_and_equals_the_library(tmp_path):
    t = np.arange(2001) / FS  # already 10 kHz: the resampling is the identity
    y = pulse(t)
    shift = 0.005  # 50 samples
    ys = pulse(t, t0=0.08 + shift)
    a, b = write(tmp_path / "a.csv", t, y), write(tmp_path / "b.csv", t, ys)
    s, _ = rate_json(tmp_path, a, b)
    assert s["overall"] < 0.95
    lib = ORM.ISO18571(np.column_stack([t, y]), np.column_stack([t, ys]))
    assert s["overall"] == pytest.approx(lib.overall_rating(ndigits=-1), rel=1e-9, abs=1e-12)
    assert s["corridor"] == pytest.approx(lib.corridor_rating(ndigits=-1), rel=1e-9, abs=1e-12)
    # ISO/TS 18571 phase score with k_p = 1 and the 20 % shift limit: (0.2 N - n) / (0.2 N)
    n_lim = 0.2 * t.size
    assert s["phase"] == pytest.approx((n_lim - 50) / n_lim, rel=1e-9)


def test_curves_sampled_at_1khz_are_resampled_to_10khz_over_the_common_interval(tmp_path):
    t1 = np.arange(0.0, 0.2501, 0.001)
    t2 = np.arange(0.01, 0.3001, 0.001)
    a, b = write(tmp_path / "a.csv", t1, pulse(t1)), write(tmp_path / "b.csv", t2, 1.1 * pulse(t2))
    s, _ = rate_json(tmp_path, a, b)
    assert s["start_s"] == pytest.approx(0.01) and s["end_s"] == pytest.approx(0.25)
    assert s["samples"] == 2401
    assert 0.3 < s["overall"] < 1.0 and s["phase"] == 1.0  # same shape, 10 % larger: no shift


@pytest.mark.parametrize("args, msg", [(["--column", "nope"], "no column 'nope'"),
                                       (["--end", "5.0"], "not covered by both curves")])
def test_bad_input_is_one_line_and_exit_2(tmp_path, args, msg):
    t = np.arange(201) / 1000.0
    a = write(tmp_path / "a.csv", t, pulse(t))
    r = runner.invoke(app, ["rate", str(a), str(a), *args])
    assert r.exit_code == 2 and msg in r.output


def test_cfc_option_filters_before_rating(tmp_path):
    t = np.arange(2001) / FS
    rng = np.random.default_rng(0)
    noisy = pulse(t) + rng.normal(0, 2.0, t.size)
    a, b = write(tmp_path / "a.csv", t, pulse(t)), write(tmp_path / "b.csv", t, noisy)
    raw, _ = rate_json(tmp_path, a, b)
    filt, _ = rate_json(tmp_path, a, b, "--cfc", "60")
    assert filt["overall"] > raw["overall"]


def test_rmse_and_rmse_over_rms_sd(tmp_path):
    t = np.arange(1001) / FS
    y = pulse(t)
    ref = tmp_path / "ref.csv"
    np.savetxt(ref, np.column_stack([t, y, np.full_like(t, 2.0)]), delimiter=",", header="time_s,y,sd", comments="")
    cand = write(tmp_path / "c.csv", t, y + 0.5, name="y")  # a constant offset: RMSE = 0.5 exactly
    s, out = rate_json(tmp_path, ref, cand, "--column", "y", "--sd-column", "sd")
    assert s["rmse"] == pytest.approx(0.5, rel=1e-9)
    assert s["rmse_over_rms_sd"] == pytest.approx(0.25, rel=1e-9)
    assert "RMSE / RMS(SD) 0.250" in out


def test_the_dtw_kernels_under_the_magnitude_rating_get_a_disk_cache():
    """dtwalign jit-compiles its DTW without cache=True (≈ 20–35 s per process); the rating gives
    those dispatchers numba's disk cache, so only the first process on a machine compiles them."""
    pytest.importorskip("objective_rating_metrics")
    from neckreflex import _numba
    if _numba.numba is None:
        pytest.skip(f"numba not used here: {_numba.reason}")
    from dtwalign import backtrack, cost, window

    from neckreflex.analysis.rating import _cache_dtw_kernels

    disps = (cost._calc_cumsum_matrix_jit, backtrack._backtrack_jit, window._gen_itakura_window)
    _cache_dtw_kernels()
    kinds = {type(d._cache).__name__ for d in disps}
    assert "NullCache" not in kinds, kinds
    _cache_dtw_kernels()  # a second call leaves the caches as they are
    assert {type(d._cache).__name__ for d in disps} == kinds
