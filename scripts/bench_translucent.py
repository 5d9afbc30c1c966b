"""Benchmark of the translucent stage: accuracy against volpath, speed, and where the dipole fails.

    python scripts/bench_translucent.py -o out/bench_translucent.json [--res 512] [--spp 512] [--parts ...]

Writes JSON with
- ``accuracy``: relMSE on the object's pixels (full coverage in the G-buffer) against a cached volpath
  reference (``reference.cache``), with the reference's own noise on the same pixels (from its halves),
  for the translucent stage's indirect sources ``traced`` (one-bounce gather), ``path`` (path-traced
  gather: every bounce) and ``none``, plus the transmitted light alone (Figure 3 right) as EXR images;
- ``prc``: the PRC renderer's ``full`` (``--caches``) against the same reference (volpath's ``full`` and
  ``translucent`` are one render for a scene with media): object, near-object (pixels within ``res/12``
  of it) and rest-of-frame relMSE for the samples' indirect irradiance ``gather`` (final gather through the
  caches, the default), ``lookup`` and ``traced``, and ``gather`` without the object's light in the
  lumitexels, and ``gather`` with the samples lit by two bounces in the lumitexels every frame
  (``TranslucentSettings(feedback="two_bounce")``, instead of the previous frame's caches); with the timings of the
  translucent parts (after one warm edit of the floor);
- ``timing``: the translucent pass with ``--samples`` irradiance samples (default 20,000), after warm-up,
  and the first run (compile and view set-up) separately;
- ``edit``: the PRC warm edit (``set_material("floor", kd=...)`` then ``render("full")``) at ``--edit-res``
  (default 128 and 512) with ``--caches``, with the object and without it (the same scene, every translucent
  part switched off: the opaque warm edit), median of ``--edit-repeats`` edits after one warm-up edit, in wall
  and process (CPU, all threads) seconds, with the stage breakdown of the last edit;
- ``thin`` (``--thin-mfp``): where a thin creature's deficit goes -- the stage with each indirect source,
  shadow maps or exact rays, each thin-part term on and off, the PRC ``full`` with the terms on and off, and
  volpath's unscattered view transmittance (the scene with albedo 0) as a share of the object's mean;
- ``sweeps``: object relMSE against optical thickness (creature height in mean free paths, 0.5 to 50, by
  scaling sigma_t) and albedo (0.3 to 0.99), at ``--sweep-res``, per diffusion profile (every name in
  ``approx.settings.DIFFUSION_MODELS``, or ``--sweep-models``) and with / without the thin-part terms
  (``TranslucentSettings.view_transmittance`` and ``light_transmittance``), for the translucent stage with
  the path-traced gather and exact shadow rays (the profile apart from the irradiance) and the PRC ``full``
  (``--sweep-caches``); a chart ``<output>_sweeps.png`` of both sweeps (matplotlib, if installed).
"""
from __future__ import annotations

import argparse
import gc
import re
import sys
import time
from pathlib import Path

import numpy as np
from scipy.ndimage import binary_dilation

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import reference  # noqa: E402  (after the path: the checkout's packages)
from approx.gbuffer import render_gbuffer  # noqa: E402
from approx.prc import PRCRenderer  # noqa: E402
from approx.scene_data import SceneData  # noqa: E402
from approx.settings import DIFFUSION_MODELS, PRCSettings, TranslucentSettings  # noqa: E402
from approx.shadowmap import build_shadow_maps  # noqa: E402
from approx.translucent import TranslucentRenderer  # noqa: E402
from approx.translucent_transmittance import MediumTable  # noqa: E402
from matedit.core.imageio import write_exr, write_json  # noqa: E402
from matedit.core.metrics import relmse  # noqa: E402
from matedit.core.provenance import provenance  # noqa: E402
from reference.cache import cached_reference  # noqa: E402
from reference.render import noise_relmse  # noqa: E402

SCENE = ROOT / "scenes" / "translucent.xml"
#: The creature's height (its thinnest extent), for "mean free paths across".
THICKNESS = 0.43


