"""Layout of square ArUco markers on the target plane and the object-frame points they define.

Pure geometry (numpy only): no OpenCV here, so the layout can be validated and its points
handed to the observer without the vision stack.

Frames and units. Markers lie in the target's x-y plane (``z_o = 0``), axis-aligned, sizes and
centres in metres. The object frame Σo has ``z_o`` pointing away from the camera (see
:mod:`common.sim.quadrotor`), so the camera looks along ``+z_o`` at the face of the plane
that faces ``-z_o``.

Corner order. OpenCV's ArUco detector returns the corners of a marker clockwise *on the
marker's own drawing*, starting at its top-left corner (0 top-left, 1 top-right, 2
bottom-right, 3 bottom-left), where "top-left" is row 0, column 0 of the image that
``cv2.aruco.generateImageMarker`` draws. It decodes the marker's orientation from its bits,
so this labelling follows the marker whatever its rotation in the image. A marker of this
layout is drawn on the plane with its columns (left → right) along ``+x_o`` and its rows
(top → bottom) along ``+y_o``, on the face seen from ``-z_o``. A camera with ``R_co = I``
(OpenCV axes: x right, y down, z forward) then sees ``+x_o`` to the right and ``+y_o``
downwards, i.e. the drawing upright and not mirrored, because (x_o, y_o, z_o) is
right-handed with ``z_o`` pointing away from the viewer, just like (x_c, y_c, z_c). So for a
marker centred at ``(x, y)`` with half side ``h`` the corners are

    0: (x - h, y - h)   1: (x + h, y - h)   2: (x + h, y + h)   3: (x - h, y + h)

(object frame, m). ``corner_points`` stacks them marker by marker: point ``4 m + c`` is
corner ``c`` of the marker at position ``m`` of ``MarkerLayout.ids``.

The corners are those of the black square the detector finds (``size_m`` is its side). A
white quiet zone of ``border_modules`` modules (one module = ``size_m / (bits + 2)``)
surrounds each marker; the quiet zones of two markers may touch but not overlap.
"""

from __future__ import annotations

import re
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from zenoh_teleop.common.config.errors import ConfigError
from zenoh_teleop.common.math.checks import is_finite_real
from zenoh_teleop.common.math.geometry import Array

CORNERS_PER_MARKER = 4
# Names of the DICT_<n>X<n>_<count> ArUco dictionaries (the same names as cv2.aruco's constants).
_DICTIONARY_NAME = re.compile(r"DICT_([4-7])X\1_(50|100|250|1000)")
_OVERLAP_TOL_M = 1e-12  # quiet zones closer than this count as touching, not overlapping


class MarkerLayoutError(ConfigError):
    """A :class:`MarkerLayout` field is out of range, or its markers overlap."""


def dictionary_bits(name: str) -> tuple[int, int]:
    """``(bits, count)`` of an ArUco dictionary name like ``"DICT_4X4_50"``.

    ``bits`` is the side of the data grid (the marker is ``bits + 2`` modules wide with its
    black border); ``count`` the number of markers (valid ids are ``0 .. count-1``).
    """
    match = _DICTIONARY_NAME.fullmatch(name) if isinstance(name, str) else None
    if match is None:
        raise MarkerLayoutError(
            f"dictionary={name!r}: must be one of DICT_<n>X<n>_<count> with n in 4..7 and "
            "count in {50, 100, 250, 1000}, e.g. 'DICT_4X4_50'"
        )
    return int(match.group(1)), int(match.group(2))


