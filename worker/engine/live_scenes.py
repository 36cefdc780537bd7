"""The scenes this process holds loaded, and what of them a frozen recording must name as inputs.

Why a frozen kernel needs objects of *other* scenes: a traced virtual call over BSDFs
(``si.bsdf()``) dispatches over every BSDF registered in the process, not only the traced
scene's. A frozen function (``dr.freeze``) collects the variables the kernel may read by walking
its inputs; from a scene it reaches the shapes, their BSDFs and the scene's own top-level
objects, and with them the registry of every BSDF that a shape references, in any scene. It
never reaches a BSDF of *another* scene that none of that scene's shapes references (an orphan:
an unnamed ``bumpmap`` around a named BSDF, common in exported scenes). Recording then fails
with "Variable ... was created before recording was started" or "virtual function call ... no
such object instance was found in the function's inputs" (``../shared/scenes/freeze-repro``).
Farm workers keep several scenes loaded (a cache of renderers, a frame that reuses its key
frame's renderer, a benchmark's reference beside its methods), so every recording passes the
other live scenes' *unreferenced* top-level objects as inputs too (:func:`unreferenced_besides`).
Passing the whole other scenes works as well, but each replay then walks all of them (measured:
a small scene's frame 2.3x slower with six others loaded); their unreferenced objects are few.

Scenes register through their owner (``mi.Scene`` takes no weak reference): a scene counts as
live while its owner does. A scene loaded outside the project's loaders (a bare ``mi.load_file``
kept alive by the caller) is not seen; wrap it in :class:`SceneHolder`.
"""

from __future__ import annotations

import threading
import weakref

_lock = threading.Lock()
# owner -> (registration number, the scene, its unreferenced top-level objects)
_owners: "weakref.WeakKeyDictionary[object, tuple[int, object, tuple]]" = weakref.WeakKeyDictionary()
_counter = 0


class SceneHolder:
    """An owner for a scene loaded without one (tests, benchmarks): live while it is referenced."""

    def __init__(self, scene):
        self.scene = scene
        register(self, scene)


def top_level_objects(scene) -> list:
    """The objects the scene holds directly (integrator, sensors, BSDFs, shapes, ...), as its
    ``traverse`` reports them."""
    import mitsuba as mi

    class _Collect(mi.TraversalCallback):
        def __init__(self):
            super().__init__()
            self.objects = []

        def put(self, name, value, flags, *rest):
            if isinstance(value, mi.Object):
                self.objects.append(value)

        def put_value(self, *args):
            pass

    collect = _Collect()
    scene.traverse(collect)
    return collect.objects


def unreferenced_objects(scene) -> tuple:
    """The scene's top-level objects that neither are a shape, sensor, emitter or integrator nor
    a shape's BSDF: the ones only the scene itself leads to (orphan BSDFs, unused textures)."""
    import mitsuba as mi

    used = [shape.bsdf() for shape in scene.shapes()]
    kinds = (mi.Shape, mi.Sensor, mi.Emitter, mi.Integrator)
    return tuple(obj for obj in top_level_objects(scene)
                 if not isinstance(obj, kinds) and not any(obj is bsdf for bsdf in used))


def register(owner, scene) -> None:
    """Count ``scene`` as live for as long as ``owner`` is alive."""
    global _counter
    unreferenced = unreferenced_objects(scene)
    with _lock:
        _counter += 1
        _owners[owner] = (_counter, scene, unreferenced)


def unreferenced_besides(scene) -> tuple:
    """The unreferenced objects of every live scene other than ``scene``, in registration order
    (a recording's inputs must come in a stable order)."""
    with _lock:
        held = sorted(_owners.values(), key=lambda entry: entry[0])
    seen, result = {id(scene)}, []
    for _, other, unreferenced in held:
        if id(other) not in seen:
            seen.add(id(other))
            result.extend(unreferenced)
    return tuple(result)
