"""Training samples, shards on disk, on-the-fly datasets, augmentation and collation.

A *sample* is a dict (one image and its objects), typed as :class:`Sample`:

========================  ======================  ==============================================
key                       dtype, shape            meaning
========================  ======================  ==============================================
``image``                 uint8 (H, W, 3)         RGB
``K``                     float64 (3, 3)          OpenCV intrinsics (x right, y down, z forward)
``boxes``                 float32 (N, 4)          visible 2-D boxes, xyxy pixels
``classes``               int64 (N,)              class index in [0, C) (no background)
``quaternions``           float32 (N, 4)          unit w-x-y-z, rotation object -> camera; one
                                                  ground-truth pose per object even when
                                                  ambiguous (as the paper)
``depths_m``              float32 (N,)            z of the object origin in the camera, metres
``centers_px``            float32 (N, 2)          projection of the object origin, pixels
``ambiguous``             bool (N,)               optional, evaluation only
``axes``                  float32 (N, 3)          optional, ambiguity axis (camera frame)
``equivalent_quaternions`` float32 (E, 4)         optional, all poses equivalent to the ground
                                                  truth, objects concatenated, with
``equivalent_offsets``    int64 (N + 1,)          object i owns rows [off[i], off[i+1])
``masks``                 bool (N, H, W)          optional, visible masks
``feature_pixels``        int32 (N,)              optional, visible pixels of the object's
                                                  feature parts (cup handle, mark); -1 for
                                                  objects without feature parts
========================  ======================  ==============================================

A *shard* is one ``.npz`` (``numpy.savez_compressed``, read with ``allow_pickle=False``) holding
S samples with per-object arrays concatenated and ``object_offsets`` (S + 1,), plus the shard's
meta as JSON text. Beside the shards, ``meta.json`` holds the dataset-level meta (class names,
image size, seed, count, format version). Nothing is ever pickled.
"""

from __future__ import annotations

import fcntl
import fnmatch
import json
import math
import os
from collections import OrderedDict
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any, NamedTuple, Protocol, TypedDict, cast

import numpy as np
import torch
from torch.utils.data import Dataset

from .atomic_write import atomic_write, atomic_write_bytes
from .loss import Target

__all__ = [
    "FEATURE_MIN_PIXELS",
    "FORMAT_VERSION",
    "Batch",
    "OnTheFlyDataset",
    "Sample",
    "SampleSequence",
    "ShardDataset",
    "augment_image",
    "collate",
    "read_meta",
    "read_shard",
    "validate_sample",
    "write_shard",
]

FORMAT_VERSION = 1
FEATURE_MIN_PIXELS = 3
"""A feature part (the cup's handle, the mark) on fewer visible pixels than this counts as
hidden: the ground truth's threshold (:mod:`ambigrasp.envs.ground_truth`) and the one
``feature_pixels`` is read against in training."""
META_FILE = "meta.json"


class _SampleRequired(TypedDict):
    image: np.ndarray
    """uint8 (H, W, 3) RGB."""
    K: np.ndarray
    """float64 (3, 3) OpenCV intrinsics (x right, y down, z forward)."""
    boxes: np.ndarray
    """float32 (N, 4) visible 2-D boxes, xyxy pixels."""
    classes: np.ndarray
    """int64 (N,) class index in [0, C)."""
    quaternions: np.ndarray
    """float32 (N, 4) unit w-x-y-z, rotation object -> camera (one per object)."""
    depths_m: np.ndarray
    """float32 (N,) z of the object origin in the camera, metres."""
    centers_px: np.ndarray
    """float32 (N, 2) projection of the object origin, pixels."""


