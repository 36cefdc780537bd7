"""A frame's learnt guide: the world guide its tiles sample, and what its learning pass decided.

The learning pass (worker/engine/frame_guide.py) leaves two things for every tile of a frame:
the distribution (``WorldGuide``: records in, alias tables out) and the frame's decisions with
it: whether the frame uses it at all (``pays``), what it measured on the way (the zero-radiance
ratio, the light guide's and the directions' gains), whether it was seeded from a key frame's
(``reused``), and the learning samples that reach the image. Both travel together, as one blob,
from the worker that learnt them to the others (worker/farm/shared_frame_guide.py).
"""

from __future__ import annotations

import io
import math
import threading
import zlib
from dataclasses import dataclass, field

import numpy as np

from worker.engine.accumulate import LearntImage


@dataclass
class LearntFrame:
    """A frame's world guide with its learning pass's decisions (see the module docstring)."""

    world: object                        # the WorldGuide (worker/engine/guiding/world_guide.py)
    pays: bool = True                    # the frame renders with the guide (world_auto)
    zero_ratio: float | None = None      # the unguided first iteration's zero-radiance ratio
    light_gain: float | None = None      # a lights-only frame's measured gain per sample
    direction_gain: float | None = None  # the measured decision: the directions' gain per sample ...
    direction_cost: float | None = None  # ... and their cost per sample, both against path
    reused: bool = False                 # seeded from its key frame's guide (GuidingSpec.reuse)
    learning_image: LearntImage | None = None  # the learning samples that reach the image
    # ... while another thread or worker still finishes them (a farm's learner, PendingImage):
    # read the image through image(), which waits for it.
    pending_image: "PendingImage | None" = field(default=None, repr=False, compare=False)

    DECISIONS = ("zero_ratio", "light_gain", "direction_gain", "direction_cost")

    @property
    def directions(self) -> bool:
        """The guide samples directions (False: it chooses NEE's emitters only)."""
        return self.world.directions

    @property
    def layout(self):
        return self.world.layout

    def image(self) -> LearntImage | None:
        """The learning samples that reach the image, waited for if they are still pending."""
        if self.pending_image is not None:
            self.learning_image, self.pending_image = self.pending_image.result(), None
        return self.learning_image

    def to_bytes(self) -> bytes:
        """The guide's state, the decisions and the learning image in one blob: an ``.npz``, zlib'd
        at level 1 (the frame's workers wait for it: 0.075 s against ``savez_compressed``'s 0.14 s
        at 320x180, 14% larger)."""
        buffer = io.BytesIO()
        decisions = {name: np.float64(math.nan if getattr(self, name) is None else getattr(self, name))
                     for name in self.DECISIONS}
        np.savez(buffer, **self.world.state_arrays(), pays=np.bool_(self.pays),
                 reused=np.bool_(self.reused), **decisions, **_image_arrays(self.image()))
        return zlib.compress(buffer.getvalue(), 1)

    @staticmethod
    def layout_in(data: bytes):
        """The grid layout (``GridLayout``) a :meth:`to_bytes` blob was learnt on (None in a blob
        older than the layout's field): a reused key frame's guide keeps its own cells
        (GuidingSpec.reuse)."""
        from worker.engine.guiding.world_guide import GridLayout

        with _load(data) as blob:
            if "dims" not in blob:
                return None
            return GridLayout(tuple(float(v) for v in blob["bbox_min"]), tuple(float(v) for v in blob["bbox_max"]),
                              tuple(int(v) for v in blob["dims"]))

    @classmethod
    def from_bytes(cls, guide, data: bytes) -> LearntFrame:
        """The frame of a :meth:`to_bytes` blob, its state loaded into ``guide`` (an empty
        WorldGuide on the blob's layout, :meth:`layout_in`)."""
        with _load(data) as blob:
            guide.load_state(blob)
            # (A blob older than one of the decisions has no field for it: None.)
            decisions = {name: _none_for_nan(float(blob[name])) if name in blob else None for name in cls.DECISIONS}
            return cls(guide, pays=bool(blob["pays"]), reused=bool(blob["reused"]) if "reused" in blob else False,
                       learning_image=_image_of(blob), **decisions)

    @staticmethod
    def image_in(data: bytes) -> LearntImage | None:
        """The learning image of a :meth:`to_bytes` blob, without loading its guide."""
        with _load(data) as blob:
            return _image_of(blob)

    def seed(self, guide) -> LearntFrame:
        """Another frame's start from this key frame (GuidingSpec.reuse): ``guide`` (empty, on
        this one's layout) takes this guide's records, the decisions are this frame's, and its
        learning image stays None (this frame's pixels are not the other's)."""
        return LearntFrame(guide.seed_from(self.world), pays=self.pays, reused=True,
                           **{name: getattr(self, name) for name in self.DECISIONS})


class PendingImage:
    """A frame's learning image that a thread of its own gets (``fetch()``: finishes it, or
    waits for the worker that does, worker/farm/shared_frame_guide.py) while the tiles render
    from the guide, which they need first; :meth:`result` waits for it. Where the fetch failed (a
    Redis outage, say), each :meth:`result` fetches again in the caller's thread and raises what
    that raises: the tile fails and is retried, as on any error, and its retry fetches anew."""

    def __init__(self, fetch):
        self._fetch, self._image, self._error = fetch, None, None
        self._thread = threading.Thread(target=self._run, name="learning-image", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        try:
            self._image = self._fetch()
        except BaseException as exc:  # (re-raised in the thread that needs the image)
            self._error = exc

    def result(self) -> LearntImage | None:
        self._thread.join()
        if self._error is not None:
            self._image = self._fetch()
            self._error = None
        return self._image


def _load(data: bytes):
    """The ``.npz`` of a :meth:`LearntFrame.to_bytes` blob: zlib'd, or (an older worker's) a
    compressed ``.npz`` itself (a zip: ``PK``)."""
    return np.load(io.BytesIO(data if data[:2] == b"PK" else zlib.decompress(data)))


def _none_for_nan(value: float) -> float | None:
    return None if math.isnan(value) else value


def _image_arrays(image: LearntImage | None) -> dict:
    if image is None:
        return {}
    arrays = {"learning_mean": image.mean, "learning_variance": image.variance,
              "learning_count": np.int64(image.count), "learning_sample_weight": np.float64(image.sample_weight)}
    if image.alpha is not None:
        arrays["learning_alpha"] = image.alpha
    if image.filtered_rgb is not None:
        arrays.update(learning_filtered_rgb=image.filtered_rgb, learning_filtered_weight=image.filtered_weight,
                      learning_filtered_alpha=image.filtered_alpha)
    return arrays


def _image_of(blob) -> LearntImage | None:
    if "learning_count" not in blob:
        return None

    def optional(name):
        return blob[name] if name in blob else None

    return LearntImage(blob["learning_mean"], blob["learning_variance"], int(blob["learning_count"]),
                       float(blob["learning_sample_weight"]), optional("learning_filtered_rgb"),
                       optional("learning_filtered_weight"), optional("learning_alpha"),
                       optional("learning_filtered_alpha"))
