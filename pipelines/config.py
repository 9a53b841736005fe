"""The pipeline config: one YAML file describes a whole run (data, priors, model, training, evaluation).

Top-level sections::

    name: tiny                    # runs/<name>/ unless --out says otherwise
    dataset: data/tiny            # where `datagen render` writes the frames of `data`
    data: {...}                   # the dataset config of datagen (datagen/dataset_config.py)
    meshes: {train: 4, val: 2}    # instances per category and library split for `datagen meshes`
    priors: {source: build, per_category: 20}   # or source: <path to a (K, 1024, 3) .npy, K categories>
    model: {rgb: pixelformer, point: pointformer, variant: lite}
    train: {...}                  # TrainConfig
    detector: {...}               # DetectorConfig (optional): train-eval then scores on detections
    eval: {...}                   # EvalConfig

Real data. ``train.sources`` / ``eval.source`` may name CAMERA25 / REAL275 folders laid out as
SPD's preprocessing leaves them (kind ``camera`` or ``real``); left empty they use the rendered
``dataset``. Every key is checked: an unknown key or a wrong type fails naming the key and file.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

from common.configtools import apply_overrides, from_dict, read_yaml_mapping
from common.errors import UserError
from datagen.categories import NOCS_NAMES
from datagen.dataset_config import DatasetConfig, dataset_config_from_dict
from model.config import LossWeights, ModelConfig


@dataclass(frozen=True)
class MeshesConfig:
    train: int = 20  # instances per category in the library's train split
    val: int = 5
    test: int = 0
    seed: int = 0

    def __post_init__(self) -> None:
        if min(self.train, self.val, self.test) < 0 or self.train == 0:
            raise ValueError("meshes.train must be positive and meshes.val / meshes.test non-negative")


@dataclass(frozen=True)
class PriorsConfig:
    source: str = "build"  # "build" (Chamfer barycentre of the train instances) or a .npy path
    per_category: int = 20
    iterations: int = 30

    def __post_init__(self) -> None:
        if self.per_category < 1 or self.iterations < 1:
            raise ValueError("priors.per_category and priors.iterations must be positive")


@dataclass(frozen=True)
class SourceConfig:
    kind: Literal["synthetic", "camera", "real"] = "synthetic"
    root: str = ""  # "" = the run's rendered dataset
    split: str = "train"
    weight: int = 1  # relative share of training samples (SPD mixes CAMERA : Real at 3 : 1)


class _PerCategory:
    """A value for each category by name (``{bottle: 2.0, teapot: 1.5}``); categories left out take the default.

    Immutable and hashable like the frozen configs; the six NOCS categories are always listed, so the
    default reads and writes as it always has. Names are checked against the config's category set by
    ``PipelineConfig``.
    """

    KEY = ""
    DEFAULT = 0.0
    EXPECTED = ""

    def __init__(self, _names: Sequence[str] | None = None, **values: float) -> None:
        """``_names``: the categories listed (default: the NOCS six, and any other given)."""
        given = {k: float(v) for k, v in values.items()}
        for name, v in given.items():
            if not self.valid(v):
                raise ValueError(f"{self.KEY}.{name} must be {self.EXPECTED}, got {v}")
        object.__setattr__(self, "_given", tuple(given.items()))  # what the config named (checked against the set)
        names = tuple(_names) if _names is not None else NOCS_NAMES
        object.__setattr__(self, "_values", tuple({**dict.fromkeys(names, self.DEFAULT), **given}.items()))

    def for_set(self, names: Sequence[str]):
        """The same values listed for the categories ``names`` (what a config of that set writes back)."""
        self.check_names(names)
        return type(self)(tuple(names), **{n: self.get(n) for n in names})

    @staticmethod
    def valid(v: float) -> bool:
        return True

    def __setattr__(self, name: str, value: object) -> None:
        raise AttributeError(f"{type(self).__name__} is immutable")

    def __getattr__(self, name: str) -> float:
        values = dict(object.__getattribute__(self, "_values"))
        if name in values:
            return values[name]
        raise AttributeError(name)

    def __eq__(self, other: object) -> bool:
        return type(other) is type(self) and other._values == self._values

    def __hash__(self) -> int:
        return hash(self._values)

    def __repr__(self) -> str:
        return f"{type(self).__name__}({', '.join(f'{k}={v}' for k, v in self._values)})"

    def names(self) -> tuple[str, ...]:
        return tuple(k for k, _ in self._values)

    def get(self, name: str) -> float:
        return dict(self._values).get(name, self.DEFAULT)

    def as_tuple(self, names: Sequence[str] = NOCS_NAMES) -> tuple[float, ...]:
        """The values of ``names`` in that order (default: the NOCS six)."""
        return tuple(self.get(n) for n in names)

    def as_dict(self) -> dict[str, float]:
        return dict(self._values)

    def to_config(self) -> dict[str, float]:
        return self.as_dict()

    @classmethod
    def from_config(cls, value: object, key: str, where: str):
        if not isinstance(value, dict):
            raise UserError(f"{where}: key '{key}' must be a mapping of category names to numbers, got {value!r}")
        for k, v in value.items():
            if isinstance(v, bool) or not isinstance(v, (int, float)):
                raise UserError(f"{where}: key '{key}.{k}' must be a number, got {v!r}")
        try:
            return cls(**{str(k): v for k, v in value.items()})
        except ValueError as e:
            raise UserError(f"{where}: {e}") from None

    def check_names(self, names: Sequence[str]) -> None:
        extra = [n for n, _ in self._given if n not in names]
        if extra:
            raise ValueError(f"{self.KEY}.{extra[0]}: '{extra[0]}' is not a category of the config's set "
                             f"({', '.join(names)})")


class CategoryWeights(_PerCategory):
    """How often a training sample takes an instance of each category from a frame that holds several
    (pipelines/data/instance_choice.py); all equal (the default): uniformly, as SPD does."""

    KEY, DEFAULT, EXPECTED = "train.category_weights", 1.0, "positive and finite"

    @staticmethod
    def valid(v: float) -> bool:
        return v > 0 and math.isfinite(v)


class HeadingSpans(_PerCategory):
    """How far the depth refinement's heading search reaches from the network's heading, per category, in
    degrees (pipelines/pose/refine.py): 180 (the default) tries all 12 start headings, 90 the seven within a quarter
    turn, 0 the network's alone."""

    KEY, DEFAULT, EXPECTED = "eval.refine_span_deg", 180.0, "in [0, 180] degrees"

    @staticmethod
    def valid(v: float) -> bool:
        return 0 <= v <= 180


