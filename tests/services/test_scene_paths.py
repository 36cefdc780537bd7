"""An upload reads only its own files: every form of file reference, with parameters resolved first.

Each refused case is a way a job could make a worker read a file of its host; each accepted
case is a legitimate scene whose resolved XML must name the file that was checked.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

from services.scene_paths import FolderFiles, MemoryFiles, ScenePathError, resolve_scene

SHARED = Path(__file__).resolve().parents[3] / "shared" / "scenes"


def scene(body: str, defaults: str = "") -> bytes:
    return f'<scene version="3.0.0">{defaults}{body}</scene>'.encode()


def bitmap(value: str) -> str:
    return (f'<bsdf type="diffuse"><texture name="reflectance" type="bitmap">'
            f'<string name="filename" value="{value}"/></texture></bsdf>')


UPLOAD = {"scene.xml": b"", "tex/wood.png": b"png", "tex/sub/a.png": b"png", "parts/room.xml": b"",
          "spectra/d65.spd": b"400 1"}


def upload(main: bytes, extra: dict[str, bytes] | None = None) -> MemoryFiles:
    files = {**UPLOAD, **(extra or {}), "scene.xml": main}
    return MemoryFiles(files)


# ------------------------------------------------------------------ refused ---
REFUSED = [
    # (what, scene xml, job params, words the message must hold)
    ("absolute filename", scene(bitmap("/etc/passwd")), {}, ["/etc/passwd", "absolute path", "<string"]),
    ("climbing out", scene(bitmap("../../../etc/passwd")), {}, ["../../../etc/passwd", "not in the upload"]),
    ("a file of the worker's folder", scene(bitmap("pyproject.toml")), {}, ["pyproject.toml", "not in the upload"]),
    ("through a default", scene(bitmap("$m"), '<default name="m" value="/etc/passwd"/>'), {},
     ["/etc/passwd", "absolute path"]),
    ("through the job's params", scene(bitmap("$m"), '<default name="m" value="tex/wood.png"/>'),
     {"m": "/etc/shadow"}, ["/etc/shadow"]),
    ("a prefix of a longer name", scene(bitmap("$md"), '<default name="m" value="/etc/passw"/>'), {},
     ["/etc/passwd"]),
    ("chained defaults", scene(bitmap("$long"), '<default name="x" value="/etc/hosts"/><default name="long" value="$x"/>'),
     {}, ["/etc/hosts"]),
    ("a job param naming a default", scene(bitmap("$long"), '<default name="x" value="/etc/hosts"/>'), {"long": "$x"},
     ["/etc/hosts"]),
    ("a parameter as the name", scene('<shape type="ply"><string name="$n" value="secret"/></shape>',
                                      '<default name="n" value="filename"/>'), {}, ["secret", "not in the upload"]),
    ("spectrum filename attribute", scene('<bsdf type="diffuse"><spectrum name="reflectance" filename="/etc/passwd"/></bsdf>'),
     {}, ["<spectrum", "/etc/passwd"]),
    ("include outside", scene('<include filename="/etc/passwd"/>'), {}, ["<include", "/etc/passwd"]),
    ("include climbing out", scene('<include filename="../x.xml"/>'), {}, ["../x.xml"]),
    ("search path outside", scene('<path value="/etc"/>' + bitmap("passwd")), {}, ["<path", "/etc"]),
    ("search path climbing out", scene('<path value=".."/>' + bitmap("passwd")), {}, ["<path", "'..'"]),
    ("home folder", scene(bitmap("~/.ssh/id_rsa")), {}, ["~/.ssh/id_rsa"]),
    ("backslashes", scene(bitmap("..\\..\\etc\\passwd")), {}, ["backslashes"]),
    ("any string that is a path", scene('<emitter type="envmap"><string name="source" value="/proc/self/environ"/></emitter>'),
     {}, ["/proc/self/environ"]),
    ("an undefined parameter", scene(bitmap("$nope")), {}, ["$nope is not defined"]),
    ("an escaped dollar", scene(bitmap("a\\$b.png")), {}, ["not defined"]),
    ("a filename attribute elsewhere", scene('<shape type="ply" filename="/etc/passwd"/>'), {}, ["filename attribute"]),
    ("a doctype", b'<!DOCTYPE x [<!ENTITY e SYSTEM "/etc/passwd">]><scene version="3.0.0">&e;</scene>', {}, ["DOCTYPE"]),
]


@pytest.mark.parametrize("what, xml, params, words", REFUSED, ids=[r[0] for r in REFUSED])
def test_refused(what, xml, params, words):
    with pytest.raises(ScenePathError) as caught:
        resolve_scene(upload(xml), "scene.xml", params)
    for word in words:
        assert word in str(caught.value), str(caught.value)


def test_a_bad_path_inside_an_included_file_names_that_file():
    part = scene(bitmap("$secret"))
    main = scene('<include filename="parts/room.xml"/>', '<default name="secret" value="/etc/passwd"/>')
    with pytest.raises(ScenePathError, match=r"/etc/passwd.*absolute|absolute.*/etc/passwd") as caught:
        resolve_scene(upload(main, {"parts/room.xml": part}), "scene.xml")
    assert "parts/room.xml" in str(caught.value)


def test_nested_includes_stop_at_mitsubas_limit():
    loop = scene('<include filename="loop.xml"/>')
    files = MemoryFiles({"scene.xml": loop, "loop.xml": loop})
    with pytest.raises(ScenePathError, match="nested"):
        resolve_scene(files, "scene.xml")


# ----------------------------------------------------------------- accepted ---
def _values(xml: str, tag: str, attr: str = "value") -> list[str]:
    return [e.get(attr) for e in ET.fromstring(xml).iter(tag) if e.get(attr) is not None]


def test_includes_are_spliced_and_paths_rewritten_relative_to_the_scene():
    part = scene('<default name="tex" value="wood"/>' + bitmap("$tex.png"))   # found through <path>
    main = scene('<path value="tex"/><include filename="parts/room.xml"/>'
                 '<bsdf type="diffuse"><spectrum name="reflectance" filename="spectra/d65.spd"/></bsdf>')
    resolved = resolve_scene(upload(main, {"parts/room.xml": part}), "scene.xml")
    assert _values(resolved.xml, "string") == ["tex/wood.png"]
    assert _values(resolved.xml, "spectrum", "filename") == ["spectra/d65.spd"]
    assert not list(ET.fromstring(resolved.xml).iter("include"))
    assert not list(ET.fromstring(resolved.xml).iter("path"))
    assert not list(ET.fromstring(resolved.xml).iter("default"))
    assert "$" not in resolved.xml
    assert resolved.files == {"scene.xml", "parts/room.xml", "tex/wood.png", "spectra/d65.spd"}


def test_job_params_win_over_defaults_and_reach_file_names():
    main = scene(bitmap("tex/$name.png"), '<default name="name" value="wood"/>')
    assert _values(resolve_scene(upload(main), "scene.xml").xml, "string") == ["tex/wood.png"]
    resolved = resolve_scene(upload(main), "scene.xml", {"name": "sub/a"})
    assert _values(resolved.xml, "string") == ["tex/sub/a.png"]


def test_a_scene_in_a_subfolder_resolves_against_its_own_folder():
    files = MemoryFiles({"room/scene.xml": scene(bitmap("tex/wood.png")), "room/tex/wood.png": b"png",
                         "shared/x.png": b"png"})
    assert _values(resolve_scene(files, "room/scene.xml").xml, "string") == ["tex/wood.png"]
    other = MemoryFiles({"room/scene.xml": scene(bitmap("../shared/x.png")), "shared/x.png": b"png"})
    assert _values(resolve_scene(other, "room/scene.xml").xml, "string") == ["../shared/x.png"]


def test_plain_strings_are_not_taken_for_files():
    main = scene('<film type="hdrfilm"><string name="pixel_format" value="rgb"/>'
                 '<string name="file_format" value="openexr"/><string name="component_format" value="float16"/></film>')
    resolve_scene(upload(main), "scene.xml")


def test_a_link_out_of_an_unpacked_upload_counts_as_missing(tmp_path):
    (tmp_path / "outside.png").write_bytes(b"secret")
    folder = tmp_path / "upload"
    folder.mkdir()
    (folder / "scene.xml").write_bytes(scene(bitmap("tex.png")))
    (folder / "tex.png").symlink_to(tmp_path / "outside.png")
    with pytest.raises(ScenePathError, match="not in the upload"):
        resolve_scene(FolderFiles(folder), "scene.xml")
    (folder / "tex.png").unlink()
    (folder / "tex.png").write_bytes(b"png")
    assert resolve_scene(FolderFiles(folder), "scene.xml").files == {"scene.xml", "tex.png"}


@pytest.mark.skipif(not SHARED.is_dir(), reason="../shared/scenes is not beside the repository")
@pytest.mark.parametrize("name", ["veach-ajar", "staircase2", "veach-bidir", "mitsuba-cbox", "mitsuba-matpreview"])
def test_real_scenes_resolve_to_their_own_files(name):
    resolved = resolve_scene(FolderFiles(SHARED / name), "scene.xml")
    assert len(resolved.files) > 1 and "$" not in resolved.xml
    for path in resolved.files:
        assert (SHARED / name / path).is_file()
