"""Training, detection, pose recovery and evaluation on NOCS-layout frames, one package per stage.

Imports run one way (docs/architecture.md): data/ (frames, SPD's samples, what a run needs first) ->
training/ (the pose network's loop, torchrun) -> detection/ (the detectors) -> pose/ (the per-frame path:
the network, Umeyama + RANSAC, the depth scale check and refinement) -> evaluation/ (predictions, the NOCS
protocol, the report) -> predict/ (`pipeline predict` on a user's frames) -> run.py (`pipeline run
train-eval`) and cli.py (`pipeline`). Below every stage: config.py (the pipeline config), checkpoints.py,
run_log.py, device.py, console.py, model_summary.py.
"""
