"""A stand-in for :class:`matedit.app.studio.state.StudioState` without a renderer, for the server's tests
and the page's browser tests (they test the protocol and the page, not the solve, in seconds).

:class:`FakeState` has the state's interface. Its image is a fixed gradient; a stroke sets the pixels of its
disks (rasterised by :func:`edit.paint.rasterize_strokes`, the studio's own rasteriser) to the linear radiance
of its colour (:func:`matedit.core.color.display_inverse` at the stroke's exposure), so a test can check the
painted region against the colour independently; undo, redo and reset restore exact earlier images; the
stroke log is the real one (:class:`matedit.app.studio.state.ActionLog`). ``delay_s`` makes each solve take
that long (a slow solve, for queueing); the colour :data:`FAIL_COLOR` makes a stroke fail with a UserError.
"""
from __future__ import annotations

import asyncio
import threading
import time
from pathlib import Path

import numpy as np

from edit.paint import paint_from_strokes
from edit.settings import EditSettings
from matedit.app.studio.state import ActionLog, Change, StudioConfig, hello_fields, history_item
from matedit.core.color import display_inverse, parse_hex_color
from matedit.core.errors import UserError
from matedit.core.imageio import write_exr, write_json

#: A stroke of this colour is refused by the fake solve.
FAIL_COLOR = "#000001"


def gradient(width: int, height: int) -> np.ndarray:
    """The fake's render: red rising left to right, green top to bottom, blue 0.25 (float32 linear)."""
    x = (np.arange(width, dtype=np.float32) + 0.5) / width
    y = (np.arange(height, dtype=np.float32) + 0.5) / height
    img = np.empty((height, width, 3), dtype=np.float32)
    img[..., 0] = x[None, :]
    img[..., 1] = y[:, None]
    img[..., 2] = 0.25
    return img