def _object_pixels(res, settings_kw, ref, *, scene_path=SCENE, visibility="shadowmap", repeats=3):
    scene = reference.load_scene(scene_path, res=(res, res))
    sd = SceneData.from_scene(scene)
    gb = render_gbuffer(sd)
    ts = TranslucentSettings(**settings_kw)
    # The shadow maps as the renderers build them: with the translucent layer where lights see through.
    table = MediumTable(sd) if ts.light_transmittance else None
    vis = build_shadow_maps(sd, translucent=table).visibility if visibility == "shadowmap" else None
    t0 = time.perf_counter()
    tr = TranslucentRenderer(sd, ts, visibility=vis)
    setup = time.perf_counter() - t0
    t0 = time.perf_counter()
    tr.indirect_irradiance()
    indirect_s = time.perf_counter() - t0
    first = tr.render(gb).timings
    runs, cpu = [], []
    for _ in range(repeats):        # keep the timings only: results held alive would make every run allocate
        c0 = time.process_time()
        r = tr.render(gb)
        cpu.append(time.process_time() - c0)
        runs.append(r.timings)
    img = gb.resolve(r.radiance)
    mask = gb.resolve(r.mask) > 0.999
    out = {"settings": settings_kw, "samples": tr.samples.count, "setup_s": setup, "indirect_precompute_s": indirect_s,
           "first_s": first["total_s"], "warm_s": float(np.median([x["total_s"] for x in runs])),
           "warm_splat_s": float(np.median([x["splat_s"] for x in runs])),
           "warm_runs_s": [x["total_s"] for x in runs], "warm_process_s": float(np.median(cpu)),
           "stats": r.stats, "object_pixels": int(mask.sum()), "finite": bool(np.all(np.isfinite(img)))}
    if ref is not None:
        m3 = np.repeat(mask[..., None], 3, axis=2)
        out["relmse"] = relmse(img, ref.image, mask=mask)
        out["noise_relmse"] = noise_relmse(ref.half_a[m3], ref.half_b[m3], ref.image[m3],
                                           spp_a=ref.half_spp[0], spp_b=ref.half_spp[1])
        out["mean_test"] = img[mask].mean(axis=0).tolist()
        out["mean_ref"] = ref.image[mask].mean(axis=0).tolist()
    return out, img, mask


