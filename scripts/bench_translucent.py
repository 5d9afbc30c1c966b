"""Benchmark of the translucent stage (issue 5): accuracy against volpath, speed, and where the dipole fails.

    python scripts/bench_translucent.py -o out/bench_translucent.json [--res 512] [--spp 512]

Writes JSON with
- ``accuracy``: relMSE on the object's pixels (full coverage in the G-buffer) against a cached volpath
  reference (``reference.cache``), with the reference's own noise on the same pixels (from its halves),
  for the indirect sources ``traced`` (one-bounce gather, the stand-in until the radiance caches land)
  and ``path`` (path-traced gather: every bounce, what converged caches should give), plus the
  transmitted light alone (Figure 3 right) as EXR images beside the JSON;
- ``timing``: the translucent pass with ``--samples`` irradiance samples (default 20,000), after warm-up,
  and the first run (compile) separately;
- ``sweeps``: relMSE against optical thickness (sigma_t scaled) and albedo, at ``--sweep-res``.
"""
from __future__ import annotations

import argparse
import json
import re
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
SCENE = ROOT / "scenes" / "translucent.xml"
#: The creature's height (its thinnest extent), for "mean free paths across".
THICKNESS = 0.43


def _object_pixels(res, settings_kw, ref, *, scene_path=SCENE, visibility="shadowmap", repeats=3):
    import drjit as dr
    import reference
    from approx.gbuffer import render_gbuffer
    from approx.scene_data import SceneData
    from approx.shadowmap import build_shadow_maps
    from approx.translucent import TranslucentRenderer, TranslucentSettings
    scene = reference.load_scene(scene_path, res=(res, res))
    sd = SceneData.from_scene(scene)
    gb = render_gbuffer(sd)
    vis = build_shadow_maps(sd).visibility if visibility == "shadowmap" else None
    t0 = time.perf_counter()
    tr = TranslucentRenderer(sd, TranslucentSettings(**settings_kw), visibility=vis)
    setup = time.perf_counter() - t0
    t0 = time.perf_counter()
    tr.indirect_irradiance()
    indirect_s = time.perf_counter() - t0
    first = tr.render(gb)
    runs = [tr.render(gb) for _ in range(repeats)]
    r = runs[-1]
    img = gb.resolve(r.radiance)
    mask = gb.resolve(r.mask) > 0.999
    out = {"settings": settings_kw, "samples": tr.samples.count, "setup_s": setup, "indirect_precompute_s": indirect_s,
           "first_s": first.timings["total_s"], "warm_s": float(np.median([x.timings["total_s"] for x in runs])),
           "warm_splat_s": float(np.median([x.timings["splat_s"] for x in runs])),
           "stats": r.stats, "object_pixels": int(mask.sum()), "finite": bool(np.all(np.isfinite(img)))}
    if ref is not None:
        from matedit.metrics import relmse
        from reference.render import noise_relmse
        m3 = np.repeat(mask[..., None], 3, axis=2)
        out["relmse"] = relmse(img, ref.image, mask=mask)
        out["noise_relmse"] = noise_relmse(ref.half_a[m3], ref.half_b[m3], ref.image[m3],
                                           spp_a=ref.half_spp[0], spp_b=ref.half_spp[1])
        out["mean_test"] = img[mask].mean(axis=0).tolist()
        out["mean_ref"] = ref.image[mask].mean(axis=0).tolist()
    return out, img, mask