class FakeState:
    """:class:`~matedit.app.studio.state.StudioState`'s interface on a gradient image (module docstring);
    ``quick=True``: strokes are announced as a quick preview and :meth:`refine` follows (the same image).

    ``config.scene`` need not exist. ``started`` is set when a solve begins (tests wait on it) and ``threads``
    collects the thread names the state's methods ran on.
    """

    def __init__(self, config: StudioConfig, *, progress=None, size=(32, 24), delay_s: float = 0.0,
                 cold_s: float = 0.0, quick: bool = False):
        self.config = config
        self.width, self.height = size
        self.names = ["floor", "wall"]
        self.has_indirect = False
        self.edit_settings = EditSettings(caches=0, seed=config.seed, exposure=config.exposure)
        self.version = 0
        self.delay_s = delay_s
        self.quick = quick                      # strokes come as a quick preview, then refine() (same image)
        self._pending_refine = False
        self.started = threading.Event()
        self.threads: set[str] = {threading.current_thread().name}
        if progress is not None:
            for i, step in enumerate(("load", "cold start", "render")):
                progress("cold", step, i, 3, cold_s * i / 3)
                time.sleep(cold_s / 3)
        self.outdir = Path(config.outdir)
        self.outdir.mkdir(parents=True, exist_ok=True)
        self._before = gradient(self.width, self.height)
        self._image = self._before
        self._items: list[dict] = []
        self._images: list[np.ndarray] = []     # the image before each applied stroke
        self._redo: list[dict] = []
        self.log = ActionLog(self.outdir / "strokes.json", exposure=config.exposure)
        self.saves = 0

    def hello(self) -> dict:
        return hello_fields(self.config.scene, self.width, self.height, self.edit_settings, self.names, False,
                            self.outdir)

    def before(self) -> np.ndarray:
        return self._before

    def current(self) -> Change:
        return self._change("initial", None)

    def _change(self, reason, stroke_id, **fields) -> Change:
        return Change(self.version, reason, stroke_id, self._image,
                      [history_item(i, self.edit_settings) for i in self._items], len(self._redo), **fields)

    def accept(self, msg: dict) -> None:
        self.log.accept(msg)

    def apply(self, msg: dict) -> Change:
        self.threads.add(threading.current_thread().name)
        self.started.set()
        kind = msg["type"]
        entry = self.log.head(kind)
        t0 = time.perf_counter()
        if self.delay_s:
            time.sleep(self.delay_s)
        try:
            sid, entry = self._solve(kind, entry)
        except BaseException:
            self.log.refused(self._items, self._redo)
            raise
        self.version += 1
        self.log.done(entry, self._items, self._redo)
        self._pending_refine = self.quick and kind in ("stroke", "redo")
        return self._change(kind, sid, timings={"solve_s": time.perf_counter() - t0,
                                                "total_s": time.perf_counter() - t0},
                            preview="quick" if self._pending_refine else "full")

    def refine(self) -> Change | None:
        if not self._pending_refine:
            return None
        self._pending_refine = False
        self.version += 1
        return self._change("refine", self._items[-1]["id"] if self._items else None)

    def _paint(self, item: dict) -> np.ndarray:
        brush = item["paint"][0]
        if brush["color"] == FAIL_COLOR:
            raise UserError(f"stroke {item['id']}.paint", "the fake solve refuses this colour",
                            "paint any other colour")
        paint = paint_from_strokes([{k: brush[k] for k in ("points", "radius", "color")}], self.width,
                                   self.height, source=f"stroke {item['id']}.paint")
        exposure = brush.get("exposure", self.config.exposure)
        out = self._image.copy()
        out[paint.mask] = display_inverse(np.asarray(parse_hex_color(brush["color"]), np.float64),
                                          exposure=exposure).astype(np.float32)
        return out

    def _solve(self, kind, entry):
        if kind in ("stroke", "redo"):
            item = entry if kind == "stroke" else (self._redo[-1] if self._redo else None)
            if item is None:
                raise UserError("redo", "there is no undone stroke to redo", "undo a stroke first")
            image = self._paint(item)
            self._images.append(self._image)
            self._image = image
            self._items.append(item)
            if kind == "stroke":
                self._redo.clear()
            else:
                self._redo.pop()
            return item["id"], item
        n = len(self._items) if kind == "reset" else 1
        if kind == "undo" and not self._items:
            raise UserError("undo", "there is no stroke to undo", "paint a stroke first")
        if n == 0:
            return None, None
        self._image = self._images[-n]
        del self._images[-n:]
        for _ in range(n):
            self._redo.append(self._items.pop())
        return None, {"undo": n}

    def verify_inputs(self, folder: Path) -> dict:
        self.threads.add(threading.current_thread().name)
        if not self._items:
            raise UserError("studio", "there is no stroke in the edit", "paint a stroke first")
        folder = Path(folder)
        folder.mkdir(parents=True, exist_ok=True)
        (folder / "scene.xml").write_text("<scene version='3.0.0'/>\n")
        return {"scene": folder / "scene.xml", "paint": None, "before": self._before, "after": self._image,
                "version": self.version, "res": (self.width, self.height), "exposure": self.config.exposure,
                "object_ids": np.zeros((self.height, self.width), np.uint32), "edited": [0]}

    def save(self) -> list[str]:
        self.threads.add(threading.current_thread().name)
        if not self._items:
            raise UserError("studio", "there is no stroke in the edit", "paint a stroke first")
        write_exr(self.outdir / "after.exr", self._image)
        write_json(self.outdir / "edit.json", {"fake": True, "version": self.version})
        write_json(self.outdir / "strokes.json", {"strokes": self.log.entries()})
        self.saves += 1
        return ["after.exr", "edit.json", "strokes.json"]



class FakeVerifyJob:
    """:class:`matedit.app.studio.verify.VerifyJob`'s interface without Mitsuba: ``passes`` frames of the
    ``after`` image (``spp`` rising to the target), ``delay_s`` apart, then ``done``; ``fail_after`` passes it
    raises (the verify process died). ``jobs`` collects every job made (tests inspect them)."""

    jobs: list = []
    passes = 3
    delay_s = 0.05
    fail_after: int | None = None

    def __init__(self, inputs: dict, *, spp: int, seed: int, workdir: Path, variant=None):
        self.inputs, self.spp, self.seed, self.workdir = inputs, spp, seed, Path(workdir)
        self.cancelled = False
        FakeVerifyJob.jobs.append(self)

    async def run(self, emit) -> None:
        v = self.inputs["version"]
        await emit({"type": "verify", "status": "started", "version": v, "spp": 0, "target_spp": self.spp}, None)
        after = np.asarray(self.inputs["after"], np.float32)
        for k in range(1, self.passes + 1):
            await asyncio.sleep(self.delay_s)
            if self.cancelled:
                return
            if self.fail_after is not None and k > self.fail_after:
                raise RuntimeError("the verify worker exited with status -9")
            await emit({"type": "verify_frame", "version": v, "spp": self.spp * k // self.passes,
                        "target_spp": self.spp}, {"rgb": after, "delta_e": np.zeros(after.shape[:2], np.float32)})
        await emit({"type": "verify", "status": "done", "version": v, "spp": self.spp, "target_spp": self.spp,
                    "metrics": {"painted_delta_e_median": 0.0}}, None)

    def cancel(self) -> None:
        self.cancelled = True