class Sample(_SampleRequired, total=False):
    """One image and its N objects (the module's contract; shapes and dtypes in its table):
    ``image``, ``K``, ``boxes``, ``classes``, ``quaternions``, ``depths_m``, ``centers_px``
    always; ``ambiguous``, ``axes``, ``masks``, ``equivalent_quaternions`` and
    ``equivalent_offsets`` in evaluation data only (rendered with ground truth).

    Written by :class:`ambigrasp.envs.dataset.SceneSampler` and :func:`read_shard`, read by
    :func:`write_shard`, :func:`collate`, training and calibration. A plain dict at run time.
    (Two classes, so that ``Sample.__optional_keys__`` is right at run time too.)
    """

    ambiguous: np.ndarray
    """bool (N,) ground-truth ambiguity label (evaluation data only)."""
    axes: np.ndarray
    """float32 (N, 3) ambiguity axis, camera frame (evaluation data only)."""
    masks: np.ndarray
    """bool (N, H, W) visible masks (evaluation data only)."""
    equivalent_quaternions: np.ndarray
    """float32 (E, 4) every pose equivalent to the ground truth, objects concatenated."""
    equivalent_offsets: np.ndarray
    """int64 (N + 1,): object i owns rows [off[i], off[i+1]) of ``equivalent_quaternions``."""
    roi_images: np.ndarray
    """uint8 (N, S, S, 3) region-of-interest render of each object's window (data for a pose
    stage with ``roi_size`` S; ``DatasetConfig.roi_size``)."""
    roi_windows: np.ndarray
    """float32 (N, 4) the window of each ``roi_images`` render, x0, y0, x1, y1 image pixels."""
    feature_pixels: np.ndarray
    """int32 (N,) visible pixels of each object's feature parts (the cup's handle, the marked
    cylinder's mark) in ``image``; -1 for objects without feature parts. Train and evaluation
    data alike (one segmentation render already made for the boxes)."""


class SampleSequence(Protocol):
    """What calibration indexes: ``len(data)`` samples, ``data[i]`` each (a list of samples,
    :class:`ShardDataset` or :class:`OnTheFlyDataset`)."""

    def __len__(self) -> int: ...

    def __getitem__(self, index: int, /) -> Sample: ...


_REQUIRED: dict[str, tuple[Any, int | None]] = {
    # key: (dtype, trailing shape after N, or None for the per-image keys)
    "boxes": (np.float32, 4),
    "classes": (np.int64, 0),
    "quaternions": (np.float32, 4),
    "depths_m": (np.float32, 0),
    "centers_px": (np.float32, 2),
}
_OPTIONAL_PER_OBJECT: dict[str, Any] = {
    "ambiguous": np.bool_,
    "axes": np.float32,
    "masks": np.bool_,
    "roi_images": np.uint8,
    "roi_windows": np.float32,
    "feature_pixels": np.int32,
}


class Batch(NamedTuple):
    """A collated batch of B images."""

    images: torch.Tensor
    """(B, H, W, 3) uint8 RGB (the model's :func:`~.model.preprocess` converts it)."""
    targets: list[Target]
    """Per-image ground truth."""
    K: torch.Tensor
    """(B, 3, 3) float64 intrinsics."""


def validate_sample(sample: Mapping[str, Any], image_size: int | None = None) -> None:
    """Raise ValueError naming the key when ``sample`` breaks the contract of this module."""
    image = sample.get("image")
    if not isinstance(image, np.ndarray) or image.dtype != np.uint8 or image.ndim != 3:
        raise ValueError(
            f"sample['image'] is {_describe(image)}; allowed: uint8 array of shape (H, W, 3)"
        )
    if image.shape[2] != 3 or (image_size is not None and image.shape[:2] != (image_size,) * 2):
        want = f"({image_size}, {image_size}, 3)" if image_size else "(H, W, 3)"
        raise ValueError(f"sample['image'] has shape {image.shape}; allowed: {want}")
    k = np.asarray(sample.get("K"))
    if k.shape != (3, 3):
        raise ValueError(f"sample['K'] has shape {k.shape}; allowed: (3, 3)")
    n = np.asarray(sample.get("classes", np.zeros(0))).shape[0]
    for key, (_, trail) in _REQUIRED.items():
        if key not in sample:
            raise ValueError(f"sample lacks {key!r}; required keys: {sorted(_REQUIRED)}")
        arr = np.asarray(sample[key])
        shape: tuple[int, ...] = (n,) if not trail else (n, trail)
        if arr.shape != shape:
            raise ValueError(f"sample[{key!r}] has shape {arr.shape}; allowed: {shape}")
    classes = np.asarray(sample["classes"])
    if n and not np.issubdtype(classes.dtype, np.integer):
        raise ValueError(f"sample['classes'] has dtype {classes.dtype}; allowed: integers")
    if ("roi_images" in sample) != ("roi_windows" in sample):
        raise ValueError("sample has one of 'roi_images' and 'roi_windows'; allowed: both or none")
    if "roi_images" in sample:
        roi, win = np.asarray(sample["roi_images"]), np.asarray(sample["roi_windows"])
        if roi.dtype != np.uint8 or roi.ndim != 4 or roi.shape[0] != n or roi.shape[3] != 3:
            raise ValueError(
                f"sample['roi_images'] is {_describe(roi)}; allowed: uint8 ({n}, S, S, 3)"
            )
        if roi.shape[1] != roi.shape[2] or win.shape != (n, 4):
            raise ValueError(
                f"sample['roi_images'] {roi.shape} with roi_windows {win.shape}; allowed: "
                f"square renders with windows ({n}, 4)"
            )
    if "equivalent_quaternions" in sample:
        off = np.asarray(sample.get("equivalent_offsets"))
        eq = np.asarray(sample["equivalent_quaternions"])
        if off.shape != (n + 1,) or eq.ndim != 2 or eq.shape[1] != 4 or off[-1] != eq.shape[0]:
            raise ValueError(
                f"equivalent_quaternions {eq.shape} with equivalent_offsets {off.shape}; "
                f"allowed: (E, 4) with offsets (N + 1,) = ({n + 1},) ending at E"
            )


