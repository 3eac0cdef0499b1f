# --- retrieval oracle ---
# Loop-based references for segmentation, matching, merge/intersect and DTW (indexer.segments,
# indexer.query, indexer.combine, indexer.ranking). Obviously correct and slow; compared exactly.


def naive_segment(bits):
    """Maximal runs of equal rows: list of (start, end_exclusive, code), bit i = column i."""
    out = []
    n = len(bits)
    f = 0
    while f < n:
        g = f
        while g + 1 < n and list(bits[g + 1]) == list(bits[f]):
            g += 1
        code = sum(int(bool(v)) << i for i, v in enumerate(bits[f]))
        out.append((f, g + 1, code))
        f = g + 1
    return out


def naive_match(docs, columns):
    """Adaptive fuzzy hits by backtracking over block decompositions.

    docs: iterable of (doc_id, segments, fps) with segments a list of (start, end, code);
    columns: sequence of objects with .fixed, .value, .max_mask_s (fixed 0 = all asterisks),
    the first and last not all-asterisk. Returns the set of (doc_id, start_frame, end_frame).
    """
    hits = set()
    for doc_id, segs, fps in docs:
        hits |= _naive_doc_hits(doc_id, segs, fps, columns)
    return hits


def _naive_doc_hits(doc_id, segs, fps, columns):
    m = len(columns)
    n = len(segs)

    def admits(k, j):
        c = columns[k]
        return (segs[j][2] & c.fixed) == c.value

    def ends_from(k, j):
        # all possible last segments b of block m, given block k starts at segment j
        c = columns[k]
        found = set()
        if c.fixed == 0:
            limit = int((c.max_mask_s * fps + 1e-9) // 1)
            q = j
            while q <= n:
                if q > j and segs[q - 1][1] - segs[j][0] > limit:
                    break
                if k + 1 < m:
                    found |= ends_from(k + 1, q)
                q += 1
            return found
        b = j
        while b < n and admits(k, b):
            if k == m - 1:
                if b + 1 >= n or not admits(k, b + 1):
                    found.add(b)
            else:
                found |= ends_from(k + 1, b + 1)
            b += 1
        return found

    hits = set()
    for a in range(n):
        if not admits(0, a) or (a > 0 and admits(0, a - 1)):
            continue
        ends = ends_from(0, a)
        if ends:
            hits.add((doc_id, segs[a][0], segs[min(ends)][1]))
    return hits


def naive_merge(a, b, theta):
    """Hits (doc, start, end) of a overlapped by some b of its document by > theta*|a|."""
    out = set()
    for d, s, e in a:
        for d2, s2, e2 in b:
            ov = max(0, min(e, e2) - max(s, s2))
            if d == d2 and (ov > theta * (e - s) or ov == e - s):
                out.add((d, s, e))
    return out


def naive_collapse(hits, min_overlap, costs=None):
    """Positions of hits kept by greedy suppression: best first (lowest cost, else shortest,
    ties by position), dropping a hit overlapping a kept hit of its document by at least
    min_overlap of the shorter of the two."""
    prio = costs if costs is not None else [e - s for _, s, e in hits]
    kept = []
    for i in sorted(range(len(hits)), key=lambda i: (prio[i], i)):
        d, s, e = hits[i]
        if all(
            hits[j][0] != d
            or min(e, hits[j][2]) - max(s, hits[j][1]) <= 0
            or min(e, hits[j][2]) - max(s, hits[j][1])
            < min_overlap * min(e - s, hits[j][2] - hits[j][1])
            for j in kept
        ):
            kept.append(i)
    return sorted(kept)


def naive_intersect(a, b):
    """Non-empty pairwise intersections of the hits of a and b within one document."""
    out = set()
    for d, s, e in a:
        for d2, s2, e2 in b:
            if d == d2 and min(e, e2) > max(s, s2):
                out.add((d, max(s, s2), min(e, e2)))
    return out


def naive_dtw(x, y):
    """Cheapest-path cost between two code sequences, cell cost = Hamming distance."""
    inf = float("inf")
    n, m = len(x), len(y)
    acc = [[inf] * (m + 1) for _ in range(n + 1)]
    acc[0][0] = 0.0
    for i in range(1, n + 1):
        for j in range(1, m + 1):
            cost = bin(int(x[i - 1]) ^ int(y[j - 1])).count("1")
            acc[i][j] = cost + min(acc[i - 1][j], acc[i][j - 1], acc[i - 1][j - 1])
    return acc[n][m]


# --- feature kernels ---
# Loop-based references for indexer.features: one frame at a time with plain numpy
# (np.cross, np.linalg.norm, arccos), a different route to the same values than the numba
# kernels. Compared with assert_allclose (quantities) and exactly (bits), NaN joints included.
import re as _re  # noqa: E402  (this section is appended to the file)

import numpy as _np  # noqa: E402


def _p(pos, k, j):
    return _np.asarray(pos[k, j], dtype=_np.float64)


def naive_plane_distance(pos, joints):
    a, b, c, d = joints
    out = _np.full(len(pos), _np.nan)
    for k in range(len(pos)):
        normal = _np.cross(_p(pos, k, b) - _p(pos, k, a), _p(pos, k, c) - _p(pos, k, a))
        norm = _np.linalg.norm(normal)
        if norm > 0:
            out[k] = _np.dot(_p(pos, k, d) - _p(pos, k, a), normal) / norm
    return out


def naive_nplane_distance(pos, joints):
    a, b, c, d = joints
    out = _np.full(len(pos), _np.nan)
    for k in range(len(pos)):
        normal = _p(pos, k, b) - _p(pos, k, a)
        norm = _np.linalg.norm(normal)
        if norm > 0:
            out[k] = _np.dot(_p(pos, k, d) - _p(pos, k, c), normal) / norm
    return out


def naive_joint_angle(pos, joints):
    a, b, c = joints
    out = _np.full(len(pos), _np.nan)
    for k in range(len(pos)):
        u, v = _p(pos, k, a) - _p(pos, k, b), _p(pos, k, c) - _p(pos, k, b)
        nu, nv = _np.linalg.norm(u), _np.linalg.norm(v)
        if nu > 0 and nv > 0:
            out[k] = _np.degrees(_np.arccos(_np.clip(_np.dot(u, v) / (nu * nv), -1, 1)))
    return out


def _point_segment(p, a, b):
    d = b - a
    dd = _np.dot(d, d)
    t = 0.0 if dd == 0 else min(max(_np.dot(p - a, d) / dd, 0.0), 1.0)
    return _np.linalg.norm(p - (a + t * d))


def _segment_segment(p1, q1, p2, q2):
    # the minimum is at an endpoint of one segment, or at an interior critical point
    best = min(_point_segment(p1, p2, q2), _point_segment(q1, p2, q2),
               _point_segment(p2, p1, q1), _point_segment(q2, p1, q1))  # fmt: skip
    d1, d2, r = q1 - p1, q2 - p2, p1 - p2
    m = _np.array([[_np.dot(d1, d1), -_np.dot(d1, d2)], [-_np.dot(d1, d2), _np.dot(d2, d2)]])
    if abs(_np.linalg.det(m)) > 1e-12:
        s, t = _np.linalg.solve(m, [-_np.dot(d1, r), _np.dot(d2, r)])
        if 0 <= s <= 1 and 0 <= t <= 1:
            best = min(best, _np.linalg.norm(p1 + s * d1 - p2 - t * d2))
    return best


def naive_touch_distance(pos, joints):
    out = _np.full(len(pos), _np.nan)
    for k in range(len(pos)):
        pts = [_p(pos, k, j) for j in joints]
        if not all(_np.isfinite(q).all() for q in pts):
            continue
        if len(pts) == 2:
            out[k] = _np.linalg.norm(pts[0] - pts[1])
        elif len(pts) == 3:
            out[k] = _point_segment(*pts)
        else:
            out[k] = _segment_segment(*pts)
    return out


def naive_velocity(pos, fps, j, h=1):
    """Velocity of joint column j at each frame: (p[k+h] - p[k-h]) * fps / span, clamped."""
    n = len(pos)
    out = _np.full((n, 3), _np.nan)
    for k in range(n):
        lo, hi = max(k - h, 0), min(k + h, n - 1)
        if hi > lo:
            out[k] = (_p(pos, hi, j) - _p(pos, lo, j)) * fps / (hi - lo)
    return out


def naive_fast_speed(pos, fps, joints, h=1):
    a, b = joints
    v = naive_velocity(pos, fps, b, h) - naive_velocity(pos, fps, a, h)
    return _np.array([_np.linalg.norm(x) for x in v])


def naive_move_speed(pos, fps, joints, h=1):
    a, b, c = joints
    v = naive_velocity(pos, fps, c, h) - naive_velocity(pos, fps, a, h)
    out = _np.full(len(pos), _np.nan)
    for k in range(len(pos)):
        d = _p(pos, k, b) - _p(pos, k, a)
        if _np.linalg.norm(d) > 0:
            out[k] = _np.dot(v[k], d) / _np.linalg.norm(d)
    return out


def naive_nmove_speed(pos, fps, joints, h=1):
    a, b, c, d = joints
    v = naive_velocity(pos, fps, d, h) - naive_velocity(pos, fps, a, h)
    out = _np.full(len(pos), _np.nan)
    for k in range(len(pos)):
        normal = _np.cross(_p(pos, k, b) - _p(pos, k, a), _p(pos, k, c) - _p(pos, k, a))
        if _np.linalg.norm(normal) > 0:
            out[k] = _np.dot(v[k], normal) / _np.linalg.norm(normal)
    return out


def naive_threshold(q, comparison, on, off=None):
    """Bits of a quantity, switching on at `on` and (with hysteresis) off past `off`."""
    out = _np.zeros(len(q), bool)
    state = False
    for k, x in enumerate(q):
        if _np.isnan(x):
            state = False
        elif off is None:
            state = x > on if comparison == ">" else x < on
        elif comparison == ">":
            state = x > off if state else x > on
        else:
            state = x < off if state else x < on
        out[k] = state
    return out


_NAIVE_QUANTITY = {
    "plane": lambda pos, fps, cols, opts: naive_plane_distance(pos, cols),
    "nplane": lambda pos, fps, cols, opts: naive_nplane_distance(pos, cols),
    "bent": lambda pos, fps, cols, opts: naive_joint_angle(pos, cols),
    "touch": lambda pos, fps, cols, opts: naive_touch_distance(pos, cols),
    "fast": lambda pos, fps, cols, opts: naive_fast_speed(pos, fps, cols, _h(fps, opts)),
    "move": lambda pos, fps, cols, opts: naive_move_speed(pos, fps, cols, _h(fps, opts)),
    "nmove": lambda pos, fps, cols, opts: naive_nmove_speed(pos, fps, cols, _h(fps, opts)),
}
_COMPARISON = {"plane": ">", "nplane": ">", "bent": "<", "touch": "<", "fast": ">",
               "move": ">", "nmove": ">"}  # fmt: skip


def _h(fps, opts):
    s = opts.get("smoothing_s")
    return 1 if not s else max(1, round(s * fps / 2))


def naive_expr(text, values):
    """Evaluate an expression with Python's own parser over numpy bools (tests only)."""
    py = _re.sub(r"\b(and|or|xor|not)\b", lambda m: {"and": "&", "or": "|", "xor": "^",
                                                     "not": "~"}[m.group(1).lower()], text,
                 flags=_re.IGNORECASE)  # fmt: skip
    py = py.replace("!", "~")
    return bool(eval(py, {"__builtins__": {}}, {k: _np.bool_(v) for k, v in values.items()}))


def naive_evaluate_features(motion, features):
    """Feature bits one feature and one frame at a time (built-in feature types only)."""
    pos = motion.positions / _np.float32(motion.hl)
    out = _np.zeros((motion.n_frames, len(features)), bool)

    def bits(f):
        if f.type == "expr":
            cols = {}
            for op in f.operands:
                cols[op.id] = cols[op.name] = bits(op)
            return _np.array(
                [naive_expr(f.expr, {k: v[i] for k, v in cols.items()})
                 for i in range(motion.n_frames)], bool)  # fmt: skip
        cols = [motion.joint_names.index(j) for j in f.joints]
        q = _NAIVE_QUANTITY[f.type](pos, motion.fps, cols, f.options)
        cmp = _COMPARISON[f.type]
        off = f.options.get("threshold_off")
        if off is None and "hysteresis_off" in f.options:
            off = f.options["hysteresis_off"] * f.threshold
        return naive_threshold(q, cmp, f.threshold, off)

    for j, f in enumerate(features):
        out[:, j] = bits(f)
    return out


# --- forward kinematics ---
# A per-frame, per-bone reference for plugins._kinematics.forward_kinematics built from scipy
# Rotations (matrices and its own Euler code), a different route to the same positions.
def naive_forward_kinematics(parents, offsets, values, scale, rot_cols, rot_axes, n_rot,
                             axis_rot, trans_cols, len_cols, length_scale, own):  # fmt: skip
    from scipy.spatial.transform import Rotation

    n_frames, n_bones = values.shape[0], len(parents)
    pos = _np.zeros((n_frames, n_bones, 3))
    for f in range(n_frames):
        glob = [None] * n_bones
        for b in range(n_bones):
            motion = Rotation.identity()
            for k in range(n_rot[b]):  # the first channel applied first
                angle = scale * values[f, rot_cols[b, k]]
                motion = Rotation.from_euler("xyz"[rot_axes[b, k]], angle) * motion
            c = Rotation.from_quat(axis_rot[b])
            local = c * motion * c.inv()
            t = _np.array([values[f, j] * length_scale if j >= 0 else 0.0 for j in trans_cols[b]])
            if parents[b] < 0:
                glob[b] = local
                pos[f, b] = offsets[b] + t
                continue
            p = parents[b]
            glob[b] = glob[p] * local
            v = _np.array(offsets[b], dtype=float)
            if len_cols[b] >= 0 and _np.linalg.norm(v) > 0:
                v = v + values[f, len_cols[b]] * length_scale * v / _np.linalg.norm(v)
            turn = glob[b] if own else glob[p]
            pos[f, b] = pos[f, p] + turn.apply(v) + (glob[p] * c).apply(t)
    return pos
