"""The frame sources a config names: its training mix and its evaluation split.

A source's category set must be the config's: a dataset rendered for another set is one clear line.
Training weights repeat a source (a 3 : 1 mix is three copies of the first).
"""

from __future__ import annotations

from pipelines.config import PipelineConfig, SourceConfig
from pipelines.data.frames import FrameSource, open_source


def resolve_source(src: SourceConfig, cfg: PipelineConfig) -> FrameSource:
    """The frames of ``src``; a dataset rendered with another category set than the config's is one clear line."""
    root = src.root or str(cfg.dataset_root)
    source = open_source(root, src.split, src.kind)
    cfg.categories.check_same(source.categories, f"the dataset {root}")
    return source


def train_sources(cfg: PipelineConfig) -> list[FrameSource]:
    srcs = cfg.train.sources or (SourceConfig(kind="synthetic", split="train"),)
    out = []
    for s in srcs:
        out += [resolve_source(s, cfg)] * s.weight  # weights by repetition: a 3 : 1 mix is 3 copies
    return out
