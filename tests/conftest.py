"""Shared test settings: which tests are slow.

The README's test command (``pytest -m "not slow"``) is the quick tier (≤ 3 min on the 2-core
development VM); CI (``.ci/run``) runs it and then ``pytest -m slow``, so every test runs in CI.
A test is slow when it is marked ``@pytest.mark.slow`` in its file, or listed in
``tests/slow_tests.txt`` (one node id per line, a whole test function or one parametrized case;
``#`` starts a comment, e.g. the measured duration). The list keeps the marking of the many
subprocess-driven CLI checks in one place, measured (``pytest --durations=0``); an entry that no
longer names a collected test is an error, so a renamed test cannot silently leave the list.
"""

from __future__ import annotations

from pathlib import Path

import pytest

SLOW_LIST = Path(__file__).with_name("slow_tests.txt")


def _listed() -> set[str]:
    if not SLOW_LIST.is_file():
        return set()
    out = set()
    for line in SLOW_LIST.read_text(encoding="utf-8").splitlines():
        entry = line.split("#", 1)[0].strip()
        if entry:
            out.add(entry)
    return out


@pytest.hookimpl(tryfirst=True)  # before `-m` deselects by marker
def pytest_collection_modifyitems(config, items):
    listed = _listed()
    if not listed:
        return
    seen = set()
    files = set()
    for item in items:
        nodeid = item.nodeid
        files.add(nodeid.split("::", 1)[0])
        base = nodeid.split("[", 1)[0]
        hit = nodeid if nodeid in listed else base if base in listed else None
        if hit is not None:
            item.add_marker(pytest.mark.slow)
            seen.add(hit)
    # entries of collected files that match nothing: stale (only checked when the whole file was
    # collected, i.e. no -k/node-id selection narrowed it)
    if config.getoption("keyword") or any("::" in str(a) for a in config.args):
        return
    stale = sorted(e for e in listed - seen if e.split("::", 1)[0] in files)
    if stale:
        raise pytest.UsageError(f"{SLOW_LIST.name} lists tests that do not exist: {', '.join(stale)}")
