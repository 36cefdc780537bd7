r"""
.. _integrator-pss_guided:

Primary sample space guided path tracer (``pss_guided``)
--------------------------------------------------------

.. pluginparameters::

 * - guided_bounces
   - |int|
   - n: the first n bounces take their BSDF samples from the precomputed guided array
     (Default: 2)
 * - dims_per_bounce
   - |int|
   - m: guided numbers per bounce. 2 = the BSDF direction sample (``sample2``); 3 also
     guides the lobe choice (``sample1``), in the order (sample1, sample2.x, sample2.y)
     (Default: 2)
 * - nee_first_bounce
   - |bool|
   - Next-event estimation at the first vertex. The paper's experiments turn it off
     to make the effect of guiding visible (Default: true)
 * - emitter_sampling
   - |bool|
   - Next-event estimation at all: off, only BSDF sampling finds emitters (weight 1, no MIS):
     the BSDF-only path tracer that published guiding results compare against (Default: true)
 * - max_depth
   - |int|
   - Longest path, as in Mitsuba's ``path``; -1 = infinite (Default: 8)
 * - rr_depth
   - |int|
   - Depth at which Russian roulette starts (Default: 5)
 * - world_from_bounce
   - |int|
   - First bounce whose direction may come from the world-space guide, when one is passed to
     ``sample_guided`` (Default: the first bounce after the ``guided_bounces``)
 * - world_bounces
   - |int|
   - How many bounces, from ``world_from_bounce`` on, the world guide serves (Default: 4)
 * - world_rr
   - |float|
   - Guide-driven Russian roulette window (0: Mitsuba's rule only): a path survives with at least
     ``world_rr`` times its expected contribution over the pixel's value (Default: 4)
 * - world_weight_bound
   - |float|
   - B: the most the world guide may multiply a path's weight over BSDF sampling's, over all its
     guided vertices (0: no bound) (Default: 0)
 * - world_resolution
   - |int|
   - R: the world guide's directional bins per side (R x R over the sphere) (Default: 16)
 * - world_record_depths
   - |int|
   - K: world-guide records are kept for the first K vertices of a path (Default: 4)
 * - every_shadow_ray
   - |bool|
   - Cast NEE's shadow ray for every emitter sample, as Mitsuba's ``path`` does, instead of only
     where the BSDF value towards it is non-zero (same pixels; for timing comparisons,
     ``benchmarks/experiments/kernel_timings.py``) (Default: false)

A unidirectional path tracer with BSDF sampling, next-event estimation (NEE)
combined by multiple importance sampling (power heuristic), and Russian
roulette: the same estimator, sample for sample, as Mitsuba's native ``path``
integrator (``src/integrators/path.cpp``), written with Dr.Jit symbolic loops so
it compiles into one kernel. It does *not* handle participating media or
polarisation, and it does not hide emitters.

**The one extra input: guided primary samples.** ``sample_guided()`` takes
``guided_u``, a list of ``n*m`` Float arrays (one value per lane), and ``guided_w``.
At bounce ``k < n`` the BSDF sample numbers come from ``guided_u[k*m : (k+1)*m]``
instead of the sampler; every other dimension (pixel position, emitter samples,
Russian roulette, bounces ``>= n``) stays with the sampler, so paths longer than
``n`` bounces continue with uniform numbers and the estimator stays unbiased.
The guided numbers are drawn *outside* the kernel, from a k-d tree per guiding
region mixed with uniform (``worker.engine.guiding``); only the numbers change.

**The weight.** Let ``u`` in [0,1)^D (D = n*m) be the guided vector and ``a`` the
guide probability. One-sample mixture: with probability ``a`` the vector comes
from the tree (density ``p_tree``), otherwise it is uniform (density 1). Its
density, for the WHOLE vector, is

    q(u) = (1 - a) + a * p_tree(u)

(a product of per-bounce mixtures would be a different, wrong density: the
choice is made once per vector). The path's other dimensions are uniform and
independent of ``u``, so the joint density of all primary samples is ``q(u)``
times 1, and the estimator of the pixel integral

    I = \int f(u, v) du dv    is    F = f(u, v) / q(u),   (u, v) ~ q x uniform,

whose expectation is exactly ``I`` wherever ``q > 0`` (q >= 1 - a > 0 everywhere).
Terms of ``f`` that do not depend on ``u`` (emission seen by the camera and NEE
at the first vertex, both computed before the first guided number is used) are
left unweighted: ``E[g / q(u)] = g`` for such a term too, but the weight only
adds variance there. So the throughput is multiplied by ``guided_w = 1 / q(u)``
right after the first BSDF sample, and ``1 / q <= 1 / (1 - a)`` bounds every
weight.

**What goes back to the tree.** ``record`` is the luminance of the part of the
estimate that depends on the guided dimensions (everything after the first BSDF
sample), *including* the ``1/q`` weight: the sum of such records over a tree node
estimates N times the integral of the contribution over the node, which is the
target density the next iteration should sample. Recording the unweighted
contribution instead would compound the previous tree into the next.

**Zero-radiance statistics** (the paper's Table 1): per lane, ``zero_path`` is
true when the camera path gathered no emission through BSDF sampling (its own
"full path" brought back nothing), ``nee_count`` counts the emitter samples that reached
their emitter (occluded ones have density 0, as in Mitsuba) and ``nee_zero`` those of them
that contributed nothing. Outside the learning pass a sample towards which the BSDF is 0 is
not traced and counts as occluded (``shadow_test``; the learning pass's first iteration,
whose zero ratio decides how the frame renders, traces every one).

**The relay: a world-space guide after the PSS bounces.** With ``world`` (the arrays of a
``worker.engine.guiding.world_guide.WorldGuide``) the direction at a vertex of bounces
``world_from_bounce`` to ``world_from_bounce + world_bounces - 1`` whose BSDF has a diffuse
lobe and no delta lobe is drawn from the one-sample mixture

    p_mix(w) = alpha * p_guide(w | cell(x)) + (1 - alpha) * p_bsdf(w)

(alpha = the cell's guide probability times the lane's; 0 where the cell learnt nothing,
which is then plain BSDF sampling). A coin ``u_sel < alpha`` chooses the guide; whichever
way ``w`` was drawn, the path weight is ``f(w) cos / p_mix(w)`` with both densities
evaluated at ``w``, so the estimator is unbiased wherever ``p_mix > 0`` for ``f > 0`` (the
BSDF's own sampling covers its support). NEE at such a vertex weighs its emitter sample
against ``p_mix`` at the emitter direction, and emission found by the next vertex weighs
``p_mix`` against the emitter density: MIS stays a partition of unity. The coin and the
guide's two numbers are taken from the sampler at every bounce, guided or not, so the
other dimensions never shift. The guided bounce numbers of the PSS trees (bounce 0 with
``guided_bounces = 1``) and the world guide never serve the same bounce.

**A bound on what the guide can weigh** (``world_weight_bound`` B > 0). At a guided vertex the
weight is ``f cos / p_mix`` and ``p_mix >= (1 - alpha) p_bsdf``, so the guide multiplies the BSDF
sample's weight by at most ``1 / (1 - alpha)`` there (where the guide says "no light" but the
BSDF sample finds some), and by the product of those over a path's guided vertices: 2^k at
alpha 0.5 over k vertices. With B the kernel keeps ``amp``, that product so far, and uses
``alpha' = min(alpha, max(0, 1 - amp / B))`` at the next vertex, so ``amp`` never exceeds B. alpha'
depends on the path's own earlier vertices only, so the mixture at each vertex is a valid density
and the estimator stays unbiased; the guide simply serves fewer vertices of a path it has already
bent. (The guide-driven roulette never weighs more than Mitsuba's rule: its survival probability is
at least Mitsuba's; the PSS weight is bounded by 1 / (1 - guide_prob); MIS weights are at most 1.)

**World records** (``collect_world``): at each of the first K vertices with a smooth,
non-delta BSDF the kernel writes the vertex's cell and direction bin, the luminance of L
after the vertex's own emission and NEE, and ``lum(beta_next) * p(w) / |cos|``; with the
path's final luminance the host gets the record ``(L_final - L_vertex) |cos| / (lum(beta_next)
p(w))``: the incident radiance along ``w`` times the cosine at the vertex, over the density it
was drawn with. The vertex's emitter sample is a second record, in its direction:
``lum(L_e V / p_em) * w_mis * |cos|``; the two are the one-sample MIS estimate of the light
arriving at the vertex, so the guide learns where direct light comes from even where NEE (not
the BSDF) finds it. Records only teach the guide; they never enter the image.

**The light guide** (``world`` with ``light_prob``: worker/engine/guiding/light_guide.py). NEE at
every vertex picks its emitter from the vertex's cell's distribution P(e | cell) instead of
the scene's fixed weights (``light_guide_kernel.sample_emitter_direction``); the emitter sample
is weighted by ``L_e V / (P(e | cell) p_e)`` and MIS weighs it with the density
``P(e | cell) p_e``. Emission found by BSDF sampling is weighed against the same density,
with the distribution of the vertex the BSDF sample left from (``prev_light_row``), so the two
strategies' weights still sum to one. Only vertices whose BSDF has a diffuse lobe use their
cell's distribution (and record); the others use the scene's own selection
(``light_guide_kernel.light_row``). Every P(e | cell) keeps a share of the scene's own probability, so
no emitter that can light a vertex is ever left out. With ``collect_world`` each vertex's
emitter sample is also a light record: (cell, emitter, lum(f L_e V / p)) without the MIS
weight (the whole direct light of that emitter, whatever strategy carries it in the image).

**Guide-driven Russian roulette** (``world_rr`` > 0): Mitsuba's rule continues a path with
probability ``min(max(beta) eta^2, 0.95)``; with the guide the probability is at least
``min(world_rr * lum(beta) * L_cell / pixel, 0.95)``, ``L_cell`` the cell's mean incident
radiance and ``pixel`` the region's mean luminance from the earlier iterations (Vorba and
Krivanek 2016, without splitting). Any probability > 0 with the 1/p weight keeps the
estimator unbiased; this one stops killing dim paths that are about to reach a bright cell.
Only where the guide samples directions: with the light guide alone (a frame whose samples
mostly find light) its longer paths cost about what they bought (staircase2 320x180: 11% less
variance for 13% more time; many-lights: the same variance, 1-3% more time; BENCHMARKS.md).

With ``guided_u=None`` and ``world=None`` (``sample()``, what ``mi.render`` calls) every
number comes from the sampler and the weight is 1: the plain, unguided path tracer.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import drjit as dr
import mitsuba as mi

from worker.engine.integrators import light_guide_kernel as lg
from worker.engine.integrators import world_guide_kernel as wg

LUMINANCE = (0.2126, 0.7152, 0.0722)


def mis_weight(pdf_a, pdf_b):
    """Power heuristic (beta = 2), as in Mitsuba; 0 when both densities are 0 or inf."""
    a2 = dr.square(pdf_a)
    w = a2 / (a2 + dr.square(pdf_b))
    return dr.detach(dr.select(dr.isfinite(w), w, 0))


def luminance(value: mi.Spectrum) -> mi.Float:
    return LUMINANCE[0] * value[0] + LUMINANCE[1] * value[1] + LUMINANCE[2] * value[2]


def shadow_test(scene: mi.Scene, si: mi.SurfaceInteraction3f, ds: mi.DirectionSample3f, em_weight: mi.Spectrum,
                bsdf_value_em: mi.Spectrum, active_em, every_sample: bool = False
                ) -> tuple[mi.DirectionSample3f, mi.Spectrum, mi.Bool]:
    """The emitter sample's visibility, tested only where the BSDF value towards it is non-zero.

    NEE's contribution is f(w_y) L_e V / p: where f is exactly 0 (an emitter behind a surface that
    only reflects, the far side of a one-sided BSDF) V cannot change it, and Mitsuba's own
    ``sample_emitter_direction(test_visibility=True)`` would still cast the ray. Such a sample
    is treated as an occluded one (density and weight 0), so the pixel is the same value for
    value (up to float rounding); the zero-radiance statistics count it as they count occluded
    samples (not at all). The unguided kernel against the test of every sample
    (``benchmarks/experiments/kernel_timings.py``, ``mi.render`` at 4 spp): veach-ajar 21% less time,
    staircase2 9%, cornell-box 5% (BENCHMARKS.md).

    ``every_sample`` tests them all, as Mitsuba does: the learning pass's first iteration, whose
    zero ratio decides how a frame renders, with thresholds measured on that definition (a
    visible emitter behind the surface counts as a sample that brought nothing; without the
    test cornell-box read 0.29 instead of 0.40, mitsuba-matpreview 0.02 instead of 0.16).
    """
    test = active_em
    if not every_sample:
        test = test & dr.any(bsdf_value_em != 0.0) & dr.any(em_weight != 0.0)
    visible = test & ~scene.ray_test(si.spawn_ray_to(ds.p), test)
    ds.pdf = dr.select(visible, ds.pdf, 0.0)
    return ds, dr.select(visible, em_weight, 0.0), visible


class PSSGuidedIntegrator(mi.SamplingIntegrator):
    def __init__(self, props: mi.Properties):
        super().__init__(props)
        self.max_depth = props.get("max_depth", 8)
        self.rr_depth = props.get("rr_depth", 5)
        self.guided_bounces = props.get("guided_bounces", 2)
        self.dims_per_bounce = props.get("dims_per_bounce", 2)
        self.nee_first_bounce = props.get("nee_first_bounce", True)
        self.emitter_sampling = props.get("emitter_sampling", True)
        self.world_from_bounce = props.get("world_from_bounce", self.guided_bounces)
        self.world_bounces = props.get("world_bounces", 4)
        self.world_rr = props.get("world_rr", 4.0)
        self.world_weight_bound = props.get("world_weight_bound", 0.0)
        self.world_resolution = props.get("world_resolution", 16)
        self.world_record_depths = props.get("world_record_depths", 4)
        self.every_shadow_ray = props.get("every_shadow_ray", False)
        if self.max_depth < 0 and self.max_depth != -1:
            raise ValueError("max_depth must be -1 (infinite) or >= 0")
        if self.dims_per_bounce not in (2, 3):
            raise ValueError(f"dims_per_bounce must be 2 or 3, got {self.dims_per_bounce}")
        if self.guided_bounces < 1:
            raise ValueError(f"guided_bounces must be >= 1, got {self.guided_bounces}")

    @property
    def guided_dims(self) -> int:
        return self.guided_bounces * self.dims_per_bounce

    # mi.render() and the unguided tile renders come through here.
    def sample(self, scene, sampler, ray, medium=None, active=True):
        result = self.sample_guided(scene, sampler, ray, None, None, active=active)
        return result["L"], result["valid"], []

    def _guided_numbers(self, guided_u, depth, sampler, active):
        """(sample1, sample2) for this bounce: from guided_u below n bounces, else the sampler."""
        sample1 = sampler.next_1d(active)
        sample2 = sampler.next_2d(active)
        if guided_u is None:
            return sample1, sample2
        m = self.dims_per_bounce
        for k in range(self.guided_bounces):
            at_k = depth == k
            dims = guided_u[k * m:(k + 1) * m]
            if m == 3:
                sample1 = dr.select(at_k, dims[0], sample1)
                dims = dims[1:]
            sample2 = dr.select(at_k, mi.Point2f(dims[0], dims[1]), sample2)
        return sample1, sample2

    @dr.syntax
    def sample_guided(self, scene: mi.Scene, sampler: mi.Sampler, ray: mi.Ray3f,
                      guided_u: list | None, guided_w: mi.Float | None, world: dict | None = None,
                      collect_world: bool = False, active=True) -> dict:
        """Trace one path per lane; see the module docstring for inputs and outputs."""
        ray = mi.Ray3f(ray)
        active = mi.Bool(active)
        w = mi.Float(1.0) if guided_w is None else mi.Float(guided_w)
        # -1 (infinite) becomes the largest UInt32, as in Mitsuba's own integrators.
        depth_limit = mi.UInt32(0xFFFFFFFF if self.max_depth == -1 else self.max_depth)

        depth = mi.UInt32(0)                 # Depth of the current vertex
        L = mi.Spectrum(0)                   # Radiance accumulator
        L_fixed = mi.Spectrum(0)             # Part of L computed before any guided number is used
        β = mi.Spectrum(1)                   # Path throughput weight
        η = mi.Float(1)                      # Index of refraction
        emission_found = mi.Bool(False)      # Did BSDF sampling ever hit emission?
        nee_count = mi.UInt32(0)             # Emitter samples taken
        nee_zero = mi.UInt32(0)              # ... that contributed nothing
        valid = mi.Bool(False)               # Camera ray hit something
        prev = _Previous(dr.zeros(mi.Interaction3f), mi.Float(1.0), mi.Bool(True), mi.Bool(False), mi.UInt32(0))
        guide_amp = mi.Float(1.0)            # Product of 1 / (1 - alpha) over the guided vertices so far

        # The world guide (Python-level switches: each combination is its own kernel).
        mode = _KernelMode.of(self, world, collect_world)
        K = self.world_record_depths
        scene_lane = None  # lanes that select NEE's emitters as the scene does (compare_lights)
        if dr.hint(mode.record_world, mode="scalar"):
            lane = dr.arange(mi.UInt32, dr.width(ray))
            if dr.hint(mode.compare_lights, mode="scalar"):
                scene_lane = (lane & 1) == 1
            records = _WorldRecords(dr.width(ray), K, mode)

        while dr.hint(active, max_iterations=self.max_depth, label="pss_guided"):
            si = scene.ray_intersect(ray, ray_flags=mi.RayFlags.All, coherent=(depth == 0))
            valid |= (depth == 0) & si.is_valid()
            active_next = (depth + 1 < depth_limit) & si.is_valid()
            v = self._vertex(scene, sampler, world, mode, ray, si, depth, β, prev, guide_amp, guided_u,
                             active_next, scene_lane)
            emission_found |= dr.any(v.Le != 0)
            Lr_dir = dr.select(v.active_em, β * v.mis_em * v.bsdf_value_em * v.em_weight, 0)
            nee_count += dr.select(v.active_em, 1, 0)
            nee_zero += dr.select(v.active_em & dr.all(Lr_dir == 0), 1, 0)

            # Everything gathered at the first vertex is independent of the guided numbers.
            L_fixed += dr.select(depth == 0, v.Le + Lr_dir, 0)
            L += v.Le + Lr_dir

            # ---------------------- Next vertex ----------------------
            ray = si.spawn_ray(v.step.wo)
            η *= v.step.eta
            β *= v.step.weight
            β *= dr.select(depth == 0, w, 1.0)   # 1/q(u): the whole guided vector's density
            guide_amp = v.guide_amp

            # ---------------------- World-guide records ----------------------
            if dr.hint(mode.record_directions, mode="scalar"):
                records.add_directions(lane * K + depth, depth, β, L, v, self.world_resolution)
            if dr.hint(mode.record_lights, mode="scalar"):
                records.add_light(lane * K + depth, depth, v, world["light_count"])

            prev = _Previous(mi.Interaction3f(si), v.step.pdf, v.step.delta, v.nee_here,
                             v.light_row if mode.use_lights else prev.light_row)
            β, active_next = self._russian_roulette(world, v.cell, mode, β, η, depth, sampler, active_next)
            depth[si.is_valid()] += 1
            active = active_next

        out = {"L": L, "valid": valid, "record": luminance(L - L_fixed), "zero_path": ~emission_found,
               "nee_count": nee_count, "nee_zero": nee_zero}
        if dr.hint(mode.record_world, mode="scalar"):
            out["vertices"] = depth  # the path's vertices: what the learning pass's cost model counts
            out.update(records.outputs(luminance(L)))
        return out

    def _vertex(self, scene, sampler, world, mode, ray, si, depth, β, prev, guide_amp, guided_u, active_next,
                scene_lane) -> _Vertex:
        """What the path finds and samples at the vertex ``si``: the emission its last direction
        found, the emitter sample (NEE), the BSDF's sample or the world guide's, and the records'
        inputs. The random numbers are drawn in a fixed order: NEE, the BSDF, the guide's mixture."""
        bsdf_ctx = mi.BSDFContext()
        # Emission found by the BSDF sample, weighted against NEE where NEE could have found it.
        Le = _emission(scene, world, mode, si, prev, β)
        bsdf = si.bsdf(ray)
        flags = bsdf.flags()   # read once: NEE, the light guide and the world guide ask it

        # ---------------------- Emitter sampling ----------------------
        nee_here = self._nee_here(flags, depth)
        active_em = active_next & nee_here
        cell = n_facing = smooth = row = cell_row = light_e = None
        if mode.use_world:
            # The side of the surface the path arrived on: cells keep front and back apart.
            n_facing = dr.select(dr.dot(si.n, ray.d) > 0.0, -si.n, si.n)
            cell = wg.cell_index(world, si.p, n_facing)
            smooth = active_next & mi.has_flag(flags, mi.BSDFFlags.Smooth) & ~mi.has_flag(flags, mi.BSDFFlags.Delta)
        if mode.use_lights:  # the cell's distribution selects the emitter
            row, cell_row, ds, em_weight, light_e = _light_guided_emitter(world, cell, flags, si, sampler,
                                                                          active_em, scene_lane)
        else:
            # Visibility is tested below, once the BSDF says whether the sample can matter.
            ds, em_weight = scene.sample_emitter_direction(si, sampler.next_2d(), False, active_em)
        light_tried = active_em  # (the light guide's records: a failed emitter sample brought no light)
        active_em &= ds.pdf != 0.0

        # ------ BSDF: evaluated towards the emitter sample, and sampled, in one call ------
        # One dispatch over the scene's BSDFs instead of two (eval_pdf, then sample), as Mitsuba's
        # own path does. (Measured on cornell-box: within the noise, at most a few percent; the
        # kernel stays 11-15% slower than the C++ path there.)
        sample1, sample2 = self._guided_numbers(guided_u, depth, sampler, active_next)
        bsdf_value_em, bsdf_pdf_em, bsdf_sample, bsdf_weight = bsdf.eval_pdf_sample(
            bsdf_ctx, si, si.to_local(ds.d), sample1, sample2, active_next)
        ds, em_weight, active_em = shadow_test(scene, si, ds, em_weight, bsdf_value_em, active_em,
                                               every_sample=mode.every_shadow_ray)
        step = _Step(si.to_world(bsdf_sample.wo), bsdf_sample.pdf, bsdf_weight,
                     mi.has_flag(bsdf_sample.sampled_type, mi.BSDFFlags.Delta), bsdf_sample.eta)
        # ------ The world guide: a one-sample mixture with the BSDF (module docstring) ------
        if mode.use_directions:  # (else the light guide alone)
            step, bsdf_pdf_em, guide_amp = self._mix_with_guide(
                world, cell, si, bsdf, bsdf_ctx, flags, smooth, depth, sampler, active_next, active_em,
                ds, bsdf_sample, bsdf_weight, bsdf_pdf_em, guide_amp, step)
        mis_em = dr.select(ds.delta, 1, mis_weight(ds.pdf, bsdf_pdf_em))
        return _Vertex(Le=Le, nee_here=nee_here, active_em=active_em, ds=ds, em_weight=em_weight, mis_em=mis_em,
                       bsdf_value_em=bsdf_value_em, step=step, guide_amp=guide_amp, cell=cell, n_facing=n_facing,
                       smooth=smooth, light_row=row, cell_row=cell_row, light_e=light_e, light_tried=light_tried)

    def _russian_roulette(self, world, cell, mode, β, η, depth, sampler, active_next):
        """Mitsuba's rule from ``rr_depth`` on, survival ``min(max(β) η², 0.95)``, and the guide's:
        (β over the survival probability, the lanes that go on)."""
        β_max = dr.max(β)
        active_next &= β_max != 0
        rr_prob = dr.minimum(β_max * dr.square(η), 0.95)
        if mode.use_directions and self.world_rr > 0:
            # A path the guide expects to matter survives at least as the guide says: throughput
            # alone kills the dim paths that are about to reach a bright cell (veach-ajar).
            rr_prob = dr.maximum(rr_prob, dr.minimum(
                wg.survival(world, cell, luminance(β), self.world_rr, active_next), 0.95))
        rr_active = depth >= self.rr_depth
        β[rr_active] *= dr.rcp(rr_prob)
        rr_continue = sampler.next_1d() < rr_prob
        active_next &= ~rr_active | rr_continue
        return β, active_next

    def _nee_here(self, flags, depth) -> mi.Bool:
        """Whether the vertex takes an emitter sample (smooth BSDFs; the paper's protocol skips
        the first vertex; the BSDF-only baseline none, so its emitter hits keep MIS weight 1)."""
        nee_here = mi.has_flag(flags, mi.BSDFFlags.Smooth)
        if not self.nee_first_bounce:
            nee_here &= depth > 0
        if not self.emitter_sampling:
            nee_here = mi.Bool(False)
        return nee_here

    def _mix_with_guide(self, world, cell, si, bsdf, bsdf_ctx, flags, smooth, depth, sampler, active_next,
                        active_em, ds, bsdf_sample, bsdf_weight, bsdf_pdf_em, guide_amp, step):
        """The world guide's one-sample mixture with the BSDF at a vertex (module docstring):
        (the step drawn from the mixture, NEE's BSDF density replaced by the mixture's, the
        path's guide amplification so far)."""
        R = self.world_resolution
        u_sel = sampler.next_1d(active_next)
        u_dir = sampler.next_2d(active_next)
        # Only BSDFs with a diffuse lobe are guided: a glossy lobe samples itself better than a
        # world-space histogram can, and the mixture would halve its useful samples. (Records
        # are kept at every smooth vertex: the light arriving there is the same.)
        guidable = smooth & mi.has_flag(flags, mi.BSDFFlags.Diffuse)
        served = guidable & (depth >= self.world_from_bounce) & (depth < self.world_from_bounce + self.world_bounces)
        alpha = dr.select(served, wg.alpha(world, cell, served), 0.0)
        if self.world_weight_bound > 0:
            # The path's guided weight stays within B of BSDF sampling's (docstring).
            alpha = dr.minimum(alpha, dr.maximum(1.0 - guide_amp / self.world_weight_bound, 0.0))
            guide_amp = guide_amp / (1.0 - alpha)
        mixed = alpha > 0.0
        pick_guide = mixed & (u_sel < alpha)
        d_guide = wg.sample(world, cell, u_dir, R, pick_guide)
        f_guide, pdf_bsdf_guide = bsdf.eval_pdf(bsdf_ctx, si, si.to_local(d_guide), pick_guide)

        # NEE is weighed against the mixture's density at the emitter direction.
        bsdf_pdf_em = dr.select(mixed, alpha * wg.pdf(world, cell, ds.d, R, mixed & active_em)
                                + (1.0 - alpha) * bsdf_pdf_em, bsdf_pdf_em)

        wo_world = dr.select(pick_guide, d_guide, step.wo)
        f_cos = dr.select(pick_guide, f_guide, bsdf_weight * bsdf_sample.pdf)
        pdf_bsdf = dr.select(pick_guide, pdf_bsdf_guide, bsdf_sample.pdf)
        pdf_mix = alpha * wg.pdf(world, cell, wo_world, R, mixed) + (1.0 - alpha) * pdf_bsdf
        mixed_step = _Step(wo_world, dr.select(mixed, pdf_mix, step.pdf),
                           dr.select(mixed, dr.select(pdf_mix > 0.0, f_cos / pdf_mix, 0.0), step.weight),
                           step.delta & ~mixed,
                           dr.select(pick_guide, 1.0, step.eta))  # (only Russian roulette reads eta)
        return mixed_step, bsdf_pdf_em, guide_amp


