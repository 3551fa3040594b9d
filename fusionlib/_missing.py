r"""Absent inputs: which inputs a call has, per sample, and modality dropout.

A fusion built with ``missing_inputs=True`` accepts ``None`` for an input absent from the whole batch and
``present=``, a bool tensor broadcastable to ``(*, n)``, for inputs absent from some samples. Each fusion
then decides what an absent input becomes (`fusionlib.Fusion.fuse_absent`): a learned placeholder, or its
exact exclusion where the math has one. Either way the values at an absent position are never read:
they are replaced (``torch.where``) before any arithmetic, so a NaN there changes nothing, forward or
backward.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import TYPE_CHECKING, Any, ClassVar

import torch
from torch import Tensor, nn

from ._names import ordered_present
from ._validation import check_mask_broadcasts, describe_mask

__all__ = ["AbsentInputs", "column", "drop_inputs", "presence", "zero_absent"]


class AbsentInputs:
    """The absent-input policy of `fusionlib.Fusion`: what ``missing_inputs=True`` builds and how a call
    with absent inputs runs. A fusion changes it through the class attributes and `fuse_absent`."""

    absent_inputs: ClassVar[str] = "a learned placeholder per input (zeros at first)"
    """What an absent input becomes under ``missing_inputs=True``; the docs' table lists it per fusion."""
    placeholder_inputs: ClassVar[tuple[int, ...] | None] = None
    """The inputs that get a learned placeholder under ``missing_inputs=True`` (``None``: all of them);
    an absent input without one is 0 in `fuse_absent`, unless the fusion overrides it."""

    if TYPE_CHECKING:
        input_dims: Sequence[int]
        missing_inputs: bool
        modality_dropout: float
        training: bool
        _modules: dict[str, nn.Module | None]

        input_names: tuple[str, ...] | None

        def check_inputs(self, inputs: Sequence[Any]) -> None: ...
        def ordered_inputs(self, inputs: Sequence[Any]) -> tuple[Any, ...]: ...
        def fusion_forward(self, *inputs: Tensor) -> Tensor: ...

    @classmethod
    def placeholder_indices(cls, count: int) -> tuple[int, ...]:
        """`placeholder_inputs` for a fusion of ``count`` inputs."""
        return tuple(range(count)) if cls.placeholder_inputs is None else cls.placeholder_inputs

    def build_placeholders(self, device: torch.device | str | None, dtype: torch.dtype | None) -> None:
        """``placeholders[str(i)]``: a learned ``(input_dims[i],)`` per input that has one, zeros at first."""
        self.placeholders = nn.ParameterDict(
            {
                str(index): nn.Parameter(torch.zeros(self.input_dims[index], device=device, dtype=dtype))
                for index in self.placeholder_indices(len(self.input_dims))
            }
        )

    def checked_presence(
        self, inputs: Sequence[Any], present: Any, *, drop: bool
    ) -> tuple[tuple[Tensor, ...], Tensor | None]:
        """The call's inputs, checked, and the mask ``(*, n)`` of the present ones: ``None`` when every
        input is present (and ``drop`` draws no modality dropout), each ``None`` input then zeros. A
        fusion built without ``missing_inputs=True`` refuses absent inputs, saying how to allow them."""
        inputs = self.ordered_inputs(inputs)
        if isinstance(present, Mapping):
            present = ordered_present(type(self).__name__, self.input_names, present)
        dropping = drop and self.modality_dropout > 0
        if present is None and not dropping and all(x is not None for x in inputs):
            self.check_inputs(inputs)
            return inputs, None
        owner = type(self).__name__
        if not self.missing_inputs:
            if present is None:
                self.check_inputs(inputs)  # names the None input and the option
            raise ValueError(
                f"{owner}: present= marks absent inputs, which needs the fusion built with "
                f"missing_inputs=True (fl.create(..., missing_inputs=True)); got present= {describe_mask('present', present)}"
            )
        filled, mask = presence(owner, inputs, present, self.input_dims)
        self.check_inputs(filled)
        if dropping:
            mask = drop_inputs(mask, self.batch_shape(filled), self.modality_dropout)
        return tuple(filled), mask

    def fuse_absent(self, inputs: Sequence[Tensor], present: Tensor) -> Tensor:
        """The fusion of inputs some of which are absent: ``present (*, n)`` bool, the absent inputs'
        values arbitrary (``None`` ones are zeros). The default replaces each absent input by its learned
        placeholder ``placeholders[str(i)]`` (``(input_dims[i],)``, zeros at first), or by 0 where the
        fusion has none (`placeholder_inputs`), and fuses as usual; a fusion whose exact exclusion is
        not a substitution overrides this."""
        placeholders: dict[str, Tensor] = self._modules["placeholders"]._parameters  # type: ignore[union-attr,assignment]
        filled = [
            torch.where(column(present, index), x, placeholders.get(str(index), 0))
            for index, x in enumerate(inputs)
        ]
        return self.fusion_forward(*filled)

    def batch_shape(self, inputs: Sequence[Tensor]) -> torch.Size:
        """The leading dims of the call (its samples), that `drop_inputs` draws one mask per."""
        return torch.broadcast_shapes(*(x.shape[:-1] for x in inputs))

    def reset_placeholders(self) -> None:
        """Zeros in every placeholder, as at construction."""
        if self.missing_inputs:
            with torch.no_grad():
                for placeholder in self._modules["placeholders"].parameters():  # type: ignore[union-attr]
                    placeholder.zero_()


