"""Files from others open without running their code: a checkpoint, a results pickle, a label pickle and a
models pickle that carry a payload (it would write a file) are refused with one line and the file is never
written; the files SPD and NOCS write (plain data, numpy arrays; Python 2's too) still load."""

from __future__ import annotations

import pickle

import numpy as np
import pytest
import torch

from common import safe_pickle
from common.errors import UserError


class Payload:
    """Unpickling it runs ``exec``, which writes the file ``target``."""

    def __init__(self, target):
        self.target = str(target)

    def __reduce__(self):
        return exec, (f"open({self.target!r}, 'w').write('ran')",)


def _spd_label() -> dict:
    """A _label.pkl as SPD's preprocessing writes it (cPickle.dump of a dict of numpy arrays and lists)."""
    return {"instance_ids": [1, 2], "class_ids": [6, 1], "bboxes": np.array([[1, 2, 30, 40], [5, 6, 50, 60]], np.int32),
            "scales": np.array([0.1, 0.2], np.float32), "rotations": np.eye(3, dtype=np.float32)[None].repeat(2, 0),
            "translations": np.zeros((2, 3), np.float32), "model_list": ["mug_0001", "bottle_0003"],
            "handle_visibility": np.array([1, 1], np.int32), "size": np.ones((2, 3), np.float64),
            "poses": np.eye(4)[None].repeat(2, 0), "valid": np.bool_(True), "score": np.float32(0.5)}


def test_spd_and_nocs_files_load_as_they_were_written(tmp_path):
    label = _spd_label()
    for protocol in (2, 4, 5):
        p = tmp_path / f"label_{protocol}.pkl"
        p.write_bytes(pickle.dumps(label, protocol=protocol))
        back = safe_pickle.load(p)
        assert back.keys() == label.keys() and back["model_list"] == label["model_list"]
        assert all(np.array_equal(back[k], label[k]) and np.asarray(back[k]).dtype == np.asarray(label[k]).dtype
                   for k in label if k != "model_list")
    # protocol 2 (this project's and SPD's labels, detections): bytes, empty and not, pickle through builtins
    assert safe_pickle.loads(pickle.dumps({"a": b"", "b": b"xy", "m": np.zeros((2, 0))}, protocol=2), "p2")["b"] \
        == b"xy"
    mug_meta = {"mug_0001": [np.array([0.1, 0.0, 0.0]), 0.9]}
    assert safe_pickle.loads(pickle.dumps(mug_meta), "mug_meta")["mug_0001"][1] == 0.9
    # Python 2's cPickle (NOCS's own files): {'key': 'value', 'n': 3} with py2 byte strings
    py2 = b"\x80\x02}q\x00(U\x03keyq\x01U\x05valueq\x02U\x01nK\x03u."
    assert safe_pickle.loads(py2, "py2") == {"key": "value", "n": 3}


@pytest.mark.parametrize("reader", ["label", "results", "models", "verify"])
def test_a_pickle_with_a_payload_is_refused_and_never_runs(reader, tmp_path):
    from datagen import nocs_io

    target = tmp_path / "written_by_the_payload"
    evil = dict(_spd_label(), extra=Payload(target))
    if reader == "label":
        p = tmp_path / "0000_label.pkl"
        p.write_bytes(pickle.dumps(evil))
        with pytest.raises(UserError, match=r"0000_label.pkl: a pickle that needs builtins.exec.*none of its code ran"):
            nocs_io.read_label(p)
    elif reader == "results":
        from pipelines.evaluation.protocol import evaluate_results

        (tmp_path / "results").mkdir()
        (tmp_path / "results" / "results_val_00000_0000.pkl").write_bytes(pickle.dumps(evil))
        with pytest.raises(UserError, match=r"results file .*results_val_00000_0000.pkl: a pickle that needs "
                                            r"builtins.exec"):
            evaluate_results(tmp_path / "results", tmp_path / "metrics.json")
    elif reader == "models":
        from pipelines.predict.user_frames import _object_models

        (tmp_path / "obj_models").mkdir()
        (tmp_path / "obj_models" / "val.pkl").write_bytes(pickle.dumps({"m": Payload(target)}))
        with pytest.raises(UserError, match=r"val.pkl: a pickle that needs builtins.exec"):
            _object_models(tmp_path)
    else:
        from datagen.verify import _file_problem

        assert "builtins.exec" in _file_problem(nocs_io.LABEL_FILE, pickle.dumps(evil))
    assert not target.exists()


def test_a_checkpoint_with_a_payload_is_refused_and_never_runs(tmp_path):
    from pipelines.checkpoints import read_checkpoint

    target = tmp_path / "written_by_the_payload"
    path = tmp_path / "last.pt"
    torch.save({"model_config": {}, "model": {"w": torch.zeros(2)}, "history": [Payload(target)]}, path)
    with pytest.raises(UserError, match=r"checkpoint .*last.pt needs exec to load.*none of its code ran"):
        read_checkpoint(path)
    assert not target.exists()
    torch.save({"model_config": {"n_cat": 6}, "model": {"w": torch.zeros(2)}, "history": [{"loss": 0.5}],
                "categories": [{"name": "mug", "size": [0.1, 0.2]}], "torch_rng": torch.get_rng_state()}, path)
    assert read_checkpoint(path)["history"] == [{"loss": 0.5}]
