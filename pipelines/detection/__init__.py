"""The detection stage: a detector trained on the rendered frames (``detector.kind``: the depth detector of the
CPU configs, or torchvision's Mask R-CNN), its detections in SPD's layout, and COCO box / mask AP. The paper
scores poses on such detections.

model.py (the network), data.py (frames -> instance targets), train.py (the loop), infer.py
(detections files), coco.py (COCO metrics); depth_detector.py (the depth detector: segments.py's
depth segments classified by classifier.py); checkpoint.py (reading a detector checkpoint),
schedule.py (the learning-rate schedule).
"""
