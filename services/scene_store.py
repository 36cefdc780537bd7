"""Uploaded scenes: validation, content-addressed storage in Redis, and a local cache on each worker.

A scene is uploaded as a single Mitsuba ``.xml`` or as a ``.zip`` of the XML with
its meshes and textures. The upload's bytes are stored once under their sha256
(``pssfarm:scene:<sha>``), so a worker on any machine fetches them through Redis
and unpacks them into ``<cache_dir>/<sha>/``, once per machine; no shared
filesystem is needed.

Validation happens before anything is stored, and every problem is a
:class:`SceneError` whose message says what to change:

* a zip must hold exactly one scene XML at its top level (or one named ``scene.xml``);
  a zip whose files all sit in one folder is read as if that folder were the top;
* no absolute paths, ``..`` or links in the zip;
* the XML must parse, have a ``<scene>`` root and no DOCTYPE (no entity tricks);
* every file the scene reads, in any form and with the job's parameters applied, must be in
  the upload (:func:`check_scene_files`, built on ``services.scene_paths``); the API checks it
  for every frame at submit, and workers again before they load.
"""

from __future__ import annotations

import contextlib
import hashlib
import io
import os
import posixpath
import re
import shutil
import stat
import tempfile
import time
import xml.etree.ElementTree as ET
import zipfile
import zlib
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import redis

from services import keys
from services.jobs import SceneRef
from services.scene_paths import MemoryFiles, ScenePathError, params_reaching_files, resolve_scene

#: Largest upload accepted (Redis strings hold at most 512 MiB).
MAX_UPLOAD_BYTES = 256 * 1024 * 1024
#: Largest unpacked size of a zip (a zip bomb guard).
MAX_UNPACKED_BYTES = 2 * 1024 * 1024 * 1024
MAX_ZIP_ENTRIES = 20_000
#: Largest scene XML (or included XML) read while checking a scene.
MAX_XML_BYTES = 64 * 1024 * 1024
#: Mitsuba's hdrfilm default size, used when the scene's film sets none.
DEFAULT_FILM = (768, 576)

_REFERENCE = re.compile(r"\$([A-Za-z_][A-Za-z0-9_]*)")


class SceneError(ValueError):
    """An upload that is not a usable scene; the message says why and what to do."""


@dataclass
class SceneInfo:
    """What the API needs to know about a scene without loading it in Mitsuba."""

    kind: str                                  # "zip" or "xml"
    entry: str                                 # path of the scene XML inside the upload
    root: ET.Element                           # the parsed scene XML
    defaults: dict[str, str] = field(default_factory=dict)   # <default name=... value=...>
    param_names: set[str] = field(default_factory=set)       # defaults and every $name referenced

    def film_size(self, params: dict[str, str]) -> tuple[int, int] | None:
        """The film's (width, height) with ``params`` applied, or None when the XML alone cannot tell
        (no sensor, or a size that comes from an include or an unset parameter)."""
        sensor = self.root.find("sensor")
        if sensor is None:
            return None
        film = sensor.find("film")
        if film is None:
            return DEFAULT_FILM
        values = {**self.defaults, **params}
        size = list(DEFAULT_FILM)
        for element in film.findall("integer"):
            name = element.get("name")
            if name not in ("width", "height"):
                continue
            text = _REFERENCE.sub(lambda m: values.get(m.group(1), m.group(0)), element.get("value", ""))
            try:
                size[0 if name == "width" else 1] = int(text)
            except ValueError:
                return None
        return size[0], size[1]


# ------------------------------------------------------------ validation ---
def inspect_upload(filename: str, data: bytes) -> SceneInfo:
    """Validate an upload and describe it; raises SceneError with what to fix."""
    if len(data) > MAX_UPLOAD_BYTES:
        raise SceneError(f"{filename} is {len(data) >> 20} MiB; uploads are limited to "
                         f"{MAX_UPLOAD_BYTES >> 20} MiB (compress textures or decimate meshes)")
    if data[:4] == b"PK\x03\x04" or filename.lower().endswith(".zip"):
        return _inspect_zip(filename, data)
    if filename.lower().endswith(".xml") or data.lstrip()[:1] == b"<":
        info = _parse_scene_xml(filename, data, "xml", "scene.xml")
        referenced = _referenced_files(info.root)
        if referenced:
            raise SceneError(
                f"{filename} refers to files ({', '.join(sorted(referenced)[:5])}); a single .xml upload "
                "cannot carry them: upload a .zip of the scene folder instead (or pass the folder to pssfarm submit)")
        return info
    raise SceneError(f"{filename} is neither a Mitsuba scene .xml nor a .zip of one")


