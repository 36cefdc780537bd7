#!/usr/bin/env bash
# The relay's equal-time runs that BENCHMARKS.md quotes (its 2026-12-16 sections), one after
# another: about 75 minutes on 2 cores, most of it the references (cached in $PSSFARM_DATA_DIR
# afterwards). Results land in /tmp/relay-bench/<name>/. Run it on a quiet machine.
set -euo pipefail
cd "$(dirname "$0")/.."
export DRJIT_LIBLLVM_PATH=${DRJIT_LIBLLVM_PATH:-/usr/lib/x86_64-linux-gnu/libLLVM.so.19.1}
P=.venv/bin/pssfarm
OUT=${OUT:-/tmp/relay-bench}
SH=../shared/scenes
ADAPTIVE='relay_adaptive:{"preset":"relay","adaptive":true}'
RR1='relay_rr1:{"preset":"relay","world_rr":1}'

# The three scenes of issue #10's targets, 30 s per method, 3 seeds.
$P bench quality --scene $SH/veach-ajar/scene.xml --seconds 30 --res 160x90 --ref-spp 16384 --methods path,relay \
    --variant "$ADAPTIVE" --variant "$RR1" --seeds 3 --out $OUT/veach-ajar
$P bench quality --scene $SH/staircase2/scene.xml --seconds 30 --res 320x180 --methods path,relay \
    --variant "$ADAPTIVE" --seeds 3 --out $OUT/staircase2
$P bench quality --scene scenes/door-gap/scene.xml --param frame=5 --seconds 30 --res 320x180 --methods path,relay \
    --variant "$ADAPTIVE" --seeds 3 --out $OUT/door-gap
# The other shared scenes, 15 s, against the farm preset too.
for s in "cornell-box 128x128" "veach-bidir 128x128" "veach-mis 160x90" "mitsuba-cbox 128x128" "mitsuba-matpreview 171x128"; do
    set -- $s
    $P bench quality --scene $SH/$1/scene.xml --seconds 15 --res $2 --ref-spp 2048 --methods path,farm,relay \
        --variant "$RR1" --seeds 3 --out $OUT/$1
done
$P bench throughput --scene $SH/veach-ajar/scene.xml --res 320x180 --spp 256 --repeats 2 --out $OUT/throughput-veach-ajar
