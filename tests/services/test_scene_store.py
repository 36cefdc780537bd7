"""Scene uploads: validation messages, content addressing, the worker-side cache."""

from __future__ import annotations

import io
import time
import zipfile
from pathlib import Path

import pytest

from services.scene_store import SceneError, SceneStore, check_scene_files, inspect_upload, scene_ref

DOOR_GAP = Path(__file__).resolve().parents[2] / "scenes" / "door-gap" / "scene.xml"
MESH_SCENE = b"""<scene version="3.0.0"><default name="spp" value="4"/>
<sensor type="perspective"><film type="hdrfilm"><integer name="width" value="$w"/>
<integer name="height" value="10"/></film></sensor>
<shape type="obj"><string name="filename" value="meshes/box.obj"/></shape></scene>"""


def make_zip(files: dict[str, bytes]) -> bytes:
    buffer = io.BytesIO()
    with zipfile.ZipFile(buffer, "w") as archive:
        for name, data in files.items():
            archive.writestr(name, data)
    return buffer.getvalue()


def test_xml_scene_describes_its_parameters_and_film():
    info = inspect_upload("scene.xml", DOOR_GAP.read_bytes())
    assert info.kind == "xml" and {"frame", "resx", "resy", "spp", "max_depth"} <= info.param_names
    assert info.film_size({}) == (320, 180)
    assert info.film_size({"resx": "64", "resy": "36"}) == (64, 36)


def test_zip_of_a_folder_with_its_mesh():
    info = inspect_upload("s.zip", make_zip({"room/scene.xml": MESH_SCENE, "room/meshes/box.obj": b"v 0 0 0"}))
    assert info.entry == "room/scene.xml" and "w" in info.param_names
    assert info.film_size({"w": "20"}) == (20, 10)
    assert info.film_size({}) is None  # $w unset: the API then asks for a resolution


@pytest.mark.parametrize("files, message", [
    ({"../evil.xml": b"<scene/>"}, "absolute path or '..'"),
    ({"/etc/scene.xml": b"<scene/>"}, "absolute path or '..'"),
    ({"a.xml": b"<scene/>", "b.xml": b"<scene/>"}, "exactly one scene XML"),
    ({"scene.xml": b"<scene><shape"}, "not well-formed XML"),
    ({"scene.xml": b"<html/>"}, "root element <html>"),
    ({"scene.xml": b'<!DOCTYPE x [<!ENTITY a "b">]><scene/>'}, "DOCTYPE"),
])
def test_bad_zips_say_what_to_fix(files, message):
    with pytest.raises(SceneError, match=message.replace("(", r"\(").replace(".", r"\.")):
        inspect_upload("s.zip", make_zip(files))


def test_every_frame_is_checked_for_the_files_it_reads():
    data = make_zip({"scene.xml": MESH_SCENE.replace(b"meshes/box.obj", b"meshes/$part.obj"),
                     "meshes/box.obj": b"v 0 0 0"})
    info = inspect_upload("s.zip", data)
    check_scene_files("s.zip", data, info, [{"w": "8", "part": "box"}])
    with pytest.raises(SceneError, match=r"s\.zip: .*'meshes/lid\.obj' is not in the upload"):
        check_scene_files("s.zip", data, info, [{"w": "8", "part": "box"}, {"w": "8", "part": "lid"}])
    with pytest.raises(SceneError, match=r"meshes/\.\./\.\./etc/passwd\.obj' is not in the upload"):
        check_scene_files("s.zip", data, info, [{"w": "8", "part": "../../etc/passwd"}])
    missing = make_zip({"scene.xml": MESH_SCENE})
    with pytest.raises(SceneError, match="'meshes/box.obj' is not in the upload"):
        check_scene_files("s.zip", missing, inspect_upload("s.zip", missing), [{"w": "8"}])


