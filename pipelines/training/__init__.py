"""Training the pose network.

loop.py (the loop: resume, validation, the time budget; its checkpoints are pipelines/checkpoints.py's, its
log pipelines/run_log.py's), schedule.py (the learning-rate schedule), distributed.py (data-parallel under
torchrun).
"""
