r"""Hyperparameters declared once, as class attributes of a fusion.

A fusion lists its options in its class body; `fusionlib.Fusion` collects them, builds the constructor's
signature from them, fills in the defaults, validates every value and stores it as an attribute::

    class GatedSum(fusionlib.Fusion):
        mm_dim: int = options.size(
            default=64, doc="width of the projections", role=("projection_width", "merged_width")
        )
        normalize: bool = options.flag(default=False, doc="power normalisation", role="normalization")

Each constructor here returns an `Option` (typed ``Any`` so that ``mm_dim: int = options.size(...)``
type-checks, as ``dataclasses.field`` does). Pass ``default=`` and ``doc=`` by keyword: a type checker
reads ``default=`` as the constructor argument's default (`typing.dataclass_transform`; given by
position, the argument reads as required), and then ``fl.Block(..., mm_dim="wide")`` and ``mm_dimm=``
are errors in the editor, not at run time.

``role`` says which slot of the skeleton an option fills (`ROLES`: ``"input_dropout"``,
``"projection_width"``...): the skeleton reads roles, never names, and an option named like a slot
(``dropout_*``, ``activ_*``) without one is refused when the class is created. ``examples`` are the
small values the test suite and `fusionlib.testing.fusion_hyperparameters` draw from; ``renamed_from``
lists former names, still accepted with a ``FutureWarning``.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from typing import Any, Literal

from . import _validation as check
from ._roles import ROLES, Role, RoleName
from .layers import ACTIVATIONS

__all__ = [
    "ROLES",
    "Built",
    "Option",
    "Role",
    "activation",
    "built",
    "choice",
    "flag",
    "probability",
    "size",
    "sizes",
    "value",
]

Roles = RoleName | Sequence[RoleName] | None
"""One role, several (``mm_dim`` is often both widths), ``()`` for none, or ``None``: not declared."""

Check = Callable[[str, str, Any], Any]
"""``(owner, name, value) -> normalised value``, raising ``TypeError``/``ValueError`` naming all three."""


@dataclass
class Option:
    """One keyword-only hyperparameter: its default, its check, its documentation and test values.

    Attributes:
        default: the value when the argument is not given.
        doc: one line for the options table of the documentation.
        check: validates and normalises a value.
        examples: small valid values for tests and hypothesis strategies.
        renamed_from: former names, accepted with a ``FutureWarning``.
        roles: the skeleton slots the option fills (keys of `ROLES`); ``()``: the fusion's own option;
            ``None``: not declared (the class's creation infers it from a role's name, with a warning).
        name: the attribute name, set when the class is created.
    """

    default: Any
    doc: str
    check: Check
    examples: tuple[Any, ...]
    renamed_from: tuple[str, ...] = ()
    roles: tuple[str, ...] | None = None
    name: str = field(default="", init=False)

    def __post_init__(self) -> None:
        unknown = [role for role in self.roles or () if role not in ROLES]
        if unknown:
            raise ValueError(
                f"option roles must be among {', '.join(ROLES)}; got {', '.join(map(repr, unknown))}"
            )

    def __set_name__(self, owner: type, name: str) -> None:
        self.name = name

    def validate(self, owner: str, value: Any) -> Any:
        """The checked, normalised ``value`` (the default is checked as any other value)."""
        return self.check(owner, self.name, value)


def _roles(role: Roles) -> tuple[str, ...] | None:
    if role is None:
        return None
    return (role,) if isinstance(role, str) else tuple(role)


def size(
    default: int,
    doc: str,
    *,
    examples: Iterable[int] = range(1, 9),
    role: Roles = None,
    renamed_from: Sequence[str] = (),
) -> Any:
    """A positive integer (``mm_dim``, ``rank``, ``chunks``...)."""
    return Option(default, doc, check.check_positive_int, tuple(examples), tuple(renamed_from), _roles(role))


def optional_size(
    doc: str,
    *,
    examples: Iterable[int | None] = (None, 8),
    role: Roles = None,
    renamed_from: Sequence[str] = (),
) -> Any:
    """A positive integer, or ``None`` (the default) for a size the fusion derives (``doc`` says how)."""

    def check_optional(owner: str, name: str, value: Any) -> int | None:
        return None if value is None else check.check_positive_int(owner, name, value)

    return Option(None, doc, check_optional, tuple(examples), tuple(renamed_from), _roles(role))


def sizes(
    default: Sequence[int],
    doc: str,
    *,
    examples: Iterable[Sequence[int]] = ((), (4,), (6, 3)),
    role: Roles = None,
    renamed_from: Sequence[str] = (),
) -> Any:
    """A sequence of positive integers, stored as a tuple (hidden widths)."""
    examples = tuple(tuple(e) for e in examples)
    return Option(tuple(default), doc, check.check_dims, examples, tuple(renamed_from), _roles(role))


def flag(default: bool, doc: str, *, role: Roles = None, renamed_from: Sequence[str] = ()) -> Any:
    """A bool (``numpy.bool_`` accepted)."""
    return Option(default, doc, check.check_bool, (False, True), tuple(renamed_from), _roles(role))


def probability(default: float, doc: str, *, role: Roles = None, renamed_from: Sequence[str] = ()) -> Any:
    """A float in [0, 1): a dropout probability."""
    return Option(default, doc, check.check_probability, (0.0, 0.1), tuple(renamed_from), _roles(role))


def activation(default: str | None, doc: str, *, role: Roles = None, renamed_from: Sequence[str] = ()) -> Any:
    """``None`` or the name of an elementwise activation of ``torch.nn.functional`` (`fusionlib.layers`)."""

    def check_name(owner: str, name: str, value: Any) -> str | None:
        return check.check_activation(owner, name, value, tuple(ACTIVATIONS))

    return Option(default, doc, check_name, (None, "relu", "tanh"), tuple(renamed_from), _roles(role))


def choice(
    default: str,
    choices: Sequence[str],
    doc: str,
    *,
    role: Roles = None,
    renamed_from: Sequence[str] = (),
) -> Any:
    """One of a fixed set of strings."""
    allowed = tuple(choices)

    def check_choice(owner: str, name: str, value: Any) -> str:
        return check.check_choice(owner, name, value, allowed)

    return Option(default, doc, check_choice, allowed, tuple(renamed_from), _roles(role))


def value(
    default: Any,
    doc: str,
    *,
    check: Check,
    examples: Iterable[Any],
    role: Roles = None,
    renamed_from: Sequence[str] = (),
) -> Any:
    """Any other kind of value, with its own ``check(owner, name, value)``."""
    return Option(default, doc, check, tuple(examples), tuple(renamed_from), _roles(role))


class Built:
    """The marker `built` returns: removed from the class when it is created (the attribute is set by
    ``build`` or the skeleton on each instance)."""


def built(*, init: Literal[False] = False) -> Any:
    """A submodule or tensor the fusion builds, annotated in the class body for its type::

        projections: InputProjections = options.built()

    Type checkers read the annotation as the attribute's type and not as a constructor argument (a bare
    annotation would be one, required, under `typing.dataclass_transform`)."""
    return Built()
