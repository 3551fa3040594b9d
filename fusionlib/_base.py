"""The base class every fusion derives from: sizes, input checks, config, repr and analytics."""

from __future__ import annotations

import difflib
import inspect
from collections.abc import Mapping, Sequence
from typing import Any, ClassVar

import torch
from torch import Tensor, nn

from ._memory import check_fits
from ._validation import check_input_dims, check_positive_int

__all__ = ["Fusion"]

_FACTORY_KWARGS = ("device", "dtype")


class Fusion(nn.Module):
    r"""Base class of the fusions: ``Fusion(input_dims, output_dim, *, <hyperparameters>)``.

    A fusion maps ``n`` inputs ``x_i`` of shape ``(*, input_dims[i])`` to ``(*, output_dim)``,
    broadcasting the leading dims by torch's rules. Subclasses declare their hyperparameters as
    keyword-only constructor arguments, pass them to ``super().__init__`` (which validates them with
    `check_hyperparameters` and stores each as an attribute of the same name), and implement
    `fusion_forward` on inputs that have already been checked.

    Attributes:
        input_dims: the last dimension of each input, a tuple of ints.
        output_dim: the last dimension of the output.
        max_inputs: class attribute, the most inputs the math allows (``None``: any number >= 2).
    """

    max_inputs: ClassVar[int | None] = None

    def __new__(cls, *args: Any, **kwargs: Any) -> Fusion:
        # Python would name the private base whose __init__ it called and no valid option; this names the
        # class the user wrote, its options and the close match. (pickle and copy call __new__ bare.)
        if kwargs:
            check_option_names(cls, kwargs)
        return super().__new__(cls)

    def __init__(
        self,
        input_dims: Sequence[int],
        output_dim: int,
        *,
        device: torch.device | str | None = None,
        dtype: torch.dtype | None = None,
        **hyperparameters: Any,
    ) -> None:
        super().__init__()
        owner = type(self).__name__
        self.input_dims: tuple[int, ...] = check_input_dims(owner, input_dims, self.max_inputs)
        self.output_dim: int = check_positive_int(owner, "output_dim", output_dim)
        checked = self.check_hyperparameters(self.input_dims, self.output_dim, dict(hyperparameters))
        # device and dtype are where the subclass will allocate: refuse now what cannot fit there.
        check_fits(type(self), self.input_dims, self.output_dim, checked, device, dtype)
        self._hyperparameter_names = tuple(checked)
        for name, value in checked.items():
            setattr(self, name, value)

    # ----------------------------------------------------------------------------------- validation
    @classmethod
    def check_hyperparameters(
        cls, input_dims: tuple[int, ...], output_dim: int, hyperparameters: dict[str, Any]
    ) -> dict[str, Any]:
        """Validate the hyperparameters and return them normalised. Subclasses override this."""
        return hyperparameters

    @classmethod
    def hyperparameter_names(cls) -> tuple[str, ...]:
        """The keyword-only constructor arguments, ``device`` and ``dtype`` excepted."""
        parameters = inspect.signature(cls.__init__).parameters.values()
        return tuple(p.name for p in parameters if p.kind is p.KEYWORD_ONLY and p.name not in _FACTORY_KWARGS)

    @classmethod
    def resolve_hyperparameters(
        cls, input_dims: Sequence[int], output_dim: int, **hyperparameters: Any
    ) -> tuple[tuple[int, ...], int, dict[str, Any]]:
        """Fill in defaults and validate, exactly as the constructor would, without building anything."""
        owner = cls.__name__
        names = cls.hyperparameter_names()
        unknown = sorted(set(hyperparameters) - set(names))
        if unknown:
            raise TypeError(_unknown_options_message(owner, unknown, names))
        signature = inspect.signature(cls.__init__).parameters
        resolved = {name: hyperparameters.get(name, signature[name].default) for name in names}
        dims = check_input_dims(owner, input_dims, cls.max_inputs)
        out = check_positive_int(owner, "output_dim", output_dim)
        return dims, out, cls.check_hyperparameters(dims, out, resolved)

    # -------------------------------------------------------------------------------------- forward
    def check_inputs(self, inputs: Sequence[Any]) -> None:
        """Raise ``ValueError``/``TypeError`` unless ``inputs`` match ``input_dims``."""
        owner = type(self).__name__
        if len(inputs) != len(self.input_dims):
            raise ValueError(
                f"{owner}: expected {len(self.input_dims)} inputs (input_dims={list(self.input_dims)}), "
                f"got {len(inputs)}"
            )
        # This runs on every call: one pass, and broadcast_shapes only when the leading dims differ.
        first: tuple[int, ...] | None = None
        same = True
        for index, (x, dim) in enumerate(zip(inputs, self.input_dims)):
            if not isinstance(x, Tensor):
                raise TypeError(f"{owner}: input {index} must be a Tensor, got {type(x).__name__}")
            shape = x.shape
            if not shape or shape[-1] != dim:
                raise ValueError(
                    f"{owner}: input {index} must have last dimension {dim} (input_dims[{index}]), "
                    f"got shape {tuple(shape)}"
                )
            if first is None:
                first = shape[:-1]
            elif same and shape[:-1] != first:
                same = False
        if same:
            return
        leading = [x.shape[:-1] for x in inputs]
        try:
            torch.broadcast_shapes(*leading)
        except RuntimeError:
            raise ValueError(
                f"{owner}: the leading dims of the inputs must broadcast, got shapes "
                f"{[tuple(x.shape) for x in inputs]}"
            ) from None

    def forward(self, *inputs: Tensor | Sequence[Tensor]) -> Tensor:
        """Check the inputs, then fuse them: ``(*, input_dims[i])`` for each i -> ``(*, output_dim)``.

        ``fusion(x, y)`` and ``fusion([x, y])`` are the same call: block.bootstrap.pytorch and MMF models
        pass their fusion one list of inputs.
        """
        if len(inputs) == 1 and isinstance(inputs[0], (list, tuple)):
            inputs = tuple(inputs[0])
        self.check_inputs(inputs)
        return self.fusion_forward(*inputs)  # type: ignore[arg-type]

    def fusion_forward(self, *inputs: Tensor) -> Tensor:
        """The fusion itself, on inputs that `check_inputs` accepted. Subclasses implement it."""
        raise NotImplementedError(f"{type(self).__name__} must implement fusion_forward")

    # ---------------------------------------------------------------------------- torch conventions
    def reset_parameters(self) -> None:
        """Re-initialise every parameter and buffer of the fusion, as at construction."""
        for module in self.modules():
            reset = getattr(module, "reset_parameters", None)
            if module is not self and callable(reset):
                reset()

    def extra_repr(self) -> str:
        items = [f"input_dims={self.input_dims}", f"output_dim={self.output_dim}"]
        items += [f"{name}={getattr(self, name)!r}" for name in self._hyperparameter_names]
        return ", ".join(items)

    def hyperparameters(self) -> dict[str, Any]:
        """The validated hyperparameters the fusion was built with, by name (sizes excepted)."""
        return {name: getattr(self, name) for name in self._hyperparameter_names}

    def config(self) -> dict[str, Any]:
        """A JSON-safe dict that ``fusionlib.create(**config)`` turns back into this fusion."""
        from ._registry import registered_name

        hyperparameters = {name: _json_safe(value) for name, value in self.hyperparameters().items()}
        return {
            "name": registered_name(type(self)),
            "input_dims": list(self.input_dims),
            "output_dim": self.output_dim,
            **hyperparameters,
        }

    # ------------------------------------------------------------------------------------ analytics
    @classmethod
    def num_parameters(cls, input_dims: Sequence[int], output_dim: int, **hyperparameters: Any) -> int:
        """Closed-form count of the trainable parameters (shared weights once), without building."""
        raise NotImplementedError(f"{cls.__name__} does not define num_parameters")

    @classmethod
    def flops(cls, input_dims: Sequence[int], output_dim: int, batch: int = 1, **hyperparameters: Any) -> int:
        """Closed-form forward FLOPs for ``batch`` rows: 2 per multiply-accumulate of a contraction."""
        raise NotImplementedError(f"{cls.__name__} does not define flops")


