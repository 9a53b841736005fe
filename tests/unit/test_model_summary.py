"""`pipeline model-summary`: one JSON object with integer counts and a latency; bad input is a UserError."""

from __future__ import annotations

import json

import pytest

from common.errors import UserError
from pipelines.model_summary import print_model_summary


def test_summary_prints_counts_and_latency(capsys: pytest.CaptureFixture[str]) -> None:
    print_model_summary(rgb="psp", point="mlp", variant="lite", img_size=64, repeats=1)
    info = json.loads(capsys.readouterr().out)
    for key in ("total", "rgb_backbone", "point_backbone"):
        assert isinstance(info[key], int) and info[key] > 0
    assert info["total"] == info["rgb_backbone"] + info["point_backbone"] + info["point_stem"] + info["heads"]
    assert info["latency_ms_per_instance"] > 0
    assert (info["variant"], info["img_size"], info["n_pts"]) == ("lite", 64, 1024)


BAD = [({"img_size": 100}, "multiple of 32"), ({"repeats": 0}, "repeats"), ({"rgb": "vit"}, "RGB backbone"),
       ({"variant": "huge"}, "variant")]


@pytest.mark.parametrize("kwargs,match", BAD)
def test_summary_rejects_bad_input(kwargs: dict, match: str) -> None:
    args = {"rgb": "pixelformer", "point": "pointformer", "variant": "lite", "img_size": None, "repeats": 1}
    with pytest.raises(UserError, match=match):
        print_model_summary(**{**args, **kwargs})
