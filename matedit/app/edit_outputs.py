"""What an edit writes into its ``OUTDIR``: one home for ``matedit edit`` and the studio's save.

:func:`write_edit_outputs` writes the edited scene (:func:`edit.scene_writer.write_edited_scene`), checks that
it loads back and renders as the session did (``reload_check`` in ``edit.json``), the approx ``before`` and
``after`` renders (EXR with a coverage channel, PNG) and ``edit.json``, all into a staging folder beside
``OUTDIR``, moved in only when everything succeeded (so a failure leaves ``OUTDIR`` as it was). A caller adds
its own files to the same staging folder (``matedit edit --verify``'s Mitsuba render, the studio's stroke log)
through ``extra``. The file list is :mod:`matedit.app.edit_command`'s docstring.
"""
from __future__ import annotations

import os
import shutil
import tempfile
import time
import warnings
from pathlib import Path

import numpy as np

import reference
from approx.translucent_medium import medium_of
from edit.scene_writer import write_edited_scene
from edit.session import EditSession
from matedit.core.color import display
from matedit.core.imageio import write_exr, write_json, write_png
from matedit.core.metrics import delta_e2000

__all__ = ["write_edit_outputs", "painted_delta_e", "summed_timings"]


def painted_delta_e(after, paint, session, exposure: float) -> dict:
    """Median ΔE2000 of ``after`` against ``paint`` in each object's painted pixels (what
    :meth:`edit.session.EditSession.apply_paint` reports for one stroke, for a whole edit)."""
    ids = session.object_id_image()
    de = np.full(paint.shape, np.nan)
    de[paint.mask] = delta_e2000(display(after[paint.mask], exposure=exposure), paint.srgb[paint.mask])
    return {session.names[o]: float(np.median(de[paint.mask & (ids == o)]))
            for o in np.unique(ids[paint.mask]) if o < len(session.names)}


def summed_timings(timings: list[dict]) -> dict:
    """Per-stroke timings added up, key by key (``steps_s`` step by step): an edit's ``timings``."""
    out: dict = {}
    for t in timings:
        for k, v in t.items():
            if isinstance(v, dict):
                out.setdefault(k, {})
                for kk, vv in v.items():
                    out[k][kk] = out[k].get(kk, 0.0) + vv
            else:
                out[k] = out.get(k, 0.0) + v
    return out


def write_edit_outputs(outdir, session: EditSession, before: np.ndarray, after: np.ndarray, edit_meta: dict, *,
                       extra=None, started: float | None = None) -> list[str]:
    """Write an edit's ``OUTDIR`` atomically (module docstring).

    Parameters
    ----------
    outdir : Path
        The final folder (created if needed; files of the same names in it are replaced).
    session : EditSession
        The session whose current maps are the edit.
    before, after : numpy.ndarray
        The approx renders before the edit and with it (HxWx3 linear).
    edit_meta : dict
        ``edit.json``'s content; ``reload_check`` (and, with ``started``, ``total_s``) are added to it.
    extra : callable, optional
        ``extra(staging)`` writes more files into the staging folder (after the renders, before ``edit.json``).
    started : float, optional
        ``time.perf_counter()`` when the edit began: ``edit_meta["total_s"]`` is the time since.

    Returns
    -------
    list of str
        The names of the files written into ``outdir``, sorted.
    """
    outdir = Path(outdir)
    gb = session.gbuffer
    w_h = (gb.width, gb.height)
    settings = session.edit_settings
    coverage = gb.resolve(gb.points.valid)
    outdir.parent.mkdir(parents=True, exist_ok=True)
    staging = Path(tempfile.mkdtemp(prefix=f".{outdir.name}.", dir=outdir.parent))
    try:
        maps = {session.names[o]: m for o, m in session.maps.items()}
        shapes = {session.names[o]: session.scene_data.shapes[o] for o in session.maps}
        media = {session.names[o]: m for o, m in session.media.items()}
        write_edited_scene(session.description, maps, shapes, staging, relative_to=outdir, media=media)
        with warnings.catch_warnings():     # the input scene's warnings were shown; not again for its copy
            warnings.simplefilter("ignore")
            loaded = reference.load_scene(staging / "scene.xml", res=w_h)     # it must load back (validated)
            # ... and render in matedit as the session rendered it: the fast path's direct light of the written
            # scene (maps read back from disk) against the session's own.
            reloaded = EditSession(staging / "scene.xml", settings, res=w_h, caches=0)
        diff = np.abs(reloaded.render() - gb.resolve(session.base.direct_radiance())).max(axis=-1)
        # A mesh written subdivided (edit.maps) gets a new ray-tracing structure: a ray grazing an edge of the
        # room may land on the neighbouring surface. Those pixels are counted apart, not compared.
        same = reloaded.object_id_image() == session.object_id_image()
        edit_meta["reload_check"] = {
            "what": "approx direct light of the written scene vs the session's, median/max |difference| over the "
                    "pixels that see the same object in both",
            "median_abs": float(np.median(diff[same])) if same.any() else 0.0,
            "max_abs": float(np.max(diff[same])) if same.any() else 0.0,
            "pixels_other_object": int((~same).sum())}
        if media:
            # The edited media as Mitsuba reads them back (float32), against the session's.
            by_id = {sh.id(): sh for sh in loaded.shapes()}
            back = {n: medium_of(by_id[n]) for n in media}
            edit_meta["reload_check"]["media_max_rel"] = float(max(
                np.max(np.abs(np.concatenate([back[n].albedo - m.albedo, (back[n].sigma_t - m.sigma_t) / m.sigma_t])))
                for n, m in media.items()))
        edit_meta.setdefault("final", {})["media"] = {
            n: {"albedo": [float(v) for v in m.albedo], "sigma_t": [float(v) for v in m.sigma_t]}
            for n, m in media.items()}
        del reloaded
        for name, img in (("before", before), ("after", after)):
            write_exr(staging / f"{name}.exr", img, channels={"coverage": coverage})
            write_png(staging / f"{name}.png", img, exposure=settings.exposure)
        if extra is not None:
            extra(staging)
        if started is not None:
            edit_meta["total_s"] = time.perf_counter() - started
        write_json(staging / "edit.json", edit_meta)
        outdir.mkdir(parents=True, exist_ok=True)
        names = sorted(f.name for f in staging.iterdir())
        for name in names:
            os.replace(staging / name, outdir / name)
    finally:
        shutil.rmtree(staging, ignore_errors=True)
    return names