@dataclass(frozen=True)
class SensorAugment:
    """The looks of a real camera, given to training samples of rendered frames (pipelines/data/sensor.py).

    depth: the probability that a sample takes its frame's depth through the sensor model (the run's
    ``data.noise`` parameters, whatever its ``enabled``; one draw per frame, kept in the instance cache);
    colour: the probability of a real camera's colour effects on its crop (noise, blur, exposure and white
    balance, JPEG). Frames of ``real`` sources are a sensor's already and are left as they are."""

    depth: float = 0.0
    colour: float = 0.0

    def __post_init__(self) -> None:
        for key in ("depth", "colour"):
            v = getattr(self, key)
            if not 0 <= v <= 1:
                raise ValueError(f"train.sensor.{key} must be in [0, 1], got {v!r}")


@dataclass(frozen=True)
class TrainConfig:
    epochs: int = 100
    batch_size: int = 32
    iters_per_epoch: int = 0  # 0: one pass over the training frames
    lr: float = 1e-4
    lr_step_epochs: int = 20  # the paper: halve every 20 epochs
    lr_gamma: float = 0.5
    # step: lr * lr_gamma ** (epoch // lr_step_epochs) (the paper's); cosine: from lr down to lr * final_lr_ratio
    # over the time budget (by the clock) or, without one, over epochs * iters_per_epoch steps
    schedule: Literal["step", "cosine"] = "step"
    warmup_iters: int = 0  # linear warm-up from lr / 100 over the first steps (either schedule)
    final_lr_ratio: float = 0.01
    weight_decay: float = 1e-6
    loss: LossWeights = field(default_factory=LossWeights)
    category_weights: CategoryWeights = field(default_factory=CategoryWeights)
    # a mug whose label says its handle is hidden gets the symmetric classes' canonical rotation about y
    # (the NOCS protocol scores it as symmetric; SPD and the paper train it as seen)
    hidden_mugs_symmetric: bool = False
    sensor: SensorAugment = field(default_factory=SensorAugment)
    # the probability that a sample's crop shows a dead-leaves image around its object in place of its scene
    # (pipelines/data/backdrop.py): the look of an object over another background than the training rooms'
    backdrop: float = 0.0
    workers: int = 2
    threads: int = 0  # torch intra-op threads in the main process (0: torch's default)
    device: Literal["auto", "cpu", "cuda"] = "auto"  # auto: CUDA when available
    # bf16: the network's forward under bfloat16 autocast (weights, optimiser and losses in fp32); auto: bf16 where
    # the CPU / GPU computes it natively (AMX, AVX512-BF16, CUDA), fp32 elsewhere
    precision: Literal["auto", "fp32", "bf16"] = "fp32"
    seed: int = 0
    val_frames: int = 20  # frames of the eval split scored after each epoch (0: none)
    time_budget_min: float = 0.0  # stop at the step that reaches this budget, the epoch cut short (0: no budget)
    sources: tuple[SourceConfig, ...] = ()
    # decode and crop every training instance once (pipelines/data/instance_cache.py; the same samples, less CPU);
    # it takes about img_size^2 * 3 bytes plus 9 bytes per valid pixel per instance on disk
    instance_cache: bool = False
    cache_dir: str = "cache"  # where instance caches live (keyed by content; relative to the working directory)

    def __post_init__(self) -> None:
        for key in ("epochs", "batch_size", "lr_step_epochs"):
            if getattr(self, key) < 1:
                raise ValueError(f"train.{key} must be at least 1, got {getattr(self, key)}")
        if self.iters_per_epoch < 0 or self.workers < 0 or self.val_frames < 0 or self.warmup_iters < 0:
            raise ValueError("train.iters_per_epoch, train.workers, train.val_frames and train.warmup_iters must be "
                             ">= 0")
        if not 0 < self.final_lr_ratio <= 1:
            raise ValueError(f"train.final_lr_ratio must be in (0, 1], got {self.final_lr_ratio}")
        if not 0 <= self.backdrop <= 1:
            raise ValueError(f"train.backdrop must be in [0, 1], got {self.backdrop}")
        if not (self.lr > 0 and 0 < self.lr_gamma <= 1 and self.weight_decay >= 0):
            raise ValueError("train.lr must be > 0, train.lr_gamma in (0, 1], train.weight_decay >= 0")


