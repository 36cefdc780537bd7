"""The paper's sample budget: collection iterations, then one render iteration.

One budget of ``spp`` samples per pixel is shared: ``collect_fraction`` of it (1/8
in the paper) goes to collection, in 1 iteration, or 2 equal ones above 1024 spp
(section 4.3) or when guiding is adaptive; the rest renders with the trees of the
last iteration. Which iterations reach the image is ``GuidingSpec.combine``
(``worker/engine/accumulate.py``): the paper keeps the render iteration only.
"""

from __future__ import annotations

from dataclasses import dataclass

from services.render_spec import GuidingSpec


@dataclass(frozen=True)
class Iteration:
    spp: int
    collect: bool   # records go into the trees; the pixels are thrown away
    final: bool     # the image iteration


def plan_iterations(spp: int, guiding: GuidingSpec | None, collect_basis: int | None = None) -> list[Iteration]:
    """The iterations for a tile of ``spp``, collecting ``collect_fraction`` of ``collect_basis``
    (default ``spp``; RenderSpec.learning_basis_spp: less with adaptive sampling, whose spp is a
    cap). Unguided (``guiding`` None or disabled): one final iteration."""
    if guiding is None or not guiding.enabled:
        return [Iteration(spp, collect=False, final=True)]
    # Adaptive guiding compares a uniform iteration with a guided one: at least two.
    count = guiding.collect_iterations or (2 if spp > 1024 or guiding.adaptive else 1)
    per_iteration = int((spp if collect_basis is None else collect_basis) * guiding.collect_fraction) // count
    if per_iteration < 1:
        # Too few samples to learn anything: render it all, unguided (the trees stay empty).
        return [Iteration(spp, collect=False, final=True)]
    collect = [Iteration(per_iteration, collect=True, final=False) for _ in range(count)]
    return collect + [Iteration(spp - per_iteration * count, collect=False, final=True)]
