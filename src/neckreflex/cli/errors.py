"""Exit codes and one-line error handling shared by every ``neckreflex`` command.

Every command is wrapped in :func:`guarded`: whatever goes wrong ends as ONE line on stderr
(``error: …``) and a documented exit code, never a traceback. Exit 2 ("bad input") is given for
the project's own input errors (:class:`neckreflex.errors.InputError` and its subclasses), a file
that cannot be read or written, and the command line's usage errors; any other exception is an
internal error: exit 1, ``error: internal error: …`` (``neckreflex --debug …`` or
``NECKREFLEX_DEBUG=1`` prints its traceback too). SIGTERM and SIGHUP are handled like SIGINT: the
running command unwinds (worker processes stopped, temporary folders removed) and exits 130.

Exit codes:

====  =====================================================================================
0     success
1     a run failed for a reason that is not the input (a worker process died, an internal
      error: please report it)
2     bad input or an unusable environment (option, config file, pulse CSV, tuning table,
      output folder refused, missing OpenGL back end); nothing was simulated or written
3     the simulation diverged (non-finite state or an impossible head displacement)
130   interrupted (SIGINT, SIGTERM or SIGHUP); nothing partial was left behind
====  =====================================================================================
"""

from __future__ import annotations

import ctypes.util
import functools
import logging
import os
import signal
import sys
import traceback
from pathlib import Path
from typing import NoReturn

import typer

EXIT_OK = 0
EXIT_FAILED = 1
EXIT_BAD_INPUT = 2
EXIT_DIVERGED = 3
EXIT_INTERRUPTED = 130

#: one paragraph for every command's ``--help`` (and the README's "Exit codes" section)
EXIT_CODES_HELP = (
    "Exit codes: 0 ok; 1 a run failed (worker process died, internal error: --debug shows its "
    "traceback); 2 bad input or output folder refused (nothing simulated or written); 3 simulation diverged; "
    "130 interrupted (SIGINT/SIGTERM/SIGHUP; no partial output left)."
)


class Interrupted(KeyboardInterrupt):
    """Raised in the main thread by the SIGTERM/SIGHUP/SIGINT handler of :func:`guarded`."""

    def __init__(self, signame: str):
        super().__init__(signame)
        self.signame = signame


_received: list[str] = []


def received_signal() -> str | None:
    """Name of the first termination signal this process received (or None)."""
    return _received[0] if _received else None


def _on_signal(signum, frame):  # pragma: no cover - exercised through subprocess tests
    name = signal.Signals(signum).name
    _received.append(name)
    if len(_received) == 1:  # later signals do not interrupt the clean-up of the first
        raise Interrupted(name)


def install_signal_handlers() -> dict:
    """SIGINT, SIGTERM and SIGHUP raise :class:`Interrupted` in the main thread.

    Returns the previous handlers (for :func:`restore_signal_handlers`)."""
    import threading

    if threading.current_thread() is not threading.main_thread():
        return {}
    _received.clear()
    old = {}
    for name in ("SIGINT", "SIGTERM", "SIGHUP"):
        sig = getattr(signal, name, None)
        if sig is not None:
            old[sig] = signal.signal(sig, _on_signal)
    return old


def restore_signal_handlers(old: dict) -> None:
    for sig, h in old.items():
        signal.signal(sig, h if h is not None else signal.SIG_DFL)


def echo_error(msg: str) -> None:
    typer.echo(f"error: {_one_line(msg)}", err=True)


def warn(msg: str) -> None:
    """One ``warning: …`` line on stderr."""
    typer.echo(f"warning: {_one_line(msg)}", err=True)


def note(msg: str) -> None:
    """One ``note: …`` line on stderr."""
    typer.echo(f"note: {_one_line(msg)}", err=True)


def fail(msg: str, code: int = EXIT_BAD_INPUT) -> NoReturn:
    """Print ``error: msg`` (one line) and exit with ``code`` (default 2, bad input)."""
    echo_error(msg)
    raise typer.Exit(code=code)


def _one_line(msg: str) -> str:
    return " ".join(str(msg).split())