@dataclass(frozen=True)
class MarkerLayout:
    """Square markers of one ArUco dictionary on the target plane.

    ``ids`` are the dictionary ids, ``centers_m`` their centres ``(x_o, y_o)`` (m, same order),
    ``size_m`` the side of each black square (m), ``border_modules`` the width of the white
    quiet zone around each marker in modules. Lists (from TOML) are accepted and stored as
    tuples.

    The default (16 corners; 0.45 m markers whose quiet zones tile a 1.2 m square) is sized
    for a 70° vertical field of view at 160x120 as well as 320x240, 1.5-3.3 m from the
    target: a module (0.075 m) spans 2.1 px at 3 m at 160x120, about the least ArUco decodes
    reliably; 0.25 m markers vanish beyond 2 m at 160x120. At 1.7 m with a 0.7 m lateral
    offset one row of markers leaves the image and 8 corners remain.
    """

    dictionary: str = "DICT_4X4_50"
    ids: tuple[int, ...] = (0, 1, 2, 3)
    centers_m: tuple[tuple[float, float], ...] = (
        (-0.3, -0.3),
        (0.3, -0.3),
        (0.3, 0.3),
        (-0.3, 0.3),
    )
    size_m: float = 0.45
    border_modules: int = 1

    def __post_init__(self) -> None:
        bits, count = dictionary_bits(self.dictionary)
        ids = self.ids
        if isinstance(ids, str | bytes) or not isinstance(ids, Sequence) or len(ids) < 1:
            raise MarkerLayoutError(f"ids={ids!r}: must be a non-empty sequence of marker ids")
        for i, marker_id in enumerate(ids):
            if isinstance(marker_id, bool) or not isinstance(marker_id, int):
                raise MarkerLayoutError(f"ids[{i}]={marker_id!r}: must be an int")
            if not 0 <= marker_id < count:
                raise MarkerLayoutError(
                    f"ids[{i}]={marker_id}: must be in [0, {count - 1}] for {self.dictionary}"
                )
        if len(set(ids)) != len(ids):
            raise MarkerLayoutError(f"ids={tuple(ids)!r}: must be unique")
        centers = self.centers_m
        if isinstance(centers, str | bytes) or not isinstance(centers, Sequence):
            raise MarkerLayoutError(f"centers_m={centers!r}: must be a sequence of (x, y) pairs")
        if len(centers) != len(ids):
            raise MarkerLayoutError(
                f"centers_m has {len(centers)} entries, ids has {len(ids)}: they must match"
            )
        for i, c in enumerate(centers):
            if (
                isinstance(c, str | bytes)
                or not isinstance(c, Sequence)
                or len(c) != 2
                or not all(is_finite_real(v) for v in c)
            ):
                raise MarkerLayoutError(f"centers_m[{i}]={c!r}: must be a finite (x, y) pair (m)")
        if not is_finite_real(self.size_m) or not 0.0 < self.size_m <= 10.0:
            raise MarkerLayoutError(f"size_m={self.size_m!r}: must be in (0, 10] m")
        b = self.border_modules
        if isinstance(b, bool) or not isinstance(b, int) or not 1 <= b <= 8:
            raise MarkerLayoutError(f"border_modules={b!r}: must be an int in [1, 8]")
        object.__setattr__(self, "ids", tuple(int(v) for v in ids))
        object.__setattr__(self, "centers_m", tuple((float(c[0]), float(c[1])) for c in centers))
        object.__setattr__(self, "size_m", float(self.size_m))
        self._check_no_overlap(bits)

    def _check_no_overlap(self, bits: int) -> None:
        side = self.size_m + 2.0 * self.border_modules * self.size_m / (bits + 2)
        for i, (xi, yi) in enumerate(self.centers_m):
            for j in range(i + 1, len(self.centers_m)):
                xj, yj = self.centers_m[j]
                gap = max(abs(xi - xj), abs(yi - yj)) - side
                if gap < -_OVERLAP_TOL_M:
                    raise MarkerLayoutError(
                        f"markers {self.ids[i]} at {self.centers_m[i]} and {self.ids[j]} at "
                        f"{self.centers_m[j]} overlap by {-gap:.4g} m (with their "
                        f"{self.border_modules}-module quiet zones, {side:.4g} m squares): "
                        "move them apart or make size_m smaller"
                    )

    @property
    def bits(self) -> int:
        """Side of the marker's data grid (4 for DICT_4X4_*)."""
        return dictionary_bits(self.dictionary)[0]

    @property
    def module_m(self) -> float:
        """Side of one module (m): the black square is ``bits + 2`` modules wide."""
        return self.size_m / (self.bits + 2)

    @property
    def border_m(self) -> float:
        """Width of the white quiet zone around each black square (m)."""
        return self.border_modules * self.module_m

    @property
    def marker_count(self) -> int:
        return len(self.ids)

    @property
    def point_count(self) -> int:
        """Number of corner points (4 per marker)."""
        return CORNERS_PER_MARKER * len(self.ids)

    def position_of(self, marker_id: int) -> int | None:
        """Position of a dictionary id in ``ids``, or None if the layout does not use it."""
        try:
            return self.ids.index(marker_id)
        except ValueError:
            return None

    def half_extent_m(self) -> float:
        """Largest ``|x_o|`` or ``|y_o|`` covered by a marker with its quiet zone (m)."""
        reach = 0.5 * self.size_m + self.border_m
        return max(max(abs(x), abs(y)) for x, y in self.centers_m) + reach


def _square(center: tuple[float, float], half_side: float) -> Array:
    x, y = center
    h = half_side
    return np.array([[x - h, y - h, 0.0], [x + h, y - h, 0.0], [x + h, y + h, 0.0],
                     [x - h, y + h, 0.0]])  # fmt: skip


def corner_points(layout: MarkerLayout) -> Array:
    """Object-frame corners (4k, 3) of the black squares, m; row ``4 m + c`` is corner ``c``
    (ArUco order: top-left, top-right, bottom-right, bottom-left) of marker position ``m``."""
    half = 0.5 * layout.size_m
    return np.vstack([_square(c, half) for c in layout.centers_m])


def quad_corners(layout: MarkerLayout, marker_position: int) -> Array:
    """Object-frame corners (4, 3) of a marker's printed square including its quiet zone, m,
    in the same corner order as :func:`corner_points` (the texture's top-left first)."""
    _check_position(layout, marker_position)
    half = 0.5 * layout.size_m + layout.border_m
    return _square(layout.centers_m[marker_position], half)


def point_index(marker_position: int, corner: int) -> int:
    """Row of :func:`corner_points` holding corner ``corner`` (0..3) of the marker at
    ``marker_position`` (its index in ``MarkerLayout.ids``, not its dictionary id)."""
    if isinstance(marker_position, bool) or not isinstance(marker_position, int):
        raise ValueError(f"marker_position={marker_position!r}: must be an int >= 0")
    if marker_position < 0:
        raise ValueError(f"marker_position={marker_position}: must be >= 0")
    if isinstance(corner, bool) or not isinstance(corner, int) or not 0 <= corner < 4:
        raise ValueError(f"corner={corner!r}: must be an int in [0, 3]")
    return CORNERS_PER_MARKER * marker_position + corner


def _check_position(layout: MarkerLayout, marker_position: int) -> None:
    if not 0 <= marker_position < layout.marker_count:
        raise ValueError(
            f"marker_position={marker_position}: must be in [0, {layout.marker_count - 1}]"
        )
