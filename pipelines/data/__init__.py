"""NOCS-layout frames -> the pose network's samples.

frames.py (where a split's frames are, one frame decoded, detections files), samples.py (SPD's
sample recipe), datasets.py (the training and evaluation datasets), instance_cache.py (every
training instance decoded once), instance_choice.py (which instance of a frame a sample takes).
"""
