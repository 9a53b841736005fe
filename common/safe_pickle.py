"""Pickles from others, opened without running their code.

The NOCS layout's pickles (``_label.pkl``, results and detections pickles, ``obj_models/*.pkl``,
``mug_meta.pkl``) are plain data as NOCS's and SPD's own code writes them (``cPickle.dump`` of dicts):
numpy arrays and numpy scalars, Python numbers, strings, bytes, None, booleans, and lists, tuples,
dicts and sets of those. ``load`` admits exactly that: a pickle naming any other global (a class, a
function: the way a pickle runs code) is refused with one line naming the file and the global, and
nothing of it runs. ``latin1`` (the default) reads NOCS's Python 2 pickles (numpy arrays inside) and
changes nothing for Python 3 ones.
"""

from __future__ import annotations

import io
import pickle
from pathlib import Path

from common.errors import UserError

# The globals numpy arrays, dtypes and scalars pickle through (numpy 1 and numpy 2 module names), and the
# codec that Python 3 pickles of bytes use; nothing here runs code beyond building plain data.
_ALLOWED = {
    ("numpy.core.multiarray", "_reconstruct"), ("numpy._core.multiarray", "_reconstruct"),
    ("numpy.core.multiarray", "scalar"), ("numpy._core.multiarray", "scalar"),
    ("numpy", "ndarray"), ("numpy", "dtype"),
    ("numpy.core.numeric", "_frombuffer"), ("numpy._core.numeric", "_frombuffer"),
    ("_codecs", "encode"),
    ("builtins", "set"), ("builtins", "frozenset"), ("builtins", "bytes"), ("builtins", "bytearray"),
    ("builtins", "complex"), ("__builtin__", "set"), ("__builtin__", "frozenset"), ("__builtin__", "bytes"),
    ("collections", "OrderedDict"),
}


class UnsafePickle(UserError):
    """A pickle that needs a global beyond plain data: refused, never run."""


class _Restricted(pickle.Unpickler):
    def __init__(self, fh, where: str, **kwargs):
        super().__init__(fh, **kwargs)
        self.where = where

    def find_class(self, module: str, name: str):
        if (module, name) in _ALLOWED:
            if module == "__builtin__":
                module = "builtins"
            if module.startswith("numpy._core") or module.startswith("numpy.core"):
                import numpy as np

                sub = module.split(".", 2)[2]  # multiarray / numeric, under whichever name this numpy has
                core = getattr(np, "_core", None) or np.core
                return getattr(getattr(core, sub), name)
            return super().find_class(module, name)
        raise UnsafePickle(f"{self.where}: a pickle that needs {module}.{name}, which NOCS-layout files never hold "
                        f"(plain data and numpy arrays only); it was not loaded and none of its code ran")


def loads(data: bytes, where: str, encoding: str = "latin1"):
    """The plain data a pickle holds (see the module doc); ``where`` names it in the one-line error."""
    try:
        return _Restricted(io.BytesIO(data), where, encoding=encoding).load()
    except UserError:
        raise
    except Exception as e:  # a truncated or corrupt file
        raise UserError(f"{where}: not a readable pickle ({type(e).__name__}: {e})") from None


def load(path: str | Path, encoding: str = "latin1"):
    """``loads`` of a file."""
    path = Path(path)
    try:
        data = path.read_bytes()
    except OSError as e:
        raise UserError(f"{path}: cannot be read ({e.strerror})") from None
    return loads(data, str(path), encoding)