def presence(
    owner: str, inputs: Sequence[Tensor | None], present: Any, input_dims: Sequence[int]
) -> tuple[list[Tensor], Tensor]:
    """The inputs with each ``None`` replaced by zeros of its size, and the mask ``(*, n)`` of the
    present ones (a ``None`` input is absent everywhere, whatever ``present`` says)."""
    count = len(input_dims)
    if len(inputs) != count:
        raise ValueError(
            f"{owner}: expected {count} inputs (input_dims={list(input_dims)}), got {len(inputs)}"
        )
    given = [x for x in inputs if isinstance(x, Tensor)]
    if not given:
        raise ValueError(f"{owner}: every input is None; at least one must be a tensor")
    like = given[0]
    filled = [like.new_zeros(dim) if x is None else x for x, dim in zip(inputs, input_dims)]
    columns = torch.tensor([x is not None for x in inputs], device=like.device)
    if present is None:
        return filled, columns
    if not isinstance(present, Tensor) or present.dtype != torch.bool:
        raise TypeError(
            f"{owner}: present must be a bool tensor of shape (*, {count}), got {describe_mask('present', present)}"
        )
    if present.dim() == 0 or present.shape[-1] != count:
        raise ValueError(
            f"{owner}: present must have shape (*, {count}), one column per input, got {tuple(present.shape)}"
        )
    _check_broadcast(owner, present, given)
    return filled, present & columns


def _check_broadcast(owner: str, present: Tensor, given: Sequence[Tensor]) -> None:
    """``present``'s leading dims broadcast with the inputs' (when theirs do: if not, the input check names
    them)."""
    try:
        leading = torch.broadcast_shapes(*(x.shape[:-1] for x in given))
    except RuntimeError:
        return
    check_mask_broadcasts(owner, "present", present, leading, "the inputs")


def drop_inputs(mask: Tensor, batch_shape: Sequence[int], probability: float) -> Tensor:
    """Modality dropout: each input of each sample made absent with ``probability`` (independently).

    Shape: ``mask`` broadcastable to ``(*batch_shape, n)`` -> ``(*batch_shape, n)``.
    """
    full = mask.expand(*torch.broadcast_shapes(tuple(batch_shape), mask.shape[:-1]), mask.shape[-1])
    keep = torch.rand(full.shape, device=mask.device) >= probability
    return full & keep


def column(mask: Tensor, index: int) -> Tensor:
    """Whether input ``index`` is present, as ``(*, 1)``: broadcasts against ``(*, features)``."""
    return mask[..., index : index + 1]


def zero_absent(inputs: Sequence[Tensor], present: Tensor) -> list[Tensor]:
    """Each input with its absent samples replaced by zeros (``torch.where``: whatever was there, NaN
    included, is never read)."""
    return [torch.where(column(present, index), x, 0) for index, x in enumerate(inputs)]
