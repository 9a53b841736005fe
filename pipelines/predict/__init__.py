"""`pipeline predict`: inputs.py (a user's RGB-D frames and intrinsics), run_folder.py (a run folder's networks,
config and priors), user_frames.py (their poses and sizes, written per frame)."""
