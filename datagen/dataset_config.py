"""The dataset config: what ``datagen render`` renders, as frozen dataclasses loaded from YAML.

A config file holds the dataset under a top-level ``data:`` mapping (other top-level sections,
e.g. ``model:``, ``train:``, ``eval:``, belong to the pipeline and are ignored here)::

    data:
      meshes: data/meshes            # mesh library root (datagen meshes --out ...)
      seed: 0
      splits:
        train: {frames: 300}         # frames drawn from the library's train instances
        val: {frames: 60, instances: val}
      camera: {width: 640, height: 480, fx: 577.5, ...}
      scene: {min_objects: 3, max_objects: 10, ...}
      lights: {...}
      noise: {enabled: false, ...}
      background: {mode: room}
      output: {png_compression: 1, float_nocs: false}
      categories: [bottle, bowl, camera, can, laptop, mug, teapot]   # default: the six NOCS ones

``categories`` is the category set (datagen/categories.py): names of the built-in categories, or
mappings ``{meshes: FOLDER}`` / ``{name: N, generator: MODULE, symmetry: S, size: [a, b]}``; it is
left out of the written config while it is the default, so NOCS datasets keep their hashes.

Every key has a default except ``meshes`` and ``splits``. An unknown key, a missing required
key, a value of the wrong type or out of range raises ``UserError`` naming the dotted key (e.g.
``data.scene.max_objects``) and the file. Relative paths (``meshes``, ``background.images``)
resolve against the current working directory, as any path on a command line does; they are
kept as written so that the config hash does not depend on where the checkout lives.

Units: metres and degrees; intrinsics in pixels with OpenCV's convention (pixel (u, v) centred
at integer coordinates, so CAMERA's cx = 319.5 is the image centre of a 640-pixel row).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path
from typing import Literal

from common.configtools import from_dict, read_yaml_mapping, to_dict
from common.errors import UserError
from datagen.categories import SPLITS, CategoryEntry, CategorySet, resolve_categories


def _range(name: str, value: tuple[float, float], lo: float | None = None, hi: float | None = None,
           strict_lo: bool = False) -> None:
    """Checks that ``value`` is an ordered [min, max] pair inside [lo, hi]."""
    a, b = value
    if a > b:
        raise ValueError(f"{name} must be [min, max] with min <= max, got {list(value)}")
    if lo is not None and (a < lo or (strict_lo and a <= lo)):
        raise ValueError(f"{name} must be {'>' if strict_lo else '>='} {lo}, got {list(value)}")
    if hi is not None and b > hi:
        raise ValueError(f"{name} must be <= {hi}, got {list(value)}")


def _check(name: str, ok: bool, expected: str, value: object) -> None:
    if not ok:
        raise ValueError(f"{name} must be {expected}, got {value!r}")


@dataclass(frozen=True)
class CameraConfig:
    """Pinhole intrinsics (OpenCV convention) and the hand-held table-top viewpoint distribution."""

    width: int = 640
    height: int = 480
    fx: float = 577.5
    fy: float = 577.5
    cx: float = 319.5
    cy: float = 239.5
    distance: tuple[float, float] = (0.55, 1.1)  # metres from the camera to its look-at point
    elevation_deg: tuple[float, float] = (20.0, 70.0)  # above the support plane
    lookat_jitter: float = 0.08  # metres: std of the look-at point around the objects' centre
    roll_deg: float = 8.0  # the camera rolls uniformly in [-roll_deg, roll_deg]
    znear: float = 0.05
    zfar: float = 20.0
    view_retries: int = 30  # resampled viewpoints when a box breaks SPD's size rule

    def __post_init__(self) -> None:
        p = "data.camera."
        _check(p + "width", 16 <= self.width <= 8192, "in [16, 8192]", self.width)
        _check(p + "height", 16 <= self.height <= 8192, "in [16, 8192]", self.height)
        _check(p + "fx", self.fx > 0, "> 0", self.fx)
        _check(p + "fy", self.fy > 0, "> 0", self.fy)
        _check(p + "cx", 0 <= self.cx <= self.width - 1, f"in [0, width - 1 = {self.width - 1}]", self.cx)
        _check(p + "cy", 0 <= self.cy <= self.height - 1, f"in [0, height - 1 = {self.height - 1}]", self.cy)
        _range(p + "distance", self.distance, lo=0.1)
        _range(p + "elevation_deg", self.elevation_deg, lo=5.0, hi=89.0)
        _check(p + "lookat_jitter", self.lookat_jitter >= 0, ">= 0", self.lookat_jitter)
        _check(p + "roll_deg", 0 <= self.roll_deg <= 45, "in [0, 45]", self.roll_deg)
        _check(p + "znear", 0 < self.znear < self.distance[0] / 2, "in (0, distance[0] / 2)", self.znear)
        _check(p + "zfar", self.zfar > 10 * self.znear, "> 10 * znear", self.zfar)
        _check(p + "view_retries", self.view_retries >= 0, ">= 0", self.view_retries)


@dataclass(frozen=True)
class SceneConfig:
    """Support surface, room and object placement."""

    support: Literal["table", "floor", "random"] = "random"
    support_size: tuple[float, float] = (0.8, 1.2)  # metres: each side of the rectangular support area
    min_objects: int = 3  # category objects per layout
    max_objects: int = 10
    min_distractors: int = 0  # class-0 shapes per layout
    max_distractors: int = 3
    lying_probability: float = 0.3  # bottles and cans on their side
    gap: float = 0.005  # metres kept between object footprints
    placement_tries: int = 60  # positions tried per object before it is skipped (and counted)
    layout_retries: int = 10  # whole layouts redrawn when fewer than min_objects fit
    frames_per_layout: int = 10  # frames i with the same i // frames_per_layout share a layout
    clutter: tuple[int, int] = (4, 10)  # room clutter items (room mode)
    room_size: tuple[float, float] = (6.5, 9.0)  # metres: side of the square room
    textured_probability: float = 0.7  # support, walls and clutter get a procedural texture

    def __post_init__(self) -> None:
        p = "data.scene."
        _range(p + "support_size", self.support_size, lo=0.05)
        _check(p + "min_objects", 1 <= self.min_objects <= 50, "in [1, 50]", self.min_objects)
        _check(p + "max_objects", self.min_objects <= self.max_objects <= 50,
               f"in [min_objects = {self.min_objects}, 50]", self.max_objects)
        _check(p + "min_distractors", 0 <= self.min_distractors <= 50, "in [0, 50]", self.min_distractors)
        _check(p + "max_distractors", self.min_distractors <= self.max_distractors <= 50,
               f"in [min_distractors = {self.min_distractors}, 50]", self.max_distractors)
        _check(p + "lying_probability", 0 <= self.lying_probability <= 1, "in [0, 1]", self.lying_probability)
        _check(p + "gap", 0 <= self.gap < 0.5, "in [0, 0.5)", self.gap)
        _check(p + "placement_tries", 1 <= self.placement_tries <= 10000, "in [1, 10000]",
               self.placement_tries)
        _check(p + "layout_retries", 0 <= self.layout_retries <= 1000, "in [0, 1000]", self.layout_retries)
        _check(p + "frames_per_layout", 1 <= self.frames_per_layout <= 10, "in [1, 10]",
               self.frames_per_layout)
        _range(p + "clutter", self.clutter, lo=0, hi=100)
        _range(p + "room_size", self.room_size, lo=1.0)
        _check(p + "textured_probability", 0 <= self.textured_probability <= 1, "in [0, 1]",
               self.textured_probability)


@dataclass(frozen=True)
class LightConfig:
    """Random lights per frame: point lights above the support, some directional ones."""

    count: tuple[int, int] = (1, 4)
    intensity: tuple[float, float] = (6.0, 24.0)  # point lights (pyrender: radiance = intensity / d^2)
    directional_probability: float = 0.3
    directional_intensity: tuple[float, float] = (1.5, 4.5)
    colour_jitter: float = 0.15  # each channel of a white light scaled by 1 + U(-j, j)
    ambient: tuple[float, float] = (0.2, 0.5)  # grey ambient level
    height: tuple[float, float] = (1.0, 2.5)  # metres above the support

    def __post_init__(self) -> None:
        p = "data.lights."
        _range(p + "count", self.count, lo=1, hi=4)  # pyrender shades at most 4 lights of a kind
        _range(p + "intensity", self.intensity, lo=0.0)
        _check(p + "directional_probability", 0 <= self.directional_probability <= 1, "in [0, 1]",
               self.directional_probability)
        _range(p + "directional_intensity", self.directional_intensity, lo=0.0)
        _check(p + "colour_jitter", 0 <= self.colour_jitter < 1, "in [0, 1)", self.colour_jitter)
        _range(p + "ambient", self.ambient, lo=0.0, hi=1.0)
        _range(p + "height", self.height, lo=0.1)


@dataclass(frozen=True)
class NoiseConfig:
    """Structured-light depth-sensor noise applied to the written depth (ground truth stays exact)."""

    enabled: bool = False
    baseline: float = 0.075  # metres between projector and IR camera
    disparity_step: float = 0.125  # pixels: sub-pixel disparity quantisation (1/8 px)
    disparity_sigma: float = 0.05  # pixels of Gaussian disparity noise before quantisation
    shift_sigma: float = 0.5  # pixels: std of the per-pixel sampling shift
    edge_threshold: float = 0.03  # relative depth jump that marks a discontinuity
    edge_dropout: float = 0.6  # probability that a pixel on a discontinuity has no reading
    missing: float = 0.005  # probability of a random missing reading
    depth_range: tuple[float, float] = (0.2, 6.0)  # metres: readings outside are missing
    shadow: bool = True  # the projector's shadow beside depth edges (the projector baseline m to the right)
    dark_level: float = 0.1  # luminance below which readings start to fail
    dark_dropout: float = 0.8  # probability of no reading at black
    specular_level: float = 0.97  # luminance of a highlight
    specular_dropout: float = 0.5  # probability of no reading on one
    thin_width: int = 5  # px: parts thinner than this (an opening of the mask) ...
    thin_dropout: float = 0.7  # ... lose their reading with this probability
    keep_clean_depth: bool = False  # also write the exact depth as _depth_clean.png

    def __post_init__(self) -> None:
        p = "data.noise."
        _check(p + "baseline", self.baseline > 0, "> 0", self.baseline)
        _check(p + "disparity_step", self.disparity_step >= 0, ">= 0", self.disparity_step)
        _check(p + "disparity_sigma", self.disparity_sigma >= 0, ">= 0", self.disparity_sigma)
        _check(p + "shift_sigma", 0 <= self.shift_sigma <= 5, "in [0, 5]", self.shift_sigma)
        _check(p + "edge_threshold", self.edge_threshold > 0, "> 0", self.edge_threshold)
        _check(p + "edge_dropout", 0 <= self.edge_dropout <= 1, "in [0, 1]", self.edge_dropout)
        _check(p + "missing", 0 <= self.missing <= 1, "in [0, 1]", self.missing)
        _range(p + "depth_range", self.depth_range, lo=0.0, strict_lo=True)
        for name in ("dark_level", "dark_dropout", "specular_level", "specular_dropout", "thin_dropout"):
            _check(p + name, 0 <= getattr(self, name) <= 1, "in [0, 1]", getattr(self, name))
        _check(p + "thin_width", 0 <= self.thin_width <= 64, "in [0, 64]", self.thin_width)


@dataclass(frozen=True)
class BackgroundConfig:
    """``room``: a synthetic room; ``images``: CAMERA-style compositing over a folder of images.

    In ``images`` mode the folder holds RGB images (.png/.jpg/.jpeg) and, optionally, for an image
    ``NAME.png`` its depth ``NAME_depth.png`` (uint16 millimetres); the written depth is the
    objects' depth where they are and the image's depth (or 0, no reading) elsewhere.
    """

    mode: Literal["room", "images"] = "room"
    images: str | None = None

    def __post_init__(self) -> None:
        if self.mode == "images" and not self.images:
            raise ValueError("data.background.images must name a folder of images when mode is 'images'")


@dataclass(frozen=True)
class OutputConfig:
    png_compression: int = 1  # 0..9 (cv2.IMWRITE_PNG_COMPRESSION); 1 is fast and still lossless
    float_nocs: bool = False  # also write _nocs.npy: (H, W, 3) float32 NOCS, NaN off-instance
    handle_min_pixels: int = 20  # a mug's handle counts as visible with at least this many pixels
    # nocs: the NOCS layout; bop: BOP's layout alone, in <out>/bop (datagen/bop.py); both. Left out: nocs, and the
    # written config (its hash) is as it was
    format: str = field(default="nocs", metadata={"omit_default": True})

    def __post_init__(self) -> None:
        p = "data.output."
        if self.format not in ("nocs", "bop", "both"):
            raise ValueError(f"data.output.format must be nocs, bop or both, got {self.format!r}")
        _check(p + "png_compression", 0 <= self.png_compression <= 9, "in [0, 9]", self.png_compression)
        _check(p + "handle_min_pixels", self.handle_min_pixels >= 1, ">= 1", self.handle_min_pixels)


@dataclass(frozen=True)
class SplitConfig:
    frames: int
    instances: str | None = None  # the library split whose instances appear (default: the same name)


@dataclass(frozen=True)
class DatasetConfig:
    meshes: str  # mesh library root
    splits: dict[str, SplitConfig]
    seed: int = 0
    camera: CameraConfig = field(default_factory=CameraConfig)
    scene: SceneConfig = field(default_factory=SceneConfig)
    lights: LightConfig = field(default_factory=LightConfig)
    noise: NoiseConfig = field(default_factory=NoiseConfig)
    background: BackgroundConfig = field(default_factory=BackgroundConfig)
    output: OutputConfig = field(default_factory=OutputConfig)
    # The category set: names of datagen.categories.BUILTIN or mappings (CategoryEntry); () = the NOCS six
    categories: tuple[str | CategoryEntry, ...] = field(default=(), metadata={"omit_default": True})

    def __post_init__(self) -> None:
        try:
            if self.categories and self.category_set.is_builtin_nocs:  # the six written out are the default
                object.__setattr__(self, "categories", ())
                self.__dict__.pop("category_set", None)
            _ = self.category_set  # resolves (and checks) the set now, naming the config file
        except UserError as e:
            raise ValueError(str(e)) from None
        if not self.splits:
            raise ValueError("data.splits must name at least one split")
        for name, sp in self.splits.items():
            if name not in SPLITS:
                raise ValueError(f"data.splits: unknown split '{name}' (expected one of {list(SPLITS)})")
            _check(f"data.splits.{name}.frames", 1 <= sp.frames <= 10_000_000, "in [1, 10000000]", sp.frames)
            if sp.instances is not None and sp.instances not in SPLITS:
                raise ValueError(f"data.splits.{name}.instances must be one of {list(SPLITS)}, "
                                 f"got {sp.instances!r}")
        _check("data.seed", 0 <= self.seed < 2**32, "in [0, 2**32)", self.seed)
        # Room clutter stands outside every line of sight from the camera to the support, so
        # that only objects and distractors can occlude objects (see scene.py).
        reach = self.camera.distance[1] + 3 * self.camera.lookat_jitter + max(self.scene.support_size) * 0.75
        if self.background.mode == "room" and self.scene.room_size[0] / 2 < reach + 0.6:
            raise ValueError(f"data.scene.room_size must be >= {2 * (reach + 0.6):.2f} m for camera "
                             f"distances up to {self.camera.distance[1]} m, got {list(self.scene.room_size)}")

    @cached_property
    def category_set(self) -> CategorySet:
        """The resolved ``categories`` (datagen.categories.resolve_categories)."""
        return resolve_categories(self.categories)

    def library_split(self, split: str) -> str:
        """The library split whose instances the frames of ``split`` show."""
        return self.splits[split].instances or split


@dataclass(frozen=True)
class _DataSection:
    data: DatasetConfig


def dataset_config_from_dict(data: dict, where: str = "<config>") -> DatasetConfig:
    """Builds a DatasetConfig from the plain mapping under ``data:`` (keys named ``data.*``)."""
    if not isinstance(data, dict):
        raise UserError(f"{where}: 'data' must be a mapping, got {type(data).__name__}")
    return from_dict(_DataSection, {"data": data}, where).data


def load_categories(path: str | Path) -> CategorySet:
    """The category set of a config file's ``data.categories``."""
    return load_dataset_config(path).category_set


def load_dataset_config(path: str | Path) -> DatasetConfig:
    """Reads the ``data:`` section of a YAML config file; the other sections are not looked at."""
    raw = read_yaml_mapping(path, " with a 'data:' section")
    if "data" not in raw:
        raise UserError(f"{path}: no top-level 'data:' mapping (the dataset config lives under 'data:')")
    return dataset_config_from_dict(raw["data"], str(path))


# the sensor artifacts' settings: they change a frame only where the noise is on
_ARTIFACT_KEYS = ("shadow", "dark_level", "dark_dropout", "specular_level", "specular_dropout", "thin_width",
                  "thin_dropout")


def content_dict(cfg: DatasetConfig) -> dict:
    """``to_dict(cfg)`` less the settings that change none of its frames: the sensor artifacts' where the noise is
    off (so a noise-free dataset keeps the hash it had before they existed)."""
    data = to_dict(cfg)
    if not cfg.noise.enabled:
        for key in _ARTIFACT_KEYS:
            data["noise"].pop(key)
    return data
