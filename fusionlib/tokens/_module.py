"""What every token module shares: a JSON-safe config that rebuilds it, a repr of its options, and a
scorer given by registry name or as a built fusion."""

from __future__ import annotations

import inspect
from collections.abc import Callable, Iterator, Mapping, Sequence
from typing import Any, ClassVar

import torch
from torch import Tensor, nn

from .._base import Fusion
from .._config import json_safe
from .._frames import own_method
from .._input_checks import labelled_dtype_mismatch
from .._registry import create
from ._dropout import drop_tokens

__all__ = ["TokenModule", "from_config"]


class TokenModule(nn.Module):
    """Base of the token modules. A subclass calls `_record` with its constructor's options, once they
    are validated; `config` returns them and `from_config` (or ``type(module)(**options)``) rebuilds it."""

    classes: ClassVar[dict[str, type[TokenModule]]] = {}
    _options: dict[str, Any]
    token_dropout: float = 0.0

    def __init_subclass__(cls, **kwargs: Any) -> None:
        super().__init_subclass__(**kwargs)
        own_method(cls, "__call__")  # each module's compiled variants of its own (`fusionlib._frames`)
        if not cls.__name__.startswith("_"):
            TokenModule.classes[cls.__name__] = cls

    def __call__(self, *args: Any, **kwargs: Any) -> Any:
        try:  # free when nothing is raised (Python 3.11); the dtype check runs only after a failure
            return super().__call__(*args, **kwargs)
        except (RuntimeError, TypeError) as error:  # TypeError: an inner module's or fusion's own check
            mismatch = labelled_dtype_mismatch(self, self._token_arguments(args, kwargs), "token module")
            if mismatch is None:
                raise
            raise TypeError(mismatch) from error

    def _token_arguments(self, args: tuple[Any, ...], kwargs: dict[str, Any]) -> Iterator[tuple[str, Any]]:
        """The token sets of a call, by the names ``forward`` gives them (masks and lengths left out)."""
        try:
            bound = inspect.signature(self.forward).bind(*args, **kwargs)
        except TypeError:
            return
        for name, value in bound.arguments.items():
            if "mask" in name or "lengths" in name:
                continue
            if isinstance(value, tuple) and name in _variadic(self.forward):
                yield from ((f"{name}[{i}]", item) for i, item in enumerate(value))
            else:
                yield name, value

    def _record(self, **options: Any) -> None:
        self._options = options

    def config(self) -> dict[str, Any]:
        """``{"name": <class name>, **options}``, JSON-safe; `fusionlib.tokens.from_config` rebuilds the
        module (with fresh weights: the weights travel in the ``state_dict``)."""
        options = {key: _config_value(value) for key, value in self._options.items()}
        return {"name": type(self).__name__, **options}

    def kept_tokens(
        self, mask: Tensor | None, leading: Sequence[int], count: int, device: torch.device
    ) -> Tensor | None:
        """The tokens attention may read: ``mask`` itself, or in training with ``token_dropout`` a
        ``(*, count)`` draw of it (`fusionlib.tokens._dropout`), over ``leading`` and the mask's own
        leading dims broadcast, so that each sample draws its own."""
        if not (self.training and self.token_dropout):
            return mask
        if mask is not None:
            leading = torch.broadcast_shapes(tuple(leading), mask.shape[:-1])
        return drop_tokens(mask, self.token_dropout, leading, count, device)

    def extra_repr(self) -> str:
        return ", ".join(f"{key}={_config_value(value)!r}" for key, value in self._options.items())


def _variadic(function: Callable[..., Any]) -> set[str]:
    return {
        name
        for name, parameter in inspect.signature(function).parameters.items()
        if parameter.kind is inspect.Parameter.VAR_POSITIONAL
    }


def from_config(config: Mapping[str, Any]) -> TokenModule:
    """The token module that ``config`` (from ``module.config()``) describes."""
    if not isinstance(config, Mapping) or "name" not in config:
        raise TypeError(f"from_config: config must be a mapping with a 'name', got {config!r}")
    name = config["name"]
    cls = TokenModule.classes.get(name)
    if cls is None:
        known = ", ".join(sorted(TokenModule.classes))
        raise ValueError(f"from_config: unknown token module {name!r}; known: {known}")
    return cls(**{key: value for key, value in config.items() if key != "name"})


def build_scorer(owner: str, scorer: str | Mapping[str, Any] | Fusion, input_dims: tuple[int, int],
                 output_dim: int, options: Mapping[str, Any]) -> Fusion:  # fmt: skip
    """A fusion scoring ``(x, y)`` pairs with ``output_dim`` scores: by registry name (built with
    ``options``), from a fusion's config, or a built fusion, whose sizes must then match."""
    if isinstance(scorer, Fusion):
        if options:
            raise ValueError(
                f"{owner}: scorer_options apply to a scorer given by name, not to a built fusion"
            )
        fusion = scorer
    elif isinstance(scorer, Mapping):
        fusion = create(**scorer)
    elif isinstance(scorer, str):
        fusion = create(scorer, input_dims, output_dim, **options)
    else:
        raise TypeError(
            f"{owner}: scorer must be a registry name, a fusion's config or a built fusion, got "
            f"{type(scorer).__name__}"
        )
    if tuple(fusion.input_dims) != input_dims or fusion.output_dim != output_dim:
        raise ValueError(
            f"{owner}: the scorer must take input_dims={input_dims} and give output_dim={output_dim}, got "
            f"input_dims={tuple(fusion.input_dims)}, output_dim={fusion.output_dim}"
        )
    return fusion


def _config_value(value: Any) -> Any:
    return value.config() if isinstance(value, Fusion) else json_safe(value)
