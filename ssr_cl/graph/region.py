"""What the compaction found in one frame: a record, read on the host after the compact pass.

It sizes the SSR launch (its segment count) and bounds every copy of an image that declares a
``crossing`` (``ssr_cl.graph.images``): the rows the reflected rays can reach, the reflective
rows, the segment list up to its count. No OpenCL here.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

INT_MAX = np.iinfo(np.int32).max
REGION_RESET = np.array([0, INT_MAX, -1, INT_MAX, -1, 0, 0, 0], dtype=np.int32)


@dataclass(frozen=True)
class Region:
    """What the compaction found in one frame."""

    segments: int  # reflective 8-pixel row segments
    rows: tuple[int, int]  # [first, end) rows with a reflective pixel
    reach_rows: tuple[int, int] | None  # [first, end) rows the reflected rays can read; None:
    # not computed (a frame whose schedule copies nothing to a second device skips it)

    @classmethod
    def from_array(cls, a: np.ndarray) -> "Region":
        if a[0] == 0:
            return cls(0, (0, 0), (0, 0))
        reach = (int(a[3]), int(a[4]) + 1) if a[3] <= a[4] else None  # left at the reset: skipped
        return cls(int(a[0]), (int(a[1]), int(a[2]) + 1), reach)

    @classmethod
    def whole(cls, width: int, height: int) -> "Region":
        """Every segment and every row (no compaction)."""
        return cls(height * -(-width // 8), (0, height), (0, height))

    @property
    def empty(self) -> bool:
        return self.segments == 0

    def span(self, crossing: str | None) -> tuple[int, int] | None:
        """The part of an image a copy carries: rows [a, b) of a planar image, elements [a, b)
        of the segment list; None: all of it."""
        if crossing is None:
            return None
        if crossing == "segments":
            return (0, self.segments)
        rows = getattr(self, crossing)
        return None if rows is None else tuple(rows)  # reach not computed: the whole image

    def as_header(self) -> dict:
        reach = None if self.reach_rows is None else list(self.reach_rows)
        return {"segments": self.segments, "rows": list(self.rows), "reach_rows": reach}
