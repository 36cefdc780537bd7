"""Resolve an uploaded scene into one self-contained XML that reads only the upload's own files.

An upload is data. Mitsuba's XML can name files in several ways, and any of them could
point a worker at a file of its host (``/etc/passwd``, the worker's own configuration):

* ``<string name="filename" value="..."/>`` (meshes, bitmaps, envmaps, volumes, measured BSDFs)
  and any other ``<string>`` whose name or value is a path;
* the ``filename`` *attribute* of ``<spectrum>`` (read while parsing);
* ``<include filename="..."/>`` (another XML file, itself holding any of these);
* ``<path value="..."/>`` (adds a folder to Mitsuba's file search path);
* any of these built from parameters: ``value="$m"`` with ``<default name="m" value="/etc/passwd"/>``
  or with ``m`` set by the job's ``params``.

:func:`resolve_scene` does what Mitsuba's parser would do before it opens a file: it
substitutes the parameters (job values first, then each ``<default>`` from where it
appears, longest name first, as Mitsuba 3.9's parser does), splices every ``<include>``
into place and removes ``<default>`` and ``<path>``. Every path-like value is resolved the
way Mitsuba's file resolver would (the including file's folder, then the ``<path>``
folders, then the scene's folder) but only inside the upload, and is rewritten to an
explicit path relative to the scene XML. The result has no parameter, no include and no
search path left, so loading it (``mi.load_string`` with a file resolver that holds only
the scene folder) reads exactly the files that were checked: the check and the load
cannot disagree about what a value means.

The API calls it at submit for every frame's parameters (refusing the job with the
element and value at fault); workers call it again before they load (defence in depth).
Error messages name elements and values, never the contents of any file.
"""

from __future__ import annotations

import posixpath
import re
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from pathlib import Path
from typing import Protocol

#: Mitsuba's own limit on nested <include> files.
MAX_INCLUDE_DEPTH = 15

#: ``<string>`` names that always hold a file: "filename", "file", "path", "dir", "*_filename", ...
_FILE_NAME = re.compile(r"(.*_)?(filename|file|path|dir|directory|folder)s?")
#: Values that look like a path whatever their name: a separator, a home folder, a drive, a file extension.
_PATH_VALUE = re.compile(r"[/\\]|^~|^[A-Za-z]:|\.[A-Za-z][A-Za-z0-9]{0,7}$")


class ScenePathError(ValueError):
    """A scene names a file outside its upload (or one that is not there); the message says which."""


class UploadFiles(Protocol):
    """The files of one upload, by POSIX path relative to the upload's root."""

    def is_file(self, path: str) -> bool: ...
    def is_dir(self, path: str) -> bool: ...
    def read(self, path: str) -> bytes: ...


@dataclass
class MemoryFiles:
    """An upload held in memory (a zip's members, or a single XML): name -> bytes."""

    files: dict[str, bytes]
    _dirs: set[str] = field(init=False)

    def __post_init__(self) -> None:
        self._dirs = {""}
        for name in self.files:
            parts = name.split("/")[:-1]
            self._dirs.update("/".join(parts[:i + 1]) for i in range(len(parts)))

    def is_file(self, path: str) -> bool:
        return path in self.files

    def is_dir(self, path: str) -> bool:
        return path in self._dirs

    def read(self, path: str) -> bytes:
        return self.files[path]


class FolderFiles:
    """An unpacked upload on disk; a link that leads out of the folder counts as missing."""

    def __init__(self, root: str | Path):
        self.root = Path(root).resolve()

    def _inside(self, path: str) -> Path | None:
        real = (self.root / path).resolve()
        return real if real == self.root or self.root in real.parents else None

    def is_file(self, path: str) -> bool:
        real = self._inside(path)
        return real is not None and real.is_file()

    def is_dir(self, path: str) -> bool:
        real = self._inside(path)
        return real is not None and real.is_dir()

    def read(self, path: str) -> bytes:
        real = self._inside(path)
        if real is None:
            raise ScenePathError(f"{path} is outside the upload")
        return real.read_bytes()


@dataclass
class ResolvedScene:
    """One self-contained scene XML and the upload files it reads (relative to the upload root)."""

    xml: str
    files: set[str]


