"""Benchmark of the diffusion profiles on isolated translucent objects against Mitsuba volpath.

    python scripts/bench_profiles.py [-o docs/benchmarks/translucent_profiles.json] [--res 64] [--spp 256]

Renders objects of the bundled creature's medium (``sigma_t`` 100 per unit, isotropic phase, ``null``
boundary: eta = 1) with nothing else in the scene, under one point light:
- ``slab_normal`` / ``slab_oblique``: the top face of a thick slab (80 x 80 x 40 mean free paths) seen from
  far above, the light 30 mfp above its centre or 30 mfp away at 60 degrees from the normal;
- ``sphere_view`` / ``sphere_45`` / ``sphere_90``: a sphere 20 mfp in radius, the light along the view or at
  45 / 90 degrees to it;
for albedo triples (one per RGB channel: a sweep 0.3 .. 0.95 and the scene's 0.96 / 0.99 / 0.975). Volpath
renders each twice, in full and with ``max_depth = 2``: in Mitsuba 3's volpath the depth grows at medium
scattering events and at non-null BSDF samples only (``src/integrators/volpath.cpp``), and a point light is
reached by emitter sampling only, so through a ``null`` boundary ``max_depth = 2`` is exactly the light that
scattered once (next-event estimation at the first scattering), and ``full - single`` the multiply scattered
light. Each profile (:data:`approx.dipole.MODELS`) renders the translucent stage (``indirect = none``, exact
shadow rays) with its single-scattering term computed apart (``TranslucentResult.single``), and the report
gives, per configuration, channel and profile, on the object's fully covered pixels:
- ``mean_ratio`` / ``relmse`` of the multiple-scattering profile alone and of profile + single scattering
  (``+ss``) against volpath full;
- ``ms_mean_ratio`` / ``ms_relmse``: the profile against volpath's multiply scattered light (full - single);
- ``ss_mean_ratio`` / ``ss_relmse``: the single-scattering term against volpath ``max_depth = 2``;
- ``default``: each model with its default single scattering (:data:`approx.settings.SINGLE_SCATTERING_DEFAULT`).
Volpath images are cached under ``.cache/bench_profiles`` (keyed by the scene text, spp and seed). Progress
lines go to stderr.
"""
from __future__ import annotations

import argparse
import hashlib
import math
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import drjit as dr  # noqa: E402
import mitsuba as mi  # noqa: E402

import reference  # noqa: E402  (after the path: the checkout's packages)
from approx import dipole  # noqa: E402
from approx.gbuffer import render_gbuffer  # noqa: E402
from approx.irradiance_samples import exact_visibility_fn  # noqa: E402
from approx.scene_data import SceneData  # noqa: E402
from approx.settings import SINGLE_SCATTERING_DEFAULT, TranslucentSettings  # noqa: E402
from approx.translucent import TranslucentRenderer  # noqa: E402
from matedit.core.imageio import write_json  # noqa: E402
from matedit.core.metrics import relmse  # noqa: E402
from matedit.core.provenance import provenance  # noqa: E402

SIGMA_T = 100.0
ALBEDO_SETS = {"scene": (0.96, 0.99, 0.975), "sweep_high": (0.8, 0.9, 0.95), "sweep_low": (0.3, 0.5, 0.7)}
CONFIGS = ("slab_normal", "slab_oblique", "sphere_view", "sphere_45", "sphere_90")
CACHE = ROOT / ".cache" / "bench_profiles"


def _log(msg: str) -> None:
    print(f"[bench_profiles {time.strftime('%H:%M:%S')}] {msg}", file=sys.stderr, flush=True)


