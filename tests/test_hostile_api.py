"""Hostile probing, round 2 (issue 22, cases 13-24): the compiled fast path under a hostile
numba setup, the MuJoCo adapter's API, hand-edited preset files, tuning tables that are no
files, and messages that claimed what was not true.

Command-line cases run ``python -m neckreflex`` in a subprocess (the package under test is
the one this process imports; tests that edit the package or break its cache build their own
copy of it, or point ``NUMBA_CACHE_DIR`` at a temporary folder, and never touch the shared
ones). API cases call the adapter on a model read from the file ``neckreflex export`` wrote.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
import sys
import warnings
from pathlib import Path

import numpy as np
import pytest

import neckreflex
from test_cli_safety import SHORT, error_line

PACKAGE = Path(neckreflex.__file__).resolve().parent
#: Address-space cap of the subprocesses that might read a device forever (bytes): a run that
#: reads /dev/zero fails with MemoryError instead of taking the machine's memory.
AS_CAP = 4 << 30


def _limit_memory():  # pragma: no cover - runs in the child
    import resource

    resource.setrlimit(resource.RLIMIT_AS, (AS_CAP, AS_CAP))


def run(args, cwd: Path, *, env=None, drop=(), timeout=180, cap_memory=False, python=None):
    """``python -m neckreflex ARGS`` (or ``python -c PYTHON``) in ``cwd``; ``env`` adds to the
    environment, ``drop`` removes variables from it."""
    e = {k: v for k, v in os.environ.items() if k not in drop}
    e.update({"COLUMNS": "200", **(env or {})})
    cmd = [sys.executable, "-c", python] if python is not None else [sys.executable, "-m", "neckreflex",
                                                                       *map(str, args)]
    return subprocess.run(cmd, cwd=cwd, env=e, capture_output=True, text=True, timeout=timeout,
                          preexec_fn=_limit_memory if cap_memory else None)


def package_copy(root: Path) -> Path:
    """A private copy of the package under test (without caches): ``root/pkg/neckreflex``.
    Returns the folder to put on PYTHONPATH."""
    dst = root / "pkg"
    shutil.copytree(PACKAGE, dst / "neckreflex", ignore=shutil.ignore_patterns("__pycache__", "*.pyc"))
    return dst


def notes(r) -> list[str]:
    return [ln for ln in r.stderr.splitlines() if ln.startswith("note:")]


# ---------------------------------------------------------------------------------- numba (13-15)
def test_13_numba_disable_jit_runs_the_reference_loop_with_its_results(tmp_path):
    """NUMBA_DISABLE_JIT=1: numba would run the kernels as Python, where their pointer
    intrinsics cannot run; the run takes the reference loop instead, said in one note line, and
    writes bit for bit the files of the reference loop run where numba compiles."""
    off = run(["simulate", "--out", "off", *SHORT], tmp_path, env={"NUMBA_DISABLE_JIT": "1"})
    assert off.returncode == 0, off.stderr
    assert "Traceback" not in off.stderr and "error:" not in off.stderr, off.stderr
    n = notes(off)
    assert len(n) == 1 and "NUMBA_DISABLE_JIT" in n[0] and "reference loop" in n[0], off.stderr
    # the reference loop in a process where the compiled kernels can be used (the engine told to
    # take the reference loop, as run_scenario(engine="reference") does)
    script = ("import sys, runpy\n"
              "from neckreflex.model import kernels\n"
              "assert kernels.available(), kernels.unavailable_reason\n"
              "import neckreflex.sim.batch as b\n"
              "b.default_kernels = lambda: 'reference'\n"
              f"sys.argv = ['neckreflex', 'simulate', '--out', 'ref', *{list(map(str, SHORT))!r}]\n"
              "runpy.run_module('neckreflex', run_name='__main__', alter_sys=True)\n")
    ref = run([], tmp_path, python=script, drop=("NUMBA_DISABLE_JIT",))
    assert ref.returncode == 0, ref.stderr
    for name in ("kinematics.csv", "activations.csv"):
        assert (tmp_path / "off" / name).read_bytes() == (tmp_path / "ref" / name).read_bytes(), name


@pytest.mark.slow
def test_14_no_writable_numba_cache_compiles_without_one_with_a_note(tmp_path):
    """A read-only installation and HOME, NUMBA_CACHE_DIR unset: numba finds no cache folder
    (here: every ``__pycache__`` of a private copy of the package is a file, and HOME is a file,
    so even root cannot write there). The kernels compile without a cache, with one note."""
    pkg = package_copy(tmp_path)
    for d in [p for p in pkg.rglob("*") if p.is_dir()] + [pkg]:
        (d / "__pycache__").write_text("not a folder\n")
    home = tmp_path / "home"
    home.write_text("not a folder\n")
    work = tmp_path / "work"
    work.mkdir()
    before = sorted(str(p.relative_to(pkg)) for p in pkg.rglob("*"))
    r = run(["simulate", "--out", "o", *SHORT], work, timeout=300,
            env={"PYTHONPATH": str(pkg), "HOME": str(home), "PYTHONDONTWRITEBYTECODE": "1"},
            drop=("NUMBA_CACHE_DIR", "XDG_CACHE_HOME", "NUMBA_DISABLE_JIT"))
    assert r.returncode == 0, r.stderr
    assert "Traceback" not in r.stderr and "error:" not in r.stderr, r.stderr
    n = notes(r)
    assert len(n) == 1 and "NUMBA_CACHE_DIR" in n[0] and "without" in n[0], r.stderr
    assert (work / "o" / "kinematics.csv").is_file()
    assert sorted(str(p.relative_to(pkg)) for p in pkg.rglob("*")) == before  # nothing written there
    assert sorted(p.name for p in work.iterdir()) == ["o"]


@pytest.mark.slow
def test_15_a_corrupted_numba_cache_is_recompiled_not_an_unpickling_error(tmp_path):
    """Every ``.nbc`` of the cache (a private one: NUMBA_CACHE_DIR in tmp) overwritten with
    random bytes: the next run recompiles (one note), gives the same numbers, and the entries
    it rewrote load again in the run after it (no note)."""
    cache = tmp_path / "numba-cache"
    env = {"NUMBA_CACHE_DIR": str(cache)}
    drop = ("NUMBA_DISABLE_JIT",)
    first = run(["simulate", "--out", "a", *SHORT], tmp_path, env=env, drop=drop, timeout=300)
    assert first.returncode == 0, first.stderr
    data = sorted(cache.rglob("*.nbc"))
    assert data, "the run wrote no numba cache entries"
    rng = np.random.default_rng(15)
    for p in data:
        p.write_bytes(rng.integers(0, 256, 200, dtype=np.uint8).tobytes())
    second = run(["simulate", "--out", "b", *SHORT], tmp_path, env=env, drop=drop, timeout=300)
    assert second.returncode == 0, second.stderr
    assert "Traceback" not in second.stderr and "error:" not in second.stderr, second.stderr
    n = notes(second)
    assert len(n) == 1 and "could not be read" in n[0], second.stderr
    assert (tmp_path / "a" / "kinematics.csv").read_bytes() == (tmp_path / "b" / "kinematics.csv").read_bytes()
    third = run(["simulate", "--out", "c", *SHORT], tmp_path, env=env, drop=drop, timeout=300)
    assert third.returncode == 0 and notes(third) == [], third.stderr


# ---------------------------------------------------------------------------------- the adapter (16-20)
@pytest.fixture(scope="module")
def neck_xml(tmp_path_factory) -> Path:
    """The MJCF file as a user gets it: ``neckreflex export`` in its own process."""
    d = tmp_path_factory.mktemp("export")
    r = run(["export", "neck.xml"], d)
    assert r.returncode == 0, r.stderr
    return d / "neck.xml"


@pytest.fixture()
def neck(neck_xml):
    import mujoco

    from neckreflex.mjcf.adapter import NeckAdapter

    m = mujoco.MjModel.from_xml_path(str(neck_xml))
    d = mujoco.MjData(m)
    return NeckAdapter(m, d)


def test_16_the_adapter_routes_mujoco_warnings_no_log_file(neck_xml, tmp_path):
    """A process that uses only the adapter (no Plant): MuJoCo's warning of an unstable step is
    a Python RuntimeWarning, and no MUJOCO_LOG.TXT appears in the working directory."""
    code = f"""