def _emission(scene, world, mode, si, prev: _Previous, β) -> mi.Spectrum:
    """β times the emitted radiance the path's last direction found, MIS-weighted against the
    emitter sample the previous vertex took where it could have found this emitter (NEE's density:
    the light guide's row where the light guide selects)."""
    ds = mi.DirectionSample3f(scene, si=si, ref=prev.si)
    nee_possible = ~prev.bsdf_delta & prev.nee
    if mode.use_lights:
        em_pdf = lg.pdf_emitter_direction(world, prev.light_row, prev.si, ds, nee_possible)
    else:
        em_pdf = scene.pdf_emitter_direction(prev.si, ds, nee_possible)
    return β * mis_weight(prev.bsdf_pdf, em_pdf) * ds.emitter.eval(si)


def _light_guided_emitter(world, cell, flags, si, sampler, active_em, scene_lane):
    """NEE with the light guide: (the light-selection row used, whether it is the vertex's own
    cell's, the emitter sample, its weight, the emitter chosen). ``scene_lane`` (or None): lanes
    that select as the scene does, to measure what the guide buys."""
    row = lg.light_row(world, cell, flags)
    cell_row = row == cell  # the vertex is one the light guide serves
    if scene_lane is not None:
        row = dr.select(scene_lane, mi.UInt32(world["light_scene_row"]), row)
    ds, em_weight, light_e = lg.sample_emitter_direction(world, row, si, sampler.next_2d(), active_em)
    return row, cell_row, ds, em_weight, light_e