def scene_xml(config: str, albedo, res: int, spp: int, max_depth: int = -1) -> str:
    """Mitsuba scene of one isolated object (module docstring)."""
    if config.startswith("slab"):
        half = 0.25                                  # the camera sees [-0.25, 0.25]^2 of the top face
        dist = 8.0
        fov = 2 * math.degrees(math.atan(half / dist))
        origin, target = (0, 0, dist), (0, 0, 0)
        theta = 0.0 if config == "slab_normal" else math.radians(60.0)
        light = (0.3 * math.sin(theta), 0.0, 0.3 * math.cos(theta))
        shape = ('<shape type="cube"><transform name="to_world"><scale x="0.4" y="0.4" z="0.2"/>'
                 '<translate z="-0.2"/></transform>')
    else:
        radius, dist = 0.2, 1.0
        fov = 2 * math.degrees(math.atan(radius * 1.1 / math.sqrt(dist * dist - radius * radius)))
        origin, target = (0, 0, dist), (0, 0, 0)
        theta = math.radians({"sphere_view": 0.0, "sphere_45": 45.0, "sphere_90": 90.0}[config])
        light = (2.0 * math.sin(theta), 0.0, 2.0 * math.cos(theta))
        shape = f'<shape type="sphere"><float name="radius" value="{radius}"/>'
    a = ", ".join(f"{v:.6g}" for v in albedo)
    return f"""<scene version="3.0.0">
 <integrator type="volpath"><integer name="max_depth" value="{max_depth}"/></integrator>
 <sensor type="perspective"><float name="fov" value="{fov:.8g}"/>
  <transform name="to_world"><lookat origin="{origin[0]}, {origin[1]}, {origin[2]}" target="{target[0]}, {target[1]}, {target[2]}" up="0, 1, 0"/></transform>
  <sampler type="independent"><integer name="sample_count" value="{spp}"/></sampler>
  <film type="hdrfilm"><integer name="width" value="{res}"/><integer name="height" value="{res}"/><rfilter type="box"/></film></sensor>
 <emitter type="point"><point name="position" x="{light[0]:.8g}" y="{light[1]:.8g}" z="{light[2]:.8g}"/><rgb name="intensity" value="1"/></emitter>
 {shape}<bsdf type="null"/>
  <medium type="homogeneous" name="interior"><rgb name="albedo" value="{a}"/><rgb name="sigma_t" value="1"/>
  <float name="scale" value="{SIGMA_T}"/><phase type="isotropic"/></medium></shape></scene>"""


def volpath(xml: str, seed: int) -> np.ndarray:
    """Volpath image of a scene text (cached by text and seed)."""
    CACHE.mkdir(parents=True, exist_ok=True)
    key = hashlib.sha256(f"{xml}\nseed={seed}\nmitsuba={mi.__version__}".encode()).hexdigest()[:20]
    path = CACHE / f"{key}.npy"
    if path.exists():
        return np.load(path)
    scene = mi.load_string(xml, optimize=False)
    img = np.array(mi.render(scene, seed=seed), dtype=np.float64)[..., :3]
    np.save(path, img)
    return img


def _channel_stats(test, ref, mask) -> tuple[list, list]:
    """Per channel: object-mean ratio and relMSE on the object pixels."""
    ratio, err = [], []
    for c in range(3):
        t, r = test[..., c], ref[..., c]
        ratio.append(float(t[mask].mean() / max(r[mask].mean(), 1e-30)))
        scale = 1.0 / max(r[mask].mean(), 1e-30)      # relMSE's epsilon then acts at the same relative level
        err.append(relmse(np.repeat((t * scale)[..., None], 3, 2), np.repeat((r * scale)[..., None], 3, 2),
                          mask=mask))
    return ratio, err


def _model_key(key: str) -> tuple:
    """``"burley"`` -> (burley, exact); ``"jensen/profile"`` -> (jensen, profile): a model and its incidence
    weighting (``TranslucentSettings.incidence``)."""
    model, _, incidence = key.partition("/")
    return model, incidence or "exact"


def run_config(config: str, albedo_sets, res: int, spp: int, seed: int, models, folder: Path) -> list:
    """Rows of one geometry: per albedo set, every model against volpath (full and single).

    One renderer per model is built for the first albedo set (put the highest first: its profile reach is
    the longest) and the others are albedo edits of it (:meth:`TranslucentRenderer.set_medium`: data only).
    """
    folder.mkdir(parents=True, exist_ok=True)
    refs = []
    for albedo in albedo_sets:
        t0 = time.perf_counter()
        full = volpath(scene_xml(config, albedo, res, spp), seed)
        single = volpath(scene_xml(config, albedo, res, spp, max_depth=2), seed)
        refs.append((full, single, time.perf_counter() - t0))
        _log(f"{config} albedo {albedo}: volpath {refs[-1][2]:.1f} s")
    path = folder / f"{config}.xml"
    path.write_text(scene_xml(config, albedo_sets[0], res, spp))
    sd = SceneData.from_scene(reference.load_scene(path))
    gb = render_gbuffer(sd)
    vis = exact_visibility_fn(sd.scene)
    rows = [{"config": config, "albedo": list(a), "reference_s": ref[2], "models": {}}
            for a, ref in zip(albedo_sets, refs)]
    for key in models:
        model, incidence = _model_key(key)
        t1 = time.perf_counter()
        # Single scattering as the model renders it (the incidence weights assume the model's own choice):
        # for a model without it, "ss" is zero and "+ss" is the model itself.
        tr = TranslucentRenderer(sd, TranslucentSettings(model=model, indirect="none", incidence=incidence,
                                                         seed=seed), visibility=vis)
        setup_s = time.perf_counter() - t1
        for albedo, (full, single, _), row in zip(albedo_sets, refs, rows):
            t1 = time.perf_counter()
            tr.set_medium(tr.objects[0].object_id, albedo=albedo)
            r = tr.render(gb)
            ms = np.asarray(gb.resolve(r.multiple), dtype=np.float64).reshape(res, res, 3)
            ss = np.asarray(gb.resolve(r.single), dtype=np.float64).reshape(res, res, 3)
            mask = np.asarray(gb.resolve(dr.select(r.mask, 1.0, 0.0))).reshape(res, res) > 0.999
            out = {"samples": tr.samples.count, "object_pixels": int(mask.sum()), "setup_s": setup_s}
            out["mean_ratio"], out["relmse"] = _channel_stats(ms, full, mask)
            out["+ss_mean_ratio"], out["+ss_relmse"] = _channel_stats(ms + ss, full, mask)
            out["ms_mean_ratio"], out["ms_relmse"] = _channel_stats(ms, full - single, mask)
            out["ss_mean_ratio"], out["ss_relmse"] = _channel_stats(ss, single, mask)
            out["default_single"] = SINGLE_SCATTERING_DEFAULT[model]
            out["incidence"] = incidence
            pre = "+ss_" if out["default_single"] else ""
            out["default_mean_ratio"], out["default_relmse"] = out[f"{pre}mean_ratio"], out[f"{pre}relmse"]
            out["render_s"] = time.perf_counter() - t1
            row["models"][key] = out
            row["volpath_single_share"] = [float(single[mask, c].mean() / full[mask, c].mean()) for c in range(3)]
            _log(f"{config} albedo {albedo} {key}: default mean ratio "
                 f"{np.round(out['default_mean_ratio'], 3).tolist()} relMSE "
                 f"{np.round(out['default_relmse'], 4).tolist()}")
    return rows


