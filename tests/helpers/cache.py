"""The one store of generated test data: each item is made once per test session.

Items are keyed by what they are made from (a name and the generator's
parameters); the first request makes the item in a fresh folder under
pytest's temporary root (``tmp_path_factory``, so pytest removes it with its
other temporary folders), later requests get the same result. Session-scoped
fixtures in ``tests/conftest.py`` are the only users: a test asks for the
fixture, never for the cache.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Callable, Hashable


class DataCache:
    """Generated data of one test session, made on first use.

    Parameters
    ----------
    tmp_path_factory : pytest.TempPathFactory
        Where the folders are made (``mktemp``).
    """

    def __init__(self, tmp_path_factory) -> None:
        self._factory = tmp_path_factory
        self._items: dict[tuple, Any] = {}

    def get(self, name: str, make: Callable[[Path], Any], **params: Hashable) -> Any:
        """The item ``name`` made with ``params``: ``make(folder)`` on the first request, then the same result.

        ``make`` receives a new empty folder (named after ``name``) and returns the item (e.g. the path
        of what it wrote there); ``params`` are only the key, ``make`` must already use them. Results
        are shared: tests copy a folder before changing it.
        """
        key = (name, tuple(sorted(params.items())))
        if key not in self._items:
            self._items[key] = make(self._factory.mktemp(name))
        return self._items[key]
