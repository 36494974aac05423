"""The progress callback that long-running library functions accept.

Library code never prints; it calls ``progress(done, total, label)`` when it is given one, and
the CLI draws the bar (``hrsa_cam.cli.progress_bar``).
"""

from __future__ import annotations

from collections.abc import Callable

__all__ = ["ProgressFn"]

#: ``progress(done, total, label)``: ``done`` of ``total`` units of the step named ``label``.
ProgressFn = Callable[[int, int, str], None]
