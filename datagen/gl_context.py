"""The GL set-up and the patches of pyrender's behaviour that the renderer (render.py) relies on.

The only module that imports pyrender: render.py (and a script that draws with pyrender) takes ``pyrender``
and PyOpenGL's ``GL`` from here, so that importing them always goes through the set-up below first.

Set-up, at import, in this order:
  1. ``PYOPENGL_PLATFORM``, set here and nowhere else, before PyOpenGL and pyrender are imported (PyOpenGL
     picks its platform when first imported): ``osmesa`` (headless, CPU) unless the user already chose
     another platform, e.g. ``egl`` on a machine with a GPU.
  2. On OSMesa, triton's library loaded before Mesa's (``_load_triton_first``: their two copies of LLVM).
  3. PyOpenGL's per-call error checks off (the renderer checks once a pass).

Patches of pyrender 0.1.45, each installed by the renderer on its own objects (none changes pyrender's
module state but ``_single_sample``, and that one only while it runs):
  - ``_StableProgramCache``: shader programs cached whatever context pointer OSMesa returns;
  - ``_set_uniform_at_known_location``: uniform locations looked up once, repeated values not sent again;
  - ``_Scene``: lights in insertion order, so frames are byte-identical whichever process renders them;
  - ``_single_sample``: multisampling kept off while pyrender renders;
  - ``_read_colour``, ``_read_front_rgba``: pyrender's colour read-backs without the depth buffer's read, and
    with the alpha channel.
"""

from __future__ import annotations

import contextlib
import os
import sys
import types

# PyOpenGL picks its platform when first imported: an import of OpenGL before this module leaves
# it on GLX, which has no display here (the renderer's error then says so).
_OPENGL_FIRST = "OpenGL" in sys.modules and "PYOPENGL_PLATFORM" not in os.environ
os.environ.setdefault("PYOPENGL_PLATFORM", "osmesa")


def _load_triton_first() -> None:
    """PyPI's torch (a CUDA build) brings triton, whose libtriton carries its own copy of LLVM.
    Loaded after OSMesa's llvmpipe (Mesa's libLLVM) in one process, its static initialisers bind to
    Mesa's LLVM and segfault, which happens as soon as torch.optim imports torch._dynamo after a
    render. Loaded first, it keeps its symbols local and each library keeps its own LLVM."""
    import importlib.util

    if "triton" not in sys.modules and importlib.util.find_spec("triton") is not None:
        with contextlib.suppress(ImportError, OSError):
            import triton._C.libtriton  # noqa: F401


if os.environ["PYOPENGL_PLATFORM"] == "osmesa":
    _load_triton_first()

import OpenGL  # noqa: E402

# PyOpenGL calls glGetError after every GL call by default, which doubles the Python cost of a
# pass; the renderer checks once after each pass instead (render.py's ``_pass``).
# DATAGEN_GL_ERROR_CHECKING=1 turns the per-call checks back on for debugging.
OpenGL.ERROR_CHECKING = os.environ.get("DATAGEN_GL_ERROR_CHECKING", "0") == "1"

import numpy as np  # noqa: E402
import pyrender  # noqa: E402
import pyrender.renderer as _pyrender_renderer  # noqa: E402
import pyrender.shader_program  # noqa: E402
from OpenGL import GL  # noqa: E402


class _StableProgramCache(pyrender.shader_program.ShaderProgramCache):
    """pyrender's shader cache, keyed without the GL context object.

    pyrender keys compiled programs by ``OpenGL.contextdata.getContext()``; on OSMesa PyOpenGL
    returns a fresh ctypes pointer on every call, so the cache never hits: every draw call
    compiles (and leaks) its shader program. One renderer owns one context, so the
    shader names and defines are key enough.
    """

    def __init__(self):
        super().__init__()
        self._stable: dict[tuple, object] = {}

    def get_program(self, vertex_shader, fragment_shader, geometry_shader=None, defines=None):
        defines = defines or {}
        names = [os.path.split(fn)[1] for fn in (vertex_shader, fragment_shader, geometry_shader) if fn]
        key = tuple(sorted([(n, 1) for n in names] + list(defines.items())))
        program = self._stable.get(key)
        if program is None:
            program = super().get_program(vertex_shader, fragment_shader, geometry_shader, defines)
            program.set_uniform = types.MethodType(_set_uniform_at_known_location, program)
            self._stable[key] = program
        return program


