#!/bin/sh
# The benchmarks of record on a CUDA GPU (MATEDIT_VARIANT=cuda_ad_rgb), JSON out: what issue #14 asks of a
# GPU when one is lent ("512^2, 12k caches, warm >= 30 fps"). CI never runs this (no GPU there).
#
#   scripts/bench_gpu.sh [OUTDIR]            (default docs/benchmarks/gpu)
#
# Needs Python with this repository's packages (scripts/setup, or wheels installed by the caller: on a bare
# machine without network, `pip download` mitsuba/drjit/numpy/scipy/... for its Python beforehand and
# install them with --no-index, then run with PY=python3). Steps, each one JSON:
#   1. a cuda_ad_rgb smoke test: the tests/ copies parametrised over both variants (the PRC and lumitexel
#      ones), so what breaks on CUDA shows first;
#   2. bench_prc.py speed at 512^2, 12k and 60k caches (cold start, warm re-render, peak RSS);
#   3. profile_prc.py at 512^2, 12k caches (warm edits per kernel);
#   4. matedit bench on cornell with the equal-error speedups.
set -eu
cd "$(dirname "$0")/.."
OUTDIR=${1:-docs/benchmarks/gpu}
PY=${PY:-.venv/bin/python}
export MATEDIT_VARIANT=cuda_ad_rgb PYTHONUNBUFFERED=1
mkdir -p "$OUTDIR"
$PY - <<'PYEOF'
import drjit as dr, mitsuba as mi
mi.set_variant("cuda_ad_rgb")
print("cuda_ad_rgb ok:", dr.sum(dr.arange(mi.Float, 10))[0] == 45.0)
PYEOF
$PY -m pytest -q -p no:cacheprovider -k cuda tests/test_prc.py tests/test_lumitexel.py tests/test_splat.py \
    tests/test_preconvolve.py 2>&1 | tee "$OUTDIR/tests_cuda.txt" || true
$PY scripts/bench_prc.py --sections speed --res 512 --caches 12000,60000 -o "$OUTDIR/bench_prc_speed.json"
$PY scripts/profile_prc.py --res 512 --caches 12000 -o "$OUTDIR/profile_prc.json"
$PY -m matedit.app.cli bench scenes/cornell.xml --res 512x512 --caches 12000 --converged-spp 4096 \
    -o "$OUTDIR/matedit_bench.json" --overwrite
$PY - "$OUTDIR/bench_prc_speed.json" <<'PYEOF'
import json, sys
for r in json.load(open(sys.argv[1]))["speed"]:
    print(f"{r['caches']} caches: cold {r['cold_s'] + r['first_render_s']:.2f} s, warm {r['warm_median_s']:.4f} s "
          f"= {1.0 / r['warm_median_s']:.1f} fps (target >= 30 fps at 12k)")
PYEOF
