"""A worker's `EncodedDocument` (`shard.encode_document`) stores exactly what its
`PreparedDocument` stores, and a pooled `mocap index` stores what a serial one does."""

from __future__ import annotations

import pickle
from pathlib import Path

import numpy as np
import pytest
from mocap_retrieval.indexer import EncodedDocument, encode_document
from mocap_retrieval.indexer.database import Database
from mocap_retrieval.indexer.identity import options_for
from mocap_retrieval.indexer.ingest import Ingest, ingest_files, prepare_task
from mocap_retrieval.indexer.shard import ShardError, prepare_file
from mocap_retrieval.plugins import SAMPLE_DATA

TAKES = sorted((SAMPLE_DATA / "cmu").glob("*.amc"))


def _doc_files(db_path: Path) -> dict[str, bytes]:
    return {f.name: f.read_bytes() for f in sorted(db_path.rglob("docs/*.doc"))}


def test_an_encoded_document_stores_what_its_prepared_document_stores(tmp_path: Path) -> None:
    with Database.create(tmp_path / "a") as a, Database.create(tmp_path / "b") as b:
        for f in TAKES[:2]:
            prep = prepare_file(f, a.feature_set)
            enc = encode_document(prep)
            assert isinstance(enc, EncodedDocument) and enc.doc == prep.doc
            assert a.add_prepared(prep) == (prep.doc, True)
            assert b.add_prepared(enc) == (prep.doc, True)
            assert b.add_prepared(enc) == (prep.doc, False)  # present: skipped by its key
        rows = [(d.doc, d.path, d.frames, d.fps, d.segments, d.format) for d in a.documents()]
        assert rows == [(d.doc, d.path, d.frames, d.fps, d.segments, d.format)
                        for d in b.documents()]  # fmt: skip
        for d in a.documents():
            pa, na = a.positions(d.doc)
            pb, nb = b.positions(d.doc)
            assert na == nb and np.array_equal(pa, pb)
            assert np.array_equal(a.bits(d.doc), b.bits(d.doc))
            sa, sb = a.skeleton(d.doc), b.skeleton(d.doc)
            assert np.array_equal(sa.local_rotations, sb.local_rotations)
    assert _doc_files(tmp_path / "a") == _doc_files(tmp_path / "b")  # the same bytes


def test_an_encoded_document_that_does_not_fit_is_refused(tmp_path: Path) -> None:
    with Database.create(tmp_path / "db") as db:
        prep = prepare_file(TAKES[0], db.feature_set)
        narrow = encode_document(prep)
        object.__setattr__(narrow, "bits", narrow.bits[:, :5])
        with pytest.raises(ShardError, match="do not fit"):
            db.add_prepared(narrow)
        torn = encode_document(prep)
        object.__setattr__(torn, "data", torn.data[:-10])  # cut short on its way
        with pytest.raises(ShardError, match="encoded document file: its parts' lengths"):
            db.add_prepared(torn)
        object.__setattr__(torn, "data", b"not a parts file")
        with pytest.raises(ShardError, match="bad magic"):
            db.add_prepared(torn)
        object.__setattr__(prep, "bits", prep.bits[1:])
        with pytest.raises(ShardError, match="do not fit"):
            encode_document(prep)
        assert len(db) == 0


def test_a_worker_sends_its_document_encoded_and_smaller(tmp_path: Path) -> None:
    with Database.create(tmp_path / "db") as db:
        fs = db.feature_set
    f = TAKES[0]
    plain = prepare_task(str(f), fs.to_dict(), fs.digest, options_for(f, {}))
    enc = prepare_task(str(f), fs.to_dict(), fs.digest, options_for(f, {}), encode=True)
    assert isinstance(enc, EncodedDocument) and not isinstance(plain, EncodedDocument)
    # the poses travel compressed: fewer bytes to pickle between the processes (about 0.6 of
    # the arrays' on CMU takes)
    assert len(pickle.dumps(enc)) < 0.75 * len(pickle.dumps(plain))


def test_a_pooled_ingest_stores_what_a_serial_one_stores(tmp_path: Path) -> None:
    for jobs in (1, 2):
        with Database.create(tmp_path / f"j{jobs}") as db, db.group_commit():
            ingest = Ingest(db)
            ingest_files(ingest, TAKES, lambda f: options_for(f, {}), jobs=jobs)
            assert ingest.added == len(TAKES) and not ingest.failed
    assert _doc_files(tmp_path / "j1") == _doc_files(tmp_path / "j2")
    assert len(_doc_files(tmp_path / "j1")) == len(TAKES)
