"""The one import name of each of the project's packages: ``mocap_retrieval.<folder>``.

The repository's top-level folders (``plugins/``, ``indexer/``, ``query_service/``,
``viewer/``, ``bench/``) are the subpackages of ``mocap_retrieval``. Imported by a folder's
own name instead (``import bench`` with the repository's root on ``sys.path``, as ``python
-m bench.x`` run there has), each module would exist twice, and numba's on-disk cache,
which is keyed by the source file, would record kernels under a module name the other
identity cannot import: a later run fails deep inside numba with ``No module named
'bench'``. `check_import_name` refuses the second name when the package is imported.
"""

from __future__ import annotations

__all__ = ["check_import_name"]


def check_import_name(name: str, folder: str) -> None:
    """Raise ImportError unless a package's ``__name__`` is ``mocap_retrieval.<folder>``.

    >>> check_import_name("mocap_retrieval.bench", "bench")
    >>> check_import_name("bench", "bench")  # doctest: +ELLIPSIS
    Traceback (most recent call last):
    ...
    ImportError: the folder bench/ is the package mocap_retrieval.bench: import it by that ...
    """
    expected = f"mocap_retrieval.{folder}"
    if name != expected:
        raise ImportError(
            f"the folder {folder}/ is the package {expected}: import it by that name "
            f"(imported as {name!r}; python -m {expected}.<module> runs one of its modules)"
        )