DETECTOR_BACKBONES = ("resnet18", "resnet34", "resnet50", "resnet101")


@dataclass(frozen=True)
class SegmentConfig:
    """The depth detector's proposals (pipelines/detection/segments.py): metres, pixels, fractions."""

    fill_holes: int = 400  # px: holes in the depth up to this size are filled before segmenting (0: none)
    min_height: float = 0.006  # m above the support plane where the foreground starts
    max_height: float = 0.6  # m above it where it ends (walls and furniture beyond it)
    plane_threshold: float = 0.006  # m: RANSAC inlier distance of the support plane
    plane_iters: int = 200  # RANSAC triplets
    min_plane_fraction: float = 0.15  # of the image the support's inliers must cover, else no plane
    plane_borders: int = 2  # image borders the support's inliers must reach, else no plane (0: no such rule)
    edge_abs: float = 0.01  # m: a depth step larger than this (or edge_rel x depth) cuts segments apart
    edge_rel: float = 0.02
    min_pixels: int = 100  # smaller segments are dropped
    max_segments: int = 40  # per frame, the largest kept
    merge_step: float = 0.05  # m: touching segments with at most this depth step also give their union (0: none)
    max_unions: int = 20  # per frame, the pairs with the longest common border
    touch_px: int = 4  # px: segments this near each other touch (a laptop's lid and base across its hinge)
    fragment_step: float = 0.15  # m: ... or at most this step where one has at most fragment_ratio of the other's
    fragment_ratio: float = 0.3  # pixels (a mug's handle beside its body, behind it; 0: no such unions)

    def __post_init__(self) -> None:
        p = "detector.segments."
        if not 0 <= self.min_height < self.max_height:
            raise ValueError(f"{p}min_height must be >= 0 and below {p}max_height, got {self.min_height}, "
                             f"{self.max_height}")
        if not (self.plane_threshold > 0 and self.edge_abs > 0 and self.edge_rel >= 0):
            raise ValueError(f"{p}plane_threshold and {p}edge_abs must be > 0 and {p}edge_rel >= 0")
        if not 0 <= self.min_plane_fraction <= 1:
            raise ValueError(f"{p}min_plane_fraction must be in [0, 1], got {self.min_plane_fraction}")
        if not 0 <= self.plane_borders <= 4:
            raise ValueError(f"{p}plane_borders must be in [0, 4], got {self.plane_borders}")
        if self.merge_step < 0 or self.max_unions < 0 or self.fragment_step < 0:
            raise ValueError(f"{p}merge_step, {p}fragment_step and {p}max_unions must be >= 0")
        if self.touch_px < 1:
            raise ValueError(f"{p}touch_px must be >= 1, got {self.touch_px}")
        if not 0 <= self.fragment_ratio <= 1:
            raise ValueError(f"{p}fragment_ratio must be in [0, 1], got {self.fragment_ratio}")
        if self.fill_holes < 0:
            raise ValueError(f"{p}fill_holes must be >= 0, got {self.fill_holes}")
        for key in ("plane_iters", "min_pixels", "max_segments"):
            if getattr(self, key) < 1:
                raise ValueError(f"{p}{key} must be at least 1, got {getattr(self, key)}")


