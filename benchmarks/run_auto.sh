#!/usr/bin/env bash
# The default preset (relay with world_auto: the world guide only on frames that need it)
# against Mitsuba's path and the farm preset on every shared scene and door-gap, 3 seeds:
# issue #10's three target scenes at 30 s per method, the others at 15 s. About 75 minutes on
# 2 cores with the references (cached in $PSSFARM_DATA_DIR afterwards). Results in $OUT/<scene>/.
# ONLY="name ..." runs a subset (default: all). Run it on a quiet machine: the ratios are
# measured in one run, rung by rung.
set -euo pipefail
cd "$(dirname "$0")/.."
export DRJIT_LIBLLVM_PATH=${DRJIT_LIBLLVM_PATH:-/usr/lib/x86_64-linux-gnu/libLLVM.so.19.1}
P=.venv/bin/pssfarm
OUT=${OUT:-/tmp/auto-bench}
SH=../shared/scenes
M=path,farm,relay
# name  scene  resolution  seconds  extra arguments
RUNS=(
    "veach-ajar $SH/veach-ajar/scene.xml 160x90 30 --ref-spp 16384"
    "door-gap scenes/door-gap/scene.xml 320x180 30 --param frame=5"
    "staircase2 $SH/staircase2/scene.xml 320x180 30"
    "cornell-box $SH/cornell-box/scene.xml 128x128 15 --ref-spp 2048"
    "mitsuba-cbox $SH/mitsuba-cbox/scene.xml 128x128 15 --ref-spp 2048"
    "mitsuba-matpreview $SH/mitsuba-matpreview/scene.xml 171x128 15 --ref-spp 2048"
    "veach-mis $SH/veach-mis/scene.xml 160x90 15 --ref-spp 2048"
    "veach-bidir $SH/veach-bidir/scene.xml 128x128 15 --ref-spp 2048"
)
for run in "${RUNS[@]}"; do
    set -- $run
    name=$1 scene=$2 res=$3 seconds=$4
    shift 4
    if [ -n "${ONLY:-}" ] && [[ " $ONLY " != *" $name "* ]]; then continue; fi
    $P bench quality --scene "$scene" --seconds "$seconds" --res "$res" --methods $M --seeds 3 \
        --out "$OUT/$name" "$@"
done
