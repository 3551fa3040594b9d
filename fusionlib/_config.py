"""A fusion as a JSON-safe dict, which ``fusionlib.create(**config)`` turns back into the fusion."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

__all__ = ["fusion_config", "json_safe"]


def fusion_config(
    cls: type,
    input_dims: Sequence[int] | Mapping[str, int],
    output_dim: int,
    hyperparameters: Mapping[str, Any],
) -> dict[str, Any]:
    """``{"name": <registry name>, "input_dims": [...] or {name: size}, "output_dim": ...,
    **hyperparameters}``; a class that is not registered (`fusionlib.register` sets ``registry_name`` on
    it) has no config."""
    name = vars(cls).get("registry_name")
    if name is None:
        raise ValueError(
            f"{cls.__qualname__} is not registered; decorate it with @fusionlib.register(name) "
            "to give it a config() that fusionlib.create can rebuild"
        )
    return {
        "name": name,
        "input_dims": dict(input_dims) if isinstance(input_dims, Mapping) else list(input_dims),
        "output_dim": output_dim,
        **{key: json_safe(value) for key, value in hyperparameters.items()},
    }


def json_safe(value: Any) -> Any:
    """Tuples as lists, numpy and tensor scalars and arrays as plain numbers and lists (``.tolist()``)."""
    if isinstance(value, (tuple, list)):
        return [json_safe(item) for item in value]
    if isinstance(value, Mapping):
        return {str(key): json_safe(item) for key, item in value.items()}
    if not isinstance(value, (str, bytes)) and callable(getattr(value, "tolist", None)):
        return json_safe(value.tolist())
    return value
