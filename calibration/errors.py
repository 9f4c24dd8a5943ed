"""The one exception type for sessions that cannot be calibrated (bad input the operator can fix)."""

from __future__ import annotations

from common.errors import UserError


class CalibrationError(UserError, ValueError):
    """A session or file that cannot be used; the message says what is wrong and what to do."""