def _describe(x: Any) -> str:
    if isinstance(x, np.ndarray):
        return f"an array of dtype {x.dtype} and shape {x.shape}"
    return f"a {type(x).__name__}"


def write_shard(
    path: str | os.PathLike[str], samples: Sequence[Sample], meta: Mapping[str, Any]
) -> None:
    """Write ``samples`` as one shard and record it in the directory's ``meta.json``.

    Args:
        path: the ``.npz`` file to write (its directory must exist).
        samples: samples following the module contract; all with the same image size.
        meta: JSON-serialisable dataset meta; ``class_names`` (list of str) is required,
            ``seed`` and other keys are stored as given. ``image_size``, ``count`` and
            ``format_version`` are filled in.

    Both files are written atomically (temp file + ``os.replace``): an error leaves no partial
    shard. ``meta.json`` is updated under a file lock so parallel writers can share a
    directory; class names and image size must agree with what it already holds.
    """
    path = Path(path)
    if path.suffix != ".npz":
        raise ValueError(f"shard path {str(path)!r} must end in .npz")
    if not samples:
        raise ValueError(f"no samples given for shard {str(path)!r}; allowed: at least one")
    if "class_names" not in meta:
        raise ValueError("meta lacks 'class_names'; allowed: a list of class names")
    size = samples[0]["image"].shape[0]
    for i, s in enumerate(samples):
        try:
            validate_sample(s, size)
        except ValueError as exc:
            raise ValueError(f"sample {i} of shard {str(path)!r}: {exc}") from exc
    num_classes = len(meta["class_names"])
    arrays = _flatten(samples, num_classes, str(path))
    shard_meta = {
        **dict(meta),
        "class_names": list(meta["class_names"]),
        "image_size": int(size),
        "count": len(samples),
        "format_version": FORMAT_VERSION,
    }
    arrays["meta_json"] = np.array(json.dumps(shard_meta, sort_keys=True))
    atomic_write(path, lambda f: np.savez_compressed(f, **arrays))  # type: ignore[arg-type]  # numpy's stubs match **arrays against allow_pickle: bool; the keys are array names
    _update_meta(path.parent, path.name, shard_meta)