def summarize(rows, models) -> dict:
    """Per model: mean |1 - mean ratio| and mean relMSE over configs and channels, with its default single."""
    out = {}
    for model in models:
        for key in ("", "+ss", "default"):
            pre = f"{key}_" if key else ""
            ratios = np.array([r["models"][model][f"{pre}mean_ratio"] for r in rows])
            errs = np.array([r["models"][model][f"{pre}relmse"] for r in rows])
            out[f"{model}{key and ' ' + key}"] = {"mean_abs_bias": float(np.mean(np.abs(ratios - 1))),
                                                   "mean_relmse": float(np.mean(errs)),
                                                   "worst_bias": float(np.max(np.abs(ratios - 1))),
                                                   "ms_mean_abs_bias": float(np.mean(np.abs(np.array(
                                                       [r["models"][model]["ms_mean_ratio"] for r in rows]) - 1)))}
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("-o", "--out", default=str(ROOT / "docs" / "benchmarks" / "translucent_profiles.json"))
    p.add_argument("--res", type=int, default=64, help="image size (square)")
    p.add_argument("--spp", type=int, default=256, help="volpath samples per pixel")
    p.add_argument("--seed", type=int, default=1, help="seed of volpath and of the sample placement")
    p.add_argument("--configs", nargs="+", default=list(CONFIGS), choices=CONFIGS)
    p.add_argument("--albedos", nargs="+", default=list(ALBEDO_SETS), choices=list(ALBEDO_SETS))
    keys = list(dipole.MODELS) + [f"{m}/profile" for m in dipole.MODELS]
    p.add_argument("--models", nargs="+", default=list(dipole.MODELS) + ["jensen/profile", "burley/profile"],
                   choices=keys, help="models, each with the incidence weights (exact) or, as MODEL/profile, "
                   "without them (the classical use of the profile)")
    args = p.parse_args(argv)
    variant = reference.use_variant()
    t0 = time.perf_counter()
    rows = []
    sets = sorted((ALBEDO_SETS[k] for k in args.albedos), key=max, reverse=True)   # longest reach first
    for config in args.configs:
        rows += run_config(config, sets, args.res, args.spp, args.seed, args.models, CACHE / "scenes")
    report = {"machine": provenance(variant), "res": args.res, "spp": args.spp, "seed": args.seed,
              "sigma_t": SIGMA_T, "albedo_sets": {k: ALBEDO_SETS[k] for k in args.albedos},
              "total_reflectance": {m: {str(a): float(dipole.total_reflectance(SIGMA_T, a, _model_key(m)[0]))
                                        for a in sorted({v for k in args.albedos for v in ALBEDO_SETS[k]})}
                                    for m in args.models},
              "rows": rows, "summary": summarize(rows, args.models), "seconds": time.perf_counter() - t0}
    write_json(args.out, report)
    _log(f"wrote {args.out} in {report['seconds']:.0f} s")
    for k, v in report["summary"].items():
        _log(f"{k:16s} bias {v['mean_abs_bias']:.3f} (worst {v['worst_bias']:.3f}) relMSE {v['mean_relmse']:.4f} "
             f"ms bias {v['ms_mean_abs_bias']:.3f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