def describe_exception(exc: BaseException) -> tuple[int, str]:
    """(exit code, one-line message) for an exception raised by a command.

    Exit 2 only for bad input: :class:`neckreflex.errors.InputError`, a file that is not text
    (``UnicodeDecodeError``) or that cannot be read or written (an ``OSError``). Any
    other exception, a plain ``ValueError`` included, is an internal error (exit 1)."""
    from neckreflex.errors import InputError
    from neckreflex.sim.loop import SimulationDiverged

    if isinstance(exc, SimulationDiverged):
        return EXIT_DIVERGED, str(exc)
    if isinstance(exc, InputError):
        return EXIT_BAD_INPUT, str(exc)
    if isinstance(exc, UnicodeDecodeError):  # a ValueError, but its text names no file
        return EXIT_BAD_INPUT, f"a file is not UTF-8 text (binary file?): {exc}"
    if isinstance(exc, OSError):  # a file or folder that cannot be read or written: the environment
        if exc.strerror:
            return EXIT_BAD_INPUT, f"{exc.strerror}: {exc.filename}" if exc.filename else exc.strerror
        return EXIT_BAD_INPUT, str(exc)
    cls = type(exc).__name__
    if cls == "BrokenProcessPool" or getattr(exc, "worker_died", False):
        return EXIT_FAILED, str(exc) or "a worker process died unexpectedly"
    return EXIT_FAILED, (f"internal error: {cls}: {exc} (please report it; `neckreflex --debug ...` "
                         f"or NECKREFLEX_DEBUG=1 shows the traceback)")


_debug: list[bool] = [False]


def set_debug(on: bool) -> None:
    """``--debug``: print the traceback of an internal error (as ``NECKREFLEX_DEBUG=1`` does)."""
    _debug[0] = bool(on)


def debug_enabled() -> bool:
    return _debug[0] or os.environ.get("NECKREFLEX_DEBUG", "").strip() not in ("", "0")


_mj_warned: list[str] = []


def _mujoco_warning(msg: str) -> None:  # pragma: no cover - exercised through subprocess tests
    if len(_mj_warned) < 3:
        _mj_warned.append(msg)
        warn(f"MuJoCo: {msg}")


def route_mujoco_warnings() -> None:
    """MuJoCo's warnings as ``warning:`` lines on stderr (at most 3), not a MUJOCO_LOG.TXT
    file in the working directory. Call it after validation, before simulating (it imports
    mujoco); worker processes forked later inherit the handler."""
    try:
        import mujoco

        mujoco.set_mju_user_warning(_mujoco_warning)
    except (ImportError, AttributeError):  # pragma: no cover
        pass


def _warning_origin(filename: str) -> str:
    """The package a warning comes from (its file's top-level package), not its path."""
    parts = Path(filename).parts
    for marker in ("site-packages", "dist-packages"):
        if marker in parts:
            i = parts.index(marker)
            if i + 1 < len(parts):
                return Path(parts[i + 1]).stem
    if "neckreflex" in parts:
        return "neckreflex"
    return Path(filename).stem or "python"


def _show_warning(message, category, filename, lineno, file=None, line=None):  # pragma: no cover - subprocess tests
    warn(f"{_warning_origin(str(filename))}: {getattr(category, '__name__', 'Warning')}: {message}")


class OneLineLogFormatter(logging.Formatter):
    """A log record as one ``warning: Dask <logger> (<LEVEL>): <message>`` line: an exception
    is named on the same line, its traceback is not printed."""

    def format(self, record: logging.LogRecord) -> str:
        msg = record.getMessage()
        exc = record.exc_info[1] if record.exc_info else None
        if exc is not None:
            msg += f" ({type(exc).__name__}{': ' + str(exc) if str(exc) else ''})"
        return "warning: " + _one_line(f"Dask {record.name} ({record.levelname}): {msg}")


#: Dask's logging, in this process and in the embedded cluster's workers (which inherit the
#: environment): distributed's own levels, every line through :class:`OneLineLogFormatter`
DASK_LOGGING = {
    "version": 1, "disable_existing_loggers": False,
    "formatters": {"one_line": {"()": "neckreflex.cli.errors.OneLineLogFormatter"}},
    "handlers": {"stderr": {"class": "logging.StreamHandler", "formatter": "one_line", "stream": "ext://sys.stderr"}},
    "loggers": {"distributed": {"level": "INFO", "handlers": ["stderr"], "propagate": False},
                "distributed.client": {"level": "WARNING"}, "bokeh": {"level": "ERROR"},
                "tornado": {"level": "CRITICAL"}, "tornado.application": {"level": "ERROR"}},
}