def _flatten(samples: Sequence[Sample], num_classes: int, where: str) -> dict[str, np.ndarray]:
    # The loops below read keys by name from the tables; a Mapping view allows it.
    by_key: Sequence[Mapping[str, Any]] = samples
    counts = [len(s["classes"]) for s in samples]
    out: dict[str, np.ndarray] = {
        "images": np.stack([s["image"] for s in samples]).astype(np.uint8),
        "K": np.stack([np.asarray(s["K"], dtype=np.float64) for s in samples]),
        "object_offsets": np.concatenate([[0], np.cumsum(counts)]).astype(np.int64),
    }
    for key, (dtype, trail) in _REQUIRED.items():
        shape: tuple[int, ...] = (0,) if not trail else (0, trail)
        parts = [np.asarray(s[key], dtype=dtype).reshape((-1, *shape[1:])) for s in by_key]
        out[key] = np.concatenate(parts) if parts else np.zeros(shape, dtype)
    if out["classes"].size and (out["classes"].min() < 0 or out["classes"].max() >= num_classes):
        raise ValueError(
            f"class indices in [{out['classes'].min()}, {out['classes'].max()}] for shard "
            f"{where!r}; allowed: [0, {num_classes}) for the {num_classes} class_names"
        )
    for key, dtype in _OPTIONAL_PER_OBJECT.items():
        present = [key in s for s in by_key]
        if any(present) and not all(present):
            raise ValueError(f"{key!r} is in some samples of shard {where!r} but not all")
        if all(present):
            out[key] = np.concatenate([np.asarray(s[key], dtype=dtype) for s in by_key])
    present = ["equivalent_quaternions" in s for s in samples]
    if any(present) and not all(present):
        raise ValueError(f"'equivalent_quaternions' is in some samples of {where!r} but not all")
    if all(present):
        eq = [np.asarray(s["equivalent_quaternions"], np.float32).reshape(-1, 4) for s in samples]
        offs, base = [np.zeros(1, np.int64)], 0
        for s, e in zip(samples, eq, strict=True):
            offs.append(np.asarray(s["equivalent_offsets"], np.int64)[1:] + base)
            base += e.shape[0]
        out["equivalent_quaternions"] = np.concatenate(eq)
        out["equivalent_offsets"] = np.concatenate(offs)
    return out


def _update_meta(directory: Path, shard_name: str, shard_meta: dict[str, Any]) -> None:
    lock_path = directory / ".meta.lock"
    with open(lock_path, "a+b") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        meta_path = directory / META_FILE
        current: dict[str, Any] = {}
        if meta_path.exists():
            current = json.loads(meta_path.read_text())
            for key in ("class_names", "image_size"):
                if key in current and current[key] != shard_meta[key]:
                    raise ValueError(
                        f"{key}={shard_meta[key]!r} of shard {shard_name!r} differs from "
                        f"{current[key]!r} in {meta_path}"
                    )
        shards = dict(current.get("shards", {}))
        shards[shard_name] = shard_meta["count"]
        merged = {
            **{k: v for k, v in shard_meta.items() if k not in ("count",)},
            **{k: v for k, v in current.items() if k not in ("shards", "count")},
            "shards": dict(sorted(shards.items())),
            "count": int(sum(shards.values())),
            "format_version": FORMAT_VERSION,
        }
        text = json.dumps(merged, indent=2, sort_keys=True).encode()
        atomic_write_bytes(meta_path, text)


def read_meta(directory: str | os.PathLike[str]) -> dict[str, Any]:
    """The dataset meta of a shard directory; ValueError/OSError naming the file if unusable."""
    path = Path(directory) / META_FILE
    if not path.is_file():
        what = "does not exist" if not Path(directory).exists() else f"has no {META_FILE}"
        raise FileNotFoundError(
            f"shard directory {directory} {what}; allowed: a folder written by "
            "`ambigrasp render-dataset` (its shards and meta.json)"
        )
    try:
        meta = json.loads(path.read_text())
    except json.JSONDecodeError as exc:
        raise ValueError(f"{path} is not valid JSON: {exc}") from exc
    if meta.get("format_version") != FORMAT_VERSION:
        raise ValueError(
            f"{path} has format_version={meta.get('format_version')!r}; allowed: {FORMAT_VERSION}"
        )
    return meta