def _safe_name(name: str) -> bool:
    if name.startswith(("/", "\\")) or "\\" in name or re.match(r"^[A-Za-z]:", name):
        return False
    return ".." not in name.split("/")


def _inspect_zip(filename: str, data: bytes) -> SceneInfo:
    try:
        archive = zipfile.ZipFile(io.BytesIO(data))
    except zipfile.BadZipFile as exc:
        raise SceneError(f"{filename} is not a valid zip archive ({exc})") from exc
    with archive:
        infos = archive.infolist()
        if len(infos) > MAX_ZIP_ENTRIES:
            raise SceneError(f"{filename} holds {len(infos)} entries; at most {MAX_ZIP_ENTRIES} are allowed")
        files = []
        for info in infos:
            if not _safe_name(info.filename):
                raise SceneError(f"{filename}: the entry {info.filename!r} has an absolute path or '..'; "
                                 "zip the scene folder with relative paths")
            if stat.S_ISLNK(info.external_attr >> 16):
                raise SceneError(f"{filename}: the entry {info.filename!r} is a symbolic link; zip real files")
            if not info.is_dir():
                files.append(info.filename)
        if sum(i.file_size for i in infos) > MAX_UNPACKED_BYTES:
            raise SceneError(f"{filename} unpacks to more than {MAX_UNPACKED_BYTES >> 30} GiB")
        if not files:
            raise SceneError(f"{filename} is an empty zip; it must hold the scene XML and its files")

        # A zip of a folder ("door-gap/scene.xml", ...) reads as if the folder were the top level.
        tops = {name.split("/", 1)[0] for name in files}
        base = next(iter(tops)) + "/" if len(tops) == 1 and all("/" in n for n in files) else ""
        top_xml = [n for n in files if n.lower().endswith(".xml") and "/" not in n[len(base):]]
        named = [n for n in files if posixpath.basename(n) == "scene.xml"]
        if base + "scene.xml" in top_xml:
            entry = base + "scene.xml"
        elif len(top_xml) == 1:
            entry = top_xml[0]
        elif not top_xml and len(named) == 1:
            entry = named[0]
        else:
            found = ", ".join(top_xml) if top_xml else "none"
            raise SceneError(
                f"{filename} must hold exactly one scene XML at its top level, or one named scene.xml; "
                f"found at the top level: {found}. Rename the scene to scene.xml or remove the other XML files")
        info = _parse_scene_xml(filename, _read_member(archive, entry, filename), "zip", entry)
        return info


#: What a damaged or lying archive raises while a member inflates (a member never inflates past
#: the size it declares: zipfile stops there, and the CRC then fails).
_INFLATE_ERRORS = (zipfile.BadZipFile, zlib.error, EOFError, NotImplementedError)


def _read_member(archive: zipfile.ZipFile, name: str, filename: str) -> bytes:
    try:
        return archive.read(name)
    except _INFLATE_ERRORS as exc:
        raise SceneError(f"{filename}: the entry {name!r} does not unpack ({exc}); zip the scene again") from None


def _parse_scene_xml(filename: str, data: bytes, kind: str, entry: str) -> SceneInfo:
    if b"<!DOCTYPE" in data or b"<!ENTITY" in data:
        raise SceneError(f"{entry} in {filename} has a DOCTYPE or ENTITY declaration; Mitsuba scenes need "
                         "none: remove it")
    try:
        root = ET.fromstring(data)
    except ET.ParseError as exc:
        raise SceneError(f"{entry} in {filename} is not well-formed XML: {exc}") from exc
    if root.tag != "scene":
        raise SceneError(f"{entry} in {filename} has the root element <{root.tag}>; "
                         "a Mitsuba scene starts with <scene version=\"3.0.0\">")
    defaults = {d.get("name"): d.get("value", "") for d in root.iter("default") if d.get("name")}
    names = set(defaults)
    for element in root.iter():
        for value in element.attrib.values():
            names.update(_REFERENCE.findall(value))
    return SceneInfo(kind=kind, entry=entry, root=root, defaults=defaults, param_names=names)


def _referenced_files(root: ET.Element) -> set[str]:
    """Files named literally by the scene (for the single-XML message; check_scene_files is the rule)."""
    refs = {e.get("value", "") for e in root.iter("string") if e.get("name") == "filename"}
    refs |= {e.get("filename", "") for e in root.iter() if e.tag in ("include", "spectrum")}
    return {r for r in refs if r and "$" not in r}


