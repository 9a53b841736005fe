"""Scoring a run.

predictions.py (a dataset's frames through the per-frame path -> results in the NOCS layout), summary.py
(what a prediction counts), results.py (results dicts: built, checked, written, read), protocol.py (the
NOCS protocol: results -> AP, `pipeline evaluate-results`) with iou.py (3D IoU) and matching.py (matching
and AP), chamfer.py (the reconstruction's Chamfer distance), error_split.py (where poses go wrong),
report.py (metrics.json, report.md, plots), drawing.py (3D boxes on images).
"""
