"""A log held in memory, handed to the bag readers as if it were on disk.

rosbags' readers take any object that behaves like a ``pathlib.Path`` (its ``RPath`` protocol:
``exists``, ``is_dir``, ``open``, ``read_text``, ``stat``, ``/``, ``name``, ``stem``,
``suffix``): the ROS 1 reader and the MCAP reader read through ``open("rb")``, the sqlite3
reader through an apsw virtual file system over the same ``open``. :class:`MemoryPath` is such
a path into one flat directory of ``{file name: bytes}``, so that :func:`bridge.logs.readers.
read_log_bytes` reads a bag without a temporary file — what the fuzzer
(benchmarks/fuzz_all.py) does for every input, and what a caller holding a downloaded bag can do.
"""

from __future__ import annotations

import io
from collections.abc import Mapping
from pathlib import PurePosixPath
from typing import Any, NamedTuple

__all__ = ["MemoryPath"]


class _Stat(NamedTuple):
    st_size: int


class MemoryPath:
    """A path into an in-memory directory: the directory itself (``name`` None) or one of its
    files. Read-only; a path that names no file does not exist, as on disk."""

    def __init__(
        self, files: Mapping[str, bytes], name: str | None = None, *, root: str = "memory"
    ) -> None:
        self._files = files
        self._name = name
        self._root = root

    def __str__(self) -> str:
        return self._root if self._name is None else f"{self._root}/{self._name}"

    def __repr__(self) -> str:
        return f"MemoryPath({str(self)!r})"

    def _pure(self) -> PurePosixPath:
        return PurePosixPath(self._root if self._name is None else self._name or ".")

    @property
    def name(self) -> str:
        return self._pure().name

    @property
    def stem(self) -> str:
        return self._pure().stem

    @property
    def suffix(self) -> str:
        return self._pure().suffix

    def exists(self) -> bool:
        return self._name is None or self._name in self._files

    def is_dir(self) -> bool:
        return self._name is None

    def __truediv__(self, key: object) -> MemoryPath:
        # a file of the directory; below a file (or deeper) nothing exists, as on disk
        name = str(key) if self._name is None else f"{self._name}/{key}"
        return MemoryPath(self._files, name, root=self._root)

    def _data(self) -> bytes:
        if self._name is None:
            raise IsADirectoryError(f"{self}: is a directory")
        try:
            return self._files[self._name]
        except KeyError:
            raise FileNotFoundError(f"{self}: no such file") from None

    def open(self, mode: str = "rb", *args: Any, **kwargs: Any) -> io.BytesIO:
        if mode not in ("r", "rb"):  # only reading: as a read-only file system says it
            raise PermissionError(f"{self}: read-only (mode {mode!r})")
        if mode == "r":
            raise ValueError("MemoryPath.open reads bytes: use mode 'rb' or read_text()")
        return io.BytesIO(self._data())

    def read_bytes(self) -> bytes:
        return self._data()

    def read_text(self, encoding: str | None = None, errors: str | None = None) -> str:
        return self._data().decode(encoding or "utf-8", errors or "strict")

    def stat(self, *, follow_symlinks: bool = True) -> _Stat:
        return _Stat(0 if self._name is None else len(self._data()))
