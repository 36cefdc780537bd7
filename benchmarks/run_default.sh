#!/usr/bin/env bash
# The default preset (relay) against Mitsuba's path on every shared scene and ours (door-gap's
# is in run_relay.sh), issue #29's protocol: about 160 px wide at the scene's aspect, 20 s a
# method, 3 seeds, 4096-spp references (32768 where a 4096-spp reference's own noise is half of
# path's error or more: cornell-box, mitsuba-cbox). About 60 minutes on 2 cores with the references (cached in
# $PSSFARM_DATA_DIR afterwards). Results in benchmarks/results/default-vs-path/<scene>/;
# `benchmarks/summarize.py --block default-vs-path` makes BENCHMARKS.md's table of them.
# ONLY="name ..." runs a subset (default: all); VARIANT='NAME:JSON' adds a --variant method;
# METHODS=path,relay,path_again adds the run's null (path with its own seeds). Run it on a quiet machine: the ratios are
# measured in one run, rung by rung.
set -euo pipefail
cd "$(dirname "$0")/.."
export DRJIT_LIBLLVM_PATH=${DRJIT_LIBLLVM_PATH:-/usr/lib/x86_64-linux-gnu/libLLVM.so.19.1}
P=.venv/bin/pssfarm
OUT=${OUT:-benchmarks/results/default-vs-path}
SH=../shared/scenes
# name  scene  resolution  [reference spp]
RUNS=(
    "bathroom2 $SH/bathroom2/scene.xml 160x90"
    "cornell-box $SH/cornell-box/scene.xml 128x128 32768"
    "living-room-2 $SH/living-room-2/scene.xml 160x90"
    "mitsuba-cbox $SH/mitsuba-cbox/scene.xml 128x128 32768"
    "mitsuba-matpreview $SH/mitsuba-matpreview/scene.xml 171x128"
    "sponza $SH/sponza/scene.xml 160x90"
    "staircase2 $SH/staircase2/scene.xml 160x90"
    "torus $SH/torus/scene.xml 160x120"
    "veach-ajar $SH/veach-ajar/scene.xml 160x90"
    "veach-bidir $SH/veach-bidir/scene.xml 128x128"
    "veach-mis $SH/veach-mis/scene.xml 160x90"
    "sun-room scenes/sun-room/scene.xml 160x120"
)
for run in "${RUNS[@]}"; do
    set -- $run
    name=$1 scene=$2 res=$3 ref_spp=${4:-4096}
    if [ -n "${ONLY:-}" ] && [[ " $ONLY " != *" $name "* ]]; then continue; fi
    $P bench quality --scene "$scene" --seconds 20 --res "$res" --methods "${METHODS:-path,relay}" --seeds 3 \
        --ref-spp "$ref_spp" --out "$OUT/$name" ${VARIANT:+--variant "$VARIANT"}
done