import warnings, mujoco
from neckreflex.mjcf.adapter import NeckAdapter
m = mujoco.MjModel.from_xml_path({str(neck_xml)!r})
d = mujoco.MjData(m)
neck = NeckAdapter(m, d)
with warnings.catch_warnings(record=True) as w:
    warnings.simplefilter("always")
    d.qvel[:] = 1e30  # MuJoCo warns: Nan, Inf or huge value in QVEL
    mujoco.mj_step(m, d)
print("routed", sum(issubclass(x.category, RuntimeWarning) and "MuJoCo" in str(x.message) for x in w))
"""
    r = run(None, tmp_path, python=code)
    assert r.returncode == 0, r.stderr
    assert "routed" in r.stdout and int(r.stdout.split("routed")[1].split()[0]) >= 1, r.stdout
    assert not (tmp_path / "MUJOCO_LOG.TXT").exists()
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("value", [float("nan"), float("inf"), float("-inf"), -1.0, 2.0, 1.0 + 1e-9, -1e-12])
def test_17_apply_refuses_non_finite_or_out_of_range_excitations(neck, value):
    u = np.full(neck.parts.n_parts, 0.05)
    u[7] = value
    before = neck.data.ctrl.copy()
    with pytest.raises(ValueError, match=r"excitation: 1 of 188 values are NaN, inf or outside \[0, 1\]") as e:
        neck.apply(u)
    assert neck.parts.names[7] in str(e.value)
    assert np.array_equal(neck.data.ctrl, before)  # nothing written
    for ok in (0.0, 1.0):  # the bounds themselves are excitations
        neck.apply(np.full(neck.parts.n_parts, ok), check_rom=False)
        assert np.all(neck.data.ctrl[neck.actuator_ids] == ok)


def test_18_nan_in_qpos_is_refused_by_the_constructor_naming_it(neck_xml):
    import mujoco

    from neckreflex.mjcf.adapter import NeckAdapter

    m = mujoco.MjModel.from_xml_path(str(neck_xml))
    d = mujoco.MjData(m)
    probe = NeckAdapter(m, d)
    d.qpos[probe.qpos_adr[4]] = np.nan
    with pytest.raises(ValueError, match="NaN") as e:
        NeckAdapter(m, d)
    assert probe.joint_names[4] in str(e.value) and "qpos" in str(e.value)
    # start() with the current posture meets the same check (the data went NaN after construction)
    d2 = mujoco.MjData(m)
    neck = NeckAdapter(m, d2)
    d2.qpos[neck.qpos_adr[0]] = np.inf
    with pytest.raises(ValueError, match="NaN or inf") as e:
        neck.start(posture=False)
    assert neck.joint_names[0] in str(e.value)


def test_19_start_with_an_unknown_preset_raises_first_without_the_export_warning(neck):
    with warnings.catch_warnings(record=True) as w:
        warnings.simplefilter("always")
        with pytest.raises(ValueError, match="unknown preset 'bogus'; allowed: reference, calibrated"):
            neck.start("bogus")
    assert [str(x.message) for x in w] == []


def test_20_an_unknown_body_name_lists_the_valid_ones(neck):
    from neckreflex.model.builder import BODY_NAMES

    with pytest.raises((ValueError, KeyError)) as e:
        neck.body_angles_deg("C9")
    msg = str(e.value)
    assert "C9" in msg and all(b in msg for b in BODY_NAMES), msg
    assert neck.body_angles_deg("C7").shape == (3,)


# ---------------------------------------------------------------------------------- preset files (21)
def _edited_preset(tmp_path: Path, edit) -> tuple[Path, Path]:
    """A private package copy whose calibrated.toml ``edit(path)`` changed: (PYTHONPATH, file)."""
    pkg = package_copy(tmp_path)
    path = pkg / "neckreflex" / "presets" / "calibrated.toml"
    edit(path)
    return pkg, path


def _set_line(path: Path, key: str, value: str) -> None:
    text = path.read_text()
    new, n = re.subn(rf"(?m)^{key} = .*$", f"{key} = {value}", text)
    assert n == 1
    path.write_text(new)


def _simulate_calibrated(tmp_path: Path, pkg: Path, **kw):
    work = tmp_path / "work"
    work.mkdir(exist_ok=True)
    r = run(["simulate", "--preset", "calibrated", "--out", "o", *SHORT], work, env={"PYTHONPATH": str(pkg)}, **kw)
    return r, work


def test_21a_a_bad_controller_gain_in_the_preset_is_not_a_plant_error(tmp_path):
    pkg, path = _edited_preset(tmp_path, lambda p: _set_line(p, "k_theta", "-1.0"))
    r, work = _simulate_calibrated(tmp_path, pkg)
    assert r.returncode == 2, r.stderr
    line = error_line(r)
    assert "plant:" not in line and "k_theta" in line and "calibrated" in line and str(path) in line, line
    assert list(work.iterdir()) == []


def test_21b_a_binary_preset_file_is_named_in_one_line(tmp_path):
    pkg, path = _edited_preset(tmp_path, lambda p: p.write_bytes(bytes(range(256)) * 4))
    r, work = _simulate_calibrated(tmp_path, pkg)
    assert r.returncode == 2, r.stderr
    line = error_line(r)
    assert str(path) in line and "UTF-8" in line and "codec" not in line, line
    assert list(work.iterdir()) == []


def test_21c_a_folder_in_place_of_the_preset_is_not_missing(tmp_path):
    def to_folder(p: Path) -> None:
        p.unlink()
        p.mkdir()

    pkg, path = _edited_preset(tmp_path, to_folder)
    r, work = _simulate_calibrated(tmp_path, pkg)
    assert r.returncode == 2, r.stderr
    line = error_line(r)
    assert "missing" not in line and "folder" in line and str(path) in line, line
    assert list(work.iterdir()) == []


# ---------------------------------------------------------------------------------- tuning tables (22)
@pytest.fixture()
def not_files(tmp_path):
    """{kind word: path}: a FIFO, /dev/zero and a folder."""
    fifo = tmp_path / "table.fifo"
    os.mkfifo(fifo)
    folder = tmp_path / "table_dir"
    folder.mkdir()
    return {"FIFO": fifo, "character device": Path("/dev/zero"), "folder": folder}


@pytest.mark.skipif(not hasattr(os, "mkfifo") or not Path("/dev/zero").exists(), reason="needs POSIX")
@pytest.mark.parametrize("kind", ["FIFO", "character device", "folder"])
def test_22_a_config_tuning_csv_that_is_no_file_is_said_as_such(tmp_path, not_files, kind):
    target = not_files[kind]
    cfg = tmp_path / "c.toml"
    cfg.write_text(f'[controller]\ntuning_csv = "{target}"\n')
    r = run(["simulate", "--config", cfg, "--out", "o", *SHORT], tmp_path, timeout=60, cap_memory=True)
    assert r.returncode == 2, r.stderr
    line = error_line(r)
    assert kind in line and "not found" not in line and str(target) in line, line
    assert not (tmp_path / "o").exists()


@pytest.mark.skipif(not hasattr(os, "mkfifo") or not Path("/dev/zero").exists(), reason="needs POSIX")
@pytest.mark.parametrize("kind", ["FIFO", "character device", "folder"])
def test_22_a_preset_tuning_csv_that_is_no_file_is_never_opened(tmp_path, not_files, kind):
    """In the preset (a private package copy): the table is loaded by the controller itself
    (TuningTable.load), which never opens it (a FIFO would block, /dev/zero fill the memory)."""
    target = not_files[kind]
    pkg, _ = _edited_preset(tmp_path / "p", lambda p: _set_line(p, "tuning_normaliser", f'0.886\ntuning_csv = "{target}"'))
    r, work = _simulate_calibrated(tmp_path / "p", pkg, timeout=60, cap_memory=True)
    assert r.returncode == 2, r.stderr
    line = error_line(r)
    assert kind in line and "not found" not in line and str(target) in line, line
    assert list(work.iterdir()) == []


def test_22_api_tuning_table_load_names_what_the_path_is(tmp_path):
    from neckreflex.control.tuning import TuningTable

    (tmp_path / "d").mkdir()
    with pytest.raises(ValueError, match="is a folder|a folder, not a regular file"):
        TuningTable.load(tmp_path / "d")
    with pytest.raises(ValueError, match="not found"):
        TuningTable.load(tmp_path / "none.csv")


# ---------------------------------------------------------------------------------- messages (23-24)
def test_23_a_short_upright_run_gets_no_verdict_over_a_window_it_does_not_have(tmp_path):
    r = run(["simulate", "--posture", "upright", "--duration", "0.1", "--no-plots", "--out", "up"], tmp_path)
    assert r.returncode == 0, r.stderr
    assert "over the last 0.5 s" not in r.stdout + r.stderr, r.stdout
    line = [ln for ln in r.stdout.splitlines() if ln.startswith("upright:")]
    assert len(line) == 1 and "no settle verdict" in line[0] and "0.5 s" in line[0] and "0.1 s" in line[0], r.stdout
    assert "did not settle" not in r.stderr and "settled" not in line[0]
    s = json.loads((tmp_path / "up" / "summary.json").read_text())["upright"]
    assert s["stable"] is None and s["stability"]["stable"] is None and s["stability"]["run_s"] == pytest.approx(0.1)


def test_23_api_the_verdict_names_the_window_it_used():
    """No simulation: the verdict on synthetic still heads of 0.3 s (no verdict) and 0.8 s (one,
    over the last 0.5 s)."""
    from types import SimpleNamespace

    from neckreflex.cli import _upright_verdict

    for T, expected in ((0.3, None), (0.499, None), (0.5, True), (0.8, True)):
        t = np.arange(0.0, T + 5e-4, 0.001)
        z = np.zeros_like(t)
        kin = {"time_s": t, "head_dx_mm": z, "head_dy_mm": z, "head_dz_mm": z,
               "head_rotation_deg": z, "head_rx_deg": z, "head_ry_deg": z, "head_rz_deg": z}
        res = SimpleNamespace(kinematics=kin, warnings=[])
        v = _upright_verdict(res, Path("x"))
        assert v["stable"] is expected, T
        assert res.warnings == []
        if expected is not None:
            assert v["stability"]["window_s"] == pytest.approx(0.5)


def _suggestions(line: str, field: str) -> list[float]:
    m = re.search(rf"e\.g\. {field}(?: = )?([0-9.e+-]+(?: or [0-9.e+-]+)*)", line)
    assert m, line
    return [float(x) for x in m.group(1).split(" or ")]


@pytest.mark.parametrize("dt", ["0.0007", "0.0003", "0.002"])
def test_24_a_dt_that_does_not_divide_the_recording_interval_states_the_rule_first(tmp_path, dt):
    """The rule (dt divides the 1 ms recording interval and the controller delays) is the
    message, not a duration; each time step it suggests passes every check of a run."""
    from neckreflex.experiments.runner import validate
    from neckreflex.experiments.scenario import Scenario

    r = run(["simulate", "--dt", dt, "--out", "o", "--no-plots"], tmp_path, timeout=60)
    assert r.returncode == 2, r.stderr
    line = error_line(r)
    assert "'dt_s'" in line and "record_dt_s = 0.001" in line and "delay_K_s" in line and "delay_ML_s" in line, line
    assert "duration" not in line, line
    assert not (tmp_path / "o").exists()
    sug = _suggestions(line, "dt_s")
    assert sug
    for x in sug:
        validate(Scenario(dt_s=x))  # the default duration and recording interval, the preset's delays
        validate(Scenario(dt_s=x, posture="upright"))


def test_24_duration_suggestions_pass_the_checks_they_are_suggested_for():
    from neckreflex.experiments.runner import validate
    from neckreflex.experiments.scenario import Scenario

    for dt, duration in ((5e-4, 0.4003), (1e-4, 0.12345), (2.5e-4, 0.3)):
        try:
            Scenario(dt_s=dt, duration_s=duration)
        except ValueError as exc:
            sug = _suggestions(str(exc), "")
            for x in sug:
                validate(Scenario(dt_s=dt, duration_s=x))
        else:
            assert abs(duration / dt - round(duration / dt)) < 1e-9
