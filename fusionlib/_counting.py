"""The closed-form counts of a fusion, without building it: parameters and forward FLOPs.

A fusion writes the hooks `ClosedForms.closed_form_parameters` and `ClosedForms.closed_form_flops`, given
its options resolved and checked; `num_parameters` and `flops` resolve the options once for all of them
and add what the absent-input policy adds (the placeholders' parameters).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

__all__ = ["ClosedForms"]


class ClosedForms:
    """`fusionlib.Fusion`'s counts: the calls, and the hooks a fusion writes."""

    if TYPE_CHECKING:

        @classmethod
        def resolve_hyperparameters(
            cls, input_dims: Sequence[int], output_dim: int, **hyperparameters: Any
        ) -> tuple[tuple[int, ...], int, dict[str, Any]]: ...

        @classmethod
        def placeholder_indices(cls, count: int) -> tuple[int, ...]: ...

    @classmethod
    def num_parameters(cls, input_dims: Sequence[int], output_dim: int, **hyperparameters: Any) -> int:
        """Closed-form count of the trainable parameters (shared weights once), without building;
        ``missing_inputs=True`` adds the placeholders'."""
        missing = bool(hyperparameters.get("missing_inputs", False))
        dims, out, hp = cls._resolved(input_dims, output_dim, hyperparameters)
        count = cls.closed_form_parameters(dims, out, hp)
        return count + (cls.placeholder_parameters(dims) if missing else 0)

    @classmethod
    def flops(cls, input_dims: Sequence[int], output_dim: int, batch: int = 1, **hyperparameters: Any) -> int:
        """Closed-form forward FLOPs for ``batch`` rows: 2 per multiply-accumulate of a contraction (a
        placeholder of ``missing_inputs=True`` is a select, not counted)."""
        return cls.closed_form_flops(*cls._resolved(input_dims, output_dim, hyperparameters), batch)

    @classmethod
    def uncounted_flops(
        cls, input_dims: Sequence[int], output_dim: int, batch: int = 1, **hyperparameters: Any
    ) -> int:
        """The part of `flops` that ``torch.utils.flop_counter`` does not count (it counts matrix products
        and convolutions): 0 unless the fusion's `closed_form_uncounted_flops` says otherwise."""
        return cls.closed_form_uncounted_flops(*cls._resolved(input_dims, output_dim, hyperparameters), batch)

    @classmethod
    def placeholder_parameters(cls, dims: Sequence[int]) -> int:
        """The parameters ``missing_inputs=True`` adds: one placeholder per input that has one."""
        return sum(dims[index] for index in cls.placeholder_indices(len(dims)))

    @classmethod
    def _resolved(
        cls, input_dims: Sequence[int], output_dim: int, hyperparameters: dict[str, Any]
    ) -> tuple[tuple[int, ...], int, dict[str, Any]]:
        """The sizes and options resolved as the constructor would, the absent-input ones set aside (they
        change no count but the placeholders')."""
        options = {
            k: v for k, v in hyperparameters.items() if k not in ("missing_inputs", "modality_dropout")
        }
        return cls.resolve_hyperparameters(input_dims, output_dim, **options)

    @classmethod
    def closed_form_uncounted_flops(
        cls, dims: tuple[int, ...], out: int, hp: dict[str, Any], batch: int
    ) -> int:
        """Hook of `uncounted_flops` (MCB: its FFTs); the contract checks the rest against flop_counter."""
        return 0

    @classmethod
    def closed_form_parameters(cls, dims: tuple[int, ...], out: int, hp: dict[str, Any]) -> int:
        """Hook of `num_parameters`: the count for resolved sizes and options."""
        raise NotImplementedError(f"{cls.__name__} does not define closed_form_parameters")

    @classmethod
    def closed_form_flops(cls, dims: tuple[int, ...], out: int, hp: dict[str, Any], batch: int) -> int:
        """Hook of `flops`: the forward FLOPs for resolved sizes and options, ``batch`` rows."""
        raise NotImplementedError(f"{cls.__name__} does not define closed_form_flops")
