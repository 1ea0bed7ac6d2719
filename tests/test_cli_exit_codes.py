"""Exit codes are typed: 2 only for the project's own input errors (neckreflex.errors), 1 with
"internal error" for anything else, the traceback only under --debug or NECKREFLEX_DEBUG=1."""

from __future__ import annotations

import pytest
from typer.testing import CliRunner

from neckreflex.cli import app
from neckreflex.cli.errors import EXIT_BAD_INPUT, EXIT_FAILED, describe_exception
from neckreflex.errors import ConfigError, DataFileError, InputError, OutputFolderError

runner = CliRunner()


def _boom(exc):
    def run_scenario(*args, **kwargs):
        raise exc
    return run_scenario


def _simulate(tmp_path, *extra):
    return runner.invoke(app, [*extra, "simulate", "--duration", "0.01", "--no-plots", "--out", str(tmp_path / "o")])


@pytest.mark.parametrize("exc", [ValueError("boom inside a run"), RuntimeError("boom inside a run")])
def test_an_internal_error_is_exit_1_without_traceback(tmp_path, monkeypatch, exc):
    monkeypatch.delenv("NECKREFLEX_DEBUG", raising=False)
    monkeypatch.setattr("neckreflex.experiments.runner.run_scenario", _boom(exc))
    r = _simulate(tmp_path)
    assert r.exit_code == EXIT_FAILED, r.output
    lines = [ln for ln in r.output.splitlines() if ln.startswith("error:")]
    assert len(lines) == 1 and "internal error" in lines[0] and type(exc).__name__ in lines[0]
    assert "boom inside a run" in lines[0] and "--debug" in lines[0]
    assert "Traceback" not in r.output and not (tmp_path / "o").exists()


def test_debug_shows_the_traceback_of_an_internal_error(tmp_path, monkeypatch):
    monkeypatch.delenv("NECKREFLEX_DEBUG", raising=False)
    monkeypatch.setattr("neckreflex.experiments.runner.run_scenario", _boom(ValueError("boom inside a run")))
    r = _simulate(tmp_path, "--debug")
    assert r.exit_code == EXIT_FAILED
    assert "Traceback" in r.output and "internal error" in r.output
    # the next command without --debug is quiet again
    r = _simulate(tmp_path)
    assert r.exit_code == EXIT_FAILED and "Traceback" not in r.output


def test_the_environment_variable_shows_the_traceback_too(tmp_path, monkeypatch):
    monkeypatch.setenv("NECKREFLEX_DEBUG", "1")
    monkeypatch.setattr("neckreflex.experiments.runner.run_scenario", _boom(RuntimeError("boom inside a run")))
    r = _simulate(tmp_path)
    assert r.exit_code == EXIT_FAILED and "Traceback" in r.output


def test_an_input_error_is_exit_2_without_traceback(tmp_path, monkeypatch):
    monkeypatch.setenv("NECKREFLEX_DEBUG", "1")  # bad input is not a bug: no traceback even here
    r = runner.invoke(app, ["simulate", "--mode", "XYZ", "--out", str(tmp_path / "o")])
    assert r.exit_code == EXIT_BAD_INPUT
    assert "mode" in r.output and "Traceback" not in r.output and "internal error" not in r.output


@pytest.mark.parametrize("exc, code", [
    (InputError("x"), EXIT_BAD_INPUT), (ConfigError("x"), EXIT_BAD_INPUT), (DataFileError("x"), EXIT_BAD_INPUT),
    (OutputFolderError("x"), EXIT_BAD_INPUT), (FileNotFoundError(2, "No such file or directory", "f.csv"), EXIT_BAD_INPUT),
    (ValueError("x"), EXIT_FAILED), (TypeError("x"), EXIT_FAILED), (KeyError("x"), EXIT_FAILED),
    (ZeroDivisionError("x"), EXIT_FAILED),
])
def test_exit_code_by_type(exc, code):
    got, msg = describe_exception(exc)
    assert got == code
    assert ("internal error" in msg) == (code == EXIT_FAILED)


def test_input_errors_carry_file_and_field():
    e = ConfigError("config file c.toml: [controller] k_theta: -1 is negative", file="c.toml", field="controller.k_theta")
    assert isinstance(e, ValueError) and e.file == "c.toml" and e.field == "controller.k_theta"