class _ZipFiles:
    """A zip's members as upload files (services.scene_paths.UploadFiles), read only when asked."""

    def __init__(self, archive: zipfile.ZipFile):
        self.archive = archive
        self.index = MemoryFiles({info.filename: b"" for info in archive.infolist() if not info.is_dir()})

    def is_file(self, path: str) -> bool:
        return self.index.is_file(path)

    def is_dir(self, path: str) -> bool:
        return self.index.is_dir(path)

    def read(self, path: str) -> bytes:
        info = self.archive.getinfo(path)
        if info.file_size > MAX_XML_BYTES:
            raise SceneError(f"{path} unpacks to {info.file_size >> 20} MiB; a scene XML may be at most "
                             f"{MAX_XML_BYTES >> 20} MiB: move large data into PLY or OBJ files")
        return _read_member(self.archive, path, "the scene archive")


def check_scene_files(filename: str, data: bytes, info: SceneInfo,
                      param_sets: list[dict[str, str]]) -> None:
    """Refuse (SceneError) an upload that, with any of ``param_sets`` applied, would read a file
    outside itself or one it does not hold: meshes, textures, spectra, includes, <path> folders,
    whether written literally, through <default> values or through the job's params.

    Parameter sets that differ only in parameters no file reference uses read the same files:
    one of them is checked (an animation's 10,000 frames, each its own ``frame``, took 8 s
    checked one by one). A parameter value holding a "$" could bring any parameter into a file
    name: then every set is checked."""
    try:
        with contextlib.ExitStack() as stack:
            if info.kind == "zip":
                archive = stack.enter_context(zipfile.ZipFile(io.BytesIO(data)))
                files = _ZipFiles(archive)
                xml_names = [n.filename for n in archive.infolist()
                             if not n.is_dir() and n.filename.lower().endswith(".xml")]
            else:
                files, xml_names = MemoryFiles({info.entry: data}), [info.entry]
            names = {name for params in param_sets for name in params}
            relevant = None
            if names and not any("$" in value for params in param_sets for value in params.values()):
                relevant = params_reaching_files([files.read(name) for name in xml_names], names)
            unique = {}
            for params in param_sets or [{}]:
                key = tuple(sorted((k, v if relevant is None or k in relevant else None) for k, v in params.items()))
                unique.setdefault(key, params)
            for key in sorted(unique):
                resolve_scene(files, info.entry, dict(unique[key]))
    except ScenePathError as exc:
        hint = ("" if info.kind == "zip" else
                " (a single .xml upload carries no other file: upload a .zip of the scene folder)")
        raise SceneError(f"{filename}: {exc}{hint}") from None


# ---------------------------------------------------------------- store ---
def unpack_upload(kind: str, entry: str, data: bytes, folder: Path) -> None:
    """Write an upload's files into ``folder`` (an existing, empty folder)."""
    if kind == "zip":
        with zipfile.ZipFile(io.BytesIO(data)) as archive:
            for info in archive.infolist():
                if not _safe_name(info.filename):  # validated at upload; checked again here
                    raise SceneError(f"unsafe entry {info.filename!r} in the scene upload")
            try:
                archive.extractall(folder)
            except _INFLATE_ERRORS as exc:
                raise SceneError(f"the scene upload does not unpack ({exc})") from None
    else:
        (folder / entry).write_bytes(data)


def scene_ref(filename: str, data: bytes, info: SceneInfo) -> SceneRef:
    """The content address (sha256) and description of a validated upload."""
    return SceneRef(sha256=hashlib.sha256(data).hexdigest(), kind=info.kind, entry=info.entry,
                    name=os.path.basename(filename), param_names=sorted(info.param_names))