class _Step(NamedTuple):
    """The path's next direction (world space), the density it was drawn with, f cos / density,
    whether it was a delta lobe's, and its relative index of refraction."""

    wo: mi.Vector3f
    pdf: mi.Float
    weight: mi.Spectrum
    delta: mi.Bool
    eta: mi.Float


@dataclass
class _Previous:
    """The previous vertex, for MIS at this one: where it was, its direction's density and whether
    delta, whether it took an emitter sample, and the light-selection row it used."""

    si: mi.Interaction3f
    bsdf_pdf: mi.Float
    bsdf_delta: mi.Bool
    nee: mi.Bool
    light_row: mi.UInt32


@dataclass
class _Vertex:
    """What :meth:`PSSGuidedIntegrator._vertex` found and sampled at one vertex (None: the kernel
    mode has no world guide, or no light guide)."""

    Le: mi.Spectrum           # β times the emission found, MIS-weighted
    nee_here: mi.Bool         # the vertex takes an emitter sample
    active_em: mi.Bool        # ... and it can contribute (visible, BSDF non-zero)
    ds: mi.DirectionSample3f  # the emitter sample
    em_weight: mi.Spectrum    # ... L_e / p, 0 where occluded
    mis_em: mi.Float          # ... its MIS weight against the BSDF (or mixture) density
    bsdf_value_em: mi.Spectrum  # f cos towards it
    step: _Step               # the next direction
    guide_amp: mi.Float       # product of 1 / (1 - alpha) over the guided vertices so far
    cell: object              # the world guide's cell, its facing normal, whether the BSDF is smooth
    n_facing: object
    smooth: object
    light_row: object         # the light guide's row, whether it is the cell's own, the emitter chosen
    cell_row: object
    light_e: object
    light_tried: mi.Bool      # an emitter sample was tried (before its density was checked)