def _variant_scene(folder: Path, *, scale=None, albedo=None) -> Path:
    text = SCENE.read_text()
    text = text.replace('value="meshes/blob.ply"', f'value="{(SCENE.parent / "meshes" / "blob.ply").as_posix()}"')
    if scale is not None:
        text = re.sub(r'(<float name="scale" value=")[^"]*(")', rf'\g<1>{scale}\g<2>', text)
    if albedo is not None:
        text = re.sub(r'(<rgb name="albedo" value=")[^"]*(")', rf'\g<1>{albedo}, {albedo}, {albedo}\g<2>', text)
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / f"translucent_s{scale}_a{albedo}.xml"
    path.write_text(text)
    return path


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("-o", "--output", default="out/bench_translucent.json", help="JSON output")
    p.add_argument("--res", type=int, default=512, help="square resolution of the accuracy test")
    p.add_argument("--spp", type=int, default=512, help="reference samples per pixel (cached)")
    p.add_argument("--samples", type=int, default=20000, help="irradiance samples of the timing run")
    p.add_argument("--sweep-res", type=int, default=64, help="resolution of the sweeps (0: skip)")
    p.add_argument("--sweep-spp", type=int, default=256, help="reference spp of the sweeps")
    p.add_argument("--path-rays", type=int, default=64, help="rays per sample of the path-traced gather")
    args = p.parse_args(argv)

    import reference
    variant = reference.use_variant()
    from matedit.imageio import write_exr, write_json
    from matedit.provenance import provenance
    from reference.cache import cached_reference

    out_path = Path(args.output)
    out_path.parent.mkdir(parents=True, exist_ok=True)
    report = {"machine": provenance(variant), "scene": str(SCENE.relative_to(ROOT)), "res": args.res}

    ref = cached_reference(SCENE, "translucent", res=(args.res, args.res), spp=args.spp, progress=False)
    report["reference"] = {"spp": ref.spp, "noise_relmse_image": ref.noise_relmse}
    acc = {}
    for name, kw in (("traced", {"indirect": "traced"}),
                     ("path", {"indirect": "path", "indirect_rays": args.path_rays}),
                     ("none", {"indirect": "none"})):
        res, img, mask = _object_pixels(args.res, kw, ref)
        acc[name] = res
        write_exr(out_path.with_name(f"translucent_{name}.exr"), img)
        print(name, {k: res[k] for k in ("relmse", "noise_relmse", "warm_s")}, flush=True)
    write_exr(out_path.with_name("translucent_reference.exr"), ref.image)
    # Figure 3 right: the transmitted light alone -- the object's pixels, everything else black.
    m3 = np.repeat(mask[..., None], 3, axis=2)
    write_exr(out_path.with_name("transmitted_reference.exr"), np.where(m3, ref.image, 0.0).astype(np.float32))
    report["accuracy"] = acc

    timing, _, _ = _object_pixels(args.res, {"sample_count": args.samples, "indirect": "traced"}, None, repeats=5)
    report["timing"] = timing
    print("timing", {k: timing[k] for k in ("samples", "first_s", "warm_s", "warm_splat_s")}, flush=True)

    if args.sweep_res:
        sweeps = {"thickness": [], "albedo": []}
        folder = ROOT / ".cache" / "sweeps"
        for scale in (5, 12, 25, 50, 100):
            path = _variant_scene(folder, scale=scale)
            r = cached_reference(path, "translucent", res=(args.sweep_res,) * 2, spp=args.sweep_spp, progress=False)
            for indirect in ("traced", "path"):
                res, _, _ = _object_pixels(args.sweep_res, {"indirect": indirect, "indirect_rays": args.path_rays},
                                           r, scene_path=path, repeats=1)
                sweeps["thickness"].append({"mfp_across": THICKNESS * scale, "sigma_t": scale, "indirect": indirect,
                                            **{k: res[k] for k in ("relmse", "noise_relmse", "mean_test", "mean_ref",
                                                                   "finite", "samples")}})
                print("thickness", scale, indirect, res["relmse"], flush=True)
        for albedo in (0.5, 0.8, 0.9, 0.95, 0.99):
            path = _variant_scene(folder, albedo=albedo)
            r = cached_reference(path, "translucent", res=(args.sweep_res,) * 2, spp=args.sweep_spp, progress=False)
            for indirect in ("traced", "path"):
                res, _, _ = _object_pixels(args.sweep_res, {"indirect": indirect, "indirect_rays": args.path_rays},
                                           r, scene_path=path, repeats=1)
                sweeps["albedo"].append({"albedo": albedo, "indirect": indirect,
                                         **{k: res[k] for k in ("relmse", "noise_relmse", "mean_test", "mean_ref",
                                                                "finite", "samples")}})
                print("albedo", albedo, indirect, res["relmse"], flush=True)
        report["sweeps"] = sweeps
    write_json(out_path, report)
    print(f"wrote {out_path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
