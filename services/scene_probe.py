"""Loading an upload in Mitsuba, confined to its own files, and doing it at submit in a child process.

The API must refuse at submit what a worker would fail on later: a plugin Mitsuba does not
know, a parameter of the wrong type, a scene without a sensor, a frame size the renderer
refuses. Only Mitsuba's own loader knows all of that, so :func:`probe_scene` loads the scene
with each distinct parameter set of the job, in a child process (``python -m
services.scene_probe``) with the ``scalar_rgb`` variant, a memory limit and a time limit: the
API process never loads a scene, and a scene that crashes or hangs the loader costs a child.
What the load reports (film size, sensor, emitters, shapes) is kept with the job.

:func:`load_confined` is the one way pssfarm loads an upload (here and in the workers): the
scene is resolved and checked by ``services.scene_paths`` first, then loaded from that resolved
text with a file resolver holding only the scene's folder and Mitsuba's own plugins.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
import threading
from dataclasses import dataclass
from pathlib import Path

#: Limits of one probe (all of a job's parameter sets, one child process).
PROBE_MEMORY_BYTES = 8 << 30
PROBE_BASE_SECONDS = 30.0
PROBE_SECONDS_PER_SET = 2.0
#: At most this many distinct parameter sets are loaded at submit (first, last and evenly spaced
#: between); every one of them is still checked for its files (services.scene_paths).
MAX_PROBED_SETS = 64

_RESOLVER_LOCK = threading.Lock()


class ProbeError(ValueError):
    """Mitsuba refused the scene (its message, with the upload's own file names) or the load
    ran out of time or memory."""


@dataclass(frozen=True)
class SceneReport:
    """What loading one parameter set of a scene told: kept with the job."""

    film_size: tuple[int, int]
    sensor: str
    sensors: int
    emitters: int
    shapes: int
    # The film's crop window when it renders one of its frame ((width, height), (x, y)), and that
    # frame's size; None when the film renders all of it (film_size is the crop's size).
    film_crop: tuple | None = None

    def to_dict(self) -> dict:
        return {"film_size": list(self.film_size), "sensor": self.sensor, "sensors": self.sensors,
                "emitters": self.emitters, "shapes": self.shapes,
                "film_crop": None if self.film_crop is None else [list(v) for v in self.film_crop]}


def load_confined(mi, upload_root: Path, scene_path: Path, params: dict[str, str]):
    """Load an uploaded scene so that it reads only its upload's files (services.scene_paths).

    Raises ``ScenePathError`` for a path outside the upload, and whatever Mitsuba raises for a
    scene it cannot load.
    """
    from services.scene_paths import FolderFiles, ScenePathError, resolve_scene

    root = upload_root.resolve()
    try:
        entry = scene_path.resolve().relative_to(root).as_posix()
    except ValueError:
        raise ScenePathError(f"the scene file {scene_path} is outside its upload folder") from None
    resolved = resolve_scene(FolderFiles(root), entry, params)
    confined = mi.FileResolver()
    confined.clear()
    confined.append(str(scene_path.resolve().parent))
    confined.append(str(Path(mi.__file__).resolve().parent))  # Mitsuba finds its plugins through it
    with _RESOLVER_LOCK:
        previous = mi.file_resolver()
        mi.set_file_resolver(confined)
        try:
            return mi.load_string(resolved.xml, optimize=False)
        finally:
            mi.set_file_resolver(previous)


def param_set_key(params: dict[str, str]) -> tuple:
    """A parameter set as a hashable key (the same set in any order gives the same key)."""
    return tuple(sorted(params.items()))


def _sample_sets(param_sets: list[dict[str, str]]) -> list[dict[str, str]]:
    """The distinct parameter sets, in order; at most MAX_PROBED_SETS of them, evenly spread."""
    unique = list({param_set_key(p): p for p in param_sets}.values()) or [{}]
    if len(unique) <= MAX_PROBED_SETS:
        return unique
    step = (len(unique) - 1) / (MAX_PROBED_SETS - 1)
    return [unique[round(i * step)] for i in range(MAX_PROBED_SETS)]


def probe_scene(folder: Path, entry: str, sets: list[dict[str, str]], display_name: str) -> list[SceneReport]:
    """Load ``folder/entry`` with each of ``sets`` in a child process; the reports in the order
    of the sets, or ProbeError with Mitsuba's message."""
    request = json.dumps({"folder": str(folder), "entry": entry, "param_sets": sets})
    timeout = PROBE_BASE_SECONDS + PROBE_SECONDS_PER_SET * len(sets)

    def limit_memory():  # in the child, before it runs Python: address space and no core dumps
        import resource
        resource.setrlimit(resource.RLIMIT_AS, (PROBE_MEMORY_BYTES, PROBE_MEMORY_BYTES))
        resource.setrlimit(resource.RLIMIT_CORE, (0, 0))

    env = {k: v for k, v in os.environ.items() if not k.startswith("DRJIT_")}  # scalar: no JIT back end
    try:
        done = subprocess.run([sys.executable, "-m", "services.scene_probe"], input=request, capture_output=True,
                              text=True, timeout=timeout, preexec_fn=limit_memory, env=env,
                              cwd=str(Path(__file__).resolve().parents[1]))
    except subprocess.TimeoutExpired:
        raise ProbeError(f"{display_name}: Mitsuba did not load the scene within {timeout:.0f} s; "
                         "simplify it (meshes, textures) or split the job") from None
    output = done.stdout.strip().splitlines()
    if done.returncode != 0 or not output:
        if done.returncode < 0 or "MemoryError" in done.stderr or "bad_alloc" in done.stderr:
            raise ProbeError(f"{display_name}: loading the scene in Mitsuba failed (exit {done.returncode}); "
                             f"it may need more than {PROBE_MEMORY_BYTES >> 30} GiB: reduce its textures or meshes")
        raise ProbeError(f"{display_name}: the scene check failed: {done.stderr.strip()[-500:]}")
    answer = json.loads(output[-1])
    if "error" in answer:
        where = "" if len(sets) == 1 else f" with parameters {answer['params']}"
        message = answer["error"].replace(str(folder) + os.sep, "").replace(str(folder), ".")
        raise ProbeError(f"{display_name}{where}: Mitsuba cannot load it: {message}")
    return [SceneReport(tuple(r["film_size"]), r["sensor"], r["sensors"], r["emitters"], r["shapes"],
                        None if r.get("film_crop") is None else tuple(tuple(v) for v in r["film_crop"]))
            for r in answer["reports"]]


_probe_cache: dict[tuple, dict[tuple, SceneReport]] = {}
_probe_cache_lock = threading.Lock()
PROBE_CACHE_SIZE = 256


def probe_upload(sha256: str, kind: str, entry: str, data: bytes, param_sets: list[dict[str, str]],
                 display_name: str) -> dict[tuple, SceneReport]:
    """:func:`probe_scene` for an upload's bytes (a zip or a single XML), unpacked to a temp
    folder: {param_set_key: report} of the sets probed. Answers are kept per (upload,
    parameter sets) in this process, so a scene submitted again is not loaded again."""
    from services.scene_store import unpack_upload

    sets = _sample_sets(param_sets)  # see MAX_PROBED_SETS
    cache_key = (sha256, entry, tuple(param_set_key(p) for p in sets))
    with _probe_cache_lock:
        if cache_key in _probe_cache:
            return _probe_cache[cache_key]
    with tempfile.TemporaryDirectory(prefix="pssfarm-probe-") as tmp:
        unpack_upload(kind, entry, data, Path(tmp))
        reports = probe_scene(Path(tmp), entry, sets, display_name)
    answer = {key: report for key, report in zip(cache_key[2], reports)}
    with _probe_cache_lock:
        _probe_cache[cache_key] = answer
        while len(_probe_cache) > PROBE_CACHE_SIZE:
            _probe_cache.pop(next(iter(_probe_cache)))
    return answer


# ------------------------------------------------------------- the child ---
def _describe(mi, scene) -> dict:
    sensors = scene.sensors()
    if not sensors:
        raise ValueError("the scene has no sensor: add a <sensor> (e.g. type \"perspective\") with a <film>")
    film = sensors[0].film()
    size, crop = [int(v) for v in film.size()], [int(v) for v in film.crop_size()]
    return {"film_size": crop, "sensor": sensors[0].class_name(),
            "sensors": len(sensors), "emitters": len(scene.emitters()), "shapes": len(scene.shapes()),
            "film_crop": None if crop == size else [crop, [int(v) for v in film.crop_offset()], size]}


def _child_main() -> None:
    request = json.loads(sys.stdin.read())
    import mitsuba as mi
    mi.set_variant("scalar_rgb")
    folder = Path(request["folder"])
    reports = []
    for params in request["param_sets"]:
        try:
            scene = load_confined(mi, folder, folder / request["entry"], params)
            reports.append(_describe(mi, scene))
        except Exception as exc:  # noqa: BLE001 - Mitsuba's parser raises RuntimeError with its text
            print(json.dumps({"error": str(exc).strip(), "params": params}))
            return
    print(json.dumps({"reports": reports}))


if __name__ == "__main__":
    _child_main()
