"""What happens when a fusion class is created: its declared options become its constructor.

`declare` runs once per class (from ``Fusion.__init_subclass__``): it collects the `fusionlib.options`
the class and its bases declare, checks their roles (`fusionlib._roles`), records which slot each role
fills, builds ``__init__``'s signature and the docstring's ``Args:`` from them, and checks that the class
says which kind of fusion it is (a skeleton fusion writes ``merge``; a free-form one, declared
``free_form=True``, writes ``fusion_forward``). `FusionMeta` tells type checkers the same thing
(`typing.dataclass_transform`): ``fl.Block(..., mm_dimm=8)`` is an error in the editor.
"""

from __future__ import annotations

import difflib
import inspect
from collections.abc import Callable, Mapping, Sequence
from typing import Any, dataclass_transform

from . import options as declared_options
from ._roles import ROLES, looks_like_a_slot
from ._warnings import deprecated
from .options import Built, Option

__all__ = [
    "ABSENT_KWARGS",
    "FACTORY_KWARGS",
    "FusionMeta",
    "argument",
    "check_option_names",
    "declare",
    "declared_values",
    "unknown_options_message",
]

FACTORY_KWARGS = ("device", "dtype")
ABSENT_KWARGS = ("missing_inputs", "modality_dropout")


def argument(
    *, default: Any = None, kw_only: bool = True, init: bool = True, alias: str | None = None
) -> Any:
    """A constructor argument of `Fusion` itself, as type checkers read it (never evaluated at run time);
    ``alias``: the argument's name, where the attribute of the field's name has another type."""
    return default


@dataclass_transform(
    kw_only_default=True,
    field_specifiers=(
        Option,
        argument,
        declared_options.size,
        declared_options.sizes,
        declared_options.flag,
        declared_options.probability,
        declared_options.activation,
        declared_options.choice,
        declared_options.value,
        declared_options.built,
    ),
)
class FusionMeta(type):
    """The metaclass of `Fusion`: only for type checkers, which build each class's constructor from its
    annotated options as they would a dataclass's. Creating a class runs `declare` all the same."""


def declare(cls: Any, free_form: bool | None, base_init: Callable[..., None]) -> None:
    """Collect, check and install the options of a new fusion class ``cls`` (``base_init``: the
    constructor its generated ``__init__`` calls, `Fusion`'s)."""
    if free_form is not None:
        cls.free_form = free_form
    own: dict[str, Option] = {}
    for name, value in list(vars(cls).items()):
        if isinstance(value, Built):
            delattr(cls, name)  # set on each instance; a class attribute would shadow the submodule
        elif isinstance(value, Option):
            own[name] = value
            # The value lives on each instance; a class attribute would shadow a submodule or parameter
            # of the same name (Bilinear's ``bias``).
            delattr(cls, name)
    inherited: dict[str, Option] = {}
    for base in cls.__bases__:
        inherited.update(getattr(base, "options", {}))
    _check_roles(cls, own)
    cls.options = {**inherited, **own}
    cls.slots = _slots(cls.options)
    _check_kind(cls, free_form)
    for name, hook in (("num_parameters", "closed_form_parameters"), ("flops", "closed_form_flops")):
        if name in vars(cls):
            _wrap_count(cls, name, hook)
    if cls.options and "__init__" not in vars(cls):
        cls.__init__ = _declared_init(cls, cls.options, base_init)
        cls.__doc__ = _with_options_section(cls.__doc__, cls.options, cls.max_inputs)


def _check_roles(cls: type, own: Mapping[str, Option]) -> None:
    """Each role's option has the role's name; an option without a declared role gets the role its
    name is the name of (with a warning: 0.1 read slots by name), or is refused if named like a slot."""
    owner = cls.__qualname__
    for name, option in own.items():
        if option.roles is None:
            option.roles = _inferred_roles(owner, name)
        for role in option.roles:
            expected = ROLES[role].option
            if name != expected:
                raise TypeError(
                    f"{owner}: the option {name!r} has the role {role!r}, which every fusion names "
                    f"{expected!r}; declare it as {expected!r}"
                )


