"""A network's parameters (or gradients) as views into one contiguous tensor.

Nothing here changes what is computed: it changes how many kernels compute it. The
shared model, each learner's copy and its gradients each live in one flat tensor, so
that synchronising a learner is one copy, zeroing its gradient one fill, and each
RMSProp operation one kernel over all parameters instead of one per parameter tensor
(:class:`mgvn.a3c.SharedRMSprop`). Element-wise operations give the same numbers
whether they run over the flat tensor or over its pieces.
"""

from __future__ import annotations

from typing import Sequence

import torch
from torch import nn


def flatten_parameters_(module: nn.Module, storage: torch.Tensor | None = None) -> torch.Tensor:
    """Make every parameter of ``module`` a view into one 1-D tensor, and return that tensor.

    Without ``storage`` the parameters keep their values (copied into a new tensor).
    With it, they become views into ``storage`` and take its values: a process that
    receives the shared model's flat tensor rebuilds its network on it this way.
    """
    params = list(module.parameters())
    total = sum(p.numel() for p in params)
    if storage is None:
        storage = torch.cat([p.detach().reshape(-1) for p in params]) if params else torch.zeros(0)
    elif storage.dim() != 1 or storage.numel() != total or storage.dtype != params[0].dtype:
        raise ValueError(f"storage must be a 1-D {params[0].dtype} tensor of {total} elements, "
                         f"got {tuple(storage.shape)} {storage.dtype}")
    for p, view in zip(params, views_like(storage, params)):
        p.data = view
    return storage


def flatten_gradients_(module: nn.Module) -> torch.Tensor:
    """Give every parameter a zero ``.grad`` that is a view into one 1-D tensor; return it.

    ``backward`` accumulates into existing gradients in place, so the views stay views.
    """
    params = list(module.parameters())
    flat = torch.zeros(sum(p.numel() for p in params), dtype=params[0].dtype)
    for p, view in zip(params, views_like(flat, params)):
        p.grad = view
    return flat


def views_like(flat: torch.Tensor, like: Sequence[torch.Tensor]) -> list[torch.Tensor]:
    """Consecutive pieces of ``flat`` shaped like the tensors ``like``."""
    out, offset = [], 0
    for t in like:
        out.append(flat[offset:offset + t.numel()].view_as(t))
        offset += t.numel()
    return out


def as_flat(tensors: Sequence[torch.Tensor | None]) -> torch.Tensor | None:
    """The 1-D tensor that ``tensors`` tile, in order and without gaps; ``None`` if they do not."""
    if not tensors or any(t is None or not t.is_contiguous() for t in tensors):
        return None
    first = tensors[0]
    base = first.untyped_storage().data_ptr()
    start = first.storage_offset()
    offset = start
    for t in tensors:
        if t.untyped_storage().data_ptr() != base or t.storage_offset() != offset or t.dtype != first.dtype:
            return None
        offset += t.numel()
    return first.new_empty(0).set_(first.untyped_storage(), start, (offset - start,))