def read_shard(path: str | os.PathLike[str]) -> tuple[list[Sample], dict[str, Any]]:
    """Inverse of :func:`write_shard`: ``(samples, shard meta)``. Never unpickles."""
    path = Path(path)
    try:
        with np.load(path, allow_pickle=False) as z:
            data = {k: z[k] for k in z.files}
    except FileNotFoundError:
        raise
    except Exception as exc:  # zipfile.BadZipFile, pickle refusal, truncated members, ...
        raise ValueError(f"{path} is not a readable shard (.npz without pickles): {exc}") from exc
    if "meta_json" not in data or "object_offsets" not in data:
        raise ValueError(f"{path} lacks meta_json/object_offsets; it is not an ambigrasp shard")
    meta = json.loads(str(data.pop("meta_json")))
    return _unflatten(data), meta


def _unflatten(data: dict[str, np.ndarray]) -> list[Sample]:
    off = data["object_offsets"]
    eq_off = data.get("equivalent_offsets")
    samples: list[Sample] = []
    for i in range(data["images"].shape[0]):
        a, b = int(off[i]), int(off[i + 1])
        fields: dict[str, np.ndarray] = {"image": data["images"][i], "K": data["K"][i]}
        for key in (*_REQUIRED, *_OPTIONAL_PER_OBJECT):
            if key in data:
                fields[key] = data[key][a:b]
        if eq_off is not None:
            local = eq_off[a : b + 1]
            fields["equivalent_quaternions"] = data["equivalent_quaternions"][local[0] : local[-1]]
            fields["equivalent_offsets"] = local - local[0]
        # The keys are Sample's by construction (_REQUIRED, _OPTIONAL_PER_OBJECT, the two above).
        samples.append(cast(Sample, fields))
    return samples


class ShardDataset(Dataset[Sample]):
    """Map-style dataset over every ``*.npz`` shard of a directory (sorted by name).

    Shards are decompressed on first use and kept in an LRU cache of ``max_cached_shards``
    (default: all, which suits training where every shard is visited each epoch). ``pattern``
    (shell-style, e.g. ``"train_*.npz"``) selects shards when splits share a directory.
    """

    def __init__(
        self,
        directory: str | os.PathLike[str],
        pattern: str = "*.npz",
        max_cached_shards: int | None = None,
    ) -> None:
        self.directory = Path(directory)
        self.meta = read_meta(self.directory)
        self.class_names: list[str] = list(self.meta["class_names"])
        self.image_size: int = int(self.meta["image_size"])
        shards = self.meta.get("shards", {})
        names = [name for name in sorted(shards) if fnmatch.fnmatchcase(name, pattern)]
        if not names:
            raise ValueError(
                f"no shard of {self.directory / META_FILE} matches {pattern!r}; it lists "
                f"{sorted(shards)[:5]}"
            )
        self.shard_paths = [self.directory / name for name in names]
        for p in self.shard_paths:
            if not p.exists():
                raise OSError(f"{p} is listed in {self.directory / META_FILE} but missing")
        counts = [int(shards[p.name]) for p in self.shard_paths]
        self._offsets = np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)
        self._cache: OrderedDict[int, list[Sample]] = OrderedDict()
        self._max_cached = max_cached_shards

    def __len__(self) -> int:
        return int(self._offsets[-1])

    def __getitem__(self, index: int) -> Sample:
        if not -len(self) <= index < len(self):
            raise IndexError(f"index {index} out of range for {len(self)} samples")
        index %= len(self)
        shard = int(np.searchsorted(self._offsets, index, side="right") - 1)
        if shard not in self._cache:
            samples, _ = read_shard(self.shard_paths[shard])
            self._cache[shard] = samples
            if self._max_cached is not None and len(self._cache) > self._max_cached:
                self._cache.popitem(last=False)
        self._cache.move_to_end(shard)
        return self._cache[shard][index - int(self._offsets[shard])]


class OnTheFlyDataset(Dataset[Sample]):
    """Map-style dataset that generates sample ``i`` as ``sample_fn(default_rng([seed, i]))``.

    Deterministic per index, so training, resuming and distributed ranks see the same sample for
    the same index whichever process or order asks for it.
    """

    def __init__(
        self, sample_fn: Callable[[np.random.Generator], Sample], length: int, seed: int
    ) -> None:
        if length < 1:
            raise ValueError(f"length={length!r}; allowed: >= 1")
        self.sample_fn = sample_fn
        self.length = int(length)
        self.seed = int(seed)

    def __len__(self) -> int:
        return self.length

    def __getitem__(self, index: int) -> Sample:
        if not 0 <= index < self.length:
            raise IndexError(f"index {index} out of range for {self.length} samples")
        return self.sample_fn(np.random.default_rng([self.seed, int(index)]))


