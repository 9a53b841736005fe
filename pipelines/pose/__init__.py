"""From the network's NOCS estimate to a pose.

frame_poses.py (the per-frame path of evaluation and `pipeline predict`: the network, Umeyama, the depth
stages), umeyama_ransac.py (Umeyama's similarity fit and SPD's RANSAC), scale_check.py (the scale checked
against the depth image), refine.py (a heading search and ICP against the depth), depth_stages.py (those
two, here or in worker processes), geometry.py (posed boxes, rotations about y, pose errors).
"""
