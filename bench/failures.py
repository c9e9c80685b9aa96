"""One failure handling for every entry point (endovo-generate, -train, -evaluate, -report, make reproduce).

A user error (a wrong config value: ConfigError; unusable input data: DatasetError; and what an entry point adds,
e.g. NonFiniteLossError) is printed as one line, `<program>: error: <message>`, where the message names the
config key or the file at fault, and the program exits with that error's status (2 for user errors, 3 for a
loss that stopped being finite), never with a traceback. Inside a job of a Hydra multirun (`-m`) it is raised
instead, as a JobError: sys.exit there would end the whole sweep at that job (SystemExit is no Exception), while
Hydra records a raised job FAILED and runs the others. Any other exception is a bug and keeps its traceback.

    @hydra.main(version_base="1.3", config_path=str(CONFIG_DIR), config_name="train")
    @task_wrapper("endovo-train", {NonFiniteLossError: EXIT_NON_FINITE})
    def main(cfg: DictConfig) -> float: ...

(as lightning-hydra-template's `task_wrapper`). Hydra unwraps the decorated function (`__wrapped__`) to find the
calling module, so the job name stays the entry point's.
"""

from __future__ import annotations

import functools
import sys
from collections.abc import Callable, Iterator, Mapping
from contextlib import contextmanager
from typing import NoReturn, ParamSpec, TypeVar

from hydra.core.hydra_config import HydraConfig
from hydra.errors import CompactHydraException
from hydra.types import RunMode

from bench.config import ConfigError
from endovo.data.errors import DatasetError

EXIT_USER_ERROR = 2  # a config value or an input file at fault: the message names it
EXIT_NON_FINITE = 3  # training stopped: the loss is no longer finite
EXIT_OS_ERROR = 1  # endovo-generate: an unwritable data_root, a full disk... (the message names the file)
USER_ERRORS: dict[type[BaseException], int] = {ConfigError: EXIT_USER_ERROR, DatasetError: EXIT_USER_ERROR}

P = ParamSpec("P")
R = TypeVar("R")


class JobError(CompactHydraException):
    """A sweep job's user error (config, data, NaN loss): Hydra records the job FAILED and runs the others.

    Compact, so that Hydra prints the message alone, not a traceback.
    """


def in_multirun() -> bool:
    """True inside a job of a Hydra multirun (`endovo-train -m ...`)."""
    return HydraConfig.initialized() and HydraConfig.get().mode == RunMode.MULTIRUN


def job_failure(message: str, exit_code: int) -> NoReturn:
    """Report a user error: exit with `exit_code` in a single run; raise JobError in a multirun job."""
    print(message, file=sys.stderr)
    if in_multirun():
        raise JobError(message)
    sys.exit(exit_code)


def exit_code_of(error: BaseException, codes: Mapping[type[BaseException], int]) -> int | None:
    """The exit status of the first listed error type `error` is an instance of; None: not a user error."""
    return next((code for kind, code in codes.items() if isinstance(error, kind)), None)


@contextmanager
def user_errors_exit(program: str, extra: Mapping[type[BaseException], int] | None = None) -> Iterator[None]:
    """Turn the user errors raised inside (USER_ERRORS, then `extra`) into `<program>: error: ...` and an exit."""
    codes = {**USER_ERRORS, **(extra or {})}
    try:
        yield
    except tuple(codes) as exc:
        code = exit_code_of(exc, codes)
        assert code is not None
        job_failure(f"{program}: error: {exc}", code)


def task_wrapper(
    program: str, extra: Mapping[type[BaseException], int] | None = None
) -> Callable[[Callable[P, R]], Callable[P, R]]:
    """Decorate an entry point's `main` with `user_errors_exit(program, extra)`."""

    def decorate(main: Callable[P, R]) -> Callable[P, R]:
        @functools.wraps(main)
        def wrapped(*args: P.args, **kwargs: P.kwargs) -> R:
            with user_errors_exit(program, extra):  # exits or raises on a user error: never returns None
                return main(*args, **kwargs)

        return wrapped

    return decorate