@dataclass(frozen=True)
class DetectorConfig:
    """torchvision's Mask R-CNN (FPN), trained from scratch on the rendered frames (or from ``weights``).

    The paper-size setting is resnet50 at 640 x 480 (NOCS used a ResNet-101 FPN Mask R-CNN); the
    CPU configs use resnet18 at 320 x 240. Frames are resized to ``width`` x ``height`` before the
    network, and masks and boxes are mapped back to the frame's size.
    """

    # maskrcnn: torchvision's Mask R-CNN on the colour image (the paper's); depth: proposals cut from the depth
    # image above the support plane, each classified from its RGB-D crop (pipelines/detection/depth_detector.py)
    kind: Literal["maskrcnn", "depth"] = "maskrcnn"
    backbone: Literal["resnet18", "resnet34", "resnet50", "resnet101"] = "resnet50"
    # auto: GroupNorm from scratch (batch statistics of a few images are too noisy), torchvision's
    # frozen BatchNorm when starting from weights (what its weight files were trained with)
    norm: Literal["auto", "group", "batch", "frozen_batch"] = "auto"
    weights: str = ""  # a torchvision state dict (Mask R-CNN, or an ImageNet ResNet for the backbone); never fetched
    width: int = 640
    height: int = 480
    fpn_channels: int = 256  # torchvision's; fewer make every head cheaper (the CPU configs)
    # RPN anchor side (px at the network's input) on each of the 5 FPN levels (P2-P5, pool), 3 aspect
    # ratios each; torchvision's are for 800-px COCO images, the CPU configs halve them for 320 x 240
    anchor_sizes: tuple[int, int, int, int, int] = (32, 64, 128, 256, 512)
    epochs: int = 30
    batch_size: int = 4
    iters_per_epoch: int = 0  # 0: one pass over the training frames
    optimizer: Literal["sgd", "adamw"] = "sgd"
    lr: float = 0.01
    momentum: float = 0.9  # sgd
    weight_decay: float = 1e-4
    warmup_iters: int = 500  # linear warm-up from lr / 1000
    lr_step_epochs: int = 10
    lr_gamma: float = 0.1
    # step: warm-up over warmup_iters, then lr * lr_gamma ** (epoch // lr_step_epochs); cosine: warm-up over
    # warmup_fraction of the epochs * iters_per_epoch steps, then a cosine decay to 0 that ends with them
    schedule: Literal["step", "cosine"] = "step"
    warmup_fraction: float = 0.05
    precision: Literal["auto", "fp32", "bf16"] = "auto"  # auto: bf16 autocast where the CPU / GPU has it
    flip: bool = True  # horizontal flips (augmentation); colour jitter always
    workers: int = 1
    threads: int = 0  # torch intra-op threads (0: torch's default)
    device: Literal["auto", "cpu", "cuda"] = "auto"
    seed: int = 0
    time_budget_min: float = 0.0  # stop at the step that reaches it, the epoch cut short (0: none)
    rpn_post_nms_train: int = 1000  # proposals kept per image in training (torchvision: 2000)
    box_batch_per_image: int = 256  # RoIs sampled per image for the box head (torchvision: 512)
    max_detections: int = 20  # per image, after NMS
    min_score: float = 0.5  # detections written for the pose network (COCO AP uses all above 0.05)
    segments: SegmentConfig = field(default_factory=SegmentConfig)  # kind depth: the proposals
    crop: int = 64  # kind depth: side in px of the classifier's crops
    classifier_width: int = 32  # kind depth: channels of the classifier's first block (4 x in its last)
    # kind depth: the share of the rendered training frames also cut into samples from their sensor copy (the run's
    # data.noise model, pipelines/data/sensor.py): the segments and crops a real camera's depth gives
    sensor: float = 0.0

    def __post_init__(self) -> None:
        for key in ("epochs", "batch_size", "lr_step_epochs", "width", "height", "max_detections",
                    "rpn_post_nms_train", "box_batch_per_image"):
            if getattr(self, key) < 1:
                raise ValueError(f"detector.{key} must be at least 1, got {getattr(self, key)}")
        if self.width < 64 or self.height < 64:
            raise ValueError(f"detector.width and detector.height must be at least 64, "
                             f"got {self.width} x {self.height}")
        if self.iters_per_epoch < 0 or self.workers < 0 or self.warmup_iters < 0 or self.threads < 0:
            raise ValueError("detector.iters_per_epoch, workers, warmup_iters and threads must be >= 0")
        if not 0 <= self.sensor <= 1:
            raise ValueError(f"detector.sensor must be in [0, 1], got {self.sensor}")
        if not (self.lr > 0 and 0 < self.lr_gamma <= 1 and self.weight_decay >= 0 and 0 <= self.momentum < 1):
            raise ValueError("detector.lr must be > 0, lr_gamma in (0, 1], weight_decay >= 0, momentum in [0, 1)")
        if self.fpn_channels < 8 or min(self.anchor_sizes) < 4:
            raise ValueError("detector.fpn_channels must be >= 8 and detector.anchor_sizes >= 4 px")
        if not 0 <= self.min_score < 1:
            raise ValueError(f"detector.min_score must be in [0, 1), got {self.min_score}")
        if not 0 <= self.warmup_fraction < 1:
            raise ValueError(f"detector.warmup_fraction must be in [0, 1), got {self.warmup_fraction}")
        if self.crop < 16 or self.classifier_width < 4:
            raise ValueError(f"detector.crop must be >= 16 and detector.classifier_width >= 4, got {self.crop}, "
                             f"{self.classifier_width}")
        if self.kind == "depth" and self.batch_size < 2:
            raise ValueError("detector.batch_size must be >= 2 for kind 'depth' (its classifier has BatchNorm)")
        if self.norm == "batch" and self.batch_size < 2:
            raise ValueError("detector.norm 'batch' needs detector.batch_size >= 2")

    @property
    def resolved_norm(self) -> str:
        return ("frozen_batch" if self.weights else "group") if self.norm == "auto" else self.norm


