"""The retrieval core: relational features, segmentation, inverted-list index, queries, ranking.

The public names are re-exported here, flat, from the private and per-algorithm modules
behind them (``indexer.features``, ``indexer.segments``, ``indexer.index``, ``indexer.query``,
``indexer.combine``, ``indexer.ranking``, ``indexer.spec``, ``indexer.database``), so modules
can be split or renamed without breaking callers. Names load on first use: ``mocap`` commands
that never touch the index do not pay for compiling its kernels.

>>> from mocap_retrieval.indexer import load_feature_set
>>> fs = load_feature_set()
>>> len(fs.features), [len(fs.indexes[i]) for i in ("lower", "upper")]
(22, [10, 12])
"""

from __future__ import annotations

from mocap_retrieval.plugins._import_name import check_import_name

check_import_name(__name__, "indexer")

from .lazy import LazyExports

#: public name -> module that defines it
_EXPORTS: dict[str, str] = {
    "FeatureSet": "feature_set",
    "FeatureSpec": "feature_set",
    "load_feature_set": "feature_set",
    "feature_set_from_dict": "feature_set",
    "evaluate_features": "features",
    "feature_quantity": "features",
    "Segments": "segments",
    "segment": "segments",
    "Index": "index",
    "DefinitionMismatchError": "index",
    "MAX_INDEX_FEATURES": "index",
    "QueryMatrix": "query",
    "search": "query",
    "DEFAULT_MAX_MASK_S": "query",
    "Hits": "combine",
    "merge": "combine",
    "intersect": "combine",
    "Progressions": "ranking",
    "rank": "ranking",
    "QuerySpec": "spec",
    "parse_spec": "spec",
    "parse_doc_id": "spec",
    "LIMITS": "spec",
    "Limits": "spec",
    "PathExample": "spec",
    "DocExample": "spec",
    "SketchExample": "spec",
    "PosesExample": "spec",
    "BitsExample": "spec",
    "Hit": "engine",
    "QueryResult": "engine",
    "example_bits": "engine",
    "frame_range": "engine",
    "parse_range": "engine",
    "ClampWarning": "engine",
    "merge_results": "engine",
    "resolve_examples": "engine",
    "run_query": "engine",
    "search_shard": "engine",
    "Shard": "shard",
    "ShardError": "shard",
    "Document": "document",
    "PreparedDocument": "document",
    "EncodedDocument": "document",
    "prepare_file": "document",
    "encode_document": "shard",
    "file_identity": "identity",
    "shard_of": "identity",
    "Database": "database",
    "DatabaseError": "database",
    "is_database": "database",
    "MocapError": "errors",
    "SpecError": "errors",
    "DocumentNotFoundError": "errors",
    "REASONS": "errors",
}

_LAZY = LazyExports(__name__, _EXPORTS)
__all__ = _LAZY.names

__getattr__ = _LAZY.load  # PEP 562: a name not in globals() loads on first use
__dir__ = _LAZY.dir