class SceneStore:
    """Scenes by sha256 in Redis (a binary client: ``decode_responses=False``), cached on disk.

    **Garbage.** A blob lives while a job that uses it is queued or running, and for
    ``grace_s`` after its last submission (a job's record is created just after its scene is
    stored); :meth:`collect_garbage` (the compositor runs it) deletes the others. A machine's
    cache of unpacked scenes is held under ``cache_bytes``: the folders used least recently go
    first, never one used in the last ``grace_s`` (a worker may be loading from it).
    """

    def __init__(self, client: redis.Redis, cache_dir: str | Path, cache_bytes: int = 8 << 30,
                 grace_s: float = 3600.0):
        self.r = client
        self.cache_dir = Path(cache_dir)
        self.cache_bytes, self.grace_s = cache_bytes, grace_s

    def put(self, ref: SceneRef, data: bytes, job_id: str | None = None) -> None:
        """Store an upload described by :func:`scene_ref` (the bytes once, however many jobs use
        them) and note the job that uses it."""
        key = keys.scene(ref.sha256)
        if not self.r.exists(key):
            self.r.hset(key, mapping={"data": data, "kind": ref.kind, "entry": ref.entry, "name": ref.name})
        with self.r.pipeline() as pipe:
            self._note_use(pipe, ref, job_id)
            pipe.execute()

    @staticmethod
    def _note_use(pipe, ref: SceneRef, job_id: str | None) -> None:
        """Queue on ``pipe`` what keeps a blob alive: its last use, and the job that uses it."""
        pipe.hset(keys.scene(ref.sha256), "used_at", repr(time.time()))
        if job_id is not None:
            pipe.sadd(keys.scene_jobs(ref.sha256), job_id)

    def reuse(self, ref: SceneRef, job_id: str) -> bool:
        """Note another job on a blob already stored (a resubmitted job): False when it is gone
        (collected: no job used it for ``grace_s``). A collection racing this call loses (the
        blob is watched, as in :meth:`collect_garbage`)."""
        key = keys.scene(ref.sha256)
        with self.r.pipeline() as pipe:
            try:
                pipe.watch(key)
                if not pipe.exists(key):
                    return False
                pipe.multi()
                self._note_use(pipe, ref, job_id)
                pipe.execute()
                return True
            except redis.WatchError:
                return bool(self.r.exists(key)) and self.reuse(ref, job_id)

    def collect_garbage(self, job_is_live: Callable[[str], bool], now: float | None = None) -> list[str]:
        """Delete the blobs that no queued or running job uses and that no submission used in
        the last ``grace_s``; returns their hashes. A submission racing the deletion wins (the
        blob is watched between the check and the delete)."""
        now = time.time() if now is None else now
        deleted = []
        for key in self.r.scan_iter(match=keys.SCENE_PATTERN.encode(), count=200):
            sha = key.decode().rsplit(":", 1)[1]
            jobs_key = keys.scene_jobs(sha)
            with self.r.pipeline() as pipe:
                try:
                    pipe.watch(key, jobs_key)
                    used_at = pipe.hget(key, "used_at")
                    if used_at is not None and now - float(used_at) < self.grace_s:
                        continue
                    if any(job_is_live(j.decode()) for j in pipe.smembers(jobs_key)):
                        continue
                    pipe.multi()
                    pipe.delete(key, jobs_key)
                    pipe.execute()
                    deleted.append(sha)
                except redis.WatchError:
                    continue  # a submission used it meanwhile: it stays
        return deleted

    def upload_folder(self, ref: SceneRef) -> Path:
        """The folder on this machine that holds the upload's files (and nothing else)."""
        return self.cache_dir / ref.sha256

    def local_path(self, ref: SceneRef) -> Path:
        """The scene XML on this machine: fetched from Redis and unpacked once, then reused."""
        folder = self.cache_dir / ref.sha256
        if not folder.is_dir():
            data = self.r.hget(keys.scene(ref.sha256), "data")
            if data is None:
                raise SceneError(f"scene {ref.sha256} is not in the scene store (was Redis flushed?)")
            if hashlib.sha256(data).hexdigest() != ref.sha256:
                raise SceneError(f"scene {ref.sha256}: the stored bytes do not match their hash")
            self.cache_dir.mkdir(parents=True, exist_ok=True)
            # Unpack beside the final folder, then rename: a concurrent worker never sees half a scene.
            tmp = Path(tempfile.mkdtemp(prefix=f".{ref.sha256[:12]}-", dir=self.cache_dir))
            try:
                unpack_upload(ref.kind, ref.entry, data, tmp)
                os.replace(tmp, folder)
            except OSError:
                if not folder.is_dir():
                    raise
            finally:
                shutil.rmtree(tmp, ignore_errors=True)
            self.trim_cache(keep=folder)
        os.utime(folder)  # "used now": the cache keeps the folders used most recently
        return folder / ref.entry

    def trim_cache(self, now: float | None = None, keep: Path | None = None) -> list[Path]:
        """Remove unpacked scenes, least recently used first, until the cache holds at most
        ``cache_bytes`` (never ``keep``, nor one used in the last ``grace_s``); returns what went."""
        now = time.time() if now is None else now
        if not self.cache_dir.is_dir():
            return []
        folders = []
        for folder in self.cache_dir.iterdir():
            if folder.is_dir() and not folder.name.startswith("."):
                size = sum(f.stat().st_size for f in folder.rglob("*") if f.is_file())
                folders.append((folder.stat().st_mtime, size, folder))
        total = sum(size for _, size, _ in folders)
        removed = []
        for used_at, size, folder in sorted(folders):
            if total <= self.cache_bytes:
                break
            if now - used_at < self.grace_s or folder == keep:
                continue
            shutil.rmtree(folder, ignore_errors=True)
            total -= size
            removed.append(folder)
        return removed