def _inferred_roles(owner: str, name: str) -> tuple[str, ...]:
    named = tuple(role.name for role in ROLES.values() if role.option == name)
    if named:
        declaration = repr(named[0]) if len(named) == 1 else repr(named)
        deprecated(
            f"{owner}: the option {name!r} declares no role; it fills {declaration} as its name says. "
            f"Declare role={declaration} (or role=() for an option of the fusion's own): the skeleton "
            "reads roles, and will stop reading names"
        )
        return named
    if looks_like_a_slot(name):
        close = difflib.get_close_matches(name, [role.option for role in ROLES.values()], n=1)
        hint = f" (did you mean {close[0]!r}?)" if close else ""
        raise TypeError(
            f"{owner}: the option {name!r} is named like a dropout or activation slot but declares no "
            f"role{hint}; name it after a role and give it role= (one of {', '.join(ROLES)}), or "
            "role=() if the fusion applies it itself"
        )
    return ()


def _slots(declared: Mapping[str, Option]) -> dict[str, str]:
    """Each role the class's options fill -> the option's name (one per role: a role has one name)."""
    return {role: name for name, option in declared.items() for role in option.roles or ()}


def _check_kind(cls: Any, free_form: bool | None) -> None:
    """A free-form fusion writes ``fusion_forward`` and applies its own options; a skeleton fusion does
    not write ``fusion_forward`` (the skeleton's stages would not run around it)."""
    owner = cls.__qualname__
    if "fusion_forward" in vars(cls) and not cls.free_form:
        if free_form is False:
            raise TypeError(
                f"{owner} writes fusion_forward, which replaces the skeleton's stages: declare it "
                f"class {cls.__name__}(..., free_form=True), or write merge instead"
            )
        deprecated(
            f"{owner} writes fusion_forward without declaring class {cls.__name__}(..., free_form=True); "
            "it is taken as free-form (the skeleton's stages are not built), as in fusionlib 0.1"
        )
        cls.free_form = True
        return  # 0.1 applied no slot to such a fusion: its options are left as they were
    by_skeleton = sorted(role for role in cls.slots if ROLES[role].by_skeleton)
    if cls.free_form and by_skeleton:
        raise TypeError(
            f"{owner}: a free-form fusion runs none of the skeleton's stages, so the roles "
            f"{', '.join(map(repr, by_skeleton))} of its options would never apply; apply them in "
            "fusion_forward under options of role=(), or write merge instead"
        )


def _wrap_count(cls: Any, name: str, hook: str) -> None:
    """A ``num_parameters`` or ``flops`` written whole (fusionlib 0.1), kept working: it is given the
    options without ``missing_inputs``/``modality_dropout``, and the placeholders are counted for it."""
    deprecated(
        f"{cls.__qualname__} defines {name}; define the classmethod {hook}(dims, out, hp"
        f"{', batch' if name == 'flops' else ''}) instead: the options arrive resolved and checked"
    )
    function = vars(cls)[name].__func__

    def counted(owner: Any, input_dims: Sequence[int], output_dim: int, *args: Any, **options: Any) -> int:
        missing = options.pop("missing_inputs", False)
        options.pop("modality_dropout", None)
        value: int = function(owner, input_dims, output_dim, *args, **options)
        return value + (
            owner.placeholder_parameters(input_dims) if name == "num_parameters" and missing else 0
        )

    counted.__doc__ = function.__doc__
    setattr(cls, name, classmethod(counted))


def _annotation(cls: type, name: str) -> Any:
    """The annotation an option is declared with (its text, under postponed evaluation), from the class
    that declares it; `inspect.Parameter.empty` where it has none."""
    for klass in cls.__mro__:
        annotations = inspect.get_annotations(klass)
        if name in annotations:
            return annotations[name]
    return inspect.Parameter.empty


def _declared_init(
    cls: type, declared: Mapping[str, Option], base_init: Callable[..., None]
) -> Callable[..., None]:
    """``cls.__init__``: `Fusion.__init__` under the signature the options make, ``(self, input_dims,
    output_dim, *, <options>, device=None, dtype=None)``, which help(), IDEs and the API reference show."""

    def __init__(
        self: Any, input_dims: Sequence[int] | Mapping[str, int], output_dim: int, **kwargs: Any
    ) -> None:
        base_init(self, input_dims, output_dim, **kwargs)

    positional = inspect.Parameter.POSITIONAL_OR_KEYWORD
    keyword = inspect.Parameter.KEYWORD_ONLY
    parameters = [
        inspect.Parameter("self", positional),
        inspect.Parameter("input_dims", positional, annotation="Sequence[int] | Mapping[str, int]"),
        inspect.Parameter("output_dim", positional, annotation="int"),
        *(
            inspect.Parameter(name, keyword, default=option.default, annotation=_annotation(cls, name))
            for name, option in declared.items()
        ),
        inspect.Parameter("missing_inputs", keyword, default=False, annotation="bool"),
        inspect.Parameter("modality_dropout", keyword, default=0.0, annotation="float"),
        inspect.Parameter("device", keyword, default=None, annotation="torch.device | str | None"),
        inspect.Parameter("dtype", keyword, default=None, annotation="torch.dtype | None"),
    ]
    __init__.__signature__ = inspect.Signature(parameters, return_annotation=None)  # type: ignore[attr-defined]
    __init__.__qualname__ = f"{cls.__qualname__}.__init__"
    __init__.__module__ = cls.__module__
    return __init__


