"""A world-space directional guide for the bounces after the primary-sample-space trees ("relay race").

Guo et al. (2018) guide the first bounces in primary sample space and name the way on in
their future work: hand the rest of the path to a spatial-directional guide, as practical
path guiding does (Mueller et al. 2017; Intel's Open PGL). This is that guide, learnt once
per frame by a learning pass over the whole frame (``world_scope`` frame, the relay preset:
worker/engine/frame_guide.py) or per queued tile from the tile's own collection paths (``tile``);
either way a pure function of seeded samples, so tiles are bit-identical on any worker.

**Structure.** A regular grid over a box (about ``cells`` grid cells, split in proportion to
the box's sides; the renderer's box is where the camera's paths go, worker/engine/path_extent.py,
and points outside it clamp to the nearest cell); each grid cell holds one distribution per
orientation of the surface normal (+x, -x, +y, -y, +z, -z of the normal facing the incoming
ray), so a floor and the wall beside it, or the two sides of a door, never share a
distribution (without that, a guide sends half its samples below the surface). A
distribution is piecewise constant over directions: ``R x R`` bins of the cylindrical
equal-area map of the sphere, ``(u, v) = ((z + 1) / 2, phi / 2 pi)``, every bin covering the
same solid angle ``4 pi / R^2``. A bin's probability P[c, b] gives the density

    p_guide(w | c) = P[c, bin(w)] * R^2 / (4 pi)     (per steradian; integrates to 1)

Sampling is one alias-table lookup (Walker/Vose): bin k = floor(x * B), keep k when the
fraction of x is under the threshold, else take its alias; the fraction, rescaled, and a
second number place the direction uniformly inside the bin. Everything the kernel reads is
flat arrays of a fixed capacity (``capacity`` cells x B bins), so one frozen kernel serves
every tile (worker/engine/integrators/pss_guided.py reads them with gathers).

**Learning.** A record at a path vertex x with next direction w drawn with density p(w)
carries the luminance of the radiance that arrived along w times |cos| at x, over p(w);
the vertex's emitter sample is a second record in its own direction (both MIS-weighted, so
together they estimate the light arriving at x). Summed over a bin, records estimate N times
the integral of L_i |cos| over the bin: the distribution a diffuse vertex wants. (The raw
L_i, not over p, would compound the sampling density into the next guide.) Records of all
collection iterations are summed. Per-tile records are few, and a guide that samples noise
does worse than the BSDF, so the estimate is regularised three ways (each measured on
door-gap, see BENCHMARKS.md): records are clamped at the ``clamp_quantile`` of the lit ones
(learning only: a lucky path does not become a spike); an 8 x 8 level is shrunk toward the
2 x 2 x 2 block of grid cells around it and that toward the whole grid (``shrinkage``
records weigh as much as the coarser estimate); finer levels split a bin's mass over its
four children by their share of the energy, shrunk toward an even split
(``directional_shrinkage``): an adaptive quadtree in effect. A cell guides only with
``min_records`` lit records in its block; the others have guide probability 0 and sample
the BSDF alone. Each distribution keeps ``uniform_mix`` of the uniform one.

**Russian roulette.** The records also give each cell's mean incident radiance (irradiance
per vertex / pi), which the kernel's guide-driven Russian roulette reads
(``world_guide_kernel.survival``): a dim path that is about to reach a bright cell is not
killed for its low throughput, the main source of variance on veach-ajar (measured).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from worker.engine.guiding.distributions import alias_pick, build_alias, shrink_toward_blocks

FOUR_PI = 4.0 * math.pi
#: Distributions per grid cell: one per orientation of the surface normal (+x, -x, +y, -y, +z, -z).
ORIENTATIONS = 6


@dataclass(frozen=True)
class GridLayout:
    """The guide's cell grid over a bounding box: cell (i, j, k) covers an equal part of each side."""

    bbox_min: tuple[float, float, float]
    bbox_max: tuple[float, float, float]
    dims: tuple[int, int, int]

    @classmethod
    def for_box(cls, bbox_min, bbox_max, cells: int) -> "GridLayout":
        """About ``cells`` grid cells (never more), split in proportion to the box's sides."""
        lo = np.asarray(bbox_min, dtype=np.float64)
        hi = np.asarray(bbox_max, dtype=np.float64)
        extent = np.maximum(hi - lo, 1e-6 * max(float(np.max(hi - lo)), 1e-6))
        # A margin so that points on the box's faces fall inside the outer cells.
        lo, hi = lo - 1e-4 * extent, hi + 1e-4 * extent
        extent = hi - lo
        scale = (cells / np.prod(extent)) ** (1.0 / 3.0)
        dims = np.maximum(1, np.floor(extent * scale)).astype(int)
        while np.prod(dims) > cells:  # flat boxes: the floor of 1 can overshoot
            dims[np.argmax(dims)] -= 1
        while True:  # then refine the coarsest axis while the count allows
            axis = int(np.argmax(extent / dims))
            if np.prod(dims) // dims[axis] * (dims[axis] + 1) > cells:
                break
            dims[axis] += 1
        return cls(tuple(float(v) for v in lo), tuple(float(v) for v in hi), tuple(int(v) for v in dims))

    @property
    def num_cells(self) -> int:
        """Guide cells: every grid cell holds one distribution per normal orientation (6)."""
        return int(np.prod(self.dims)) * ORIENTATIONS

    @property
    def cells_per_unit(self) -> tuple[float, float, float]:
        """dims / extent per axis: position * this is the cell coordinate (after subtracting bbox_min)."""
        return tuple(d / (h - l) for d, l, h in zip(self.dims, self.bbox_min, self.bbox_max))

    def cell_of(self, points: np.ndarray, normals: np.ndarray) -> np.ndarray:
        """Guide cell of each vertex (N, 3) with its facing normal; points outside the box clamp."""
        coords = (np.asarray(points, dtype=np.float64) - np.asarray(self.bbox_min)) * np.asarray(self.cells_per_unit)
        ijk = np.clip(np.floor(coords).astype(np.int64), 0, np.asarray(self.dims) - 1)
        grid = (ijk[:, 2] * self.dims[1] + ijk[:, 1]) * self.dims[0] + ijk[:, 0]
        n = np.asarray(normals, dtype=np.float64)
        axis = np.argmax(np.abs(n), axis=1)  # ties go to the lower axis, as in the kernel
        negative = n[np.arange(len(n)), axis] < 0
        return grid * ORIENTATIONS + axis * 2 + negative


