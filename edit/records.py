"""The lumitexels' hit records as the editor reads and writes them.

Each texel of each radiance cache's lumitexel sees one surface point, its *hit record* (lane ``c T + t``,
:class:`approx.lumitexel.HitRecords`): the precomputed visibility of PRC's indirect light. The indirect
edit (:mod:`edit.indirect`) reads which object each record lies on and the radiance it sends (the
lumitexel's value there), and the editor writes the edited objects' maps into the records' BRDF
(:mod:`edit.maps`), so that reflections of an edited surface change everywhere. :class:`HitRecordView`
is that view of a :class:`approx.prc.PRCRenderer`'s lumitexels.
"""
from __future__ import annotations

import drjit as dr
import mitsuba as mi
import numpy as np

from approx.paraboloid import paraboloid_grid
from approx.preconvolve import upsample_operator
from approx.scene_data import INVALID_OBJECT

__all__ = ["HitRecordView"]


class HitRecordView:
    """The hit records of a PRC renderer's lumitexels (module docstring)."""

    def __init__(self, renderer):
        self.renderer = renderer            # the approx.prc.PRCRenderer whose lumitexels these are
        self._objects = None                # object id per record (-1: the ray escaped), cached (geometry is fixed)

    @property
    def points(self):
        """The records' surface points (:class:`approx.surface.SurfacePoints`, one lane per record)."""
        return self.renderer.lumitexels().records.points

    @property
    def bounce_points(self):
        """The surface points of the records the bounce iteration shades (the same object as :attr:`points`
        where the iteration runs at the lumitexels' own resolution)."""
        return self.renderer.lumitexels().bounce_records.points

    def point_sets(self) -> list:
        """The records' point sets a map is written into: :attr:`points`, and :attr:`bounce_points` where
        they are another set."""
        lum = self.renderer.lumitexels()
        if lum.bounce_records is lum.records:
            return [lum.records.points]
        return [lum.records.points, lum.bounce_records.points]

    def objects(self) -> np.ndarray:
        """Object id of every hit record, (R,) int64; -1 where the ray escaped."""
        if self._objects is None:
            ids = np.asarray(self.points.object_id, dtype=np.int64)
            self._objects = np.where(ids == INVALID_OBJECT, -1, ids)
        return self._objects

    def radiance(self, records: np.ndarray) -> np.ndarray:
        """Radiance the records send now (lumitexel value: direct + iterated indirect), (U, 3) float64.

        ``records`` are record lanes ``c T + t``: texel ``paraboloid_grid(N).traced[t]`` of cache ``c``. The
        value of :meth:`approx.lumitexel.Lumitexels.maps` at those texels only: the direct term gathered, the
        iterated term (at ``bounce_size``) resampled with the rows of the same upsampling operator
        (:func:`approx.preconvolve.upsample_operator`), so no full atlas is assembled.
        """
        lum = self.renderer.lumitexels()
        state = self.renderer.lumitexel_state()
        grid = paraboloid_grid(lum.size)
        records = np.asarray(records, dtype=np.int64)
        traced, texels = grid.traced_count, lum.size * lum.size
        cache, t = records // traced, records % traced
        texel = grid.traced[t]
        m = lum.bounce_size
        if m == lum.size:
            rows, cols, weights = np.arange(records.size), texel, np.ones(records.size)
        else:
            op = self._upsample(m, lum.size)
            first, count = op.row_start[texel], np.diff(op.row_start)[texel]
            rows = np.repeat(np.arange(records.size), count)
            tap = np.repeat(first - np.concatenate([[0], np.cumsum(count)[:-1]]), count) + np.arange(count.sum())
            cols, weights = op.col[tap], op.weight[tap]
        out = np.zeros((records.size, 3))
        for k in range(3):
            direct = dr.gather(mi.Float, state.direct, mi.UInt32(((3 * cache + k) * texels + texel).astype(np.uint32)))
            ind = dr.gather(mi.Float, state.indirect, mi.UInt32(((3 * cache[rows] + k) * (m * m) + cols).astype(np.uint32)))
            dr.eval(direct, ind)
            out[:, k] = np.asarray(direct, dtype=np.float64) + np.bincount(
                rows, weights=np.asarray(ind, dtype=np.float64) * weights, minlength=records.size)
        return out

    def _upsample(self, in_size: int, out_size: int):
        """The lumitexels' upsampling operator from the bounce resolution (kept: the sizes are fixed)."""
        key = (in_size, out_size)
        if getattr(self, "_up_key", None) != key:
            self._up_key, self._up = key, upsample_operator(in_size, out_size)
        return self._up

    def refresh_bounce(self, lanes: np.ndarray | None = None) -> None:
        """Tell the lumitexels that the BRDF of some bounce records (lanes of :attr:`bounce_points`; default
        all) was written in place: the bounce iteration shades from a copy of it in its own order
        (:meth:`approx.lumitexel.Lumitexels.refresh_records`)."""
        lum = self.renderer.lumitexels()
        if lanes is None:
            lum.refresh_records()
        elif lanes.size:
            lum.refresh_records(lum.slots_of_records(lanes))