def _prc_full(res, ref, *, scene_path=SCENE, caches=PRCSettings.caches, lumitexel_size=PRCSettings.lumitexel_size,
              indirect="gather", object_light=True, feedback="previous", translucent_kw=None):
    """PRC ``full`` against ``ref``: object / near-object / rest relMSE, translucent timings."""
    scene = reference.load_scene(scene_path, res=(res, res))
    settings = PRCSettings(caches=caches, lumitexel_size=lumitexel_size, bounce_size=min(16, lumitexel_size))
    r = PRCRenderer(scene, prc=settings,
                    translucent=TranslucentSettings(indirect_with_caches=indirect, feedback=feedback,
                                                    **(translucent_kw or {})))
    if not object_light:
        r.add_translucent_light = lambda maps: maps
    t0 = time.perf_counter()
    out = r.render("full")
    cold = time.perf_counter() - t0
    r.set_material("floor", kd=[0.3, 0.3, 0.3])          # an edit: the warm path (re-shade, re-splat)
    t0 = time.perf_counter()
    out = r.render("full")
    warm = time.perf_counter() - t0
    tmask = out.channels["translucent_mask"]
    mask = tmask > 0.999
    near = binary_dilation(mask, iterations=max(2, res // 12)) & (tmask == 0)
    timings = r.timings()
    keys = [k for k in timings if k.startswith("translucent")] + ["reshade_lumitexels", "iterate_bounces"]
    return {"indirect": indirect, "object_light": object_light, "feedback": feedback, "caches": caches,
            "translucent": translucent_kw or {},
            "lumitexel_size": lumitexel_size, "relmse": relmse(out.image, ref.image, mask=mask),
            "relmse_near": relmse(out.image, ref.image, mask=near), "relmse_rest": relmse(out.image, ref.image, mask=~mask),
            "relmse_image": relmse(out.image, ref.image), "mean_test": out.image[mask].mean(axis=0).tolist(),
            "mean_ref": ref.image[mask].mean(axis=0).tolist(), "finite": bool(np.isfinite(out.image).all()),
            "cold_s": cold, "warm_s": warm,
            "timings": {k: {"first_s": timings[k]["first_s"], "last_s": timings[k]["last_s"]}
                        for k in keys if k in timings}}, out.image


def _warm_edits(res, *, caches=PRCSettings.caches, repeats=3, translucent=True, scene_path=SCENE):
    """Warm BRDF edits of the PRC ``full`` frame: the floor's kd, alternating, after a cold frame and one warm-up.

    ``translucent=False`` switches every translucent part off (:meth:`approx.translucent_gi.TranslucentGI.renderer`
    gives None): the opaque warm edit of the same scene, the baseline the object's extra cost is measured
    against. Returns wall and process seconds per edit (median and runs) and the last edit's stages.
    """

    scene = reference.load_scene(scene_path, res=(res, res))
    r = PRCRenderer(scene, prc=PRCSettings(caches=caches))
    if not translucent:
        r.translucent.renderer = lambda: None
    t0 = time.perf_counter()
    r.render("full")
    cold = time.perf_counter() - t0
    wall, cpu = [], []
    for i in range(repeats + 1):                       # edit 0: the warm-up
        w0, c0 = time.perf_counter(), time.process_time()
        r.set_material("floor", kd=[0.3, 0.3, 0.3] if i % 2 == 0 else [0.5, 0.45, 0.4])
        r.render("full")
        w1, c1 = time.perf_counter(), time.process_time()
        if i > 0:
            wall.append(w1 - w0)
            cpu.append(c1 - c0)
    stages = {k: round(v["last_s"], 4) for k, v in r.timings().items() if v.get("runs", 0) > 1}
    return {"res": res, "caches": caches, "translucent": translucent, "cold_s": cold,
            "wall_s": float(np.median(wall)), "process_s": float(np.median(cpu)), "wall_runs_s": wall,
            "process_runs_s": cpu, "last_stages_s": stages, "iterations": r.stats().get("iterations")}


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


#: The thin-part terms a sweep switches on and off together (TranslucentSettings fields).
THIN_TERMS = ("view_transmittance", "light_transmittance")


def _sweep_point(path, res_s, args, extra: dict, models, thin_variants) -> list[dict]:
    """One sweep point: per profile and with/without the thin-part terms, the translucent stage with the
    path-traced gather (the dipole alone, exact shadow rays) and the PRC ``full`` (the editor's frame)."""
    r = cached_reference(path, "translucent", res=(res_s, res_s), spp=args.sweep_spp, progress=False)
    rows = []
    for model in models:
        for thin in thin_variants:
            terms = {k: thin for k in THIN_TERMS}
            t0 = time.perf_counter()
            res, _, _ = _object_pixels(res_s, {"indirect": "path", "indirect_rays": args.path_rays, "model": model,
                                               **terms}, r, scene_path=path, visibility="exact", repeats=1)
            # "indirect" names the series in the report (matedit.app.report): the translucent stage with the
            # path-traced gather, and the PRC full frame (final gather through the caches).
            rows.append({**extra, "model": model, "thin_terms": thin, "indirect": "path", **{k: res[k] for k in (
                "relmse", "noise_relmse", "mean_test", "mean_ref", "finite", "samples")}})
            noise = res["noise_relmse"]
            res, _ = _prc_full(res_s, r, scene_path=path, caches=args.sweep_caches, lumitexel_size=16,
                               translucent_kw={"model": model, **terms})
            rows.append({**extra, "model": model, "thin_terms": thin, "indirect": "prc_gather", "noise_relmse": noise,
                         **{k: res[k] for k in ("relmse", "relmse_near", "relmse_rest", "mean_test", "mean_ref",
                                                "finite")}})
            for row in rows[-2:]:
                ratio = np.mean(row["mean_test"]) / max(np.mean(row["mean_ref"]), 1e-12)
                print("sweep", extra, model, "thin" if thin else "plain", row["indirect"],
                      f"relMSE {row['relmse']:.4f} mean/ref {ratio:.3f}", f"({time.perf_counter() - t0:.0f} s)",
                      flush=True)
    return rows


def run_sweeps(args) -> dict:
    """Object relMSE against optical thickness and albedo, per profile and with/without the thin-part terms."""
    models = [m for m in args.sweep_models.split(",")] if args.sweep_models else list(DIFFUSION_MODELS)
    thin_variants = {"both": (False, True), "on": (True,), "off": (False,)}[args.sweep_thin]
    folder = ROOT / ".cache" / "sweeps"
    res_s = args.sweep_res
    out = {"res": res_s, "spp": args.sweep_spp, "caches": args.sweep_caches, "models": models,
           "thin_terms": list(THIN_TERMS), "thickness": [], "albedo": []}
    mfps = [float(x) for x in args.sweep_mfp.split(",")]
    albedos = [float(x) for x in args.sweep_albedo.split(",")]
    total = len(mfps) + len(albedos)
    t0 = time.perf_counter()
    for i, mfp in enumerate(mfps):
        scale = round(mfp / THICKNESS, 4)
        print(f"sweep point {i + 1}/{total}: {mfp} mfp ({time.perf_counter() - t0:.0f} s)", flush=True)
        out["thickness"] += _sweep_point(_variant_scene(folder, scale=scale), res_s, args,
                                         {"mfp_across": mfp, "sigma_t": scale}, models, thin_variants)
    for i, albedo in enumerate(albedos):
        print(f"sweep point {len(mfps) + i + 1}/{total}: albedo {albedo} ({time.perf_counter() - t0:.0f} s)", flush=True)
        out["albedo"] += _sweep_point(_variant_scene(folder, albedo=albedo), res_s, args, {"albedo": albedo},
                                      models, thin_variants)
    out["seconds"] = time.perf_counter() - t0
    return out


def chart(sweeps: dict, path: Path) -> str:
    """relMSE against thickness and against albedo, a line per (profile, thin terms), one panel per series."""
    try:
        import matplotlib
        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        return "matplotlib is not installed: no chart"
    series = ("path", "prc_gather")
    titles = {"path": "translucent stage, path-traced gather", "prc_gather": "PRC full"}
    fig, axes = plt.subplots(2, 2, figsize=(12, 9), squeeze=False)
    for row, (sweep, key, label) in enumerate((("thickness", "mfp_across", "creature height (mean free paths)"),
                                               ("albedo", "albedo", "single-scattering albedo"))):
        for col, name in enumerate(series):
            ax = axes[row][col]
            rows = [r for r in sweeps[sweep] if r["indirect"] == name]
            for model in sweeps["models"]:
                for thin in (False, True):
                    pts = sorted((r[key], r["relmse"]) for r in rows if r["model"] == model and r["thin_terms"] == thin)
                    if pts:
                        x, y = zip(*pts)
                        ax.plot(x, y, "o-" if thin else "s--", label=f"{model}{' + thin terms' if thin else ''}")
            if sweep == "thickness":
                ax.set_xscale("log")
                ax.axhline(0.1, color="grey", lw=0.8, ls=":")
                ax.axvline(2.0, color="grey", lw=0.8, ls=":")
            ax.set_yscale("log")
            ax.set_xlabel(label)
            ax.set_ylabel("object relMSE vs volpath")
            ax.set_title(f"{sweep}: {titles[name]}")
            ax.grid(True, which="both", alpha=0.3)
            ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return str(path)


def run_thin_budget(args) -> list[dict]:
    """Where the object's deficit at a few mean free paths goes (part ``thin``), at ``--sweep-res``.

    Per ``--thin-mfp`` point: the translucent stage (path-traced / one-bounce / no indirect gather) with the
    shadow maps or exact shadow rays, each thin-part term on and off; the PRC ``full`` with the terms on and
    off; and volpath's unscattered view transmittance alone (the same scene with albedo 0: nothing scatters,
    so the object's pixels show the scene behind it through ``exp(-sigma_t chord)``) as a share of its
    object mean.
    """
    folder = ROOT / ".cache" / "sweeps"
    res_s = args.sweep_res
    out = []
    for mfp in (float(x) for x in args.thin_mfp.split(",")):
        scale = round(mfp / THICKNESS, 4)
        path = _variant_scene(folder, scale=scale)
        ref = cached_reference(path, "translucent", res=(res_s, res_s), spp=args.sweep_spp, progress=False)
        dark = cached_reference(_variant_scene(folder, scale=scale, albedo=0.0), "translucent", res=(res_s, res_s),
                                spp=args.sweep_spp, progress=False)
        rows = []
        for vis in ("shadowmap", "exact"):
            for indirect in ("path", "traced", "none"):
                for view_t, light_t in ((False, False), (True, False), (False, True), (True, True)):
                    if indirect != "path" and (view_t or light_t) and (view_t != light_t):
                        continue            # the single terms with the path-traced gather only
                    kw = {"indirect": indirect, "indirect_rays": args.path_rays, "view_transmittance": view_t,
                          "light_transmittance": light_t}
                    res, _, mask = _object_pixels(res_s, kw, ref, scene_path=path, visibility=vis, repeats=1)
                    row = {"series": "stage", "visibility": vis, "indirect": indirect, "view_transmittance": view_t,
                           "light_transmittance": light_t, "relmse": res["relmse"],
                           "mean_ratio": (np.array(res["mean_test"]) / np.array(res["mean_ref"])).tolist()}
                    rows.append(row)
                    print("thin", mfp, row, flush=True)
        for view_t, light_t in ((False, False), (True, False), (False, True), (True, True)):
            res, _ = _prc_full(res_s, ref, scene_path=path, caches=args.sweep_caches, lumitexel_size=16,
                               translucent_kw={"view_transmittance": view_t, "light_transmittance": light_t})
            row = {"series": "prc_gather", "view_transmittance": view_t, "light_transmittance": light_t,
                   "relmse": res["relmse"], "relmse_rest": res["relmse_rest"],
                   "mean_ratio": (np.array(res["mean_test"]) / np.array(res["mean_ref"])).tolist()}
            rows.append(row)
            print("thin", mfp, row, flush=True)
        share = (dark.image[mask].mean(axis=0) / ref.image[mask].mean(axis=0)).tolist()
        print("thin", mfp, "volpath unscattered view-transmittance share of the object mean", share, flush=True)
        out.append({"mfp_across": mfp, "sigma_t": scale, "res": res_s, "reference_spp": ref.spp,
                    "volpath_view_transmittance_share": share, "rows": rows})
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("-o", "--output", default="out/bench_translucent.json", help="JSON output")
    p.add_argument("--res", type=int, default=512, help="square resolution of the accuracy test")
    p.add_argument("--spp", type=int, default=512, help="reference samples per pixel (cached)")
    p.add_argument("--caches", type=int, default=PRCSettings.caches, help="radiance caches of the PRC accuracy test")
    p.add_argument("--samples", type=int, default=20000, help="irradiance samples of the timing run")
    p.add_argument("--sweep-res", type=int, default=64, help="resolution of the sweeps")
    p.add_argument("--sweep-spp", type=int, default=256, help="reference spp of the sweeps")
    p.add_argument("--sweep-caches", type=int, default=1500, help="radiance caches of the sweeps' PRC runs")
    p.add_argument("--path-rays", type=int, default=64, help="rays per sample of the path-traced gather")
    p.add_argument("--sweep-models", default="", help="profiles of the sweeps (comma-separated; default: every "
                   "name in approx.settings.DIFFUSION_MODELS)")
    p.add_argument("--sweep-thin", choices=("both", "on", "off"), default="both",
                   help="sweeps with and/or without the thin-part terms (view and light transmittance)")
    p.add_argument("--sweep-mfp", default="0.5,1,2,5,10,50", help="thickness sweep: creature height in mfp")
    p.add_argument("--sweep-albedo", default="0.3,0.5,0.8,0.95,0.99", help="albedo sweep")
    p.add_argument("--thin-mfp", default="2", help="points of the thin part (creature height in mfp)")
    p.add_argument("--edit-res", default="128,512", help="resolutions of the warm-edit part (comma-separated)")
    p.add_argument("--edit-repeats", type=int, default=3, help="timed warm edits (after one warm-up)")
    p.add_argument("--edit-variants", default="object,opaque", help="object (translucent on) and/or opaque")
    p.add_argument("--prc-variants", default="gather,gather_two_bounce,gather_no_object_light,lookup,traced",
                   help="comma-separated PRC full-frame variants of the prc part")
    p.add_argument("--parts", default="accuracy,prc,timing,sweeps",
                   help="comma-separated parts to run (default: accuracy,prc,timing,sweeps; also: edit, thin)")
    args = p.parse_args(argv)
    parts = set(args.parts.split(","))
    known = ("gather", "gather_two_bounce", "gather_no_object_light", "lookup", "traced")
    for tag in args.prc_variants.split(","):
        if tag not in known:
            p.error(f"--prc-variants: unknown variant '{tag}' (use {', '.join(known)})")

    variant = reference.use_variant()
    out_path = Path(args.output)
    out_path.parent.mkdir(parents=True, exist_ok=True)
    report = {"machine": provenance(variant), "scene": str(SCENE.relative_to(ROOT)), "res": args.res,
              "parts": sorted(parts)}

    if parts & {"accuracy", "prc"}:
        ref = cached_reference(SCENE, "translucent", res=(args.res, args.res), spp=args.spp, progress=False)
        report["reference"] = {"spp": ref.spp, "noise_relmse_image": ref.noise_relmse}
    if "accuracy" in parts:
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
    if "prc" in parts:
        runs = []
        variants = {"gather": {"indirect": "gather"},
                    "gather_two_bounce": {"indirect": "gather", "feedback": "two_bounce"},
                    "gather_no_object_light": {"indirect": "gather", "object_light": False},
                    "lookup": {"indirect": "lookup"}, "traced": {"indirect": "traced"}}
        for tag in args.prc_variants.split(","):
            kw = variants[tag]
            res, img = _prc_full(args.res, ref, caches=args.caches, **kw)
            res["variant"] = tag
            res["reference_spp"] = ref.spp
            runs.append(res)
            write_exr(out_path.with_name(f"prc_full_{tag}.exr"), img)
            print("prc", tag, {k: res[k] for k in ("relmse", "relmse_near", "relmse_rest", "cold_s", "warm_s")},
                  flush=True)
        report["prc"] = runs

    if "timing" in parts:
        timing, _, _ = _object_pixels(args.res, {"sample_count": args.samples, "indirect": "traced"}, None,
                                      repeats=7)
        report["timing"] = timing
        print("timing", {k: timing[k] for k in ("samples", "first_s", "warm_s", "warm_splat_s", "warm_process_s")},
              flush=True)

    if "edit" in parts:
        edits = []
        for res_e in (int(x) for x in args.edit_res.split(",")):
            for variant_e in args.edit_variants.split(","):
                row = _warm_edits(res_e, caches=args.caches, repeats=args.edit_repeats,
                                  translucent=variant_e == "object")
                edits.append(row)
                print("edit", {k: row[k] for k in ("res", "translucent", "wall_s", "process_s", "wall_runs_s")},
                      row["last_stages_s"], flush=True)
                gc.collect()
        report["edit"] = edits

    if "thin" in parts:
        report["thin"] = run_thin_budget(args)
    if "sweeps" in parts:
        report["sweeps"] = run_sweeps(args)
        report["sweeps"]["chart"] = chart(report["sweeps"], out_path.with_name(out_path.stem + "_sweeps.png"))
        print("chart", report["sweeps"]["chart"], flush=True)
    write_json(out_path, report)
    print(f"wrote {out_path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