@dataclass(frozen=True)
class EvalConfig:
    split: str = "val"
    max_frames: int = 0  # 0: all frames of the split
    masks: Literal["gt", "detections"] = "gt"
    detections: str = ""  # folder of Mask R-CNN results (NOCS/SPD layout) when masks = detections
    source: SourceConfig = field(default_factory=lambda: SourceConfig(split="val"))
    batch_size: int = 16
    seed: int = 0  # RANSAC
    box_images: int = 6  # frames drawn with GT (green) and predicted (red) boxes in the report
    # check each Umeyama scale against the depth image and correct gross errors (pipelines/pose/scale_check.py);
    # not in SPD or 6D-ViT, whose pose is Umeyama + RANSAC alone
    scale_check: bool = False
    # with the scale check: keep each scale to the category's training sizes, widened by a quarter either way
    # (pipelines/data/size_prior.py; the range travels in the checkpoint); false: the depth alone decides
    size_range: bool = True
    # after the scale check, refine each rotation and translation against the observed points and the depth:
    # a search over the heading about the model's up axis, then ICP with the scale kept (pipelines/pose/refine.py);
    # not in SPD or 6D-ViT
    refine: bool = False
    # how far from the network's heading, in degrees, each category's heading search reaches (pipelines/pose/refine.py)
    refine_span_deg: HeadingSpans = field(default_factory=HeadingSpans)
    # the refinement turns each pose onto the frame's support plane before its heading search, for the categories
    # that stand upright (pipelines/pose/support.py): the network's up axis is often tilted where its heading is not
    # learnt; without a support in view the search keeps the network's axis
    refine_support: bool = True
    # the pose network's points leave out each mask's frayed edge: boundary pixels whose depth the sensor took from
    # behind the object (pipelines/data/frayed.py); not in SPD or 6D-ViT
    reject_frayed: bool = False
    # processes for the scale check and the refinement, which take the frames in turn (pipelines/pose/depth_stages.py;
    # the same poses with any number): auto = one a core where there are 16 frames or more; 0 = in this process
    pose_workers: int | Literal["auto"] = "auto"
    # torch's intra-op threads while the networks run here (0: torch's default, one a core). Beside two pose
    # workers on two cores, 1 was faster end to end (the threads stop contending with the workers; BENCHMARKS.md),
    # but the network's float sums then differ from two threads' in the last bits
    threads: int = 0

    def __post_init__(self) -> None:
        if isinstance(self.pose_workers, int) and self.pose_workers < 0:
            raise ValueError(f"eval.pose_workers must be 'auto' or >= 0, got {self.pose_workers}")
        if self.threads < 0:
            raise ValueError(f"eval.threads must be >= 0, got {self.threads}")
        if self.masks == "detections" and not self.detections:
            raise ValueError("eval.detections must name a folder when eval.masks is 'detections'")


