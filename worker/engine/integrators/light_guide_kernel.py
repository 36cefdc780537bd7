"""The light guide inside the kernel: emitter selection per cell, and its density for MIS.

The Dr.Jit twin of ``worker.engine.guiding.light_guide`` (its NumPy ``sample`` is the reference,
tested). It replaces ``Scene.sample_emitter_direction`` and ``Scene.pdf_emitter_direction``,
which select emitters by the scene's fixed weights, with the same steps taken with the
cell's probabilities: choose the emitter with the first number (alias table), reuse what is
left of that number and the second one to sample a point on it, divide by both densities (the
kernel tests visibility afterwards, as it does for the scene's own selection).
"""

from __future__ import annotations

from dataclasses import dataclass

import drjit as dr
import mitsuba as mi
import numpy as np

from worker.engine.integrators.alias_kernel import alias_pick


@dataclass(frozen=True)
class EmitterTable:
    """A scene's emitters as the kernel finds them, read once per scene (a readback from the
    device): an emitter pointer array holds each emitter's Dr.Jit registry id, and
    ``light_of_id`` maps an id back to the emitter's index in ``scene.emitters()`` (the count,
    i.e. "none", for id 0 and for ids of other scenes' emitters)."""

    emitters: object          # mi.EmitterPtr of scene.emitters_dr()
    light_of_id: np.ndarray   # (largest id + 1,) uint32

    @classmethod
    def of(cls, scene) -> "EmitterTable":
        emitters = scene.emitters_dr()
        ids = np.array(dr.reinterpret_array(mi.UInt32, emitters), dtype=np.int64)
        light_of_id = np.full(int(ids.max()) + 1, len(ids), dtype=np.uint32)
        light_of_id[ids] = np.arange(len(ids), dtype=np.uint32)
        return cls(emitters, light_of_id)


def kernel_inputs(table: EmitterTable, arrays, keep_alive: list, to_float, to_uint) -> dict:
    """The entries ``pss_guided.sample_guided(world=...)`` reads for light selection."""
    return {
        "light_count": arrays.count,
        "light_prob": to_float(arrays.prob, keep_alive),
        "light_threshold": to_float(arrays.threshold, keep_alive),
        "light_alias": to_uint(arrays.alias, keep_alive),
        "light_of_id": to_uint(table.light_of_id, keep_alive),
        "light_ids_max": len(table.light_of_id) - 1,
        "light_scene_row": arrays.scene_row,
        "emitters": table.emitters,
    }


def light_row(world: dict, cell: mi.UInt32, flags: mi.UInt32) -> mi.UInt32:
    """The selection row a vertex uses: its cell's where its BSDF has a diffuse lobe, else the
    scene's own (worker/engine/guiding/light_guide.py says why)."""
    return dr.select(mi.has_flag(flags, mi.BSDFFlags.Diffuse), cell, mi.UInt32(world["light_scene_row"]))


def emitter_index(world: dict, emitter: mi.EmitterPtr, active) -> mi.UInt32:
    """Index in ``scene.emitters()`` of each lane's emitter (the count where there is none)."""
    ids = dr.minimum(dr.reinterpret_array(mi.UInt32, emitter), world["light_ids_max"])
    return dr.gather(mi.UInt32, world["light_of_id"], ids, active)


def selection_pdf(world: dict, cell: mi.UInt32, index: mi.UInt32, active) -> mi.Float:
    """P(e | cell) (``cell``: a selection row, see :func:`light_row`): 0 for "no emitter"."""
    count = world["light_count"]
    known = active & (index < count)
    return dr.select(known, dr.gather(mi.Float, world["light_prob"], cell * count + index, known), 0.0)


def select_emitter(world: dict, cell: mi.UInt32, u: mi.Float, active) -> tuple[mi.UInt32, mi.Float, mi.Float]:
    """(emitter index, u rescaled to [0, 1) for the emitter's own sampling, P(e | cell)): one
    alias-table lookup; the part of ``u`` below or above the threshold is uniform again."""
    count = world["light_count"]
    index, within = alias_pick(world["light_threshold"], world["light_alias"], cell, count, u, active)
    return index, within, dr.gather(mi.Float, world["light_prob"], cell * count + index, active)


def sample_emitter_direction(world: dict, cell: mi.UInt32, si: mi.SurfaceInteraction3f,
                             u: mi.Point2f, active) -> tuple[mi.DirectionSample3f, mi.Spectrum, mi.UInt32]:
    """(ds, weight, emitter index): NEE with the cell's emitter selection, visibility *not* tested.

    ``weight`` is L_e / (P(e | c) p_e) and ``ds.pdf`` is P(e | c) p_e, as Mitsuba's
    ``sample_emitter_direction(test_visibility=False)`` returns them for its own selection; the
    kernel casts the shadow ray afterwards, only where the BSDF can use the sample
    (``pss_guided.shadow_test``).
    """
    index, within, p_select = select_emitter(world, cell, u.x, active)
    emitter = dr.gather(mi.EmitterPtr, world["emitters"], index, active)
    ds, weight = emitter.sample_direction(si, mi.Point2f(within, u.y), active)
    drawn = active & (ds.pdf != 0.0) & (p_select > 0.0)
    ds.pdf = dr.select(drawn, ds.pdf * p_select, 0.0)
    weight = dr.select(drawn, weight / p_select, 0.0)
    return ds, weight, index


def pdf_emitter_direction(world: dict, cell: mi.UInt32, ref: mi.Interaction3f, ds: mi.DirectionSample3f,
                          active) -> mi.Float:
    """The NEE density of ``ds`` from ``ref`` in ``cell``: P(e | cell) p_e (0 where no emitter)."""
    index = emitter_index(world, ds.emitter, active)
    p_select = selection_pdf(world, cell, index, active)
    active &= p_select > 0.0
    return dr.select(active, ds.emitter.pdf_direction(ref, ds, active) * p_select, 0.0)
