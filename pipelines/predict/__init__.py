"""`pipeline predict`: user_frames.py (poses and sizes in a user's own RGB-D frames)."""
