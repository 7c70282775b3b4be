"""Suite-wide hygiene: a test that runs a CLI in-process (which calls edge_runtime.logsetup.setup_logging) must
not leave the root logger writing to that test's captured, later closed, stderr: every later log line from a
link or loop thread would then print a '--- Logging error ---' traceback instead of the message."""

import logging

import pytest


@pytest.fixture(autouse=True)
def _root_logger_restored():
    root, coldpick = logging.getLogger(), logging.getLogger("coldpick")
    handlers, level, coldpick_level = root.handlers[:], root.level, coldpick.level
    yield
    root.handlers[:] = handlers
    root.setLevel(level)
    coldpick.setLevel(coldpick_level)