class _KernelMode(NamedTuple):
    """The Python-level switches of one kernel (each combination is its own kernel)."""

    use_world: bool          # a world guide is passed
    use_lights: bool         # ... and its cells choose NEE's emitter
    use_directions: bool     # ... and directions (else the light guide alone)
    record_world: bool       # the kernel collects the guide's records (a learning pass)
    record_directions: bool  # ... directional ones (a pass for the light guide alone keeps none)
    record_lights: bool      # ... the light guide's
    compare_lights: bool     # every other lane selects NEE's emitters as the scene does
    every_shadow_ray: bool   # test every emitter sample's visibility (shadow_test)

    @classmethod
    def of(cls, integrator, world: dict | None, collect_world: bool) -> _KernelMode:
        use_world = world is not None
        use_lights = use_world and "light_prob" in world
        use_directions = use_world and world["directions"]
        record_world = use_world and collect_world
        return cls(use_world=use_world, use_lights=use_lights, use_directions=use_directions,
                   record_world=record_world, record_directions=record_world and use_directions,
                   record_lights=record_world and use_lights,
                   # A learning pass measuring what the light guide buys (frame_guide.py).
                   compare_lights=record_world and use_lights and world.get("compare_lights", False),
                   # The learning pass's first iteration measures the frame's zero ratio as it always did.
                   every_shadow_ray=integrator.every_shadow_ray or (use_world and world.get("every_shadow_ray", False)))


