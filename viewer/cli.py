"""The ``mocap view`` command: play a motion file in a window, or render it without one.

``mocap view FILE [--skeleton ASF] [--range A:B] --render OUT.png`` writes a still picture,
``--video OUT.gif`` or ``OUT.mp4`` a clip; both render offscreen (no display needed). Without
either, the Open3D retrieval browser opens on the file (``--db`` or ``--server`` give it a
database to query). ``--range`` takes 0-based frames, end exclusive (``120:480``), or seconds
with an ``s`` suffix (``1.5s:4s``). ``--hits HITS.json`` (the output of ``mocap query
--json``) shows those hits beside FILE, the query, in a grid time-aligned at their starts;
``--query Q.json`` (a SPEC, or a learned query from ``mocap learn``) runs on ``--db`` or
``--server`` and shows its hits the same way.
Open3D is imported only when the command runs, so ``mocap`` works on hosts without it.
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

__all__ = ["parse_range", "register"]


def register(subparsers: Any) -> None:
    """Add ``mocap view`` to the ``mocap`` parser."""
    from mocap_retrieval.plugins.cli import plain_help

    p = subparsers.add_parser(
        "view",
        help="the Open3D viewer: play back a file or hits, or render them offscreen",
        description=plain_help(__doc__),
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("file", nargs="?", help="a motion file (AMC, BVH, C3D, ...)")
    p.add_argument("--skeleton", metavar="ASF", help="the ASF skeleton of an AMC file")
    p.add_argument("--range", metavar="A:B", help="frames A..B-1, or seconds as 1.5s:4s")
    p.add_argument("--render", metavar="OUT.png", help="write a still picture, no window")
    p.add_argument("--video", metavar="OUT.gif|OUT.mp4",
                   help="write a GIF or MP4 (H.264) clip, no window")  # fmt: skip
    p.add_argument(
        "--frame",
        default="keys",
        help="what each figure of the picture shows: keys (a strip of 5 key poses over its "
        "range), or one pose at middle, start, end or frame N",
    )
    p.add_argument("--size", default="960x720", metavar="WxH", help="image size in pixels")
    p.add_argument("--fps", type=float, default=15.0, help="frames per second of a clip")
    p.add_argument("--speed", type=float, default=1.0, help="playback speed of a clip")
    p.add_argument(
        "--trajectory", metavar="JOINT", action="append", default=[],
        help="draw this joint's path in the clip (repeatable, e.g. --trajectory rwrist)",
    )  # fmt: skip
    p.add_argument(
        "--hits", metavar="HITS.json",
        help="show these hits (the JSON of 'mocap query --json') beside FILE as the query",
    )  # fmt: skip
    p.add_argument(
        "--query", metavar="SPEC.json",
        help="run this SPEC or learned query (mocap learn) on --db or --server and show its "
        "hits, as --hits shows a file's",
    )  # fmt: skip
    p.add_argument("--limit", type=int, default=15, help="at most this many hits (default 15)")
    p.add_argument("--db", metavar="DB", help="database the window queries (embedded)")
    p.add_argument("--server", metavar="HOST:PORT", help="query service the window queries")
    p.add_argument("--token", help="bearer token for --server (default $MOCAP_TOKEN)")
    p.add_argument("--tls-ca", help="PEM CA: reach --server over TLS")
    p.add_argument("--tls-client-cert", help="PEM client certificate, if --server asks for one")
    p.add_argument("--tls-client-key", help="PEM key of --tls-client-cert")
    p.add_argument("--verbose", action="store_true",
                   help="show the renderer's start-up log (Filament, EGL) on stderr")  # fmt: skip
    p.add_argument("--json", action="store_true", help="print what was written as JSON")
    p.set_defaults(func=_run)


def parse_range(text: str | None, n_frames: int, fps: float) -> tuple[int, int]:
    """Frame range ``(start, end)`` from ``A:B`` (frames) or ``As:Bs`` (seconds): the engine's
    one rule (`mocap_retrieval.indexer.engine.parse_range`), clamped past the clip's end with
    a warning; raises `ValueError` with the accepted forms when `text` does not parse or the
    range holds no frame."""
    from mocap_retrieval.indexer.engine import parse_range as engine_parse_range

    return engine_parse_range(text, n_frames, fps)


def _parse_size(text: str) -> tuple[int, int]:
    try:
        w, h = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise ValueError(f"--size {text!r}: give WIDTHxHEIGHT, e.g. 960x720") from None
    if not (16 <= w <= 8192 and 16 <= h <= 8192):
        raise ValueError(f"--size {text!r}: width and height must lie in 16..8192")
    return w, h


def _parse_frame(text: str) -> Any:
    if text == "keys":
        return None  # render_hits' key-pose strips
    if text in ("middle", "start", "end"):
        return text
    try:
        return int(text)
    except ValueError:
        raise ValueError(
            f"--frame {text!r}: give keys, middle, start, end or a frame number"
        ) from None


def _load_hits(path: str, limit: int) -> list[dict[str, Any]]:
    """The hits of a ``mocap query --json`` output file (or a bare list of hits)."""
    import json

    try:
        data = json.loads(Path(path).read_text())
    except (OSError, ValueError) as exc:
        raise ValueError(f"--hits {path}: cannot read the hits JSON: {exc}") from None
    hits = data.get("hits") if isinstance(data, dict) else data
    if not isinstance(hits, list) or not all(isinstance(h, dict) for h in hits):
        raise ValueError(f"--hits {path}: expected {{'hits': [...]}} as 'mocap query --json' "
                         "prints it")  # fmt: skip
    for k, h in enumerate(hits):
        if not ("path" in h or "doc" in h) or not ("start_frame" in h or "start_s" in h):
            raise ValueError(f"--hits {path}: hit {k + 1} lacks path/doc or its start")
    return hits[: max(limit, 0)]


def _query_hits(backend: Any, path: str, limit: int) -> list[dict[str, Any]]:
    """The first `limit` ranked hits of the query file `path` (`_backend.read_query_file`),
    run through `backend`."""
    from ._backend import read_query_file

    return list(backend.run_query(read_query_file(path)).get("hits", []))[: max(limit, 0)]


def _hit_sources(backend: Any, hits: list[dict[str, Any]]) -> tuple[list[Any], list[Any]]:
    """Each hit's motion and frame range, read through `backend`."""
    motions, ranges = [], []
    for h in hits:
        local_docs = h.get("doc") is not None and type(backend).__name__ != "FileBackend"
        source = {"doc": h["doc"], "path": h.get("path")} if local_docs else {"path": h["path"]}
        if local_docs and source["path"] is None:
            source.pop("path")
        m = backend.load_motion(source)
        a = int(h.get("start_frame", round(float(h.get("start_s", 0.0)) * m.fps)))
        b = int(h.get("end_frame", round(float(h.get("end_s", m.duration)) * m.fps)))
        motions.append(m)
        ranges.append((max(a, 0), min(max(b, a + 1), m.n_frames)))
    return motions, ranges


