"""The viewer: Open3D playback, offscreen pictures and the retrieval browser (optional extra).

Importing this package needs only NumPy; Open3D (``pip install 'mocap-retrieval[viewer]'``,
pinned to 0.19.0) is imported when something is drawn. `render_hits` writes a picture of a
query and its hits (``mocap demo`` uses it); `render_video` a GIF clip; ``mocap view`` is the
command and `viewer._app` the window.
"""

from __future__ import annotations

from ._grid import hit_label
from ._render import OpenGLUnavailableError, Picture, ensure_headless, render_hits, render_video
from ._scene import Figure, bone_pairs, layout_figures, segment_colours

__all__ = [
    "Figure",
    "OpenGLUnavailableError",
    "Picture",
    "bone_pairs",
    "ensure_headless",
    "hit_label",
    "layout_figures",
    "render_hits",
    "render_video",
    "segment_colours",
]
