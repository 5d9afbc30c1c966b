#!/usr/bin/env python
"""Benchmark: the editor's accuracy targets, every edit checked against a Mitsuba re-render.

Runs ``matedit edit ... --verify`` (the command a user runs, end to end: paint in, edited scene written, both
scenes path-traced by Mitsuba with the same seed) for each bundled paint in the mode and reach it is meant
for (:data:`CASES`), and measures:

- **every case**: ΔE2000 (CIEDE2000 on display sRGB) between the Mitsuba re-render and the paint in the
  painted pixels (median; the target is at most 2 for colours the BRDF can reach), before and after, and
  approx against Mitsuba (median in the paint and over the image; target at most 3);
- **local reach** (``local`` cases of one painted object): the painted object's pixels farther than three
  stroke radii from the stroke (screen distance to the nearest painted pixel; the radius of a stroke is
  that of a disk of the painted area, ``sqrt(area / pi)``, or the stroke file's ``radius``) whose
  colour changed by more than ΔE2000 3 between the Mitsuba renders of the input and the edited scene
  (target: none beyond light transport -- the glossy surfaces' reflections of the dot), and the same count
  in the approx renders, which carry no noise;
- **material reach** (``twins``): the second sphere's pixels under the stroke mirrored about the image's
  vertical centre line (the scene is mirror-symmetric, so those pixels are lit as the painted ones) against
  the paint, and the change on the objects whose BRDF differs.

A case may ask for more Mitsuba samples than ``--spp`` where the re-render's own noise in the paint (the
median ΔE2000 between its two halves, in the JSON) would otherwise hide the edit.

Usage::

    .venv/bin/python scripts/bench_edit_targets.py -o docs/benchmarks/edit_targets.json [--cases fig2,dot]
        [--spp 256] [--caches 12000] [--work out/edit_targets]

The JSON holds every number with the command line of each edit, the machine and the commit
(:func:`matedit.core.provenance.provenance`); ``--work`` keeps every edit's output folder (renders, ΔE maps).
"""
from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.ndimage import distance_transform_edt

import reference
from approx.pipeline import ApproxRenderer
from edit.paint import load_paint
from matedit.core.color import display
from matedit.core.imageio import read_exr, write_json
from matedit.core.metrics import delta_e2000
from matedit.core.provenance import provenance

ROOT = Path(__file__).resolve().parents[1]
PAINT = ROOT / "scenes" / "paint"


@dataclass(frozen=True)
class Case:
    """One bundled edit: scene, paint, mode, reach and what else to measure (``local``, ``material``)."""
    name: str
    scene: str
    paint: str
    mode: str = "direct"
    reach: str = "local"
    checks: tuple = ()
    spp: int | None = None      # Mitsuba spp when the default leaves the paint's pixels too noisy to judge


CASES = (
    Case("fig2", "cornell.xml", "cornell_left_wall_red.json", reach="object"),
    Case("reflection_indirect", "cornell.xml", "cornell_back_wall_reflection_red.json", mode="indirect", spp=1024),
    Case("reflection_auto", "cornell.xml", "cornell_back_wall_reflection_red.json", mode="auto", spp=1024),
    Case("glossy_source_indirect", "cornell.xml", "cornell_sphere_floor_reflection_gold.png", mode="indirect",
         spp=1024),
    # Glossy surfaces: Mitsuba's noise at 256 spp (the halves' median ΔE2000 in the paint about 3 to 4) hides
    # the edit there: 1024 spp.
    Case("floor_dot", "cornell.xml", "cornell_floor_soft_dot.png", checks=("local",), spp=1024),
    Case("blue_disk", "cornell.xml", "cornell_back_wall_blue_disk.json", checks=("local",)),
    Case("box_dot", "cornell.xml", "cornell_box_dot.json", checks=("local",)),
    Case("bunny_body", "bunny.xml", "bunny_body_teal.json", reach="object", spp=1024),
    Case("bunny_back_wall", "bunny.xml", "bunny_back_wall_orange.json", checks=("local",), spp=1024),
    Case("translucent_wall", "translucent.xml", "translucent_right_wall_green.json", reach="object"),
    Case("twins_material", "twins.xml", "twins_left_sphere_material.png", reach="material", checks=("material",)),
)


