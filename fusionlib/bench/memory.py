"""Activation memory of a training step on CPU, where torch keeps no allocator statistics.

`MemoryTracker` is a dispatch mode that sees every tensor an operator returns, counts the bytes
of each new storage while some tensor still holds it, and keeps the peak. Tensors that existed before
(parameters, inputs) are not counted, so the peak is what the step itself allocates: activations,
temporaries, saved-for-backward tensors and gradients.
"""

from __future__ import annotations

import weakref
from collections.abc import Callable
from typing import Any

import torch
from torch.utils._python_dispatch import TorchDispatchMode
from torch.utils._pytree import tree_leaves


class MemoryTracker(TorchDispatchMode):
    def __init__(self) -> None:
        super().__init__()
        self.current = 0
        self.peak = 0
        self._storages: dict[int, list[int]] = {}  # data pointer -> [bytes, live tensors]
        self._existing: set[int] = set()

    def ignore(self, tensors: Any) -> None:
        """Storages that exist already (parameters, inputs) and are not the step's allocations."""
        for tensor in tree_leaves(tensors):
            if isinstance(tensor, torch.Tensor):
                self._existing.add(tensor.untyped_storage().data_ptr())

    def __torch_dispatch__(self, func: Any, types: Any, args: Any = (), kwargs: Any = None) -> Any:
        out = func(*args, **(kwargs or {}))
        for tensor in tree_leaves(out):
            if isinstance(tensor, torch.Tensor) and tensor.device.type == "cpu":
                self._track(tensor)
        return out

    def _track(self, tensor: torch.Tensor) -> None:
        storage = tensor.untyped_storage()
        pointer, size = storage.data_ptr(), storage.nbytes()
        if pointer in self._existing or size == 0:
            return
        entry = self._storages.get(pointer)
        if entry is None:
            entry = self._storages[pointer] = [size, 0]
            self.current += size
            self.peak = max(self.peak, self.current)
        entry[1] += 1
        weakref.finalize(tensor, self._release, pointer)

    def _release(self, pointer: int) -> None:
        entry = self._storages.get(pointer)
        if entry is None:
            return
        entry[1] -= 1
        if entry[1] == 0:
            self.current -= entry[0]
            del self._storages[pointer]


def peak_step_memory(step: Callable[[], Any], existing: Any = ()) -> int:
    """Peak bytes allocated while ``step()`` runs, not counting the tensors in ``existing``."""
    tracker = MemoryTracker()
    tracker.ignore(existing)
    with tracker:
        step()
    return tracker.peak


def saved_for_backward(forward: Callable[[], Any], existing: Any = ()) -> int:
    """Bytes of the distinct storages autograd saves for backward during ``forward()``.

    Parameters and inputs (``existing``) are saved by reference and not counted.
    """
    skip = {t.untyped_storage().data_ptr() for t in tree_leaves(existing) if isinstance(t, torch.Tensor)}
    seen: dict[int, int] = {}

    def pack(tensor: torch.Tensor) -> torch.Tensor:
        storage = tensor.untyped_storage()
        if storage.data_ptr() not in skip:
            seen[storage.data_ptr()] = storage.nbytes()
        return tensor

    with torch.autograd.graph.saved_tensors_hooks(pack, lambda tensor: tensor):
        result = forward()
    del result
    return sum(seen.values())