# --------------------------------------------------------------- parameters ---
class _Parameters:
    """Mitsuba 3.9's substitution: "$key" replaced longest key first; a <default> adds a key only
    when the job did not set it, from where it appears on; a "$" left unresolved is an error."""

    def __init__(self, values: dict[str, str]):
        self.items: list[tuple[str, str]] = sorted(((f"${k}", str(v)) for k, v in values.items()),
                                                   key=lambda kv: -len(kv[0]))

    def add_default(self, name: str, value: str) -> None:
        key = f"${name}"
        if any(k == key for k, _ in self.items):
            return
        at = next((i for i, (k, _) in enumerate(self.items) if len(key) > len(k)), len(self.items))
        self.items.insert(at, (key, value))

    def substitute(self, value: str, where) -> str:
        """``value`` with the parameters in; ``where()`` describes it for an error message."""
        if "$" not in value:
            return value
        for key, replacement in self.items:
            pos = value.find(key)
            while pos != -1:
                if pos > 0 and value[pos - 1] == "\\":
                    pos = value.find(key, pos + len(key))
                    continue
                value = value[:pos] + replacement + value[pos + len(key):]
                pos = value.find(key, pos + len(replacement))
        if "$" in value:
            # Escaped dollars (\$) would reach Mitsuba as literal text; no real scene needs one, and
            # refusing them keeps what is checked here identical to what Mitsuba reads.
            name = re.search(r"\$([A-Za-z0-9_]*)", value).group(1)
            raise ScenePathError(f"{where()}: the parameter ${name} is not defined (in {value!r}); "
                                 "add <default name=\"...\" value=\"...\"/> or set it in the job's params")
        return value


# ----------------------------------------------------------------- resolver ---
def _describe(element: ET.Element, file: str) -> str:
    attrs = " ".join(f'{k}="{v}"' for k, v in element.attrib.items())
    return f"<{element.tag} {attrs}/> in {file}" if attrs else f"<{element.tag}> in {file}"


def _lexical_join(folder: str, value: str) -> str | None:
    """folder/value normalised, or None when it climbs out of the upload's root."""
    joined = posixpath.normpath(posixpath.join(folder, value)) if folder else posixpath.normpath(value)
    if joined == ".":
        return ""
    if joined == ".." or joined.startswith("../") or joined.startswith("/"):
        return None
    return joined


class _Resolver:
    def __init__(self, files: UploadFiles, entry: str, params: dict[str, str]):
        self.files = files
        self.entry = entry
        self.scene_dir = posixpath.dirname(entry)
        self.params = _Parameters(params)
        self.top_paths: list[str] = []      # <path> folders of the top file: Mitsuba prepends each
        self.strings: list[tuple[ET.Element, str, str]] = []  # (element, value, file): resolved at the end
        self.read: set[str] = {entry}
        self._top_version: str | None = None

    def _search(self, include_dirs: list[str]) -> list[str]:
        """The search path Mitsuba's file resolver holds while a file is parsed: the including
        files' folders (innermost first), the <path> folders (the last one first), the scene's."""
        return [*include_dirs, *reversed(self.top_paths), self.scene_dir]

    def _find(self, value: str, search: list[str], want_dir: bool, element: ET.Element, file: str) -> str:
        if value.startswith(("/", "\\")) or re.match(r"^[A-Za-z]:", value) or value.startswith("~"):
            raise ScenePathError(f"{_describe(element, file)}: {value!r} is an absolute path; scenes may read only the files "
                                 "of their upload: use a path relative to the scene XML, inside the upload")
        if "\\" in value:
            raise ScenePathError(f"{_describe(element, file)}: {value!r} uses backslashes; write the path with '/'")
        for folder in search:
            candidate = _lexical_join(folder, value)
            if candidate is None:
                continue
            if (self.files.is_dir(candidate) if want_dir else self.files.is_file(candidate)):
                return candidate
        kind = "folder" if want_dir else "file"
        raise ScenePathError(f"{_describe(element, file)}: the {kind} {value!r} is not in the upload; scenes may read only "
                             "the files of their upload: add it to the archive, with a path relative to the scene XML")

    def _relative_to_scene(self, path: str) -> str:
        return posixpath.relpath(path, self.scene_dir) if self.scene_dir else path

    def resolve(self) -> ResolvedScene:
        root = _parse(self.files.read(self.entry), self.entry)
        self._top_version = root.get("version")
        if root.tag != "scene":
            raise ScenePathError(f"{self.entry} has the root element <{root.tag}>; "
                                 "a Mitsuba scene starts with <scene version=\"3.0.0\">")
        self._substitute_attributes(root, self.entry)
        self._children(root, self.entry, [], depth=0, top=True)
        # Strings (meshes, bitmaps, ...) are opened when the plugins are made, after parsing: by then
        # every top-level <path> has been prepended, the last one first.
        search = self._search([])
        for element, value, file in self.strings:
            found = self._find(value, search, want_dir=False, element=element, file=file)
            element.set("value", self._relative_to_scene(found))
            self.read.add(found)
        return ResolvedScene(xml=ET.tostring(root, encoding="unicode"), files=self.read)

    def _substitute_attributes(self, element: ET.Element, file: str) -> None:
        for key, value in element.attrib.items():
            element.set(key, self.params.substitute(value, lambda: f"<{element.tag}> in {file}"))

    def _children(self, parent: ET.Element, file: str, include_dirs: list[str], depth: int, top: bool) -> None:
        """Process parent's children in document order, replacing each one by what Mitsuba would see."""
        out: list[ET.Element] = []
        for child in list(parent):
            out.extend(self._element(child, file, include_dirs, depth, top and parent.tag == "scene"))
        for child in list(parent):
            parent.remove(child)
        parent.extend(out)

    def _element(self, element: ET.Element, file: str, include_dirs: list[str], depth: int,
                 at_top: bool) -> list[ET.Element]:
        self._substitute_attributes(element, file)
        tag = element.tag

        if tag == "default":
            name = element.get("name", "")
            if name:
                self.params.add_default(name, element.get("value", ""))
            return []
        if tag == "path":
            if not at_top:
                raise ScenePathError(f"{_describe(element, file)}: <path> may appear only at the top of the scene XML")
            value = element.get("value", "")
            found = self._find(value, [posixpath.dirname(file), *self._search(include_dirs)], want_dir=True,
                               element=element, file=file)
            self.top_paths.append(found)
            return []
        if tag == "include":
            return self._include(element, file, include_dirs, depth)
        if "filename" in element.attrib:
            if tag != "spectrum":
                raise ScenePathError(f"{_describe(element, file)}: only <spectrum> and <include> take a "
                                     "filename attribute")
            found = self._find(element.get("filename"), self._search(include_dirs), want_dir=False,
                               element=element, file=file)
            element.set("filename", self._relative_to_scene(found))
            self.read.add(found)
        if tag == "string":
            name, value = element.get("name", ""), element.get("value", "")
            if value and (_FILE_NAME.fullmatch(name) or _PATH_VALUE.search(value)):
                self.strings.append((element, value, file))
        self._children(element, file, include_dirs, depth, top=False)
        return [element]

    def _include(self, element: ET.Element, file: str, include_dirs: list[str], depth: int) -> list[ET.Element]:
        where = _describe(element, file)
        if depth + 1 >= MAX_INCLUDE_DEPTH:
            raise ScenePathError(f"{where}: more than {MAX_INCLUDE_DEPTH} nested <include> files")
        # Mitsuba prepends the including file's folder while it parses the included one.
        inner_dirs = [posixpath.dirname(file), *include_dirs]
        found = self._find(element.get("filename", ""), self._search(inner_dirs), want_dir=False,
                           element=element, file=file)
        self.read.add(found)
        included = _parse(self.files.read(found), found)
        if _before_v2(included.get("version")) != _before_v2(self._top_version):
            raise ScenePathError(f"{where}: {found} has version {included.get('version')!r} and the scene "
                                 f"{self._top_version!r}; convert both to one format version")
        if included.tag == "scene":
            self._substitute_attributes(included, found)
            self._children(included, found, inner_dirs, depth + 1, top=False)
            return list(included)
        included.attrib.pop("version", None)
        if element.get("name"):  # <include name="..."> names the included object as a property
            included.set("name", element.get("name"))
        return self._element(included, found, inner_dirs, depth + 1, at_top=False)