def _de(a, b) -> np.ndarray:
    """Per-pixel ΔE2000 of two linear radiance images (display transform, exposure 1)."""
    return delta_e2000(display(np.nan_to_num(a)), display(np.nan_to_num(b)))


def _stroke_radius(paint_path: Path, mask: np.ndarray) -> float:
    """The stroke file's largest radius, else the radius of a disk of the painted area."""
    if paint_path.suffix == ".json":
        spec = json.loads(paint_path.read_text())
        if isinstance(spec, list) and spec and "radius" in spec[0]:
            return float(max(s["radius"] for s in spec))
    return float(np.sqrt(mask.sum() / np.pi))


def local_check(out: Path, paint, paint_path: Path, ids: np.ndarray, names: list) -> dict:
    """Pixels of the painted object farther than 3 stroke radii from the paint that changed by ΔE2000 > 3."""
    obj = int(np.bincount(ids[paint.mask & (ids < len(names))]).argmax())
    radius = _stroke_radius(paint_path, paint.mask)
    dist = distance_transform_edt(~paint.mask)
    far = (ids == obj) & (dist > 3 * radius)
    res = {"object": names[obj], "stroke_radius_px": radius, "far_pixels": int(far.sum())}
    for what, (b, a) in {"mitsuba": ("verify_before.exr", "verify.exr"), "approx": ("before.exr", "after.exr")}.items():
        change = _de(read_exr(out / b)[..., :3], read_exr(out / a)[..., :3])
        res[what] = {"changed_far_pixels": int((change[far] > 3).sum()),
                     "changed_far_fraction": float(np.mean(change[far] > 3)) if far.any() else 0.0,
                     "change_far_median": float(np.median(change[far])) if far.any() else 0.0,
                     "change_far_p99": float(np.percentile(change[far], 99)) if far.any() else 0.0}
    return res


def material_check(out: Path, paint, ids: np.ndarray, names: list) -> dict:
    """The twin under the mirrored stroke against the paint; the change on objects of other BRDFs."""
    mitsuba, before = read_exr(out / "verify.exr")[..., :3], read_exr(out / "verify_before.exr")[..., :3]
    mirrored = paint.mask[:, ::-1]
    srgb = paint.srgb[:, ::-1]
    painted_obj = int(np.bincount(ids[paint.mask]).argmax())
    twin_ids = ids[mirrored]
    twin = int(np.bincount(twin_ids[twin_ids < len(names)]).argmax())
    on_twin = mirrored & (ids == twin)
    de_twin = delta_e2000(display(mitsuba[on_twin]), srgb[on_twin])
    de_twin_before = delta_e2000(display(before[on_twin]), srgb[on_twin])
    change = _de(before, mitsuba)
    res = {"painted": names[painted_obj], "twin": names[twin], "twin_pixels": int(on_twin.sum()),
           "twin_delta_e_median": float(np.median(de_twin)), "twin_delta_e_median_before": float(np.median(de_twin_before)),
           "others": {}}
    for k, name in enumerate(names):
        if k in (painted_obj, twin):
            continue
        sel = ids == k
        if sel.any():
            res["others"][name] = {"pixels": int(sel.sum()), "change_median": float(np.median(change[sel])),
                                   "fraction_above_3": float(np.mean(change[sel] > 3))}
    return res