@pytest.mark.serial  # asserts on wall-clock time: run alone (Makefile)
def test_an_animation_is_checked_once_per_file_set_not_once_per_frame():
    """10,000 frames that differ in a parameter no file name uses read the same files: checked
    in well under a second (8 s when every frame was resolved); a parameter that reaches a file
    name, directly, through an included file's <default> or through another parameter's value,
    is still checked for every value."""
    import time

    data = make_zip({"scene.xml": MESH_SCENE, "meshes/box.obj": b"v 0 0 0"})
    info = inspect_upload("s.zip", data)
    start = time.monotonic()
    check_scene_files("s.zip", data, info, [{"w": str(w)} for w in range(1, 10_001)])
    assert time.monotonic() - start < 1.0
    # Through an included file's <default>: frame 3 would read meshes/part3.obj, not in the upload.
    included = make_zip({
        "scene.xml": MESH_SCENE.replace(b"meshes/box.obj", b"meshes/$part.obj").replace(
            b"<default name=\"spp\" value=\"4\"/>", b"<include filename=\"names.xml\"/>"),
        "names.xml": b'<scene version="3.0.0"><default name="part" value="part$frame"/></scene>',
        "meshes/part1.obj": b"v 0 0 0", "meshes/part2.obj": b"v 0 0 0"})
    frames = [{"w": "8", "frame": str(f)} for f in (1, 2, 3)]
    with pytest.raises(SceneError, match=r"'meshes/part3\.obj' is not in the upload"):
        check_scene_files("s.zip", included, inspect_upload("s.zip", included), frames)
    check_scene_files("s.zip", included, inspect_upload("s.zip", included), frames[:2])
    # Through another parameter's value ("$f" inside it; Mitsuba substitutes the longer name
    # first, so "part" then "f"): every set is checked.
    direct = make_zip({"scene.xml": MESH_SCENE.replace(b"meshes/box.obj", b"meshes/$part.obj"),
                       "meshes/part1.obj": b"v 0 0 0"})
    with pytest.raises(SceneError, match=r"'meshes/part2\.obj' is not in the upload"):
        check_scene_files("s.zip", direct, inspect_upload("s.zip", direct),
                          [{"w": "8", "part": "part$f", "f": str(f)} for f in (1, 2)])


def test_scene_xml_wins_over_other_top_level_xml():
    info = inspect_upload("s.zip", make_zip({"scene.xml": b"<scene/>", "other.xml": b"<scene/>"}))
    assert info.entry == "scene.xml"


def test_single_xml_with_files_and_non_scenes_are_refused():
    with pytest.raises(SceneError, match="upload a .zip"):
        inspect_upload("scene.xml", MESH_SCENE)
    with pytest.raises(SceneError, match="not a valid zip"):
        inspect_upload("scene.zip", b"PK\x03\x04 broken")
    with pytest.raises(SceneError, match="neither"):
        inspect_upload("scene.blend", b"\x00BLENDER")


def test_store_once_and_unpack_on_a_worker(farm, tmp_path):
    data = make_zip({"room/scene.xml": MESH_SCENE, "room/meshes/box.obj": b"v 0 0 0"})
    ref = scene_ref("room.zip", data, inspect_upload("room.zip", data))
    farm.scenes.put(ref, data)
    farm.scenes.put(ref, data)  # content-addressed: stored once
    assert farm.redis.keys("pssfarm:scene:*") == [f"pssfarm:scene:{ref.sha256}"]
    # A worker on another machine: its own cache folder, the scene comes through Redis.
    remote = SceneStore(farm.redis_bin, tmp_path / "other-machine")
    path = remote.local_path(ref)
    assert path == tmp_path / "other-machine" / ref.sha256 / "room" / "scene.xml"
    assert (path.parent / "meshes" / "box.obj").read_bytes() == b"v 0 0 0"
    assert remote.local_path(ref) == path  # cached


def _declare_sizes(data: bytes, size: int) -> bytes:
    """The zip with every member's declared uncompressed size (local header and central
    directory) replaced by ``size``: what a hostile archive says about itself."""
    out = bytearray(data)
    for signature, offset in ((b"PK\x03\x04", 22), (b"PK\x01\x02", 24)):
        start = 0
        while (at := out.find(signature, start)) >= 0:
            out[at + offset:at + offset + 4] = size.to_bytes(4, "little")
            start = at + 4
    return bytes(out)


def test_an_archive_that_says_it_unpacks_to_gigabytes_is_refused_before_unpacking():
    # 40 members that each declare 4 GiB - 1: 160 GiB, refused from the directory alone.
    files = {"scene.xml": DOOR_GAP.read_bytes(), **{f"tex/{i}.png": b"x" for i in range(40)}}
    bomb = _declare_sizes(make_zip({**files}), 0xFFFFFFFF)
    with pytest.raises(SceneError, match="unpacks to more than 2 GiB"):
        inspect_upload("scene.zip", bomb)


