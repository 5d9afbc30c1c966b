#!/bin/sh
# The benchmarks of record, one after another on an otherwise idle machine (timings are only comparable
# that way). Writes JSON into docs/benchmarks/ and the 256x256 report into out/report/. About 90 minutes.
set -e
cd "$(dirname "$0")/.."
scripts/setup
PY=.venv/bin/python
mkdir -p docs/benchmarks
$PY scripts/bench_prc.py --sections speed,accuracy,speedup --res 512 --caches 12000,60000 \
    --scenes scenes/cornell.xml,scenes/bunny.xml,scenes/gallery.xml -o docs/benchmarks/bench_prc.json
$PY scripts/profile_prc.py --res 512 --caches 12000 -o docs/benchmarks/profile_prc.json
$PY scripts/bench_prc.py --sections sweeps --sweeps alpha,caches,lumitexel_size --sweep-res 128 --sweep-spp 1024 \
    -o docs/benchmarks/bench_prc_sweeps.json
$PY scripts/bench_edit.py -o docs/benchmarks/bench_edit_direct.json
$PY scripts/bench_translucent.py --res 512 --parts timing,edit --edit-res 512 -o docs/benchmarks/bench_translucent_timing.json
$PY scripts/bench_translucent.py --res 256 --spp 1024 --caches 12000 --parts accuracy,prc,sweeps \
    -o docs/benchmarks/bench_translucent_256.json
# The 512x512 object error against a 1024-spp volpath (the reference alone is about 20 minutes).
$PY scripts/bench_translucent.py --res 512 --spp 1024 --caches 12000 --parts prc --prc-variants gather \
    -o docs/benchmarks/bench_translucent_512.json
$PY -m matedit.app.cli bench scenes/cornell.xml -o docs/benchmarks/matedit_bench.json
# The report: first run generates what is missing, the timed second run recomputes every section with the
# references cached (the issue's "<= 15 minutes with cached references").
/usr/bin/time -v $PY -m matedit.app.cli report scenes/cornell.xml scenes/bunny.xml scenes/translucent.xml scenes/gallery.xml -o out/report \
    --no-progress 2> docs/benchmarks/report_time_first.txt
/usr/bin/time -v $PY -m matedit.app.cli report scenes/cornell.xml scenes/bunny.xml scenes/translucent.xml scenes/gallery.xml -o out/report \
    --recompute --no-progress 2> docs/benchmarks/report_time.txt
$PY scripts/make_docs.py