class _WorldRecords:
    """The world guide's records of a learning wavefront: K slots a lane, one per vertex depth."""

    def __init__(self, n: int, K: int, mode: _KernelMode):
        self.K = K
        if mode.record_directions:
            self.index = dr.full(mi.UInt32, 0xFFFFFFFF, n * K)      # cell * R^2 + bin, or none
            self.L = dr.zeros(mi.Float, n * K)                      # luminance of L after the vertex
            self.denom = dr.zeros(mi.Float, n * K)                  # lum(beta_next) * p(w)
            self.nee_index = dr.full(mi.UInt32, 0xFFFFFFFF, n * K)  # the vertex's emitter sample: cell * R^2 + bin
            self.nee_value = dr.zeros(mi.Float, n * K)              # ... its MIS-weighted L_e V / p
        self.directions = mode.record_directions
        if mode.record_lights:
            self.light_index = dr.full(mi.UInt32, 0xFFFFFFFF, n * K)  # cell * lights + emitter sampled
            self.light_value = dr.zeros(mi.Float, n * K)              # ... lum(f L_e V / p), no MIS weight
        self.lights = mode.record_lights

    def add_directions(self, slot, depth, β, L, v: _Vertex, R: int) -> None:
        """The vertex's directional record, and its emitter sample's (β and L: after the vertex)."""
        cell, n_facing, smooth, step, ds = v.cell, v.n_facing, v.smooth, v.step, v.ds
        # Diffuse vertices gain most from a guide proportional to L_i |cos|: the cosine of the
        # record's direction with the vertex's facing normal goes into the record.
        cos_dir = dr.abs(dr.dot(n_facing, step.wo))
        denom = luminance(β) * step.pdf / dr.maximum(cos_dir, 1e-4)
        keep = smooth & (depth < self.K) & (denom > 0.0) & dr.isfinite(denom)
        dr.scatter(self.index, cell * (R * R) + wg.direction_bin(step.wo, R), slot, keep)
        dr.scatter(self.L, luminance(L), slot, keep)
        dr.scatter(self.denom, denom, slot, keep)
        # The emitter sample is a record too, in its own direction, with its MIS weight: the two
        # records together are the one-sample MIS estimate of the light arriving at the vertex.
        # Without it, where NEE carries the direct light (MIS weights the BSDF's emitter hits
        # down), the guide would never learn where the light is.
        keep_nee = smooth & (depth < self.K) & v.active_em & ~ds.delta
        dr.scatter(self.nee_index, cell * (R * R) + wg.direction_bin(ds.d, R), slot, keep_nee)
        dr.scatter(self.nee_value, luminance(v.em_weight) * v.mis_em * dr.abs(dr.dot(n_facing, ds.d)), slot, keep_nee)

    def add_light(self, slot, depth, v: _Vertex, light_count: int) -> None:
        """The light guide's record at a vertex its own cell's row served: which emitter, and the
        direct light it brought (0 when occluded or missed), whichever strategy carries it."""
        keep = v.light_tried & (depth < self.K) & v.cell_row
        dr.scatter(self.light_index, v.cell * light_count + v.light_e, slot, keep)
        dr.scatter(self.light_value, dr.select(v.active_em, luminance(v.bsdf_value_em * v.em_weight), 0.0), slot, keep)

    def outputs(self, L_lum) -> dict:
        out = {}
        if self.directions:
            out.update(world_index=self.index, world_L=self.L, world_denom=self.denom, L_lum=L_lum,
                       world_nee_index=self.nee_index, world_nee_value=self.nee_value)
        if self.lights:
            out.update(light_index=self.light_index, light_value=self.light_value)
        return out


mi.register_integrator("pss_guided", lambda props: PSSGuidedIntegrator(props))
