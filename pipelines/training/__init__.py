"""Training the pose network.

loop.py (the loop: schedule, checkpoints, resume, logs, validation), distributed.py (data-parallel
under torchrun).
"""