# ------------------------------------------------------ equal-area directions ---
def direction_to_bin(directions: np.ndarray, resolution: int) -> np.ndarray:
    """Bin of each unit direction (N, 3) in the R x R cylindrical equal-area map (row = z, column = phi)."""
    d = np.asarray(directions, dtype=np.float64)
    u = np.clip((d[:, 2] + 1.0) * 0.5, 0.0, 1.0)
    v = np.arctan2(d[:, 1], d[:, 0]) / (2.0 * math.pi)
    v = np.where(v < 0.0, v + 1.0, v)
    row = np.minimum((u * resolution).astype(np.int64), resolution - 1)
    col = np.minimum((v * resolution).astype(np.int64), resolution - 1)
    return row * resolution + col


def square_to_direction(u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """The equal-area map: (u, v) in [0, 1)^2 -> unit direction with z = 2u - 1, phi = 2 pi v."""
    z = 2.0 * np.asarray(u, dtype=np.float64) - 1.0
    r = np.sqrt(np.maximum(0.0, 1.0 - z * z))
    phi = 2.0 * math.pi * np.asarray(v, dtype=np.float64)
    return np.stack([r * np.cos(phi), r * np.sin(phi), z], axis=1)


# ----------------------------------------------------------------- building ---
@dataclass
class GuideArrays:
    """What the kernel reads (fixed sizes: ``capacity`` cells x ``bins``), all float32/uint32."""

    prob: np.ndarray        # (capacity * bins,) float32: P[c, b], the bin's probability
    threshold: np.ndarray   # (capacity * bins,) float32: alias threshold of the bin
    alias: np.ndarray       # (capacity * bins,) uint32: the bin taken above the threshold
    cell_alpha: np.ndarray  # (capacity,) float32: guide probability of the cell (0: BSDF only)
    cell_radiance: np.ndarray  # (capacity,) float32: mean incident radiance estimate (0: unknown)
    layout: GridLayout
    resolution: int
    lights: object = None   # LightArrays of the light guide (worker/engine/guiding/light_guide.py), or None
    directions: bool = True  # False: the kernel samples no direction from the guide (lights only)
    compare_lights: bool = False  # learning: every other lane selects emitters as the scene does
    every_shadow_ray: bool = False  # learning's first iteration: NEE tests every sample (pss_guided.shadow_test)


class WorldGuide:
    """A world-space guide: records in, alias tables out (see the module docstring). Only the
    distribution: what a frame decided with it is worker.engine.learnt_frame.LearntFrame's."""

    def __init__(self, layout: GridLayout, capacity: int, resolution: int = 16, alpha: float = 0.5,
                 min_records: int = 32, uniform_mix: float = 0.1, shrinkage: float = 64.0,
                 clamp_quantile: float = 0.9, coarse_resolution: int = 8, directional_shrinkage: float = 16.0,
                 light_prob: np.ndarray | None = None, light_mix: float = 0.1):
        if layout.num_cells > capacity:
            raise ValueError(f"the grid has {layout.num_cells} cells, more than the capacity {capacity}")
        self.layout, self.capacity, self.resolution = layout, capacity, resolution
        self.bins = resolution * resolution
        self.alpha, self.min_records, self.uniform_mix = alpha, min_records, uniform_mix
        self.shrinkage = shrinkage  # lit records that weigh as much as the coarser level's estimate
        self.clamp_quantile = clamp_quantile
        factor, rest = divmod(resolution, min(resolution, coarse_resolution))
        if rest or factor & (factor - 1):
            raise ValueError(f"resolution {resolution} must be the coarse resolution {coarse_resolution} "
                             "times a power of 2")
        self.coarse_resolution = coarse_resolution  # the spatially shrunk level, refined below it
        self.directional_shrinkage = directional_shrinkage
        self.energy = np.zeros((layout.num_cells, self.bins))        # sum of record values per bin
        self.lit_bins = np.zeros((layout.num_cells, self.bins), dtype=np.int64)  # records that carried light
        self.irradiance_sum = np.zeros(layout.num_cells)              # sum of record values per cell
        self.vertices = np.zeros(layout.num_cells, dtype=np.int64)     # path vertices recorded per cell
        self.min_vertices_for_radiance = 64
        self.records = 0
        # False: the cells choose NEE's emitters only (the light guide), every direction is the
        # BSDF's (a frame whose samples mostly find light, but lit by several emitters).
        self.directions = True
        # True while a learning pass measures the light guide against the scene's own emitter
        # selection (frame_guide.py: every other lane of its kernels selects as the scene does).
        self.compare_lights = False
        # The light guide (emitter selection per cell) shares the cells: with the scene's own
        # selection probabilities of its emitters (two or more), else None.
        self.lights = None
        if light_prob is not None:
            from worker.engine.guiding.light_guide import LightGuide
            self.lights = LightGuide(layout.dims, ORIENTATIONS, capacity, light_prob, uniform_mix=light_mix)
        self._arrays: GuideArrays | None = None  # made on first use (a learning part's guide only adds records)

    @property
    def arrays(self) -> GuideArrays:
        """What the kernel reads: the last :meth:`build`'s tables (before any, every cell BSDF only)."""
        if self._arrays is None:
            self._arrays = self._empty_arrays()
        return self._arrays

    @arrays.setter
    def arrays(self, value: GuideArrays) -> None:
        self._arrays = value

    @property
    def lights_only(self) -> bool:
        """The guide serves NEE's choice of emitter alone (no directions)."""
        return self.lights is not None and not self.directions

    # ------------------------------------------------ sharing a frame's guide ---
    #: The statistics a guide is built from: everything :meth:`add` accumulates.
    STATE_FIELDS = ("energy", "lit_bins", "irradiance_sum", "vertices")

    def state_arrays(self) -> dict[str, np.ndarray]:
        """What the guide is built from (the accumulated records, the layout, the light guide's
        records, ``directions``): :meth:`load_state` rebuilds the same guide from it."""
        lights = {} if self.lights is None else {name: getattr(self.lights, name)
                                                  for name in self.lights.STATE_FIELDS}
        layout = {"bbox_min": np.asarray(self.layout.bbox_min), "bbox_max": np.asarray(self.layout.bbox_max),
                  "dims": np.asarray(self.layout.dims, dtype=np.int64)}
        return {"records": np.int64(self.records), **layout, "directions": np.bool_(self.directions), **lights,
                **{name: getattr(self, name) for name in self.STATE_FIELDS}}

    def seed_from(self, key: "WorldGuide") -> "WorldGuide":
        """This empty guide with the records of ``key``, another frame's guide (GuidingSpec.reuse),
        built. Same layout, capacity and emitters required: make this guide on ``key.layout``."""
        if self.records:
            raise ValueError("seed_from needs an empty guide")
        if self.layout != key.layout:
            raise ValueError(f"the key frame's guide has the grid {key.layout}, this one {self.layout}: "
                             "make this guide on the key frame's layout")
        owners = [(self, key, name) for name in self.STATE_FIELDS]
        if (self.lights is None) != (key.lights is None):
            raise ValueError("the key frame's guide and this frame's differ in their light guide: the frames "
                             "have different emitters")
        if self.lights is not None:
            owners += [(self.lights, key.lights, name) for name in self.lights.STATE_FIELDS]
        for mine, theirs, name in owners:
            if getattr(theirs, name).shape != getattr(mine, name).shape:
                raise ValueError(f"world guide state {name} has shape {getattr(theirs, name).shape} in the key "
                                 f"frame, {getattr(mine, name).shape} here: the frames' scenes differ")
        for mine, theirs, name in owners:
            setattr(mine, name, getattr(theirs, name).copy())
        self.records = key.records
        self.directions = key.directions
        self.build()
        return self

    def load_state(self, blob) -> "WorldGuide":
        """Replace this guide's records with those of a :meth:`state_arrays` mapping and build; same
        layout and resolution required (the state of another spec or scene is refused)."""
        owners = [(self, name) for name in self.STATE_FIELDS]
        if self.lights is not None:
            owners += [(self.lights, name) for name in self.lights.STATE_FIELDS]
        for owner, name in owners:
            if name not in blob:
                raise ValueError(f"world guide state has no {name}: it was built for another scene or spec")
            value = blob[name]
            if value.shape != getattr(owner, name).shape:
                raise ValueError(f"world guide state {name} has shape {value.shape}, this guide "
                                 f"{getattr(owner, name).shape}: it was built for another scene or spec")
            setattr(owner, name, value.astype(getattr(owner, name).dtype))
        self.records = int(blob["records"])
        self.directions = bool(blob["directions"])
        self.build()
        return self

    def _empty_arrays(self) -> GuideArrays:
        size = self.capacity * self.bins
        return GuideArrays(prob=np.full(size, 1.0 / self.bins, np.float32), threshold=np.ones(size, np.float32),
                           alias=np.tile(np.arange(self.bins, dtype=np.uint32), self.capacity),
                           cell_alpha=np.zeros(self.capacity, np.float32),
                           cell_radiance=np.zeros(self.capacity, np.float32), layout=self.layout,
                           resolution=self.resolution, lights=None if self.lights is None else self.lights.arrays,
                           directions=self.directions, compare_lights=self.compare_lights)

    def add(self, index: np.ndarray, value: np.ndarray, vertices: int | None = None,
            light_index: np.ndarray | None = None, light_value: np.ndarray | None = None) -> None:
        """Records: ``index`` = cell * bins + bin, ``value`` = L_i |cos| luminance / p(w) (>= 0).

        The first ``vertices`` records (default: all) are one per path vertex; the rest (the
        vertices' emitter samples) add to the same estimates without counting a vertex.
        ``light_index``/``light_value`` are the light guide's records (``LightGuide.add``).
        """
        if self.lights is not None and light_index is not None:
            self.lights.add(light_index, light_value)
        index = np.asarray(index, dtype=np.int64)
        value = np.asarray(value, dtype=np.float64)
        keep = np.isfinite(value) & (value >= 0) & (index >= 0) & (index < self.energy.size)
        is_vertex = np.arange(len(index)) < (len(index) if vertices is None else vertices)
        index, value, is_vertex = index[keep], value[keep], is_vertex[keep]
        cells = index // self.bins
        # Unclamped sums: the mean irradiance of a cell (Russian roulette reads it).
        self.irradiance_sum += np.bincount(cells, weights=value, minlength=len(self.irradiance_sum))
        self.vertices += np.bincount(cells[is_vertex], minlength=len(self.vertices))
        self.records += len(index)
        if not self.directions:
            return  # no directional distribution is built from them (see build)
        lit = value > 0
        if lit.sum() > 100:
            # A few lucky paths (light found through a low-density direction) carry most of the
            # energy and would make the guide a handful of spikes: for learning only (the image
            # is not affected), records are clamped at a high quantile of the lit ones.
            value = np.minimum(value, np.quantile(value[lit], self.clamp_quantile))
        _add_per_bin(self.energy, index, value)
        _add_per_bin(self.lit_bins, index[value > 0])

    @property
    def lit_records(self) -> np.ndarray:
        """(cells,) records that carried light."""
        return self.lit_bins.sum(axis=1)

    def _coarse(self, a: np.ndarray, res: int) -> np.ndarray:
        """(cells, R*R) bins summed into (cells, res*res) (R a multiple of res)."""
        f = self.resolution // res
        return a.reshape(len(a), res, f, res, f).sum(axis=(2, 4)).reshape(len(a), res * res)

    def _refined(self, coarse: np.ndarray, coarse_res: int, rows: np.ndarray) -> np.ndarray:
        """The fine distribution of cells ``rows`` (their coarse distributions ``coarse``): each
        coarse bin's mass split over its 4 children, level by level, by the children's share of
        the energy, shrunk toward an even split by ``directional_shrinkage`` lit records (an
        adaptive quadtree in effect: bins refine where records say, else split evenly)."""
        p, res, cells = coarse.reshape(-1, coarse_res, coarse_res), coarse_res, len(coarse)
        k = self.directional_shrinkage
        energy, lit_bins = self.energy[rows], self.lit_bins[rows].astype(np.float64)
        while res < self.resolution:
            res *= 2
            e = self._coarse(energy, res).reshape(cells, res // 2, 2, res // 2, 2)
            n = self._coarse(lit_bins, res).reshape(cells, res // 2, 2, res // 2, 2)
            e_parent = e.sum(axis=(2, 4), keepdims=True)
            n_parent = n.sum(axis=(2, 4), keepdims=True)
            share = np.where(e_parent > 0, e / np.where(e_parent > 0, e_parent, 1.0), 0.25)
            share = (n_parent * share + k * 0.25) / (n_parent + k)
            p = (p[:, :, None, :, None] * share).reshape(cells, res, res)
        return p.reshape(cells, -1)

    def _shrunk_distributions(self) -> tuple[np.ndarray, np.ndarray]:
        """Each cell's coarse distribution, shrunk toward its neighbourhood's
        (:func:`shrink_toward_blocks`): (prob (cells, b) at the coarse resolution, lit support
        (cells,)). The support (own plus block lit records) decides whether a cell guides at all.
        """
        dx, dy, dz = self.layout.dims
        coarse_res = min(self.resolution, self.coarse_resolution)
        o, b = ORIENTATIONS, coarse_res * coarse_res
        energy = self._coarse(self.energy, coarse_res).reshape(dz, dy, dx, o, b)
        lit = self.lit_records.reshape(dz, dy, dx, o).astype(np.float64)
        p0, block_lit = shrink_toward_blocks(energy, lit, self.shrinkage, np.full(b, 1.0 / b))
        return p0.reshape(-1, b), (lit + block_lit).reshape(-1)

    def build(self) -> GuideArrays:
        """Alias tables from all records so far; cells whose neighbourhood has too few lit
        records get alpha 0 (BSDF sampling only). Only those cells are refined to the full
        resolution (most of a scene's grid is empty space). Without ``directions`` no cell
        guides, and the directional distributions are not built (a third of a lights-only
        learning pass's time on veach-mis)."""
        if self.directions:
            coarse, support = self._shrunk_distributions()
            learnt = support >= self.min_records
        else:
            learnt = np.zeros(self.layout.num_cells, dtype=bool)
        prob = np.full(self.energy.shape, 1.0 / self.bins)
        threshold = np.ones(prob.shape)
        alias = np.tile(np.arange(self.bins, dtype=np.int64), (len(prob), 1))
        rows = np.flatnonzero(learnt)
        if len(rows):
            shrunk = self._refined(coarse[rows], min(self.resolution, self.coarse_resolution), rows)
            prob[rows] = (1.0 - self.uniform_mix) * shrunk + self.uniform_mix / self.bins
            sub_t, sub_a = threshold[rows], alias[rows]
            build_alias(np.ascontiguousarray(prob[rows]), sub_t, sub_a)
            threshold[rows], alias[rows] = sub_t, sub_a
        if self.lights is not None:
            self.lights.build()
        arrays = self._empty_arrays()
        n = self.layout.num_cells * self.bins
        arrays.prob[:n] = prob.ravel()
        arrays.threshold[:n] = threshold.ravel()
        arrays.alias[:n] = alias.ravel()
        arrays.cell_alpha[:self.layout.num_cells] = np.where(learnt, self.alpha, 0.0)
        # Mean incident radiance: records estimate the irradiance E = integral of L_i |cos| per
        # vertex, and a diffuse surface's mean radiance is E / pi.
        known = self.vertices >= self.min_vertices_for_radiance
        arrays.cell_radiance[:self.layout.num_cells] = np.where(
            known, self.irradiance_sum / np.maximum(self.vertices, 1) / math.pi, 0.0)
        self.arrays = arrays
        return arrays

    @property
    def learnt_cells(self) -> int:
        return int((self.arrays.cell_alpha > 0).sum())

    # ------------------------------------------- reference implementations (tests) ---
    def pdf(self, cell: np.ndarray, directions: np.ndarray) -> np.ndarray:
        """p_guide(w | cell) per steradian, as the kernel computes it."""
        b = direction_to_bin(directions, self.resolution)
        return self.arrays.prob[np.asarray(cell) * self.bins + b].astype(np.float64) * self.bins / FOUR_PI

    def sample(self, cell: np.ndarray, u1: np.ndarray, u2: np.ndarray) -> np.ndarray:
        """Directions drawn from cell's distribution with uniform numbers u1, u2 (as the kernel does)."""
        b, within = alias_pick(self.arrays.threshold, self.arrays.alias, cell, self.bins, u1)
        row, col = np.divmod(b, self.resolution)
        return square_to_direction((row + within) / self.resolution,
                                   (col + np.asarray(u2, dtype=np.float64)) / self.resolution)


def _add_per_bin(total: np.ndarray, index: np.ndarray, value: np.ndarray | None = None) -> None:
    """``total.flat[i] += `` the sum of ``value`` (or the count) of the records at ``i``, for every i.

    Each bin's records are summed in their order from 0 and then added, as ``np.bincount`` over
    all of ``total`` would (the same bits), but where the records are few against the bins (a
    learning part's small wavefront: 4k records, 786k bins) only over the bins they touch: the
    dense pass over every bin was most of such a wavefront's host time."""
    if len(index) * 8 >= total.size:
        sums = np.bincount(index, weights=value, minlength=total.size)
        total += sums.astype(total.dtype, copy=False).reshape(total.shape)
        return
    bins, inverse = np.unique(index, return_inverse=True)
    total.flat[bins] += np.bincount(inverse, weights=value, minlength=len(bins)).astype(total.dtype, copy=False)
