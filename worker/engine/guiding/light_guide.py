"""Which light to sample at a vertex: an emitter-selection distribution per world-guide cell.

Next-event estimation (NEE) picks one emitter per vertex and samples a point on it. Mitsuba
picks in proportion to the emitters' ``sampling_weight`` (all 1 by default), wherever the
vertex is. In a scene lit by many small lights most of a vertex's direct light comes from
one or two of them and the others are far, dim or occluded: on staircase2 (13 lights) the
brightest light gives 90% of a first-hit pixel's direct light on average, and choosing each
light in proportion to its contribution, mixed half and half with the uniform choice, cut
the first-hit NEE variance 7x in an oracle experiment (per-pixel contributions from 16
samples of each light; BENCHMARKS.md). This guide learns that choice per cell of the world
guide's grid (same cells: grid cell x orientation of the facing normal), from the learning
pass's own emitter samples.

**Estimator.** With the emitter e drawn with probability P(e | c) at a vertex x in cell c
and a point on it with density p_e(y | x) (per solid angle, as the emitter's own
``sample_direction`` gives it), the NEE estimate

    X = f(x, w_y) L_e(y) V(x, y) / (P(e | c) p_e(y | x))

is unbiased for the direct light wherever P(e | c) > 0 for every emitter that can contribute:
the defensive mixture with the scene's own selection probabilities (``uniform_mix``) keeps
every P(e | c) >= uniform_mix * P_scene(e) > 0. MIS against BSDF sampling uses the same
density ``P(e | c) p_e`` of the cell the BSDF sample left from, so the weights still sum to one.

**Learning.** Every emitter sample at a vertex of cell c is a record (c, e, X) with the
luminance of X without its MIS weight (the whole direct light, whatever strategy carries it
in the image) and with visibility (occluded lights earn nothing). ``sum of X over the
records of (c, e) / records of c`` estimates the mean direct light of emitter e over the
cell's vertices, whatever distribution drew the records, and the guide selects in
proportion to it. Only vertices whose BSDF has a diffuse lobe use the guide and teach it
(``light_guide_kernel.light_row``): at a glossy vertex MIS gives most of a small light's
contribution to NEE, and a cell's mean, spread over vertices of other orientations on the
plate, could starve exactly that light and leave it to rare BSDF hits (fireflies on
veach-mis); those vertices select as the scene does. A cell's own estimate from n records that carried light is shrunk toward
its 2 x 2 x 2 block's (same orientation) and that toward the whole grid's,
``(n * p_own + k * p_parent) / (n + k)``, as the directional guide does.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from worker.engine.guiding.distributions import alias_pick, build_alias, shrink_toward_blocks

#: At most this many emitters: beyond it the table per cell outgrows what a gather should
#: read, and Mitsuba's own selection is used (a light hierarchy would be the tool there).
MAX_LIGHTS = 64


@dataclass
class LightArrays:
    """What the kernel reads: ``capacity`` cells x ``count`` emitters, float32/uint32, and one
    row more (``scene_row``) with the scene's own selection, for the vertices the guide does not
    serve."""

    prob: np.ndarray        # ((capacity + 1) * count,) P(e | c)
    threshold: np.ndarray   # ((capacity + 1) * count,) alias threshold
    alias: np.ndarray       # ((capacity + 1) * count,) uint32: the emitter taken above the threshold
    count: int              # emitters in the scene (E)
    scene_row: int          # the row of the scene's own selection (= capacity)


def alias_tables(prob: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(threshold, alias) of Vose's alias method for each row of ``prob`` (rows sum to 1)."""
    threshold = np.ones(prob.shape)
    alias = np.tile(np.arange(prob.shape[1], dtype=np.int64), (len(prob), 1))
    build_alias(np.ascontiguousarray(prob, dtype=np.float64), threshold, alias)
    return threshold, alias


class LightGuide:
    """Emitter selection per cell, learnt from emitter-sample records (module docstring)."""

    #: The statistics a guide is built from (shared between workers with the world guide's).
    STATE_FIELDS = ("light_sum", "light_lit", "light_samples")

    def __init__(self, grid_dims: tuple[int, int, int], orientations: int, capacity: int,
                 scene_prob: np.ndarray, uniform_mix: float = 0.1, shrinkage: float = 16.0):
        self.grid_dims, self.orientations = tuple(grid_dims), orientations
        self.num_cells = int(np.prod(grid_dims)) * orientations
        self.capacity = capacity
        self.scene_prob = np.asarray(scene_prob, dtype=np.float64)
        self.scene_prob = self.scene_prob / self.scene_prob.sum()
        self.count = len(self.scene_prob)
        self.uniform_mix, self.shrinkage = uniform_mix, shrinkage
        self.light_sum = np.zeros((self.num_cells, self.count))          # sum of X per (cell, emitter)
        self.light_lit = np.zeros(self.num_cells, dtype=np.int64)         # records with X > 0 per cell
        self.light_samples = np.zeros(self.num_cells, dtype=np.int64)     # records per cell
        self.arrays = self._arrays(np.tile(self.scene_prob, (self.num_cells, 1)))

    def add(self, index: np.ndarray, value: np.ndarray) -> None:
        """Records: ``index`` = cell * count + emitter, ``value`` = luminance of X (>= 0)."""
        index = np.asarray(index, dtype=np.int64)
        value = np.asarray(value, dtype=np.float64)
        keep = np.isfinite(value) & (value >= 0) & (index >= 0) & (index < self.light_sum.size)
        index, value = index[keep], value[keep]
        cells = index // self.count
        self.light_sum += np.bincount(index, weights=value, minlength=self.light_sum.size).reshape(self.light_sum.shape)
        self.light_samples += np.bincount(cells, minlength=self.num_cells)
        self.light_lit += np.bincount(cells[value > 0], minlength=self.num_cells)

    def selection(self) -> np.ndarray:
        """P(e | c), (num_cells, count): the shrunk estimates mixed with the scene's own choice."""
        dx, dy, dz = self.grid_dims
        mean = self.light_sum / np.maximum(self.light_samples, 1)[:, None]
        lit = self.light_lit.reshape(dz, dy, dx, self.orientations).astype(np.float64)
        # Means weighted by the records that carried light, so that a block is not ruled by one
        # cell's few samples (a cell's own distribution is the same either way).
        weighted = mean.reshape(dz, dy, dx, self.orientations, self.count) * lit[..., None]
        p_cell, _ = shrink_toward_blocks(weighted, lit, self.shrinkage, self.scene_prob)
        p_cell = p_cell.reshape(self.num_cells, self.count)
        return (1.0 - self.uniform_mix) * p_cell + self.uniform_mix * self.scene_prob

    def build(self) -> LightArrays:
        self.arrays = self._arrays(self.selection())
        return self.arrays

    def _arrays(self, prob: np.ndarray) -> LightArrays:
        full = np.tile(self.scene_prob, (self.capacity + 1, 1))
        full[:len(prob)] = prob
        threshold, alias = alias_tables(full)
        return LightArrays(prob=full.astype(np.float32).ravel(), threshold=threshold.astype(np.float32).ravel(),
                           alias=alias.astype(np.uint32).ravel(), count=self.count, scene_row=self.capacity)

    # ------------------------------------------- reference implementations (tests) ---
    def sample(self, cell: np.ndarray, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(emitter, the rescaled number left for the emitter's own sampling), as the kernel draws them."""
        return alias_pick(self.arrays.threshold, self.arrays.alias, cell, self.count, u)
