#!/usr/bin/env python
"""Benchmark: paint-driven translucent edits (edit/translucent.py) on scenes/translucent.xml, checked by volpath.

For each case of :data:`CASES` (a target albedo of the creature) the script makes a paint and edits with it on
one warm :class:`edit.editor.Editor` (undone between cases), then re-renders the edited scene with Mitsuba's
``volpath`` (:func:`edit.verify.verify_edit`) and measures:

- **paint**: median ΔE2000 (CIEDE2000 on display sRGB) between the volpath re-render of the edited scene and
  the paint, in the painted pixels (target at most 3 for reachable colours), with the re-render's own noise
  (median ΔE2000 between its halves in the paint; the full render's is about half of that);
- **approx vs volpath** on the edited scene: median ΔE2000 over the creature's pixels and in the paint
  (target at most 3);
- **solve**: the stroke's wall time (paint -> medium -> preview; contended timings on a shared machine), the
  renders the inversion needed, and the recovered albedo against the one the paint was made from.

**The paint** (deterministic, from ``--seed``): ``--dabs`` round dabs of radius ``--radius`` pixels at
creature pixels drawn by the seed among those at least ``radius + 1`` pixels inside the creature's
silhouette (so a dab lies on the creature alone), each of one flat colour: the approx render's mean
radiance over the dab's pixels (display sRGB, rounded to ``#rrggbb`` as a painter's colour picker gives it)
when the creature's albedo is the case's target -- the dab's typical colour, so that the dabs carry the
render's pattern at their own scale (:mod:`edit.translucent`'s sigma_t rule reads it per colour). The colours are reachable by construction (an albedo in [0, 1]
gives them in the editor's own renderer); each dab is flat where the render is shaded, so a dab's own
shading spread is part of the residual. ``--paint-dir`` writes each case's stroke JSON (usable with
``matedit edit scenes/translucent.xml --paint FILE --res WxH``).

Usage::

    .venv/bin/python scripts/bench_translucent_edit.py -o docs/benchmarks/translucent_edit.json
        [--res 128] [--caches 4000] [--spp 256] [--cases warm,cool] [--paint-dir out/translucent_paint]

The JSON holds every number with the settings, the machine and the commit
(:func:`matedit.core.provenance.provenance`).
"""
from __future__ import annotations

import argparse
import platform
import sys
import tempfile
import time
import warnings
from pathlib import Path

import numpy as np
from scipy.ndimage import distance_transform_edt

import reference
from edit.editor import Editor
from edit.scene_writer import write_edited_scene
from edit.session import EditSession
from edit.strokes import Stroke
from edit.verify import verify_edit
from matedit.core.color import display, to_uint8
from matedit.core.imageio import write_json
from matedit.core.provenance import provenance

ROOT = Path(__file__).resolve().parents[1]
SCENE = ROOT / "scenes" / "translucent.xml"

#: Target albedos of the creature (the scene's is 0.96, 0.99, 0.975): a warm, a cool and a pale medium.
CASES = {
    "warm": (0.90, 0.70, 0.45),
    "cool": (0.55, 0.85, 0.97),
    "pale": (0.93, 0.95, 0.80),
}


def log(msg: str) -> None:
    print(msg, flush=True)


def make_paint(session: EditSession, obj: int, albedo, *, dabs: int, radius: float, seed: int) -> list[dict]:
    """The case's strokes (module docstring); the session's medium is put back afterwards."""
    ids = session.object_id_image()
    inside = distance_transform_edt(ids == obj) > radius + 1
    cand = np.argwhere(inside)
    if cand.size == 0:
        raise SystemExit(f"bench_translucent_edit: no creature pixel lies {radius + 1} px inside the silhouette "
                         "at this resolution; use a larger --res or a smaller --radius")
    rng = np.random.default_rng(seed)
    picks = cand[rng.choice(len(cand), size=min(dabs, len(cand)), replace=False)]
    before = session.medium(obj)
    session.set_medium(obj, albedo=albedo)
    img = session.render()
    session.set_medium(obj, albedo=before.albedo)
    session.render()
    ys, xs = np.mgrid[0:img.shape[0], 0:img.shape[1]] + 0.5
    out = []
    for y, x in picks:
        dab = (ys - (y + 0.5)) ** 2 + (xs - (x + 0.5)) ** 2 <= radius ** 2     # the rasteriser's footprint
        shown = to_uint8(display(img[dab].mean(axis=0), exposure=session.edit_settings.exposure))
        out.append({"points": [[float(x) + 0.5, float(y) + 0.5]], "radius": float(radius),
                    "color": "#%02x%02x%02x" % tuple(int(c) for c in shown)})
    return out