def _constructor_options(cls: type[Fusion]) -> tuple[tuple[str, ...], bool]:
    """The keyword names ``cls(...)`` accepts, and whether it takes any (``**kwargs``)."""
    parameters = list(inspect.signature(cls.__init__).parameters.values())[1:]
    names = tuple(p.name for p in parameters if p.kind in (p.KEYWORD_ONLY, p.POSITIONAL_OR_KEYWORD))
    return names, any(p.kind is p.VAR_KEYWORD for p in parameters)


def check_option_names(cls: type[Fusion], kwargs: Mapping[str, Any]) -> None:
    """``TypeError`` naming ``cls``, the unknown keywords, the close matches and every valid option."""
    names, any_keyword = _constructor_options(cls)
    unknown = [name for name in kwargs if name not in names]
    if unknown and not any_keyword:
        raise TypeError(_unknown_options_message(cls.__name__, unknown, names))


def _unknown_options_message(owner: str, unknown: Sequence[str], names: Sequence[str]) -> str:
    hints = []
    for name in unknown:
        close = difflib.get_close_matches(name, names, n=1, cutoff=0.6)
        hints.append(f"{name!r} (did you mean {close[0]!r}?)" if close else repr(name))
    plural = "s" if len(unknown) > 1 else ""
    return f"{owner}: unknown option{plural} {', '.join(hints)}; {owner} takes {', '.join(names)}"


def _json_safe(value: Any) -> Any:
    """Tuples as lists, numpy and tensor scalars and arrays as plain numbers and lists (``.tolist()``)."""
    if isinstance(value, (tuple, list)):
        return [_json_safe(item) for item in value]
    if isinstance(value, Mapping):
        return {str(key): _json_safe(item) for key, item in value.items()}
    if not isinstance(value, (str, bytes)) and callable(getattr(value, "tolist", None)):
        return _json_safe(value.tolist())
    return value
