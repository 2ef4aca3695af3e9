"""The last move views the server built (frames packed for Meshcat), kept for the next viewer.

Bounded by entries and by bytes (`twister serve --view-cache-bytes`): a view's size grows with
its motion's frames -- a default move 1.3 MB, one at the largest allowed options about twice
that -- so eight of them from heavy games would hold 20 MB or more. The oldest views go first;
a view larger than the whole budget is returned but not kept.
"""

from __future__ import annotations

from collections import OrderedDict


def view_bytes(value) -> int:
    """Bytes held by a view's packed blobs (frames, overlay, final pose)."""
    if isinstance(value, (bytes, bytearray, memoryview)):
        return len(value)
    if isinstance(value, str):
        return len(value)
    if isinstance(value, dict):
        return sum(view_bytes(v) for v in value.values())
    if isinstance(value, (list, tuple)):
        return sum(view_bytes(v) for v in value)
    return 8


class ViewCache:
    def __init__(self, max_entries: int = 8, max_bytes: int = 16 << 20):
        self.max_entries, self.max_bytes = max_entries, max_bytes
        self._items: OrderedDict = OrderedDict()  # key -> (view, size)
        self.bytes = 0

    def __contains__(self, key) -> bool:
        return key in self._items

    def __len__(self) -> int:
        return len(self._items)

    def get(self, key):
        item = self._items.get(key)
        if item is None:
            return None
        self._items.move_to_end(key)
        return item[0]

    def put(self, key, view) -> None:
        size = view_bytes(view)
        if key in self._items:
            self.bytes -= self._items.pop(key)[1]
        if size > self.max_bytes:
            return
        self._items[key] = (view, size)
        self.bytes += size
        while len(self._items) > self.max_entries or self.bytes > self.max_bytes:
            _key, (_view, old) = self._items.popitem(last=False)
            self.bytes -= old