def _with_options_section(
    doc: str | None, declared: Mapping[str, Option], max_inputs: int | None
) -> str | None:
    """The class docstring with an ``Args:`` section made from the options, before ``Shape:`` (if it has
    no ``Args:`` of its own): each option's line and default, written once where it is declared."""
    if doc is None or "\n    Args:\n" in doc:
        return doc
    lines = [
        "    Args:",
        f"        input_dims: last dimension of each input ({_input_count(max_inputs)}), or ``{{name: size}}``"
        " to take the inputs by name.",
        "        output_dim: last dimension of the output.",
    ]
    lines += [
        f"        {name}: {option.doc} (default ``{option.default!r}``)." for name, option in declared.items()
    ]
    lines += [
        "        missing_inputs: accept absent inputs (``None``, ``present=``); see `Fusion.fuse_absent`.",
        "        modality_dropout: in training, each input of each sample made absent with this probability.",
        "        device: where to allocate the parameters.",
        "        dtype: their dtype.",
        "",
    ]
    section = "\n".join(lines) + "\n"
    for marker in ("\n    Shape:\n", "\n    Attributes:\n", "\n    Examples:\n"):
        if marker in doc:
            return doc.replace(marker, "\n" + section + marker.lstrip("\n"), 1)
    return doc.rstrip() + "\n\n" + section


def _input_count(max_inputs: int | None) -> str:
    return "two or more" if max_inputs is None else f"two to {max_inputs}" if max_inputs > 2 else "two"


def declared_values(cls: Any, given: Mapping[str, Any]) -> dict[str, Any]:
    """Every declared option of ``cls``: renamed ones moved (with a warning), defaults filled, each checked."""
    owner = cls.__name__
    values = dict(given)
    for name, option in cls.options.items():
        for old in option.renamed_from:
            if old not in values:
                continue
            if name in values:
                raise TypeError(f"{owner}: {old!r} is the former name of {name!r}; give only {name!r}")
            deprecated(f"{owner}: the option {old!r} is now called {name!r}")
            values[name] = values.pop(old)
    return {
        name: option.validate(owner, values.get(name, option.default)) for name, option in cls.options.items()
    }


def constructor_options(cls: Any) -> tuple[tuple[str, ...], bool]:
    """The keyword names ``cls(...)`` accepts, and whether it takes any (``**kwargs``)."""
    if cls.options and "__init__" not in vars(cls):
        return ("input_dims", "output_dim", *cls.options, *ABSENT_KWARGS, *FACTORY_KWARGS), False
    parameters = list(inspect.signature(cls.__init__).parameters.values())[1:]
    names = tuple(p.name for p in parameters if p.kind in (p.KEYWORD_ONLY, p.POSITIONAL_OR_KEYWORD))
    return names, any(p.kind is p.VAR_KEYWORD for p in parameters)


def renamed_options(cls: Any) -> set[str]:
    """The former names of ``cls``'s options (accepted with a warning)."""
    return {old for option in cls.options.values() for old in option.renamed_from}


def check_option_names(cls: Any, kwargs: Mapping[str, Any]) -> None:
    """``TypeError`` naming ``cls``, the unknown keywords, the close matches and every valid option."""
    names, any_keyword = constructor_options(cls)
    renamed = renamed_options(cls)
    unknown = [name for name in kwargs if name not in names and name not in renamed]
    if unknown and not any_keyword:
        raise TypeError(unknown_options_message(cls.__name__, unknown, names))


def unknown_options_message(owner: str, unknown: Sequence[str], names: Sequence[str]) -> str:
    hints = []
    for name in unknown:
        close = difflib.get_close_matches(name, names, n=1, cutoff=0.6)
        hints.append(f"{name!r} (did you mean {close[0]!r}?)" if close else repr(name))
    plural = "s" if len(unknown) > 1 else ""
    return f"{owner}: unknown option{plural} {', '.join(hints)}; {owner} takes {', '.join(names)}"
