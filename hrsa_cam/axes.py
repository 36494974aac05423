"""The axis words of a program: which quantity each RS274 axis letter carries.

A G-code controller interpolates its axis words linearly between blocks. The words are
therefore linear images of the bending vector ``w = (u1, v1, u2, v2, u3, v3)`` (rad), so that
the controller's word-linear interpolation is exactly the linear-in-``w`` interpolation that
the time law, block placement and verify assume:

- ``bending`` (the default): ``X Y Z A B C = u1 v1 u2 v2 u3 v3`` in degrees;
- ``tendons``: ``X Y Z A B C U V W`` = the nine tendon length changes ``s<k>_t<i>`` in mm
  (:func:`hrsa_cam.kinematics.tendon_displacements`, linear in ``w``).

Joint words ``qd, qb`` are not offered: ``(qd, qb) -> w`` is not linear, and word-linear
interpolation of them leaves the path (by up to 114 mm across ``qd = +-90`` deg on the example
blade, 0.16 mm on blocks that cross no edge).

Rate limits in word space: each word is ``words = A w`` with a fixed ``(n, 6)`` matrix ``A``,
so ``|d words_i / dt^k| <= sum_j |A_ij| |d^k w_j / dt^k| <= (|A| @ limit_w)_i``. The header
states these bounds (:meth:`AxisSpace.word_limits`); for the bending space they are the
bending-vector limits in degrees, exactly.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import numpy as np

from . import kinematics as kin
from .exceptions import InputError

__all__ = ["AXIS_SPACES", "BENDING_NAMES", "AxisSpace", "tendon_names"]

AXIS_SPACES = ("bending", "tendons")
BENDING_NAMES = ("u1", "v1", "u2", "v2", "u3", "v3")
_LETTERS = ("X", "Y", "Z", "A", "B", "C", "U", "V", "W")


def tendon_names(m: int = 3) -> tuple[str, ...]:
    """``s<k>_t<i>`` for the ``m`` tendons of each of the three sections, section-major."""
    return tuple(f"s{k}_t{i}" for k in (1, 2, 3) for i in range(1, m + 1))


@dataclass(frozen=True, eq=False)
class AxisSpace:
    """What the axis words are: ``words = matrix @ w`` (``w`` in rad).

    Attributes:
        kind: ``bending`` or ``tendons``. letters, names: the axis letters and the quantity each
            carries. unit: ``deg`` or ``mm``. decimals: digits after the point in the words.
        matrix: ``(n, 6)`` words per radian of ``w``. layout: the tendon layout (tendons only).
    """

    kind: Literal["bending", "tendons"]
    letters: tuple[str, ...]
    names: tuple[str, ...]
    unit: str
    decimals: int
    matrix: np.ndarray
    layout: kin.TendonLayout | None = None

    @classmethod
    def bending(cls) -> AxisSpace:
        """``X..C = u1..v3`` in degrees, 6 decimals."""
        return cls("bending", _LETTERS[:6], BENDING_NAMES, "deg", 6, np.eye(6) * (180 / math.pi))

    @classmethod
    def tendons(cls, layout: kin.TendonLayout | None = None) -> AxisSpace:
        """``X..W`` = the nine tendon length changes in mm, 6 decimals."""
        layout = layout or kin.TendonLayout()
        m = len(layout.angles[0])
        if m != 3 or any(len(a) != 3 for a in layout.angles):
            raise InputError(f"tendon words need 3 tendons per section, got {m}", where="axes")
        # The map is linear: its columns are the displacements of the unit vectors.
        matrix = kin.tendon_displacements(np.eye(6), layout).reshape(6, 9).T
        return cls("tendons", _LETTERS, tendon_names(3), "mm", 6, matrix, layout)

    @classmethod
    def named(cls, kind: str, layout: kin.TendonLayout | None = None) -> AxisSpace:
        """The space called ``kind`` (one of :data:`AXIS_SPACES`)."""
        if kind == "bending":
            return cls.bending()
        if kind == "tendons":
            return cls.tendons(layout)
        raise InputError(
            f"unknown axis space {kind!r}, expected one of {AXIS_SPACES}", where="axes"
        )

    @property
    def declaration(self) -> str:
        """The header's ``axes`` value, e.g. ``X=u1 Y=v1 ...``."""
        return " ".join(f"{a}={n}" for a, n in zip(self.letters, self.names, strict=True))

    @property
    def pinv(self) -> np.ndarray:
        """``(6, n)``: ``w = pinv @ words`` for words in the range of :attr:`matrix`."""
        return np.linalg.pinv(self.matrix)

    def words(self, w: np.ndarray) -> np.ndarray:
        """``(..., 6)`` bending vectors (rad) -> ``(..., n)`` word values."""
        return np.asarray(w, float) @ self.matrix.T

    def to_bending(self, words: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(..., n)`` words -> ``(w (..., 6) rad, residual (...,))``: the least-squares ``w``
        and how far the words are from any bending vector's (word units; 0 for ``bending``)."""
        words = np.asarray(words, float)
        w = words @ self.pinv.T
        resid = np.abs(self.words(w) - words).max(axis=-1, initial=0.0)
        return w, resid

    @property
    def quant_word(self) -> float:
        """Largest rounding of a word (half its last decimal), word units."""
        return 0.5 * 10.0**-self.decimals

    @property
    def quant_w(self) -> np.ndarray:
        """``(6,)`` largest effect of the words' rounding on each component of ``w``, rad."""
        return np.abs(self.pinv).sum(axis=1) * self.quant_word

    def quant_mm(self, arm_length_mm: float) -> float:
        """Largest effect of the words' rounding on the tip, mm: a section's rotation changes by
        at most ``|delta w_k|`` and every point is within the arm length of it, so the tip moves
        at most ``arm length x sum_k |delta w_k|``."""
        per_section = np.hypot(self.quant_w[0::2], self.quant_w[1::2])
        return float(arm_length_mm * per_section.sum())

    def word_limits(self, limit_w: np.ndarray) -> np.ndarray:
        """``(n,)`` bound on each word's rate given per-component limits ``(6,)`` on ``w``'s."""
        return np.abs(self.matrix) @ np.asarray(limit_w, float)

    def header(self) -> dict[str, str]:
        """Header keys describing the space beyond ``axes`` (the tendon layout)."""
        if self.layout is None:
            return {}
        angles = np.rad2deg(np.asarray(self.layout.angles, float)).ravel()
        return {
            "tendon.radius_mm": repr(float(self.layout.radius)),
            "tendon.angles_deg": " ".join(repr(float(a)) for a in angles),
        }

    @classmethod
    def from_header(cls, axes: str, values: dict[str, str]) -> AxisSpace:
        """The space a header declares (``axes`` value and, for tendons, the layout keys).

        Raises:
            InputError: an unknown declaration or a malformed tendon layout.
        """
        if axes == cls.bending().declaration:
            return cls.bending()
        if axes != cls.tendons().declaration:
            raise InputError(
                f"axes: expected {cls.bending().declaration!r} or the nine tendon words, "
                f"got {axes!r}",
                where="header",
            )
        try:
            radius = float(values["tendon.radius_mm"])
            angles = [float(a) for a in values["tendon.angles_deg"].split()]
        except (KeyError, ValueError):
            raise InputError(
                "tendon words need tendon.radius_mm and tendon.angles_deg (9 numbers)",
                where="header",
            ) from None
        if len(angles) != 9 or not all(map(math.isfinite, [radius, *angles])) or radius <= 0:
            raise InputError(
                "tendon.radius_mm must be > 0 and tendon.angles_deg 9 finite numbers",
                where="header",
            )
        rad = np.deg2rad(np.reshape(angles, (3, 3)))
        layout = kin.TendonLayout(radius, tuple(tuple(float(a) for a in row) for row in rad))
        return cls.tendons(layout)