@dataclass(frozen=True)
class PipelineConfig:
    name: str
    data: DatasetConfig
    dataset: str = ""  # "" = data/<name>
    meshes: MeshesConfig = field(default_factory=MeshesConfig)
    priors: PriorsConfig = field(default_factory=PriorsConfig)
    model: ModelConfig = field(default_factory=ModelConfig)
    train: TrainConfig = field(default_factory=TrainConfig)
    eval: EvalConfig = field(default_factory=EvalConfig)
    detector: DetectorConfig | None = None

    def __post_init__(self) -> None:
        cats = self.data.category_set
        if cats.is_nocs:
            self.train.category_weights.check_names(cats.names)
            self.eval.refine_span_deg.check_names(cats.names)
        else:  # listed (and written back) for the set's categories alone; for_set checks the names
            object.__setattr__(self, "train", dataclasses.replace(
                self.train, category_weights=self.train.category_weights.for_set(cats.names)))
            object.__setattr__(self, "eval", dataclasses.replace(
                self.eval, refine_span_deg=self.eval.refine_span_deg.for_set(cats.names)))
        if self.model.n_cat != len(cats):
            if self.model.n_cat != 6:  # 6 is the key's default: it follows the set
                raise ValueError(f"model.n_cat is {self.model.n_cat} but data.categories has {len(cats)} categories")
            object.__setattr__(self, "model", dataclasses.replace(self.model, n_cat=len(cats)))
        if not cats.is_nocs:
            for k, src in [*((f"train.sources[{i}]", s) for i, s in enumerate(self.train.sources)),
                           ("eval.source", self.eval.source)]:
                if src.kind != "synthetic":
                    raise ValueError(f"{k}: {src.kind} data holds the six NOCS categories, but data.categories is "
                                     f"[{', '.join(cats.names)}]")

    @property
    def categories(self):
        """The config's datagen.categories.CategorySet."""
        return self.data.category_set

    @property
    def dataset_root(self) -> Path:
        return Path(self.dataset or f"data/{self.name}")


def pipeline_config_from_dict(raw: dict, where: str = "<config>") -> PipelineConfig:
    if not isinstance(raw, dict):
        raise UserError(f"{where}: the top level must be a mapping")
    if "data" not in raw:
        raise UserError(f"{where}: missing required key 'data'")
    raw = dict(raw)
    data = dataset_config_from_dict(raw.pop("data"), where)
    cfg = from_dict(_PipelineRest, raw, where)
    try:
        return PipelineConfig(data=data, **{k: getattr(cfg, k) for k in _PipelineRest.__dataclass_fields__})
    except ValueError as e:
        raise UserError(f"{where}: {e}") from None


@dataclass(frozen=True)
class _PipelineRest:
    """Everything of PipelineConfig but ``data``, which datagen validates with its own key names."""

    name: str
    dataset: str = ""
    meshes: MeshesConfig = field(default_factory=MeshesConfig)
    priors: PriorsConfig = field(default_factory=PriorsConfig)
    model: ModelConfig = field(default_factory=ModelConfig)
    train: TrainConfig = field(default_factory=TrainConfig)
    eval: EvalConfig = field(default_factory=EvalConfig)
    detector: DetectorConfig | None = None


def load_pipeline_config(path: str | Path, overrides: Sequence[str] = ()) -> PipelineConfig:
    """Reads a pipeline YAML; ``overrides`` are ``dotted.key=value`` strings applied first (``--set``)."""
    raw = apply_overrides(read_yaml_mapping(path), overrides, f"{path} --set")
    return pipeline_config_from_dict(raw, str(path))
