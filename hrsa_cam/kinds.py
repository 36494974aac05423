"""One vocabulary for what a tool-path point or a program block is for.

:class:`PointKind` is what the tool path, planner, time law and report use; the program's
target comments carry one letter per block (``docs/program-format.md``). Both live here so
that no module spells them again.
"""

from __future__ import annotations

from enum import IntEnum

import numpy as np

__all__ = [
    "AIM_LETTERS",
    "DWELL",
    "INTERPOLATED_MOVE",
    "INTERPOLATED_PASS",
    "KIND_LETTER",
    "KIND_LETTERS",
    "ON_PASS_LETTERS",
    "POINT_LETTERS",
    "PointKind",
]


class PointKind(IntEnum):
    """What a tool-path point is for."""

    CUT = 0  # on the surface, in a pass, at the feed; timed without stops
    APPROACH = 1  # from standoff to the first point of a pass
    RETRACT = 2  # from the last point of a pass to standoff
    LINK = 3  # between passes, at standoff (point-to-point in joint space)
    INSPECT = 4  # an inspection station (dwell), aim + standoff


#: Block letter of each point kind in the program's target comments.
KIND_LETTER: dict[int, str] = {
    PointKind.CUT: "C",
    PointKind.APPROACH: "A",
    PointKind.RETRACT: "R",
    PointKind.LINK: "L",
    PointKind.INSPECT: "S",
}
#: ``KIND_LETTERS[kind]`` is the letter of an integer kind array.
KIND_LETTERS = np.array([KIND_LETTER[k] for k in sorted(KIND_LETTER)])
#: Letters of blocks that are not tool-path points: inside a pass, inside a move, a dwell.
INTERPOLATED_PASS, INTERPOLATED_MOVE, DWELL = "I", "M", "D"
#: Letters whose target is a planned tool-path point (checked at the position tolerance); the
#: others lie on the intended path between points (checked at the path tolerance).
POINT_LETTERS = frozenset("CARLSD")
#: Letters whose target is a point looked at from a standoff along the tool axis (``sr=``).
AIM_LETTERS = frozenset("SD")
#: Letters of blocks on a cutting pass (the tool touches the part there).
ON_PASS_LETTERS = frozenset("CI")
