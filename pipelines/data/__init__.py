"""NOCS-layout frames -> the pose network's samples, and what a run needs before it trains.

frames.py (where a split's frames are, one frame decoded, detections files), samples.py (SPD's
sample recipe), datasets.py (the training and evaluation datasets), instance_cache.py (every
training instance decoded once), instance_choice.py (which instance of a frame a sample takes),
size_prior.py (the training instances' sizes, a model's size), sources.py (the config's frame sources),
prepare.py (the mesh library, the priors and the frames a run needs).
"""
