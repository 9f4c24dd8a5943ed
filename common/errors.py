"""The one exception hierarchy of pyranav. Library code raises these; only the CLI (pyranav/cli.py) turns them into
messages and exit codes.

    PyranavError                 root of everything pyranav raises on purpose
    +-- UserError                input the user can fix (a file, a field, an option): exit 2, no traceback
    |   +-- UsageError           a command line that cannot work (option values, impossible combinations)
    +-- DeviceError              a board or link misbehaved (timeout, crash, refusal): exit 1, with the board's words
    +-- InternalError            a broken promise inside pyranav (a bug): exit 1, traceback in the log

Concrete errors keep ValueError / FileNotFoundError as a second base where callers already catch those.
"""

from __future__ import annotations


class PyranavError(Exception):
    """Root of the errors pyranav raises on purpose."""


class UserError(PyranavError):
    """An error the user can fix: the message names the file, place or option and what was expected."""


class UsageError(UserError):
    """A command line that cannot work (bad option value, impossible combination)."""


class DeviceError(PyranavError):
    """A board or link did not behave: timeouts, crashes, refusals. The message says what the device did."""


class InternalError(PyranavError):
    """Something pyranav promised itself does not hold: a bug to report, not an input to fix."""


EXIT_OK = 0
EXIT_FAILED = 1      # a check failed, a device misbehaved, or an internal error
EXIT_USAGE = 2       # user input error (file, field, option)
EXIT_INTERRUPTED = 130
