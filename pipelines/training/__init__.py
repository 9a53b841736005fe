"""Training the pose network.

loop.py (the loop: checkpoints, resume, logs, validation, the time budget), schedule.py (the
learning-rate schedule), distributed.py (data-parallel under torchrun).
"""
