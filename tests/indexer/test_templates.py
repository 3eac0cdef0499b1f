"""Motion templates on real clips: learning from warped copies, masking, the engine's path."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from mocap_retrieval.indexer.database import Database
from mocap_retrieval.indexer.errors import FeatureSetMismatchError, SpecError
from mocap_retrieval.indexer.feature_set import BUILTIN_FEATURE_SET, load_feature_set
from mocap_retrieval.indexer.template_query import TemplateQuery, parse_query
from mocap_retrieval.indexer.templates import Clip, clip_distance, learn_template, match_clip

from .test_identity import build

#: one jumping jack of 13_29, frames (120 Hz): 0.5 s .. 1.6 s
JJ = (60, 192)


@pytest.fixture(scope="module")
def db(tmp_path_factory: pytest.TempPathFactory) -> Database:
    d = build(tmp_path_factory.mktemp("tpl") / "db", 1)
    yield d
    d.close()


def _doc(db: Database, name: str) -> str:
    return next(d.doc for d in db.documents() if Path(d.path).name == name)


def _warp(bits: np.ndarray, factor: float, bend: float = 0.0) -> np.ndarray:
    """`bits` replayed `factor` times as long, with a nonlinear bend of the time axis."""
    n = bits.shape[0]
    t = np.linspace(0.0, 1.0, round(n * factor))
    t = t + bend * np.sin(np.pi * t) / np.pi  # stays in [0, 1] for |bend| < 1
    return bits[np.clip((t * (n - 1)).round().astype(int), 0, n - 1)]


def _jj_template(db: Database) -> tuple[np.ndarray, TemplateQuery]:
    bits = db.bits(_doc(db, "13_29.amc"))[JJ[0] : JJ[1]]
    copies = [_warp(bits, f, b) for f, b in ((0.8, 0.2), (1.0, -0.3), (1.25, 0.1), (1.4, -0.1))]
    negatives = [Clip(db.bits(_doc(db, "16_01.amc")), 120.0, "16_01")]
    clips = [Clip(c, 120.0, f"warp{k}") for k, c in enumerate(copies)]
    return bits, learn_template(clips, db.feature_set, "jumping_jack", negatives=negatives)


def test_template_from_warped_copies_finds_the_original(db: Database) -> None:
    bits, q = _jj_template(db)
    assert q.values.shape[1] == len(db.feature_set.all_ids)
    assert 0 < q.tau <= 1
    # the unwarped original is within the threshold, as a match spanning most of it
    found = match_clip(q, bits, 120.0)
    assert found and min(c for _, _, c in found) <= q.tau
    s, e, _ = min(found, key=lambda m: m[2])
    assert e - s >= 0.5 * (JJ[1] - JJ[0])
    # through the engine: the best hit lies in 13_29's jumping jacks (frames 0..468)
    for pre in (True, False):
        res = db.query({**q.to_json(), "preselect": pre})
        assert res.hits, f"no hit with preselect={pre}"
        top = res.hits[0]
        assert Path(top.path).name == "13_29.amc" and top.end_frame <= 480
        assert top.cost is not None and top.cost <= q.tau
        assert all(h.cost is not None and h.cost <= q.tau for h in res.hits)
        assert [h.cost for h in res.hits] == sorted(h.cost or 0.0 for h in res.hits)


def test_masking_ignores_a_feature_that_varies_between_examples(db: Database) -> None:
    fs = db.feature_set
    bits = db.bits(_doc(db, "13_29.amc"))[JJ[0] : JJ[1]]
    k = 0  # a feature forced on in half the examples and off in the others
    on, off = bits.copy(), bits.copy()
    on[:, k], off[:, k] = True, False
    varied = [Clip(_warp(x, f), 120.0) for x, f in ((on, 0.9), (off, 1.0), (on, 1.1), (off, 1.2))]
    q = learn_template(varied, fs, "varied")
    assert not q.mask[:, k].any()  # feature k is masked throughout
    assert clip_distance(q, on, 120.0) == pytest.approx(clip_distance(q, off, 120.0), abs=1e-12)
    # a template whose examples agree on the feature does care about it
    fixed = learn_template([Clip(_warp(off, f), 120.0) for f in (0.9, 1.0, 1.1, 1.2)], fs, "off")
    assert fixed.mask[:, k].all()
    assert clip_distance(fixed, on, 120.0) > clip_distance(fixed, off, 120.0) + 0.02


def test_learned_query_round_trips_and_refuses_other_feature_sets(db: Database) -> None:
    _, q = _jj_template(db)
    doc = json.loads(json.dumps(q.to_json()))
    back = parse_query(doc, db.feature_set)
    assert isinstance(back, TemplateQuery)
    # the file form is the learned query to the bit: its hits are the ones learning measured
    assert back.weights is not None and q.weights is not None
    np.testing.assert_array_equal(back.values, q.values)
    np.testing.assert_array_equal(back.weights, q.weights)
    assert back.tau == q.tau and back.label == "jumping_jack"
    assert not np.array_equal(q.values, np.round(q.values, 4))  # not only short decimals
    got = [(h.doc, h.start_frame, h.end_frame, h.cost) for h in db.query(doc).hits]
    assert got and got == [(h.doc, h.start_frame, h.end_frame, h.cost) for h in db.query(q).hits]
    other = load_feature_set(BUILTIN_FEATURE_SET.parent / "table1_pose.toml")
    assert other.digest != db.feature_set.digest
    alien = {"template": {**doc["template"], "digest": other.digest}}
    with pytest.raises(FeatureSetMismatchError) as err:
        db.query(alien)
    assert err.value.reason == "FEATURE_SET_MISMATCH" and "--feature-set" in str(err.value)


@pytest.mark.parametrize(
    ("change", "word"),
    [
        ({"values": [[2.0] * 22]}, "template.values"),
        ({"tau": "low"}, "template.tau"),
        ({"colour": 1}, "unknown keys"),
        ({"weights": [[1.0]]}, "template.weights"),
    ],
)
def test_malformed_learned_query_is_refused_naming_the_key(
    db: Database, change: dict, word: str
) -> None:
    _, q = _jj_template(db)
    doc = q.to_json()
    doc["template"] = {**doc["template"], **change}
    with pytest.raises(SpecError, match=word) as err:
        db.query(doc)
    assert err.value.reason == "MALFORMED_REQUEST"


def test_groups_must_name_every_positive(db: Database) -> None:
    bits = db.bits(_doc(db, "13_29.amc"))[JJ[0] : JJ[1]]
    clips = [Clip(_warp(bits, f), 120.0) for f in (0.9, 1.0, 1.1)]
    with pytest.raises(ValueError, match="one group per positive"):
        learn_template(clips, db.feature_set, "jj", groups=["a", "b"])
    by_group = learn_template(clips, db.feature_set, "jj", groups=["a", "a", "b"])
    assert 0 < by_group.tau <= 1


def test_chunked_distance_curve_equals_one_chunk(db: Database, monkeypatch) -> None:
    from mocap_retrieval.indexer import templates

    _, q = _jj_template(db)
    x, _ = templates.feature_columns(db.bits(_doc(db, "13_29.amc")), 120.0, q.rate_hz)
    whole = templates.distance_curve(q, x)
    monkeypatch.setattr(templates, "CHUNK_COLUMNS", 7)  # chunk edges inside every match
    parts = templates.distance_curve(q, x)
    np.testing.assert_array_equal(whole[0], parts[0])
    np.testing.assert_array_equal(whole[1], parts[1])
    assert np.isfinite(whole[0]).sum() > 0.9 * x.shape[0]


def test_parse_spec_names_a_learned_query_where_only_specs_go(db: Database) -> None:
    from mocap_retrieval.indexer.spec import parse_spec

    _, q = _jj_template(db)
    with pytest.raises(SpecError, match="learned query") as err:
        parse_spec(q.to_json())
    assert err.value.reason == "MALFORMED_REQUEST"


def _jack_with_walking(db: Database, index: str) -> np.ndarray:
    """13_29's jumping jack (`JJ`) with the features of `index` (``"lower"`` or
    ``"upper"``) taken from 16_01's walk, resampled to the jack's length."""
    bits = db.bits(_doc(db, "13_29.amc"))[JJ[0] : JJ[1]]
    other = db.bits(_doc(db, "16_01.amc"))
    walk = other[np.linspace(0, len(other) - 1, len(bits)).round().astype(int)]
    cols = [db.feature_set.all_ids.index(f) for f in db.feature_set.indexes[index]]
    out = bits.copy()
    out[:, cols] = walk[:, cols]
    return out


def test_feature_subset_is_one_that_tells_the_negatives_apart(db: Database) -> None:
    fs = db.feature_set
    bits = db.bits(_doc(db, "13_29.amc"))[JJ[0] : JJ[1]]
    pos = [Clip(_warp(bits, f, b), 120.0) for f, b in ((0.8, 0.2), (1.0, -0.3), (1.25, 0.1))]
    # negatives whose legs do the jumping jack: the lower-body features cannot tell them
    # apart, so the template never counts only those
    arms = [Clip(_warp(_jack_with_walking(db, "upper"), f), 120.0) for f in (0.9, 1.1)]
    q = learn_template(pos, fs, "jj", negatives=arms)
    assert set(q.learned["features"]) >= set(fs.indexes["upper"])
    assert len(q.learned["subset_scores"]) == 3
    off = [fs.all_ids.index(f) for f in fs.all_ids if f not in q.learned["features"]]
    assert not q.cell_weights[:, off].any()
    # with negatives differing in either half, only all features separate them all
    both = [*arms, *(Clip(_warp(_jack_with_walking(db, "lower"), f), 120.0) for f in (0.9, 1.1))]
    q = learn_template(pos, fs, "jj", negatives=both)
    assert q.learned["features"] == list(fs.all_ids)
    assert max(q.learned["positive_distances"]) < q.tau < min(q.learned["negative_distances"])
    # subsets=() keeps every feature whatever the negatives
    q = learn_template(pos, fs, "jj", negatives=arms, subsets=())
    assert q.learned["features"] == list(fs.all_ids)


def test_a_rejector_that_would_drop_the_positives_is_pruned(db: Database) -> None:

    from mocap_retrieval.indexer.templates import choose_rejectors, prune_rejectors

    bits = db.bits(_doc(db, "13_29.amc"))[JJ[0] : JJ[1]]
    pos = [Clip(_warp(bits, f, b), 120.0) for f, b in ((0.8, 0.2), (1.0, -0.3), (1.25, 0.1))]
    other = db.bits(_doc(db, "16_01.amc"))
    neg = [Clip(other[a : a + 150], 120.0) for a in range(0, len(other) - 150, 60)]
    q = learn_template(pos, db.feature_set, "jj", negatives=neg)
    walk = learn_template(neg, db.feature_set, "walk", negatives=pos)
    # the same template under another name and a looser τ: its Δ / τ is lower on every
    # positive, so as a rejector it would silence the class
    twin = replace(q, label="twin", tau=min(1.0, 2 * q.tau), learned={})
    kept = prune_rejectors(replace(q, rejectors=(walk, twin)), pos, neg)
    assert [r.label for r in kept.rejectors] == ["walk"]
    chosen = choose_rejectors([q, walk], {"jj": pos, "walk": neg})
    assert [r.label for r in chosen["jj"]] == ["walk"]
    assert [r.label for r in chosen["walk"]] == ["jj"]


def test_rival_taus_count_only_the_negatives_no_rejector_drops(db: Database) -> None:
    from mocap_retrieval.indexer.templates import rival_taus

    fs = db.feature_set
    bits = db.bits(_doc(db, "13_29.amc"))[JJ[0] : JJ[1]]
    near = _jack_with_walking(db, "upper")  # the jack's legs under walking arms: close
    clips = {
        "jj": [Clip(_warp(bits, f, b), 120.0) for f, b in ((0.8, 0.2), (1.0, -0.3), (1.25, 0.1))],
        "near": [Clip(_warp(near, f, b), 120.0) for f, b in ((0.9, 0.1), (1.1, -0.2), (1.2, 0.0))],
    }
    jj = learn_template(clips["jj"], fs, "jj", negatives=clips["near"])
    nr = learn_template(clips["near"], fs, "near", negatives=clips["jj"])
    # without rejectors nothing is dropped: the τ learned alone
    alone = rival_taus([jj, nr], clips, {"jj": (), "near": ()})
    # (the learned distances are stored to 4 decimals)
    assert [q.tau for q in alone] == pytest.approx([jj.tau, nr.tau], rel=1e-3)
    # with each other as rejectors, a negative the rival claims at a lower Δ / τ no longer
    # holds the threshold down
    both = rival_taus([jj, nr], clips, {"jj": (nr,), "near": (jj,)})
    assert all(b.tau >= a.tau - 1e-12 for a, b in zip(alone, both, strict=True))
    assert all(b.learned["tau_alone"] == a.tau for a, b in zip((jj, nr), both, strict=True))
    assert not any(q.rejectors for q in both)


def test_a_rivals_distance_on_its_own_clips_is_leave_one_out_however_they_are_labelled(
    db: Database,
) -> None:
    """`mocap learn --reject` sees the rival's training clips among its negatives, unlabelled:
    the rival's Δ on them must be the leave-one-out one it learned with, found by the clip's
    content (`Clip.key`), as when the clips come labelled by class (`mocap bench learn`)."""
    from mocap_retrieval.indexer._template_rivals import _distances
    from mocap_retrieval.indexer.templates import rival_taus

    fs = db.feature_set
    jacks, walk = db.bits(_doc(db, "13_29.amc")), db.bits(_doc(db, "13_30.amc"))
    # three performances a class (distinct jumping jacks; stretches of 13_30), not copies
    jj_clips = [Clip(jacks[a : a + 132], 120.0) for a in (60, 192, 324)]
    near_clips = [Clip(walk[a : a + 240], 120.0) for a in (0, 800, 1600)]
    jj = learn_template(jj_clips, fs, "jj", negatives=near_clips)
    nr = learn_template(near_clips, fs, "near", negatives=jj_clips)
    assert nr.learned["positive_keys"] == [c.key for c in near_clips]
    assert len(set(nr.learned["positive_keys"])) == 3  # content, not the (empty) names
    assert Clip(near_clips[0].bits.copy(), 120.0, "renamed").key == near_clips[0].key
    assert Clip(near_clips[0].bits, 100.0).key != near_clips[0].key
    # the rival's leave-one-out Δ on its own clips is above its Δ computed afresh
    fresh = [clip_distance(nr, c.bits, c.fps) for c in near_clips]
    assert sum(nr.learned["positive_distances"]) > sum(fresh) + 0.1
    lumped = [("", k, c) for k, c in enumerate(near_clips)]
    np.testing.assert_array_equal(_distances(nr, lumped, {"jj": jj_clips, "": near_clips}),
                                  nr.learned["positive_distances"])  # fmt: skip
    labelled = rival_taus([jj], {"jj": jj_clips, "near": near_clips}, {"jj": (nr,)})[0]
    assert rival_taus([jj], {"jj": jj_clips, "": near_clips}, {"jj": (nr,)})[0].tau == labelled.tau
    # a file written before the keys: Δ on the unlabelled clips is computed afresh
    old = replace(nr, learned={k: v for k, v in nr.learned.items() if k != "positive_keys"})
    np.testing.assert_allclose(_distances(old, lumped, {"": near_clips}), fresh)


def test_a_rival_files_hand_edited_statistics_do_not_stop_learning(db: Database) -> None:
    """The ``learned`` statistics learning reads from a ``--reject`` file (positive keys and
    distances, ``tau_alone``) are not checked by the grammar: malformed ones count as
    absent, and ``tau_alone`` is what τ answers."""
    from mocap_retrieval.indexer.templates import learn_query

    fs = db.feature_set
    jacks, walk = db.bits(_doc(db, "13_29.amc")), db.bits(_doc(db, "13_30.amc"))
    pos = [Clip(jacks[a : a + 132], 120.0) for a in (60, 192, 324)]
    neg = [Clip(walk[a : a + 240], 120.0) for a in (0, 800, 1600)]
    rival = learn_template(neg, fs, "walk", negatives=pos)
    bare = replace(rival, learned={})
    want, _ = learn_query(pos, fs, "jj", negatives=neg, rejectors=[bare], kind="template")
    junks = [{"positive_keys": [1, 2, 3], "positive_distances": ["a", None, 0.1]},
             {"positive_keys": "abc", "positive_distances": [0.1]},
             {"tau_alone": "low"}, {"tau_alone": 7.0}, {"tau_alone": float("nan")}]  # fmt: skip
    for junk in junks:
        got, _ = learn_query(pos, fs, "jj", negatives=neg,
                             rejectors=[replace(rival, learned=junk)], kind="template")  # fmt: skip
        assert (got.tau, len(got.rejectors)) == (want.tau, len(want.rejectors)), junk
    # τ answers the rival as learned alone: a rival whose τ rose keeps the first one there
    lax = replace(bare, tau=min(1.0, 3 * rival.tau), learned={"tau_alone": rival.tau})
    got, _ = learn_query(pos, fs, "jj", negatives=neg, rejectors=[lax], kind="template")
    assert got.tau == want.tau
    assert all(r.tau == lax.tau for r in got.rejectors)  # and acts with its own


def test_the_estimate_folds_by_performer_and_counts_the_negatives_once(db: Database) -> None:
    from mocap_retrieval.indexer.templates import estimate_query

    fs = db.feature_set
    jacks = db.bits(_doc(db, "13_29.amc"))
    pos = [Clip(jacks[a : a + 132], 120.0) for a in (60, 192, 324, 456, 588, 720, 852)]
    neg = [Clip(db.bits(_doc(db, n)), 120.0) for n in ("16_01.amc", "16_02.amc")]
    by_clip = estimate_query(pos, fs, "jj", negatives=neg)
    assert (by_clip["folds"], by_clip["by"]) == (6, "clip")  # 7 clips dealt into 6 folds
    groups = ["a", "a", "b", "b", "c", "c", "c"]
    est = estimate_query(pos, fs, "jj", negatives=neg, groups=groups)
    assert (est["folds"], est["by"]) == (3, "group")
    for e in (by_clip, est):
        assert 0 < e["recall"] <= 1 and 0 <= e["negatives_hit"] <= 1
        # the negatives count once (their mean over the folds), not once a fold
        tp, fp = e["recall"] * len(pos), e["negatives_hit"] * len(neg)
        assert e["precision"] == pytest.approx(tp / (tp + fp))
    assert estimate_query(pos[:1], fs, "jj", negatives=neg)["recall"] is None
    assert estimate_query(pos, fs, "jj", groups=["a"] * 7)["by"] == "clip"


def _two_styles(db: Database) -> tuple[list[Clip], list[Clip], np.ndarray, np.ndarray]:
    """One class performed in two styles (13_29's jumping jack, 16_01's walk: three warped
    copies each, grouped by style and warp), and negatives (16_02, 13_30 in pieces, and the
    jack's legs under walking arms, which one average of both styles cannot tell apart);
    and the two unwarped originals."""
    jack = db.bits(_doc(db, "13_29.amc"))[JJ[0] : JJ[1]]
    walk = db.bits(_doc(db, "16_01.amc"))[120:270]
    warps = ((0.8, 0.2), (1.0, -0.3), (1.25, 0.1))
    pos = [Clip(_warp(x, f, b), 120.0, f"{n}{k}") for n, x in (("jack", jack), ("walk", walk))
           for k, (f, b) in enumerate(warps)]  # fmt: skip
    neg = []
    for name in ("16_02.amc", "13_30.amc"):
        other = db.bits(_doc(db, name))
        neg += [Clip(other[a : a + 150], 120.0, name) for a in range(0, len(other) - 150, 90)]
    neg += [Clip(_warp(_jack_with_walking(db, "upper"), f), 120.0, "near") for f in (0.9, 1.1)]
    return pos, neg, jack, walk


def test_kmedoids_splits_two_groups_deterministically() -> None:
    from mocap_retrieval.indexer._template_learn import _kmedoids

    pts = np.array([0.0, 0.1, 0.2, 5.0, 5.1, 0.15, 9.0])
    dist = np.abs(pts[:, None] - pts[None, :])
    assert _kmedoids(dist, 1).tolist() == [0] * 7
    assert _kmedoids(dist, 2).tolist() == [0, 0, 0, 1, 1, 0, 1]  # largest cluster first
    assert _kmedoids(dist, 3).tolist() == [0, 0, 0, 1, 1, 0, 2]
    assert _kmedoids(dist, 2).tolist() == _kmedoids(dist.copy(), 2).tolist()


def test_kmedoids_beyond_the_exhaustive_bound_finds_the_same_groups(monkeypatch) -> None:
    from mocap_retrieval.indexer import _template_learn as learn

    rng = np.random.default_rng(7)
    pts = np.concatenate([rng.normal(c, 0.3, size=n) for c, n in ((0.0, 9), (4.0, 6), (9.0, 4))])
    dist = np.abs(pts[:, None] - pts[None, :])
    exact = learn._kmedoids(dist, 3)
    monkeypatch.setattr(learn, "KMEDOIDS_EXHAUSTIVE", 0)  # PAM: build and swaps
    assert learn._kmedoids(dist, 3).tolist() == exact.tolist() == [0] * 9 + [1] * 6 + [2] * 4


def test_several_templates_serve_a_class_of_two_styles(db: Database) -> None:
    fs = db.feature_set
    pos, neg, _, walk = _two_styles(db)
    groups = [c.name[-1] for c in pos]  # leave one warp out: both styles stay in training
    one = learn_template(pos, fs, "mixed", negatives=neg, groups=groups)
    two = learn_template(pos, fs, "mixed", negatives=neg, groups=groups, clusters=2)
    assert one.alternatives == () and "clusters" not in one.learned
    # the two styles are the two clusters, each its own template at the class's one τ
    assert two.learned["clusters"] == [3, 3] and len(two.alternatives) == 1
    assert len(two.learned["cluster_scores"]) == 2
    # kept for a higher leave-one-out F1 (`separation`'s first figure)
    assert two.learned["cluster_scores"][1][0] > two.learned["cluster_scores"][0][0]
    assert all(m.tau == two.tau for m in two.members)
    # the one average of both styles masks what they disagree on (its Δ is low on anything);
    # each style's own template keeps more cells
    assert all(m.mask.mean() > one.mask.mean() for m in two.members)
    assert clip_distance(two, walk, 120.0) <= two.tau
    assert min(clip_distance(m, walk, 120.0) for m in two.members) == clip_distance(
        two, walk, 120.0
    )
    # through the engine: the walk's document hit, every hit within τ, and the hits are the
    # union of the members' (each member's own hits fall in the same documents)
    res = db.query(replace(two, limit=1000))
    names = {Path(h.path).name for h in res.hits}
    assert "16_01.amc" in names
    assert all(h.cost is not None and h.cost <= two.tau + 1e-9 for h in res.hits)
    alone = set()
    for m in two.members:
        alone |= {Path(h.path).name for h in db.query(replace(m, limit=1000, alternatives=())).hits}
    assert names == alone
    # the alternative's best match is in the class's hits, at its cost or lower
    (best, *_) = db.query(replace(two.alternatives[0], limit=1000)).hits
    assert any(h.doc == best.doc and h.start_frame < best.end_frame
               and best.start_frame < h.end_frame and (h.cost or 0.0) <= (best.cost or 0.0) + 1e-9
               for h in res.hits)  # fmt: skip
    # the file round-trips with its alternative; a file without the key reads as one template
    doc = json.loads(json.dumps(two.to_json()))
    assert len(doc["template"]["alternatives"]) == 1
    back = parse_query(doc, fs)
    assert isinstance(back, TemplateQuery) and len(back.members) == 2
    assert [(h.doc, h.start_frame) for h in db.query(doc).hits][:50] == [
        (h.doc, h.start_frame) for h in db.query(two.to_json()).hits
    ][:50]
    # a rival class with two templates rejects with both of them, in the file too
    host = replace(one, label="host", rejectors=(two,))
    again = parse_query(json.loads(json.dumps(host.to_json())), fs)
    assert isinstance(again, TemplateQuery)
    assert [len(r.members) for r in again.rejectors] == [2]
    np.testing.assert_allclose(again.rejectors[0].alternatives[0].values,
                               two.alternatives[0].values, atol=1e-4)  # fmt: skip
    old = {**doc, "template": {k: v for k, v in doc["template"].items() if k != "alternatives"}}
    assert parse_query(old, fs).alternatives == ()  # type: ignore[union-attr]
    # an alternative carries neither rejectors nor alternatives, and shares the label
    for change in ({"rejectors": []}, {"label": "other"}):
        bad = {**doc, "template": {**doc["template"], "alternatives": [
            {**doc["template"]["alternatives"][0], **change}]}}  # fmt: skip
        with pytest.raises(SpecError, match="alternatives"):
            parse_query(bad, fs)


def test_annotation_resolves_overlaps_by_each_class_typical_distance(db: Database) -> None:
    from mocap_retrieval.indexer.annotate import annotate, clip_label, resolve_scale

    _, q = _jj_template(db)
    doc = _doc(db, "13_29.amc")
    # two classes matching the same stretches at the same Δ and τ (Δ / τ ties, which the label
    # order breaks: "alpha"); "beta"'s unseen performances are typically farther (median
    # leave-one-out Δ 0.2 against 0.05), so a match at this Δ is more typical of it
    alpha = replace(
        q,
        label="alpha",
        limit=1000,
        learned={**q.learned, "positive_distances": [0.04, 0.05, 0.06]},
    )
    beta = replace(q, label="beta", limit=1000, learned={
        **q.learned, "positive_distances": [0.1, 0.2, 0.3, float("inf")]})  # fmt: skip
    assert resolve_scale(beta) == pytest.approx(0.2)  # the infinite one left out
    assert resolve_scale(alpha) == pytest.approx(0.05)
    assert resolve_scale(alpha, "tau") == alpha.tau
    assert resolve_scale(replace(q, learned={})) == q.tau  # an old file without them: τ
    assert resolve_scale(replace(q, learned={"positive_distances": [0.0, 0.0]})) == q.tau
    with pytest.raises(ValueError, match="resolve"):
        resolve_scale(q, "cost")
    by_typ = annotate(db, [alpha, beta])
    by_tau = annotate(db, [alpha, beta], resolve="tau")
    assert clip_label(by_typ, doc) == "beta"
    assert clip_label(by_tau, doc) == "alpha"
    # the same stretches, relabelled: every stretch of the document goes to the one label
    assert {r["label"] for r in by_typ if r["doc"] == doc} == {"beta"}
    assert [(r["doc"], r["start_s"], r["end_s"], r["cost"]) for r in by_typ] == [
        (r["doc"], r["start_s"], r["end_s"], r["cost"]) for r in by_tau
    ]
    # the rows' cost stays Δ / τ of the label's query (1.0: just accepted)
    alone = annotate(db, [beta])
    assert [r["cost"] for r in by_typ] == [r["cost"] for r in alone]
    assert by_typ and all(0.0 <= r["cost"] <= 1.0 + 1e-9 for r in by_typ)


def _beaten(k, s, e, norm, rk, rs, re, rnorm) -> np.ndarray:
    """`template_scan.rejected` by the cost rule alone (no containment)."""
    from mocap_retrieval.indexer.template_scan import rejected

    return np.asarray(rejected(k, s, e, norm, rk, rs, re, rnorm, 0.0))


def _contained(k, s, e, rk, rs, re, ratio: float) -> np.ndarray:
    """`template_scan.rejected` by the containment rule alone: every cost equal, so neither
    the cost rule nor the hit's beating of its container decides."""
    from mocap_retrieval.indexer.template_scan import rejected

    same = np.zeros(len(k))
    return np.asarray(rejected(k, s, e, same, rk, rs, re, np.zeros(len(rk)), float(ratio)))


def test_contained_kernel_needs_the_whole_match_and_the_length_ratio() -> None:
    k = np.array([0, 0, 1, 1], dtype=np.int64)
    s = np.array([100, 100, 10, 50], dtype=np.int64)
    e = np.array([200, 200, 60, 70], dtype=np.int64)
    # rejector matches sorted by document, then start: doc 0 [50, 210) (1.6x, contains hit 0
    # and 1), doc 1 [0, 60) (contains [10, 60) but only 1.2x) and [40, 75) (1.75x of [50, 70))
    rk = np.array([0, 1, 1], dtype=np.int64)
    rs = np.array([50, 0, 40], dtype=np.int64)
    re = np.array([210, 60, 75], dtype=np.int64)
    assert _contained(k, s, e, rk, rs, re, 1.5).tolist() == [True, True, False, True]
    assert _contained(k, s, e, rk, rs, re, 1.7).tolist() == [False, False, False, True]
    assert _contained(k, s, e, rk, rs, re, 1.0).tolist() == [True, True, True, True]
    # a match sticking out by one frame does not contain
    assert _contained(k[:1], s[:1], np.array([211]), rk, rs, re, 1.0).tolist() == [False]
    assert _contained(k, s, e, rk[:0], rs[:0], re[:0], 1.5).tolist() == [False] * 4


def test_a_container_the_hit_beats_does_not_drop_it() -> None:
    from mocap_retrieval.indexer.template_scan import rejected

    # one hit [100, 200) at Δ/τ 0.3; containers [60, 220) (1.6x: the hit covers 0.62 of it)
    # and [0, 300) (3x: it covers a third)
    k, s, e = (np.array([v], dtype=np.int64) for v in (0, 100, 200))
    hit = np.array([0.3])

    def dropped(start: int, end: int, cost: float) -> bool:
        rk, rs, re = (np.array([v], dtype=np.int64) for v in (0, start, end))
        return bool(rejected(k, s, e, hit, rk, rs, re, np.array([cost]), 1.5)[0])

    # the container costs more and the hit covers over half of it: the cost rule would drop
    # the container for the hit, so the container cannot drop the hit
    assert not dropped(60, 220, 0.8)
    # a container twice as long or more drops it whatever the costs (the squat in a lie-down)
    assert dropped(0, 300, 0.8)
    # a container that costs no more than the hit drops it
    assert dropped(60, 220, 0.3)
    assert dropped(60, 220, 0.2)


def test_contain_drops_hits_inside_a_longer_rejector_match(db: Database) -> None:
    from mocap_retrieval.indexer.templates import DEFAULT_CONTAIN

    _, q = _jj_template(db)
    assert q.contain == DEFAULT_CONTAIN == 1.5
    doc = _doc(db, "13_29.amc")
    whole = db.bits(doc)
    # a rival learned from a warped copy of a long stretch around the jacks, its τ just above
    # its best Δ on the original: its matches there are long, and cost more than the jacks'
    long = Clip(_warp(whole[0:500], 1.15, 0.1), 120.0, "long")
    r = learn_template([long], db.feature_set, "rival")
    best = min(c for _, _, c in match_clip(r, whole, 120.0, tau=np.inf))
    r = replace(r, tau=min(1.0, best * 1.05 + 1e-4))
    host = replace(q, limit=1000, rejectors=(r,))
    by_cost = db.query(replace(host, contain=0.0)).hits
    both = db.query(host).hits
    spans = {
        d.doc: [(s, e) for s, e, _ in match_clip(r, db.bits(d.doc), d.fps)] for d in db.documents()
    }

    def inside(h) -> bool:  # type: ignore[no-untyped-def]
        n = h.end_frame - h.start_frame
        return any(s <= h.start_frame and e >= h.end_frame and e - s >= 1.5 * n
                   for s, e in spans[h.doc])  # fmt: skip

    dropped = [h for h in by_cost if inside(h)]
    assert dropped, "the test needs a hit inside the rival's longer match"
    assert [(h.doc, h.start_frame, h.end_frame) for h in both] == [
        (h.doc, h.start_frame, h.end_frame) for h in by_cost if not inside(h)
    ]
    # the file keeps the key; a file without it (before) reads as 0: the cost rule alone
    doc_json = json.loads(json.dumps(host.to_json()))
    assert doc_json["contain"] == 1.5
    back = parse_query(doc_json, db.feature_set)
    assert isinstance(back, TemplateQuery) and back.contain == 1.5
    old = {k: v for k, v in doc_json.items() if k != "contain"}
    again = parse_query(old, db.feature_set)
    assert isinstance(again, TemplateQuery) and again.contain == 0.0
    assert "contain" not in replace(host, contain=0.0).to_json()
    for bad in (-1, "x", 101):
        with pytest.raises(SpecError, match="contain"):
            parse_query({**doc_json, "contain": bad}, db.feature_set)


def test_search_template_is_the_plain_pipeline(db: Database) -> None:
    # `search_template` collapses per document in one sort and tests the rejectors before
    # it ranks: the same hits, costs and order as ranking every match, collapsing the ranked
    # list (naive greedy) and then dropping what a rejector beats or contains
    from mocap_retrieval.indexer import template_scan as ts
    from mocap_retrieval.indexer.templates import search_template

    from tests.naive import naive_collapse

    _, q = _jj_template(db)
    doc = _doc(db, "13_29.amc")
    r = learn_template([Clip(_warp(db.bits(doc)[0:300], 1.0, 0.1), 120.0, "long")],
                       db.feature_set, "rival")  # fmt: skip
    # two templates of the class (their matches interleave) and a rival that drops some
    q2 = replace(q, values=np.clip(q.values[::-1], 0, 1), tau=q.tau * 1.5)
    r = replace(r, tau=min(1.0, 1.2 * min(c for _, _, c in match_clip(r, db.bits(doc), 120.0,
                                                                        tau=np.inf))))  # fmt: skip
    host = replace(q, limit=1000, rejectors=(r,), alternatives=(q2,), tau=q.tau * 1.5)
    (shard,) = db.shards
    cols = ts.shard_columns(shard, host.rate_hz)
    k, s, e, c = (np.concatenate(p) for p in zip(*[ts.scan(t, cols) for t in host.members],
                                                 strict=True))  # fmt: skip
    order = shard.row_order()[cols.rows]
    rank = np.lexsort((e, s, order[k], c))
    k, s, e, c = k[rank], s[rank], e[rank], c[rank]
    rk, rs, re_, rn = ts.rejectors_matches(r.members, shard, cols)

    def collapsed(at: np.ndarray) -> np.ndarray:
        rows = list(zip(k[at].tolist(), s[at].tolist(), e[at].tolist(), strict=True))
        return at[np.array(naive_collapse(rows, host.collapse, c[at].tolist()), dtype=int)]

    def beaten(at: np.ndarray) -> np.ndarray:
        return ts.rejected(k[at], s[at], e[at], c[at] / host.tau, rk, rs, re_, rn, host.contain)

    keep = collapsed(np.arange(len(k)))
    keep = keep[~beaten(keep)]
    want = list(zip(cols.rows[k[keep]].tolist(), s[keep].tolist(), e[keep].tolist(),
                    c[keep].tolist(), strict=True))  # fmt: skip
    rejected_first = np.arange(len(k))[~beaten(np.arange(len(k)))]
    assert set(collapsed(rejected_first).tolist()) != set(keep.tolist())  # the order shows
    hits, costs, _ = search_template(host, shard)
    got = list(zip(hits.doc.tolist(), hits.start.tolist(), hits.end.tolist(), costs.tolist(),
                   strict=True))  # fmt: skip
    assert got == want
    assert len(got) > 3


def test_a_learned_querys_text_is_parsed_once(db: Database) -> None:
    # a service gets the same learned query file again and again: one parse, one object
    from mocap_retrieval.indexer.errors import TooManyHitsError
    from mocap_retrieval.indexer.spec import Limits
    from mocap_retrieval.indexer.template_query import parse_learned

    _, q = _jj_template(db)
    text = json.dumps({**q.to_json(), "limit": 500})
    first = parse_learned(text, db.feature_set)
    assert parse_learned(text, db.feature_set) is first
    assert parse_learned(text[:1] + text[1:], db.feature_set) is first  # equal, not the same
    other = json.dumps({**q.to_json(), "limit": 501})
    assert parse_learned(other, db.feature_set) is not first
    # what else decides the parse is part of the key: lower limits refuse the same text
    with pytest.raises(TooManyHitsError):
        parse_learned(text, db.feature_set, limits=Limits(max_hits=100))
    assert parse_learned(text, db.feature_set).limit == 500


def test_negatives_too_short_to_match_bound_no_threshold() -> None:
    from mocap_retrieval.indexer.templates import choose_tau

    pos = np.array([0.02, 0.05, 0.08])
    # negatives shorter than half the template score inf: they never match, so τ is what it
    # is without negatives, not infinite (a query that would accept everything)
    assert choose_tau(pos, np.array([np.inf, np.inf]), 0.5) == choose_tau(pos, np.zeros(0), 0.5)
    assert choose_tau(pos, np.array([np.inf, np.inf]), 0.5) <= 1.0
    # a finite one above the positives still bounds it, halfway at margin 0.5
    assert choose_tau(pos, np.array([0.3, np.inf]), 0.5) == pytest.approx(0.08 + 0.5 * 0.22)


def test_learn_classes_rounds_until_no_tau_moves(db: Database) -> None:
    from mocap_retrieval.indexer.templates import learn_classes, learn_query

    fs = db.feature_set
    jacks = db.bits(_doc(db, "13_29.amc"))
    walk = db.bits(_doc(db, "16_01.amc"))
    classes = {
        "jack": [Clip(jacks[a : a + 132], 120.0, f"j{a}") for a in (60, 192, 324, 456)],
        "walk": [Clip(walk[a : a + 100], 120.0, f"w{a}") for a in (0, 100, 200)],
    }
    calls: list[tuple[int, str]] = []
    got = learn_classes(classes, fs, kind="template", on_learned=lambda n, c: calls.append((n, c)))
    assert got.converged and list(got.queries) == ["jack", "walk"]
    assert calls == [(n, c) for n in range(1, got.rounds + 1) for c in ("jack", "walk")]
    # the last round's: its rivals are the round before's, and learning once more with
    # them as rejectors gives the same query (the rounds stopped at their fixed point)
    for c, q in got.queries.items():
        (rival,) = got.rivals[c]
        assert rival.label != c and rival.tau == got.queries[rival.label].tau
        other = [x for d in classes if d != c for x in classes[d]]
        again, _ = learn_query(classes[c], fs, c, negatives=other,
                               rejectors=[got.queries[rival.label]], kind="template")  # fmt: skip
        assert (again.tau, [r.label for r in again.rejectors]) == (
            q.tau,
            [r.label for r in q.rejectors],
        )
    one = learn_classes({"jack": classes["jack"]}, fs, kind="template")
    assert (one.rounds, one.converged, one.rivals) == (1, True, {"jack": ()})
    capped = learn_classes(classes, fs, kind="template", max_rounds=1)
    assert capped.rounds == 1 and capped.converged is False
    for bad, msg in (({"x": []}, "has no clips"), ({}, "no classes")):
        with pytest.raises(ValueError, match=msg):
            learn_classes(bad, fs)
    with pytest.raises(ValueError, match="max_rounds"):
        learn_classes(classes, fs, max_rounds=0)


def test_clip_distances_are_kept_by_content_not_tau(db: Database) -> None:
    from mocap_retrieval.indexer import templates

    bits, q = _jj_template(db)
    walk = db.bits(_doc(db, "16_01.amc"))
    templates._DISTANCES.clear()
    d = [templates.clip_distance(q, b, 120.0) for b in (bits, walk)]
    # made afresh: the same values as the curves give
    assert d[0] == float(np.min(templates.distance_curve(q, templates.feature_columns(
        bits, 120.0, q.rate_hz)[0])[0]))  # fmt: skip
    # another τ (a rival in a later round) has the same Δ and asks the memo, not the DTW
    other = replace(q, tau=q.tau / 2)
    assert other.distance_key == q.distance_key
    assert [templates.clip_distance(other, b, 120.0) for b in (bits, walk.copy())] == d
    assert len(templates._DISTANCES._items) == 2
    # what decides Δ (weights, δ) makes another key and another value
    heavier = replace(q, weights=np.ones_like(q.values) * 0.5)
    assert heavier.distance_key != q.distance_key
    assert replace(q, delta=0.3).distance_key != q.distance_key
    templates.clip_distance(heavier, bits, 120.0)
    assert len(templates._DISTANCES._items) == 3
