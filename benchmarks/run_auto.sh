#!/usr/bin/env bash
# The default preset (relay with world_auto: the world guide only on frames that need it)
# against Mitsuba's path and the farm preset on every shared scene and door-gap, 3 seeds:
# issue #10's three target scenes at 30 s per method, the others at 15 s. About 65 minutes on
# 2 cores with the references (cached in $PSSFARM_DATA_DIR afterwards). Results in $OUT/<scene>/.
# Run it on a quiet machine: the ratios are measured in one run, rung by rung.
set -euo pipefail
cd "$(dirname "$0")/.."
export DRJIT_LIBLLVM_PATH=${DRJIT_LIBLLVM_PATH:-/usr/lib/x86_64-linux-gnu/libLLVM.so.19.1}
P=.venv/bin/pssfarm
OUT=${OUT:-/tmp/auto-bench}
SH=../shared/scenes
M=path,farm,relay
$P bench quality --scene $SH/veach-ajar/scene.xml --seconds 30 --res 160x90 --ref-spp 16384 --methods $M \
    --seeds 3 --out $OUT/veach-ajar
$P bench quality --scene scenes/door-gap/scene.xml --param frame=5 --seconds 30 --res 320x180 --methods $M \
    --seeds 3 --out $OUT/door-gap
$P bench quality --scene $SH/staircase2/scene.xml --seconds 30 --res 320x180 --methods $M \
    --seeds 3 --out $OUT/staircase2
for s in "cornell-box 128x128" "mitsuba-cbox 128x128" "mitsuba-matpreview 171x128" "veach-mis 160x90" \
         "veach-bidir 128x128"; do
    set -- $s
    $P bench quality --scene $SH/$1/scene.xml --seconds 15 --res $2 --ref-spp 2048 --methods $M \
        --seeds 3 --out $OUT/$1
done
