"""Training, detection, pose recovery and evaluation on NOCS-layout frames, one package per stage.

data/ (frames and SPD's samples), training/ (the pose network's loop, torchrun), detection/ (the
detectors), pose/ (Umeyama + RANSAC, the depth scale check and refinement), evaluation/ (predictions,
the NOCS metrics, the report), predict/ (`pipeline predict` on a user's frames); at the top run.py
(`pipeline run train-eval`), config.py (the pipeline config), cli.py (`pipeline`), model_summary.py.
"""
