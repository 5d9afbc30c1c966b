#!/usr/bin/env python3
"""Benchmark of the reference renderer (reference/render.py), as JSON.

Measures, on one scene (default ``scenes/cornell.xml``) at one resolution (default 256x256):

1. **Throughput** (samples/s, samples = pixels x spp), warm: the depth-splitting integrator, which renders
   every stage (direct, indirect1, indirect, full) in one pass, and Mitsuba's built-in ``path`` at
   ``max_depth`` 2, 3 and -1 for comparison. Each is run once untimed (``first_run_s``: tracing + kernel
   compilation, or its load from Dr.Jit's disk cache) and then ``--passes`` times with distinct seeds.
2. **Compile time, cold**: a child process with an empty Dr.Jit kernel cache (a fresh ``$HOME``) renders
   one depth-split pass; its first pass against its second is the true first-run compile cost
   (``--no-cold`` skips it).
3. **Converged full reference**: progressive ``full`` render until the noise estimate from the halves
   drops below ``--target`` (default 1e-4) or ``--max-spp`` is reached; spp and seconds. If the target is
   not reached, ``spp_for_target_est`` extrapolates with noise ~ 1/spp.

Usage::

    scripts/bench_reference.py [-o bench.json] [--res 256x256] [--max-spp 16384] [--passes 5]
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

_COLD_CHILD = r"""
import json, sys, time
import numpy as np
import reference
reference.use_variant(sys.argv[3] or None)
import mitsuba as mi
scene = reference.load_scene(sys.argv[1], res=tuple(int(v) for v in sys.argv[2].split("x")))
integrator = mi.load_dict({"type": "depthsplit"})
times = []
for seed in range(2):
    t0 = time.perf_counter()
    np.array(integrator.render(scene, seed=seed, spp=int(sys.argv[4])))
    times.append(time.perf_counter() - t0)
print(json.dumps({"first_pass_s": times[0], "second_pass_s": times[1]}))
"""


def _time_integrator(mi, dr, np, scene, integrator, spp, passes):
    """(first_run_s, [warm pass seconds]) for integrator.render at spp, seeds 0..passes."""
    times = []
    for seed in range(passes + 1):
        t0 = time.perf_counter()
        img = integrator.render(scene, seed=seed, spp=spp)
        dr.eval(img)
        dr.sync_thread()
        np.asarray(img)
        times.append(time.perf_counter() - t0)
    return times[0], times[1:]


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    p.add_argument("scene", nargs="?", default=str(ROOT / "scenes" / "cornell.xml"), help="scene XML")
    p.add_argument("-o", "--output", default=None, help="JSON output file (default: stdout)")
    p.add_argument("--res", default="256x256", metavar="WxH", help="film size")
    p.add_argument("--spp", type=int, default=16, help="samples per pixel of one timed pass")
    p.add_argument("--passes", type=int, default=5, help="timed warm passes per integrator")
    p.add_argument("--max-spp", type=int, default=16384, help="spp cap of the converged full reference")
    p.add_argument("--pass-spp", type=int, default=32, help="pass size of the converged full reference")
    p.add_argument("--target", type=float, default=1e-4, help="noise relMSE of a converged reference")
    p.add_argument("--variant", default=None, help="Mitsuba variant (default: $MATEDIT_VARIANT or llvm_ad_rgb)")
    p.add_argument("--no-cold", action="store_true", help="skip the cold-compile measurement")
    p.add_argument("--no-converge", action="store_true", help="skip the converged full reference")
    args = p.parse_args(argv)

    import drjit as dr
    import mitsuba as mi
    import numpy as np

    import reference
    from matedit.core.provenance import provenance
    from reference.integrators import INTEGRATOR_VERSION
    from reference.render import ReferenceSettings, render_reference
    from reference.scene import parse_resolution, scene_hash

    variant = reference.use_variant(args.variant)
    res = parse_resolution(args.res)
    scene = reference.load_scene(args.scene, res=res)
    pixels = res[0] * res[1]
    out = {
        "benchmark": "reference", "scene": str(args.scene), "scene_hash": scene_hash(args.scene),
        "resolution": list(res), "integrator_version": INTEGRATOR_VERSION,
        "machine": {**provenance(variant), "cpu_count": os.cpu_count(), "drjit_threads": dr.thread_count()},
        "throughput": {},
    }

    # 1. Warm throughput per integrator.
    candidates = {
        "depthsplit (all stages)": {"type": "depthsplit"},
        "path max_depth=2 (direct)": {"type": "path", "max_depth": 2},
        "path max_depth=3 (direct+indirect1)": {"type": "path", "max_depth": 3},
        "path max_depth=-1 (full)": {"type": "path", "max_depth": -1},
    }
    for name, spec in candidates.items():
        first, warm = _time_integrator(mi, dr, np, scene, mi.load_dict(spec), args.spp, args.passes)
        warm_s = float(np.mean(warm))
        out["throughput"][name] = {
            "spp_per_pass": args.spp, "first_run_s": first, "warm_pass_s": warm_s,
            "warm_pass_s_min": float(np.min(warm)), "samples_per_s": pixels * args.spp / warm_s,
        }
        print(f"{name}: {pixels * args.spp / warm_s / 1e6:.2f} Msamples/s (first run {first:.2f} s)",
              file=sys.stderr)

    # 2. Cold compile (fresh Dr.Jit disk cache in a child process).
    if not args.no_cold:
        with tempfile.TemporaryDirectory() as home:
            env = {**os.environ, "HOME": home, "PYTHONPATH": str(ROOT)}
            proc = subprocess.run([sys.executable, "-c", _COLD_CHILD, str(args.scene), f"{res[0]}x{res[1]}",
                                   variant, str(args.spp)], capture_output=True, text=True, env=env,
                                  check=False)
        if proc.returncode == 0:
            cold = json.loads(proc.stdout.strip().splitlines()[-1])
            cold["compile_s_est"] = cold["first_pass_s"] - cold["second_pass_s"]
            out["cold_compile"] = cold
            print(f"cold first pass {cold['first_pass_s']:.2f} s vs warm {cold['second_pass_s']:.2f} s",
                  file=sys.stderr)
        else:
            out["cold_compile"] = {"error": proc.stderr.strip().splitlines()[-1] if proc.stderr else "failed"}

    # 3. Converged full reference.
    if not args.no_converge:
        settings = ReferenceSettings(spp=args.max_spp, pass_spp=args.pass_spp, target_noise_relmse=args.target)
        r = render_reference(scene, "full", settings, progress=True)
        reached = r.noise_relmse < args.target
        out["converged_full"] = {
            "target_noise_relmse": args.target, "reached": reached, "spp": r.spp,
            "noise_relmse": r.noise_relmse, "seconds": r.timings["total_s"], "timings": r.timings,
            "spp_for_target_est": r.spp if reached else int(round(r.spp * r.noise_relmse / args.target)),
        }
        if not reached:
            out["converged_full"]["seconds_for_target_est"] = (
                out["converged_full"]["spp_for_target_est"] * pixels / r.timings["samples_per_s"])
        print(f"full: noise {r.noise_relmse:.2e} after {r.spp} spp, {r.timings['total_s']:.1f} s"
              f"{'' if reached else ' (target not reached)'}", file=sys.stderr)

    text = json.dumps(out, indent=2, default=float)
    if args.output:
        from matedit.core.imageio import write_json
        write_json(args.output, out)
    else:
        print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
