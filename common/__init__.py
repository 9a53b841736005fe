"""What datagen and pipelines both use: errors.py (``UserError`` and the CLIs' one-line error entry),
configtools.py (frozen-dataclass configs from YAML, overrides, hashes), fileio.py (atomic writes)."""