def test_an_archive_whose_scene_inflates_past_what_it_declares_is_refused_with_bounded_memory():
    """The scene XML inflates to 48 MiB but declares 1 KiB: reading stops at what it declared
    (the CRC then fails), so it is a 400-class SceneError, not a 48 MiB read or a 500."""
    xml = DOOR_GAP.read_bytes().replace(b"</scene>", b"<!--" + b" " * (48 << 20) + b"--></scene>")
    buffer = io.BytesIO()
    with zipfile.ZipFile(buffer, "w", zipfile.ZIP_DEFLATED) as archive:
        archive.writestr("scene.xml", xml)
    liar = _declare_sizes(buffer.getvalue(), 1024)
    assert len(liar) < 1 << 20
    with pytest.raises(SceneError, match="scene.zip"):
        inspect_upload("scene.zip", liar)


def _stored(farm, name: str, job_id: str | None):
    data = make_zip({"scene.xml": MESH_SCENE, "meshes/box.obj": name.encode()})
    ref = scene_ref(f"{name}.zip", data, inspect_upload(f"{name}.zip", data))
    farm.scenes.put(ref, data, job_id)
    return ref


def test_stored_scenes_that_no_live_job_uses_are_collected_after_their_grace(farm):
    """Real Redis. A scene lives while a job that uses it is queued or running, and for the
    grace period after its last submission; then the sweep deletes its blob and its job set."""
    live_jobs = {"job-running"}
    shared = _stored(farm, "shared", "job-done")
    farm.scenes.put(shared, make_zip({"scene.xml": MESH_SCENE, "meshes/box.obj": b"shared"}), "job-running")
    alone = _stored(farm, "alone", "job-done-too")
    orphan = _stored(farm, "orphan", None)   # a submit that failed after storing its scene
    store = farm.scenes
    # Within the grace period nothing goes, whatever the jobs.
    assert store.collect_garbage(lambda j: j in live_jobs) == []
    later = time.time() + store.grace_s + 1
    assert sorted(store.collect_garbage(lambda j: j in live_jobs, now=later)) == sorted([alone.sha256, orphan.sha256])
    assert farm.redis.exists(f"pssfarm:scene:{shared.sha256}")       # a running job uses it
    assert not farm.redis.exists(f"pssfarm:scene:{alone.sha256}")
    assert not farm.redis.exists(f"pssfarm:scene-jobs:{alone.sha256}")
    # Once its last job ended, the shared one goes too.
    live_jobs.clear()
    assert store.collect_garbage(lambda j: j in live_jobs, now=later) == [shared.sha256]
    assert farm.redis.keys("pssfarm:scene*") == []


def test_a_submission_that_races_the_sweep_keeps_its_scene(farm):
    ref = _stored(farm, "raced", "old-job")
    store = farm.scenes
    later = time.time() + store.grace_s + 1

    def live(job_id):  # the check runs while a new job submits the same scene
        store.put(ref, b"same bytes: already stored", "new-job")
        return False

    assert store.collect_garbage(live, now=later) == []
    assert farm.redis.exists(f"pssfarm:scene:{ref.sha256}")


def test_a_machines_scene_cache_keeps_the_most_recently_used_under_its_cap(farm, tmp_path):
    refs = [_stored(farm, f"s{i}", f"job-{i}") for i in range(3)]
    cache = SceneStore(farm.redis_bin, tmp_path / "cache", cache_bytes=0, grace_s=0)
    paths = [cache.local_path(ref) for ref in refs]
    # A cap of 0 bytes: each new scene evicts the older ones (never the one just unpacked).
    assert [p.exists() for p in paths] == [False, False, True]
    # The scene comes back from Redis when asked again.
    assert cache.local_path(refs[0]).exists()
    # With room for all, nothing is evicted; nor, over the cap, what was used within the grace
    # period (a worker may be loading from it).
    roomy = SceneStore(farm.redis_bin, tmp_path / "roomy", cache_bytes=1 << 30, grace_s=3600)
    assert all(roomy.local_path(ref).exists() for ref in refs) and roomy.trim_cache() == []
    recent = SceneStore(farm.redis_bin, tmp_path / "recent", cache_bytes=0, grace_s=3600)
    assert all(recent.local_path(ref).exists() for ref in refs) and recent.trim_cache() == []
    assert len(recent.trim_cache(now=time.time() + 3601)) == 3