def _set_uniform_at_known_location(program, name: str, value, unsigned: bool = False) -> None:
    """pyrender's ``ShaderProgram.set_uniform`` with each uniform's location looked up once per program, and a
    value the program already holds not sent again.

    pyrender asks GL for the location at every call, and sets the camera, the lights and the material again for
    every primitive: some 1100 calls a frame, most of them repeats. A linked program's locations do not change,
    and a program keeps its uniforms' values until they are set again, so a call that would send the value the
    program holds changes nothing. The GL calls made are pyrender's own: its table of uniform functions, the
    same conversions, an unknown name or a failing call ignored as pyrender ignores them."""
    state = program.__dict__
    locations = state.setdefault("_known_locations", {})
    loc = locations.get(name)
    if loc is None:
        loc = locations[name] = int(GL.glGetUniformLocation(program._program_id, name))
    if loc == -1:
        return
    if isinstance(value, np.ndarray):
        if value.ndim == 1:
            if np.issubdtype(value.dtype, np.unsignedinteger) or unsigned:
                kind, value = "u", value.astype(np.uint32)
            elif np.issubdtype(value.dtype, np.integer):
                kind, value = "i", value.astype(np.int32)
            else:
                kind, value = "f", value.astype(np.float32)
            key, args = (value.shape[0], kind), (loc, 1, value)
        else:
            key, args = (value.shape[0], value.shape[1]), (loc, 1, GL.GL_TRUE, value)
        sent = (key, value.dtype.str, value.tobytes())
    elif isinstance(value, float):
        key, args = "glUniform1f", (loc, value)
        sent = (key, value)
    elif isinstance(value, int):  # bools too, as in pyrender
        key, args = ("glUniform1ui" if unsigned else "glUniform1i"), (loc, int(value))
        sent = (key, int(value))
    else:
        return
    held = state.setdefault("_held_values", {})
    if held.get(name) == sent:
        return
    try:  # a scalar's GL function by name, a vector's or matrix's from pyrender's table
        (getattr(GL, key) if isinstance(key, str) else program._FUNC_MAP[key])(*args)
    except Exception:  # noqa: BLE001 - pyrender's own contract: a uniform that cannot be set is skipped
        held.pop(name, None)
        return
    held[name] = sent


class _Scene(pyrender.Scene):
    """A pyrender scene whose lights come in insertion order.

    pyrender iterates a set of light nodes (ordered by object ids, so by process) to fill the
    shader's light arrays; the shader's sum over lights then rounds differently between
    processes and a pixel's colour can change by one level. Insertion order keeps frames
    byte-identical whichever process renders them.
    """

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.light_order: dict[pyrender.Node, int] = {}

    @property
    def light_nodes(self):
        return sorted(super().light_nodes, key=lambda n: self.light_order[n])


@contextlib.contextmanager
def _single_sample():
    """Keeps GL_MULTISAMPLE off while pyrender renders (it enables it for non-SEG passes)."""
    original = _pyrender_renderer.glEnable

    def enable(cap):
        if cap == GL.GL_MULTISAMPLE:
            GL.glDisable(cap)
        else:
            original(cap)

    _pyrender_renderer.glEnable = enable
    try:
        yield
    finally:
        _pyrender_renderer.glEnable = original


def _read_colour(renderer, flags) -> np.ndarray:
    """The colour half of pyrender's ``Renderer._read_main_framebuffer`` (0.1.45): the same blit, read and flip,
    so the same bytes, without the depth buffer's read-back and conversion."""
    width, height = renderer._main_fb_dims[0], renderer._main_fb_dims[1]
    GL.glBindFramebuffer(GL.GL_READ_FRAMEBUFFER, renderer._main_fb_ms)
    GL.glBindFramebuffer(GL.GL_DRAW_FRAMEBUFFER, renderer._main_fb)
    GL.glBlitFramebuffer(0, 0, width, height, 0, 0, width, height, GL.GL_COLOR_BUFFER_BIT, GL.GL_LINEAR)
    GL.glBindFramebuffer(GL.GL_READ_FRAMEBUFFER, renderer._main_fb)
    rgba = bool(flags & pyrender.RenderFlags.RGBA)
    buf = GL.glReadPixels(0, 0, width, height, GL.GL_RGBA if rgba else GL.GL_RGB, GL.GL_UNSIGNED_BYTE)
    return np.flip(np.frombuffer(buf, dtype=np.uint8).reshape((height, width, 4 if rgba else 3)), axis=0)


def _read_front_rgba(renderer) -> np.ndarray:
    """pyrender's ``Renderer.read_color_buf`` (0.1.45) with the alpha channel: the same buffer, read and flip."""
    width, height = renderer.viewport_width, renderer.viewport_height
    GL.glBindFramebuffer(GL.GL_READ_FRAMEBUFFER, 0)
    GL.glReadBuffer(GL.GL_FRONT)
    buf = GL.glReadPixels(0, 0, width, height, GL.GL_RGBA, GL.GL_UNSIGNED_BYTE)
    return np.flip(np.frombuffer(buf, dtype=np.uint8).reshape((height, width, 4)), axis=0)