def _connection(args: argparse.Namespace) -> dict[str, Any]:
    """The `query_service.client.Client` options of ``--token`` and the TLS flags."""
    return {"token": args.token, "tls_ca": args.tls_ca, "tls_cert": args.tls_client_cert,
            "tls_key": args.tls_client_key}  # fmt: skip


def _run(args: argparse.Namespace) -> int:
    from mocap_retrieval.plugins.cli import CommandError, emit

    if args.verbose:
        import os

        os.environ["MOCAP_VERBOSE"] = "1"  # read where the renderer starts (viewer._render)
    if args.query is not None:
        if args.hits:
            raise CommandError("give --hits or --query, not both")
        if not (args.db or args.server):
            raise CommandError("--query runs on a database: give --db DB or --server HOST:PORT")
    hits = _load_hits(args.hits, args.limit) if args.hits else []
    if args.render is None and args.video is None:
        from ._driver import run_app

        try:
            return run_app(args.file, skeleton=args.skeleton, db=args.db, server=args.server,
                           hits=hits, connection=_connection(args),
                           query_file=args.query)  # fmt: skip
        except RuntimeError as exc:  # no display, or Open3D's GUI cannot start
            raise CommandError(str(exc)) from None
    if args.file is None and not hits and args.query is None:
        raise CommandError("--render and --video need a FILE (or --hits, --query) to show")
    from . import _render, _scene
    from ._backend import BackendError, make_backend

    try:
        backend = make_backend(db=args.db, server=args.server, skeleton=args.skeleton,
                               connection=_connection(args))  # fmt: skip
        if args.query is not None:
            hits = _query_hits(backend, args.query, args.limit)
            if args.file is None and not hits:
                raise CommandError(f"--query {args.query} found no hits to show")
        query = backend.load_motion(args.file) if args.file else None
        motions, ranges = _hit_sources(backend, hits)
    except BackendError as exc:
        if exc.reason is not None:  # the reason mocap query gives (FEATURE_SET_MISMATCH, ...)
            from mocap_retrieval.indexer import MocapError

            raise MocapError(str(exc), reason=exc.reason) from None
        raise CommandError(str(exc)) from None
    size = _parse_size(args.size)
    out: dict[str, Any] = {"file": args.file, "hits": len(hits)}
    if args.query is not None:
        out["query"] = args.query
    qrange = None
    if query is not None:
        qrange = parse_range(args.range, query.n_frames, query.fps)
        out |= {"start_frame": qrange[0], "end_frame": qrange[1]}
    labels = None
    if hits:
        from ._grid import hit_label

        labels = [hit_label(k, str(h.get("path") or h.get("doc")), a, b, h.get("cost"))
                  for k, (h, (a, b)) in enumerate(zip(hits, ranges, strict=True), 1)]  # fmt: skip
        if query is not None:
            name = Path(str(args.file)).name
            labels.insert(0, f"{name} [{qrange[0]}:{qrange[1]})" if qrange else name)
    if query is not None and not hits:  # the file alone, drawn as the first hit colour
        motions, ranges, query = [query], [qrange], None
    try:
        if args.render:
            pic = _render.render_hits(motions, ranges, args.render, query=query,
                                      query_range=qrange, frame=_parse_frame(args.frame),
                                      labels=labels, size=size)  # fmt: skip
            out["render"] = {"path": str(pic.path), "boxes": pic.boxes, "frames": pic.frames,
                             "labels": pic.labels}  # fmt: skip
        if args.video:
            figures = _scene.layout_figures(motions, ranges, query=query, query_range=qrange,
                                            labels=labels)  # fmt: skip
            first = query if query is not None else motions[0]
            trails = [(0, first.joint_index(j), None) for j in args.trajectory]
            out["video"] = _render.render_video(
                figures, Path(args.video), size=size, fps=args.fps, speed=args.speed,
                trajectories=trails,
            )  # fmt: skip
    except _render.OpenGLUnavailableError as exc:
        raise CommandError(str(exc)) from None
    lines = [f"wrote {out[k]['path']}" for k in ("render", "video") if k in out]
    emit(args, out, "\n".join(lines))
    return 0
