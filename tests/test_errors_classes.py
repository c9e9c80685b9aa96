"""Every exception class of endovo/, baselines/ and bench/ is either a user error (endovo.errors.UserError: one line
and exit 2 from every entry point) or listed here as something else, with the reason (issue 22 item 3)."""

from __future__ import annotations

import importlib
import inspect
import pkgutil

import pytest

from endovo.errors import UserError

PACKAGES = ("endovo", "baselines", "bench")
# qualified class name -> why it is not about a user's input
NOT_USER_ERRORS = {
    "bench.failures.JobError": "carries a user error's message to Hydra inside a multirun job (it is the exit path)",
    "bench.failures.Terminated": "an interruption (SIGTERM as a KeyboardInterrupt): one line, exit 128 + signal",
    "baselines.orbslam3.worker.SlamError": "ORB-SLAM3's C++ exception on one frame, caught in the worker and recorded "
    "as that sequence's failure (the method's result, not an input)",
    "baselines.rgbd_odometry_worker.OdometryError": "Open3D raising on one frame pair, caught in the worker and "
    "recorded as that sequence's failure (the method's result, not an input)",
    "bench.diagnostics.faults.ReferenceFailed": "make faults' own stage failing uninterrupted: the harness cannot "
    "run (a defect of the suite), reported with the stage's stderr and exit 1",
}


def exception_classes() -> dict[str, type[BaseException]]:
    """Every exception class defined in a module of PACKAGES (imported one by one)."""
    found: dict[str, type[BaseException]] = {}
    for package in PACKAGES:
        root = importlib.import_module(package)
        for info in pkgutil.walk_packages(root.__path__, f"{package}."):
            if info.name.endswith("__main__"):
                continue
            module = importlib.import_module(info.name)
            for obj in vars(module).values():
                if inspect.isclass(obj) and issubclass(obj, BaseException) and obj.__module__ == info.name:
                    found[f"{info.name}.{obj.__qualname__}"] = obj
    return found


@pytest.fixture(scope="module")
def classes() -> dict[str, type[BaseException]]:
    return exception_classes()


def test_every_exception_class_is_a_user_error_or_listed_with_a_reason(classes):
    unclassified = sorted(name for name, cls in classes.items() if not issubclass(cls, UserError))
    unlisted = [name for name in unclassified if name not in NOT_USER_ERRORS]
    assert not unlisted, (
        f"{unlisted}: derive each from endovo.errors.UserError if it is about a user's input (a config value, a "
        "file, an option), or add it to NOT_USER_ERRORS with the reason it is not"
    )
    assert "endovo.data.errors.DatasetError" in classes and "bench.config.ConfigError" in classes  # the walk works


def test_the_list_names_only_classes_that_exist_and_are_not_user_errors(classes):
    for name in NOT_USER_ERRORS:
        assert name in classes, f"{name} is listed but does not exist"
        assert not issubclass(classes[name], UserError), f"{name} is a UserError: take it off the list"


def test_user_errors_keep_the_exit_status_of_a_usage_error(classes):
    codes = {name: cls.exit_code for name, cls in classes.items() if issubclass(cls, UserError)}
    assert codes.pop("endovo.train.NonFiniteLossError") == 3  # a diverged run, told apart from a wrong input
    assert set(codes.values()) == {2}, codes
