"""bench/failures.py: one failure handling for every entry point (exit status and message; raise in a sweep job)."""

from __future__ import annotations

import pytest

from bench import failures
from bench.config import ConfigError
from bench.failures import EXIT_NON_FINITE, JobError, task_wrapper
from endovo.data.errors import DatasetError


class Diverged(Exception):
    pass


@task_wrapper("endovo-test", {Diverged: EXIT_NON_FINITE})
def entry(error: BaseException | None) -> str:
    if error is not None:
        raise error
    return "done"


def test_a_user_error_exits_with_its_status_and_one_line_naming_the_key(capsys: pytest.CaptureFixture) -> None:
    assert entry(None) == "done"
    for error, code in (
        (ConfigError("config key seeds: expected a list"), 2),
        (DatasetError("/d/x", "missing"), 2),
        (Diverged("loss is nan"), 3),
    ):
        with pytest.raises(SystemExit) as exited:
            entry(error)
        assert exited.value.code == code
        assert capsys.readouterr().err == f"endovo-test: error: {error}\n"


def test_inside_a_multirun_job_the_error_is_raised_so_the_other_jobs_go_on(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture
) -> None:
    monkeypatch.setattr(failures, "in_multirun", lambda: True)
    with pytest.raises(JobError, match="endovo-test: error: config key x"):
        entry(ConfigError("config key x: wrong"))
    assert "config key x" in capsys.readouterr().err


def test_a_bug_keeps_its_traceback() -> None:
    with pytest.raises(ZeroDivisionError):
        entry(ZeroDivisionError("a bug"))
    assert entry.__wrapped__ is not None  # Hydra unwraps to find the entry point's module