def run_case(case: Case, args, work: Path) -> dict:
    """One edit through the CLI with --verify, then its measurements."""
    out = work / case.name
    scene, paint_path = ROOT / "scenes" / case.scene, PAINT / case.paint
    cmd = [sys.executable, "-m", "matedit", "edit", str(scene), "--paint", str(paint_path), "--mode", case.mode,
           "--reach", case.reach, "--caches", str(args.caches), "--verify", "--verify-spp", str(case.spp or args.spp),
           "--res", args.res, "--seed", str(args.seed), "-o", str(out), "--overwrite"]
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    res = {"case": case.name, "scene": case.scene, "paint": case.paint, "mode": case.mode, "reach": case.reach,
           "spp": case.spp or args.spp,
           "command": " ".join(["matedit"] + cmd[3:]), "wall_s": wall, "exit": proc.returncode}
    if proc.returncode != 0:
        res["stderr"] = proc.stderr[-4000:]
        print(f"{case.name}: FAILED (exit {proc.returncode})\n{proc.stderr[-2000:]}", flush=True)
        return res
    metrics = json.loads((out / "metrics.json").read_text())
    meta = json.loads((out / "edit.json").read_text())
    res["warnings"] = meta.get("warnings", [])
    res["edits"] = meta.get("edits", meta.get("strokes"))
    res["mitsuba_vs_paint_median"] = metrics["painted"]["median"]
    res["mitsuba_before_vs_paint_median"] = metrics.get("painted_before", {}).get("median")
    res["approx_vs_mitsuba_median_paint"] = metrics["approx_vs_mitsuba"]["delta_e_median_paint"]
    res["approx_vs_mitsuba_median_image"] = metrics["approx_vs_mitsuba"]["delta_e_median_image"]
    res["noise_halves_median_paint"] = metrics["noise_floor"]["delta_e_halves_median_paint"]
    res["outside_paint"] = metrics.get("outside_paint")
    w, h = (int(v) for v in args.res.split("x"))
    paint = load_paint(paint_path, width=w, height=h)
    renderer = ApproxRenderer(reference.load_scene(scene, res=(w, h)))
    ids, names = renderer.gbuffer().object_id_image(), list(renderer.scene_data.names)
    if "local" in case.checks:
        res["local"] = local_check(out, paint, paint_path, ids, names)
    if "material" in case.checks:
        res["material"] = material_check(out, paint, ids, names)
    print(f"{case.name}: Mitsuba vs paint median ΔE2000 {res['mitsuba_vs_paint_median']:.2f} "
          f"(before {res['mitsuba_before_vs_paint_median']}); approx vs Mitsuba {res['approx_vs_mitsuba_median_paint']:.2f} "
          f"in the paint, {res['approx_vs_mitsuba_median_image']:.2f} image; {wall:.0f} s", flush=True)
    return res


def main() -> int:
    ap = argparse.ArgumentParser(formatter_class=argparse.ArgumentDefaultsHelpFormatter, description=__doc__.split("\n")[0])
    ap.add_argument("--cases", default="all", help=f"comma-separated subset of: {', '.join(c.name for c in CASES)}")
    ap.add_argument("--res", default="256x256")
    ap.add_argument("--spp", type=int, default=256, help="samples per pixel of the Mitsuba re-renders")
    ap.add_argument("--caches", type=int, default=12000)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--work", default="out/edit_targets", help="folder for each edit's output")
    ap.add_argument("-o", "--output", default="out/edit_targets.json")
    ap.add_argument("--update", action="store_true",
                    help="keep the cases of an existing --output that this run does not redo (each case records "
                         "the commit and machine it ran on)")
    args = ap.parse_args()
    reference.use_variant()
    chosen = [c for c in CASES if args.cases == "all" or c.name in args.cases.split(",")]
    unknown = set(args.cases.split(",")) - {c.name for c in CASES} if args.cases != "all" else set()
    if unknown:
        print(f"--cases: unknown {', '.join(sorted(unknown))}", file=sys.stderr)
        return 2
    work = Path(args.work)
    work.mkdir(parents=True, exist_ok=True)
    kept = []
    if args.update and Path(args.output).is_file():
        redo = {c.name for c in chosen}
        kept = [c for c in json.loads(Path(args.output).read_text()).get("cases", []) if c.get("case") not in redo]
    order = {c.name: i for i, c in enumerate(CASES)}
    prov = provenance()
    results = []
    for i, case in enumerate(chosen):
        print(f"[{i + 1}/{len(chosen)}] {case.name}: {case.scene} {case.paint} ({case.mode}, {case.reach})", flush=True)
        results.append({**run_case(case, args, work), "provenance": prov})
        cases = sorted(kept + results, key=lambda c: order.get(c.get("case"), len(order)))
        write_json(args.output, {"settings": {**vars(args), "cases": ",".join(c["case"] for c in cases)},
                                 "provenance": prov, "cases": cases})
    print(f"wrote {args.output}")
    return 0 if all(r["exit"] == 0 for r in results) else 1


if __name__ == "__main__":
    sys.exit(main())
