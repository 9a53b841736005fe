"""From the network's NOCS estimate to a pose.

umeyama_ransac.py (Umeyama's similarity fit and SPD's RANSAC), scale_check.py (the scale checked
against the depth image), size_prior.py (the categories' training sizes), refine.py (a heading search
and ICP against the depth).
"""
