"""A Zarr store that flushes what it writes (:class:`SyncedStore`), for a study's regions.

A module of its own so that importing :mod:`railbridge.study` (``study plan``, ``status``)
does not import zarr (70 ms); the workers that write import it.
"""

from __future__ import annotations

import asyncio
import os

from zarr.storage import LocalStore

from .store import _fsync, _fsync_entry

__all__ = ["SyncedStore"]


class SyncedStore(LocalStore):
    """A Zarr local store that flushes every file it writes to disk, with its directory
    entry, before the write returns.

    A system's ``done`` flag is written after its region: through this store the flag
    never reaches the disk before the region's data, so a crash of the node loses the flag
    with the data and a resumed run recomputes the system, where it could otherwise find
    a flag over chunks that read back as fill values. It flushes only the files the write
    touched: ``os.sync()``, used before, waited for every file system of the node (on a
    shared cluster node, every other job's writes too).
    """

    async def set(self, key: str, value) -> None:
        await super().set(key, value)
        if os.name == "posix":  # where a directory can be opened and flushed
            await asyncio.to_thread(_fsync_entry, self.root / key)

    async def delete(self, key: str) -> None:
        # Zarr deletes a chunk that is all fill value instead of writing it.
        await super().delete(key)
        if os.name == "posix" and (self.root / key).parent.is_dir():
            await asyncio.to_thread(_fsync, (self.root / key).parent, True)
