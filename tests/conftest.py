"""Shared fixtures: every test must leave no threads or asyncio tasks behind."""

from __future__ import annotations

import asyncio
import threading
import time

import pytest


@pytest.fixture(autouse=True)
def no_leaked_threads():
    before = {t.ident for t in threading.enumerate()}
    yield
    deadline = time.monotonic() + 2.0
    while True:
        leaked = [t for t in threading.enumerate()
                  if t.ident not in before and t.is_alive() and not t.daemon
                  and not t.name.startswith(("asyncio_", "ThreadPoolExecutor"))]
        if not leaked or time.monotonic() > deadline:
            break
        time.sleep(0.02)
    assert not leaked, f"test leaked threads: {[t.name for t in leaked]}"


def pytest_collection_modifyitems(items):
    # Async tests (run by pytest-asyncio in auto mode) also get the task-leak check.
    for item in items:
        if asyncio.iscoroutinefunction(getattr(item, "function", None)):
            item.fixturenames.append("no_leaked_tasks")


@pytest.fixture
async def no_leaked_tasks():
    yield
    loop = asyncio.get_running_loop()
    current = asyncio.current_task()
    for _ in range(50):
        pending = [t for t in asyncio.all_tasks(loop) if t is not current and not t.done()]
        if not pending:
            return
        await asyncio.sleep(0.02)
    names = [t.get_name() + ":" + repr(t.get_coro()) for t in pending]
    for t in pending:
        t.cancel()
    pytest.fail(f"test leaked asyncio tasks: {names}")


@pytest.fixture
def argument_error(capsys):
    """Runs a command line that argparse must refuse (exit 2) and gives what it printed on stderr."""
    def refused(argv: list[str]) -> str:
        from appliance.cli import main

        with pytest.raises(SystemExit) as stop:
            main(argv)
        assert stop.value.code == 2
        return capsys.readouterr().err
    return refused
