"""Results pickles and `pipeline evaluate-results`: loading, the JSON layout, one-line errors."""

from __future__ import annotations

import io
import json
import pickle
import struct
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from common.errors import UserError
from datagen.categories import CATEGORIES
from pipelines.evaluation.protocol import SUMMARY_KEYS, evaluate_results
from pipelines.evaluation.results import load_results, write_results

REPO = Path(__file__).resolve().parents[2]


def _result(seed: int, shift: float = 0.0) -> dict:
    rng = np.random.default_rng(seed)
    n = 6
    rt = np.tile(np.eye(4), (n, 1, 1))
    rt[:, :3, :3] *= 0.2
    rt[:, :3, 3] = rng.uniform(-0.2, 0.2, (n, 3)) + [0, 0, 1]
    pred = rt.copy()
    pred[:, 0, 3] += shift
    sc = rng.uniform(0.4, 1.0, (n, 3))
    return {"gt_class_ids": np.arange(1, 7), "gt_bboxes": np.zeros((n, 4), np.int32), "gt_RTs": rt,
            "gt_scales": sc, "gt_handle_visibility": np.ones(n, np.int32), "pred_class_ids": np.arange(1, 7),
            "pred_bboxes": np.zeros((n, 4), np.int32), "pred_scores": rng.random(n).astype(np.float32),
            "pred_RTs": pred, "pred_scales": sc.copy(), "image_id": seed, "image_path": f"test/{seed:05d}"}


def _folder(tmp_path: Path, n: int = 3, shift: float = 0.0) -> Path:
    d = tmp_path / "results"
    for k in range(n):
        write_results(d / f"results_test_{k:04d}.pkl", _result(k, shift))
    return d


def _cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "pipelines.cli", *args], cwd=REPO, capture_output=True, text=True,
                          timeout=120)


class _Py2Pickler(pickle._Pickler):
    """Writes str and bytes as Python 2 `str` opcodes, as NOCS's Python 2 results files have them."""

    dispatch = pickle._Pickler.dispatch.copy()

    def _str8(self, b: bytes) -> None:
        if len(b) < 256:
            self.write(pickle.SHORT_BINSTRING + bytes([len(b)]) + b)
        else:
            self.write(pickle.BINSTRING + struct.pack("<i", len(b)) + b)

    def save_bytes(self, obj: bytes) -> None:
        self._str8(obj)
        self.memoize(obj)

    def save_str(self, obj: str) -> None:
        self._str8(obj.encode("latin1"))
        self.memoize(obj)

    dispatch[bytes] = save_bytes
    dispatch[str] = save_str


def test_write_and_load_round_trip(tmp_path: Path) -> None:
    d = _folder(tmp_path)
    with open(d / "results_test_0000.pkl", "rb") as f:
        assert f.read(2) == b"\x80\x02"  # protocol 2
    loaded = load_results(d)
    assert len(loaded) == 3 and loaded[1]["image_id"] == 1
    np.testing.assert_array_equal(loaded[2]["gt_RTs"], _result(2)["gt_RTs"])
    assert not list(d.glob(".*"))  # no temporary files left


def test_load_reads_python2_latin1_pickles(tmp_path: Path) -> None:
    r = _result(0)
    r["gt_RTs"][0, 0, 3] = 1.0e-300  # raw float bytes outside ASCII
    buf = io.BytesIO()
    _Py2Pickler(buf, protocol=2).dump(r)
    data = buf.getvalue().replace(b"numpy._core.multiarray", b"numpy.core.multiarray")
    with pytest.raises(UnicodeDecodeError):
        pickle.loads(data)  # why latin1 is needed
    (tmp_path / "r.pkl").write_bytes(data)
    (loaded,) = load_results(tmp_path)
    np.testing.assert_array_equal(loaded["gt_RTs"], r["gt_RTs"])
    assert loaded["image_path"] == "test/00000"


def test_evaluate_results_writes_exact_layout(tmp_path: Path) -> None:
    d = _folder(tmp_path, shift=0.03)
    out = tmp_path / "m" / "metrics.json"
    summary = evaluate_results(d, out)
    data = json.loads(out.read_text())
    assert data == summary
    assert list(data) == ["published", "corrected", "per_class", "images"]
    assert list(data["published"]) == list(SUMMARY_KEYS) == list(data["corrected"])
    assert list(data["per_class"]) == list(CATEGORIES)
    assert all(list(v) == list(SUMMARY_KEYS) for v in data["per_class"].values())
    assert data["images"] == 3
    assert data["published"]["5deg2cm"] == 0.0 and data["published"]["5deg5cm"] == 1.0
    assert all(0.0 <= v <= 1.0 for v in data["corrected"].values())


def test_cli_evaluate_results(tmp_path: Path) -> None:
    d = _folder(tmp_path)
    out = tmp_path / "metrics.json"
    proc = _cli("evaluate-results", "--results", str(d), "--out", str(out))
    assert proc.returncode == 0, proc.stderr
    data = json.loads(out.read_text())
    assert data["published"] == dict.fromkeys(SUMMARY_KEYS, 1.0) == data["corrected"]
    assert "3D50" in proc.stdout and str(out) in proc.stdout


def _missing_key(tmp_path: Path) -> Path:
    d = _folder(tmp_path, n=2)
    r = _result(5)
    del r["pred_scores"]
    with open(d / "results_test_0001.pkl", "wb") as f:
        pickle.dump(r, f, protocol=2)
    return d


def _bad_shape(tmp_path: Path) -> Path:
    d = tmp_path / "results"
    d.mkdir()
    r = _result(0)
    r["gt_RTs"] = r["gt_RTs"][:, :3]
    with open(d / "a.pkl", "wb") as f:
        pickle.dump(r, f, protocol=2)
    return d


def _not_pickle(tmp_path: Path) -> Path:
    d = tmp_path / "results"
    d.mkdir()
    (d / "a.pkl").write_text("not a pickle")
    return d


def _empty(tmp_path: Path) -> Path:
    d = tmp_path / "results"
    d.mkdir()
    (d / "notes.txt").write_text("x")
    return d


BAD = [
    (lambda p: p / "nope", "does not exist"),
    (_empty, "no results pickles"),
    (_missing_key, "results_test_0001.pkl: missing key 'pred_scores'"),
    (_bad_shape, r"'gt_RTs' has shape (6, 3, 4), expected (N, 4, 4)"),
    (_not_pickle, "not a readable pickle"),
]


@pytest.mark.parametrize("make,message", BAD)
def test_bad_results_folder_is_one_error_line(tmp_path: Path, make, message: str) -> None:
    d = make(tmp_path)
    out = tmp_path / "metrics.json"
    with pytest.raises(UserError, match="."):
        load_results(d)
    proc = _cli("evaluate-results", "--results", str(d), "--out", str(out))
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ") and message in lines[0], proc.stderr
    assert not out.exists()


def test_write_results_validates(tmp_path: Path) -> None:
    r = _result(0)
    del r["gt_scales"]
    with pytest.raises(ValueError, match="missing key 'gt_scales'"):
        write_results(tmp_path / "x.pkl", r)
    assert not (tmp_path / "x.pkl").exists()


def test_evaluate_results_starts_without_torch_or_scipy() -> None:
    """The command's start-up is most of its time: reading a config and scoring results import neither."""
    import subprocess
    import sys

    code = ("import sys; import pipelines.cli, pipelines.config, pipelines.evaluation.protocol, model; "
            "heavy = [m for m in ('torch', 'scipy.spatial') if m in sys.modules]; print(heavy); sys.exit(bool(heavy))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert out.returncode == 0, out.stdout + out.stderr