def _gaussian_kernel(sigma: float) -> np.ndarray:
    radius = max(1, math.ceil(2.5 * sigma))
    x = np.arange(-radius, radius + 1, dtype=np.float32)
    k = np.exp(-0.5 * (x / sigma) ** 2)
    return k / k.sum()


def _blur(img: np.ndarray, sigma: float) -> np.ndarray:
    k = _gaussian_kernel(sigma)
    r = k.shape[0] // 2
    pad = np.pad(img, ((r, r), (r, r), (0, 0)), mode="edge")
    h, w = img.shape[:2]
    rows = np.zeros((h, pad.shape[1], img.shape[2]), dtype=np.result_type(k, img))
    for i in range(k.shape[0]):
        rows += k[i] * pad[i : i + h, :, :]
    out = np.zeros((h, w, img.shape[2]), dtype=rows.dtype)
    for i in range(k.shape[0]):
        out += k[i] * rows[:, i : i + w, :]
    return out


def augment_image(
    image: np.ndarray,
    rng: np.random.Generator,
    *,
    brightness: float = 0.25,
    contrast: float = 0.25,
    saturation: float = 0.25,
    channel_gain: float = 0.08,
    blur_prob: float = 0.3,
    max_blur_sigma: float = 1.2,
    noise_std: float = 6.0,
) -> np.ndarray:
    """Photometric augmentation, a deterministic function of ``rng`` (geometry is untouched, so
    boxes and poses stay valid).

    Colour jitter (brightness, contrast, saturation, per-channel gain, each a factor drawn
    uniformly in ``1 +- value``), Gaussian blur with probability ``blur_prob`` (sigma uniform in
    ``[0.3, max_blur_sigma]`` pixels), and Gaussian noise with std uniform in
    ``[0, noise_std]`` grey levels.

    Args:
        image: ``(H, W, 3)`` uint8 RGB.
        rng: the generator the draws come from.

    Returns:
        ``(H, W, 3)`` uint8 RGB.
    """
    img = image.astype(np.float32)
    img = img * rng.uniform(1 - brightness, 1 + brightness)
    mean = img.mean()
    img = (img - mean) * rng.uniform(1 - contrast, 1 + contrast) + mean
    grey = img.mean(axis=2, keepdims=True)
    img = (img - grey) * rng.uniform(1 - saturation, 1 + saturation) + grey
    img = img * rng.uniform(1 - channel_gain, 1 + channel_gain, size=3).astype(np.float32)
    if rng.random() < blur_prob:
        img = _blur(img, float(rng.uniform(0.3, max_blur_sigma)))
    sigma = rng.uniform(0.0, noise_std)
    img = img + rng.standard_normal(img.shape, dtype=np.float32) * sigma
    return np.clip(img + 0.5, 0, 255).astype(np.uint8)


def collate(samples: Sequence[Sample]) -> Batch:
    """Stack images and K; keep per-image targets as a list of :class:`~.loss.Target`."""
    if not samples:
        raise ValueError("collate got no samples; allowed: at least one")
    images = torch.from_numpy(np.stack([np.asarray(s["image"], dtype=np.uint8) for s in samples]))
    k = torch.from_numpy(np.stack([np.asarray(s["K"], dtype=np.float64) for s in samples]))
    targets = [
        Target(
            boxes=torch.as_tensor(np.asarray(s["boxes"], np.float32).reshape(-1, 4)),
            classes=torch.as_tensor(np.asarray(s["classes"], np.int64).reshape(-1)),
            quaternions=torch.as_tensor(np.asarray(s["quaternions"], np.float32).reshape(-1, 4)),
            depths_m=torch.as_tensor(np.asarray(s["depths_m"], np.float32).reshape(-1)),
            centers_px=torch.as_tensor(np.asarray(s["centers_px"], np.float32).reshape(-1, 2)),
        )
        for s in samples
    ]
    return Batch(images=images, targets=targets, K=k)