def _before_v2(version: str | None) -> bool:
    try:
        return int((version or "3").split(".")[0]) < 2
    except ValueError:
        return False


def _parse(data: bytes, name: str) -> ET.Element:
    if b"<!DOCTYPE" in data or b"<!ENTITY" in data:
        raise ScenePathError(f"{name} has a DOCTYPE or ENTITY declaration; Mitsuba scenes need none: remove it")
    try:
        return ET.fromstring(data)
    except ET.ParseError as exc:
        raise ScenePathError(f"{name} is not well-formed XML: {exc}") from None


#: Elements whose attributes decide which files a scene reads (with any ``filename`` attribute).
_FILE_TAGS = {"path", "include", "string", "default"}


def params_reaching_files(documents: list[bytes], names: set[str]) -> set[str] | None:
    """Which of the parameters ``names`` can change the files a scene reads: those whose "$name"
    occurs in an attribute of a <path>, <include>, <string> or <default>, or in any filename
    attribute, of ``documents`` (every XML file of the upload: whatever the scene can include is
    among them). A superset (any occurrence as a substring counts, as Mitsuba substitutes
    substrings); the other parameters only reach values no file name depends on. None when a
    document does not parse: then every parameter counts."""
    texts = []
    for document in documents:
        try:
            root = _parse(document, "upload")
        except ScenePathError:
            return None
        texts += [value for element in root.iter() for key, value in element.attrib.items()
                  if "$" in value and (element.tag in _FILE_TAGS or key == "filename")]
    return {name for name in names if any(f"${name}" in text for text in texts)}


def resolve_scene(files: UploadFiles, entry: str, params: dict[str, str] | None = None) -> ResolvedScene:
    """The scene at ``entry`` with ``params`` applied, as one XML that reads only checked upload files.

    Raises :class:`ScenePathError` naming the element and value when the scene would read a
    file outside the upload, a file that is not in it, or uses a parameter nobody set.
    """
    return _Resolver(files, entry, params or {}).resolve()
