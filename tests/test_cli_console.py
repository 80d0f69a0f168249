"""The command line's console: a failed command's stderr is its one line."""

from __future__ import annotations

import asyncio
import logging

import pytest

from signscale.cli import _EngineCrashReportFilter


def _record(name: str, level: int, exc: BaseException | None = None, msg: str = "message") -> logging.LogRecord:
    info = (type(exc), exc, None) if exc is not None else None
    return logging.LogRecord(name, level, __file__, 1, msg, None, info)


def test_a_flows_own_error_lines_stay_and_the_engines_failure_report_goes():
    f = _EngineCrashReportFilter()
    assert f.filter(_record("prefect.flow_runs", logging.ERROR, msg="parts_catalog.csv line 3: bad")) is True
    assert f.filter(_record("prefect.task_runs", logging.ERROR, msg="Finished in state Failed('boom')")) is False


@pytest.mark.parametrize("name, level, exc, shown", [
    ("prefect.task_runs", logging.ERROR, ValueError("x"), False),
    ("prefect.flow_runs", logging.ERROR, ValueError("x"), False),  # a crash report with its traceback
    ("prefect.flow_runs", logging.INFO, None, True),
    ("prefect.server.services.task_run_recorder", logging.ERROR, asyncio.CancelledError(), False),
    ("prefect.server.services.task_run_recorder", logging.ERROR, ValueError("a real server error"), True),
    ("prefect.server.events", logging.ERROR, BaseExceptionGroup("g", [asyncio.CancelledError()]), False),
    ("signscale.build", logging.ERROR, asyncio.CancelledError(), True),
    ("prefect.events.clients", logging.WARNING, None, True),
])
def test_the_console_filter_drops_run_failure_reports_and_shutdown_cancellations(name, level, exc, shown):
    assert _EngineCrashReportFilter().filter(_record(name, level, exc)) is shown
