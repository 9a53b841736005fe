"""Scoring a run.

predictions.py (model + frames -> results in the NOCS layout), results.py (results pickles ->
metrics JSON: `pipeline evaluate-results`), metrics.py (the NOCS protocol), error_split.py (where
poses go wrong), report.py (metrics.json, report.md, plots), drawing.py (3D boxes on images).
"""