def route_dask_logs() -> None:
    """Dask's log lines as one ``warning: Dask …`` line each (tracebacks folded into the line).
    Call before anything imports distributed (a user's own ``DASK_LOGGING`` is kept)."""
    os.environ.setdefault("DASK_LOGGING", repr(DASK_LOGGING))
    if "distributed" in sys.modules:  # already configured: give its handlers the same form
        for h in logging.getLogger("distributed").handlers:
            h.setFormatter(OneLineLogFormatter())


def guarded(func):
    """Decorator for a Typer command: signals as interrupts, exceptions as one line + exit code,
    Python warnings of any library as one ``warning:`` line each (no file path, no source line)."""

    @functools.wraps(func)
    def wrapper(*args, **kwargs):
        import warnings

        previous = install_signal_handlers()
        shown = warnings.showwarning
        warnings.showwarning = _show_warning
        route_dask_logs()
        try:
            return func(*args, **kwargs)
        except typer.Exit:
            raise
        except KeyboardInterrupt as exc:
            name = getattr(exc, "signame", None) or received_signal() or "SIGINT"
            echo_error(f"interrupted by {name}; nothing partial was left behind")
            raise typer.Exit(code=EXIT_INTERRUPTED) from None
        except Exception as exc:  # noqa: BLE001 - every error becomes one line
            if received_signal():  # e.g. a worker killed by the same SIGTERM broke the pool
                echo_error(f"interrupted by {received_signal()}; nothing partial was left behind")
                raise typer.Exit(code=EXIT_INTERRUPTED) from None
            code, msg = describe_exception(exc)
            if code == EXIT_FAILED and debug_enabled():  # an internal error: where it came from
                traceback.print_exc()
            echo_error(msg)
            raise typer.Exit(code=code) from None
        finally:
            warnings.showwarning = shown
            restore_signal_handlers(previous)

    return wrapper


# ------------------------------------------------------------------ OpenGL back end check
_GL_LIBS = {"osmesa": ("OSMesa", "apt-get install libosmesa6"),
            "egl": ("EGL", "apt-get install libegl1")}
_GL_VALID = ("", "disable", "disabled", "off", "false", "0", "enable", "enabled", "on", "true", "1",
             "glfw", "glx", "egl", "osmesa")


def check_gl_environment() -> str | None:
    """Make ``import mujoco`` safe before anything imports it.

    MuJoCo's Python package loads the OpenGL back end named by ``MUJOCO_GL`` when it is
    imported, and fails with an unrelated-looking error when that library is missing. If the
    named back end cannot be loaded, rendering is disabled for this process (``MUJOCO_GL=
    disable``; animations fall back to matplotlib) and a one-line warning is returned.
    """
    if "mujoco" in sys.modules:
        return None
    value = os.environ.get("MUJOCO_GL", "").strip().lower()
    problem = None
    if value not in _GL_VALID:
        problem = (f"MUJOCO_GL={value!r} is not a valid value (egl, osmesa, glfw or unset it)")
    elif value in _GL_LIBS:
        lib, install = _GL_LIBS[value]
        if ctypes.util.find_library(lib) is None:
            problem = (f"MUJOCO_GL={value} is set but the {lib} library is not installed "
                       f"(install it, e.g. `{install}`, or unset MUJOCO_GL)")
    if problem is None:
        return None
    os.environ["MUJOCO_GL"] = "disable"
    return problem + "; MuJoCo rendering disabled for this run (animations use matplotlib)"


__all__ = [
    "EXIT_OK", "EXIT_FAILED", "EXIT_BAD_INPUT", "EXIT_DIVERGED", "EXIT_INTERRUPTED",
    "EXIT_CODES_HELP", "Interrupted", "guarded", "route_mujoco_warnings", "route_dask_logs", "fail", "warn", "note", "echo_error",
    "describe_exception", "set_debug", "debug_enabled", "received_signal", "install_signal_handlers", "restore_signal_handlers", "check_gl_environment",
]
