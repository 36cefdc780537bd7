"""What Mitsuba builds on an emitter's first sampling call, built before a kernel is recorded.

An area light whose radiance is a texture (a lamp shade, a screen: the emitter has the
``SpatiallyVarying`` flag) samples its points by that texture, and Mitsuba 3.9 builds the
texture's sampling distribution lazily, on the first ``sample_direction`` or ``pdf_direction``
call. Made inside a frozen recording (``dr.freeze``), it is not among the recording's inputs,
and Dr.Jit refuses it: "The frozen function included a virtual function call involving variable
s... no such object instance was found in the function's inputs". Every tile of such a scene then
traced its kernel anew. One eager call per such emitter, before the first recording, builds it
where the recording finds it (``tests/worker/test_recording.py``).
"""

from __future__ import annotations

import drjit as dr
import mitsuba as mi


def build_emitter_sampling(scene: mi.Scene) -> int:
    """Sample (and evaluate the density of) each spatially varying emitter once, eagerly, from
    the scene's centre; returns how many there were. The values are thrown away."""
    varying = [e for e in scene.emitters() if mi.has_flag(e.flags(), mi.EmitterFlags.SpatiallyVarying)]
    if not varying:
        return 0
    it = dr.zeros(mi.Interaction3f, 1)
    it.p = mi.Point3f(scene.bbox().center())
    outputs = []
    for emitter in varying:
        ds, weight = emitter.sample_direction(it, mi.Point2f(0.5, 0.5), True)
        outputs += [weight, emitter.pdf_direction(it, ds, True)]
    dr.eval(*outputs)  # (one launch for all of them)
    return len(varying)