def run_case(name: str, albedo, editor: Editor, args, obj: int) -> dict:
    s = editor.session
    strokes = make_paint(s, obj, albedo, dabs=args.dabs, radius=args.radius, seed=args.seed)
    if args.paint_dir:
        Path(args.paint_dir).mkdir(parents=True, exist_ok=True)
        write_json(Path(args.paint_dir) / f"translucent_creature_{name}.json", strokes)
    log(f"[{name}] paint: {len(strokes)} dab(s) of radius {args.radius:g} px, colours "
        + ", ".join(st["color"] for st in strokes) + f" (made with albedo {albedo})")
    t0 = time.perf_counter()
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        result = editor.apply(Stroke(paint=strokes, where=f"case {name}"))
    solve_s = time.perf_counter() - t0
    (e,) = [e for e in result.edits if e.mode == "translucent"]
    got = np.array(e.info["medium"]["after"]["albedo"])
    log(f"[{name}] solved in {solve_s:.2f} s ({e.info['renders']} renders): albedo {np.round(got, 4).tolist()} "
        f"(paint made with {list(albedo)}), approx median ΔE2000 in the paint "
        f"{result.painted_delta_e.get('creature', float('nan')):.2f}")
    paint = editor.paint()
    with tempfile.TemporaryDirectory(prefix="bench_translucent_edit.") as tmp:
        media = {s.names[o]: m for o, m in s.media.items()}
        scene = write_edited_scene(s.description, {}, {}, Path(tmp), media=media, relative_to=Path(tmp))
        log(f"[{name}] volpath re-render of the edited scene ({args.spp} spp) ...")
        gb = s.gbuffer
        image, metrics, _ = verify_edit(scene, paint, result.before, result.after, res=(gb.width, gb.height),
                                        spp=args.spp, seed=args.seed, exposure=s.edit_settings.exposure,
                                        coverage=gb.resolve(gb.points.valid), object_ids=s.object_id_image(),
                                        edited=[obj], names=s.names, progress=True)
    o = metrics["edited_objects"]["creature"]
    out = {
        "case": name, "paint_albedo": list(albedo), "strokes": strokes, "paint_pixels": paint.pixel_count,
        "solved_albedo": got.tolist(), "albedo_error_max": float(np.abs(got - albedo).max()),
        "option": e.option, "renders": e.info["renders"], "solve_s": solve_s,
        "solve_steps_s": result.timings.get("steps_s", {}),
        "unreachable_channels": e.info["unreachable_channels"], "sigma_t_rule": e.info["sigma_t_rule"],
        "warnings": [str(w.message) for w in caught],
        "approx_paint_delta_e_median": result.painted_delta_e.get("creature"),
        "volpath_paint_delta_e": metrics["painted"],
        "volpath_noise_delta_e_halves_median_paint": metrics["noise_floor"]["delta_e_halves_median_paint"],
        "approx_vs_volpath_delta_e_median_object": o["approx_delta_e_median"],
        "approx_vs_volpath_delta_e_median_paint": metrics["approx_vs_mitsuba"]["delta_e_median_paint"],
        "approx_vs_volpath_delta_e_median_image": metrics["approx_vs_mitsuba"]["delta_e_median_image"],
        "approx_vs_volpath_relmse_image": metrics["approx_vs_mitsuba"].get("relmse"),
        "reference": metrics["reference"],
    }
    log(f"[{name}] volpath vs paint: median ΔE2000 {metrics['painted']['median']:.2f} (target <= 3; halves' noise "
        f"{out['volpath_noise_delta_e_halves_median_paint']:.2f}); approx vs volpath on the creature "
        f"{o['approx_delta_e_median']:.2f}, in the paint {out['approx_vs_volpath_delta_e_median_paint']:.2f} (target <= 3)")
    editor.undo()
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("-o", "--output", default=str(ROOT / "docs" / "benchmarks" / "translucent_edit.json"))
    ap.add_argument("--res", type=int, default=128, help="square resolution (default 128; e.g. 256 or 512)")
    ap.add_argument("--caches", type=int, default=4000, help="PRC radiance caches (0: the direct renderer)")
    ap.add_argument("--spp", type=int, default=256, help="samples per pixel of the volpath re-render")
    ap.add_argument("--cases", default=",".join(CASES), help=f"comma-separated, of {', '.join(CASES)}")
    ap.add_argument("--dabs", type=int, default=4, help="dabs per paint")
    ap.add_argument("--radius", type=float, default=3.0, help="dab radius in pixels (at --res 128)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--paint-dir", default=None, help="write each case's stroke JSON here")
    args = ap.parse_args()
    names = [c for c in args.cases.split(",") if c]
    bad = [c for c in names if c not in CASES]
    if bad:
        print(f"bench_translucent_edit: unknown case(s) {bad}; use {', '.join(CASES)}", file=sys.stderr)
        return 2
    variant = reference.use_variant()
    t0 = time.perf_counter()
    log(f"bench_translucent_edit: {SCENE.name} at {args.res}x{args.res}, {args.caches} caches, cases {names}")

    def cold(step, event, seconds):
        if event == "end":
            log(f"  cold: {step} {seconds:.2f} s")
    session = EditSession(SCENE, res=(args.res, args.res), caches=args.caches, seed=args.seed, progress=cold)
    session.report_fn = lambda m: log(f"  {m}")
    editor = Editor(session)
    obj = session.names.index("creature")
    cases = []

    def write(final: bool) -> None:
        summary = {
            "volpath_paint_delta_e_median_max": max(c["volpath_paint_delta_e"]["median"] for c in cases),
            "approx_vs_volpath_delta_e_median_object_max": max(c["approx_vs_volpath_delta_e_median_object"]
                                                               for c in cases),
            "approx_vs_volpath_delta_e_median_paint_max": max(c["approx_vs_volpath_delta_e_median_paint"]
                                                              for c in cases),
            "solve_s_median": float(np.median([c["solve_s"] for c in cases])),
            "targets": {"volpath_paint_delta_e_median": 3.0, "approx_vs_volpath_delta_e_median": 3.0},
            "complete": final,
        }
        write_json(args.output, {
            "what": "paint-driven translucent edits on scenes/translucent.xml, verified by volpath",
            "settings": {**vars(args), "cases": names, "scene": str(SCENE.relative_to(ROOT)),
                         "model": session.translucent_model, "cold_s": session.timings["cold_s"]},
            "machine": {"node": platform.node(), "processor": platform.processor(),
                        "python": platform.python_version(),
                        "note": "timings contended unless the run was alone on the machine"},
            "summary": summary, "cases": cases, "total_s": time.perf_counter() - t0,
            "provenance": provenance(variant)})
        return summary
    for c in names:                                     # the JSON after each case: a stopped run keeps its cases
        cases.append(run_case(c, CASES[c], editor, args, obj))
        summary = write(c == names[-1])
    log(f"bench_translucent_edit: wrote {args.output} (worst volpath vs paint {summary['volpath_paint_delta_e_median_max']:.2f}, "
        f"worst approx vs volpath on the creature {summary['approx_vs_volpath_delta_e_median_object_max']:.2f})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
