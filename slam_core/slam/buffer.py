"""The typed buffer of frames / keyframes a SLAM system keeps between steps (both systems use it)."""

from __future__ import annotations

from collections import OrderedDict
from typing import Generic, Iterator, TypeVar

T = TypeVar("T")


class KeyframeBuffer(Generic[T]):
    """Items (frames, keyframes) by frame index, oldest first. With a ``capacity`` the oldest item goes
    when a push would exceed it (MonoEM-GS' FIFO of prior inputs); without one it holds what it is
    given until items are removed (S3PO-GS' window frames)."""

    def __init__(self, capacity: int | None = None):
        if capacity is not None and capacity < 1:
            raise ValueError(f"KeyframeBuffer capacity must be >= 1, got {capacity}")
        self.capacity = capacity
        self._items: OrderedDict[int, T] = OrderedDict()

    def push(self, index: int, item: T) -> list[int]:
        """Add ``item`` as the newest; returns the frame indices evicted to stay within capacity."""
        if index in self._items:
            raise ValueError(f"frame {index} is already in the buffer")
        self._items[index] = item
        out = []
        while self.capacity is not None and len(self._items) > self.capacity:
            out.append(self._items.popitem(last=False)[0])
        return out

    def replace_newest(self, index: int, item: T) -> int:
        """Put ``item`` in the newest item's place (its slot, not a new one); returns the replaced index."""
        old, _ = self._items.popitem(last=True)
        self._items[index] = item
        return old

    def keep(self, indices) -> None:
        """Drop every item whose frame index is not in ``indices``."""
        keep = set(indices)
        for i in [i for i in self._items if i not in keep]:
            del self._items[i]

    @property
    def newest(self) -> T:
        return next(reversed(self._items.values()))

    @property
    def oldest(self) -> T:
        return next(iter(self._items.values()))

    def indices(self) -> list[int]:
        return list(self._items)

    def __getitem__(self, index: int) -> T:
        return self._items[index]

    def __contains__(self, index) -> bool:
        return index in self._items

    def __iter__(self) -> Iterator[T]:
        return iter(self._items.values())

    def __len__(self) -> int:
        return len(self._items)
