"""The viewer: Open3D playback, offscreen pictures and the retrieval browser (optional extra).

Names load on first use (``mocap`` commands that draw nothing do not load them), and need
only NumPy; Open3D (``pip install 'mocap-retrieval[viewer]'``, pinned to 0.19.0) is imported
when something is drawn. `render_hits` writes a picture of a
query and its hits (``mocap demo`` uses it); `render_video` a GIF clip; ``mocap view`` is the
command and `viewer._app` the window.
"""

from __future__ import annotations

from mocap_retrieval.plugins._import_name import check_import_name

check_import_name(__name__, "viewer")

from mocap_retrieval.indexer.lazy import LazyExports

_EXPORTS: dict[str, str] = {
    "Figure": "_scene",
    "OpenGLUnavailableError": "_render",
    "Picture": "_render",
    "bone_pairs": "_scene",
    "ensure_headless": "_render",
    "hit_label": "_grid",
    "layout_figures": "_scene",
    "render_hits": "_render",
    "render_video": "_render",
    "segment_colours": "_scene",
}

_LAZY = LazyExports(__name__, _EXPORTS)
__all__ = _LAZY.names

__getattr__ = _LAZY.load  # PEP 562: a name not in globals() loads on first use
__dir__ = _LAZY.dir
