"""The base class of every fusion, and the skeleton most of them fill in.

A fusion computes ``inputs -> projections -> merge -> normalisation -> output layer``. `Fusion` owns
everything but the merge: the sizes, the input checks, the hyperparameters (declared once with
`fusionlib.options`), the shared stages and their dropout and activation slots, config, repr and the
registry's view of the class. A fusion declares its options and writes `Fusion.merge`; see the
"Adding a fusion" page of the documentation.
"""

from __future__ import annotations

import difflib
import functools
import inspect
from collections.abc import Mapping, Sequence
from typing import Any, ClassVar

import torch
from torch import Tensor, nn

from ._memory import check_fits
from ._missing import column, drop_inputs, presence
from ._validation import check_bool, check_dtype, check_input_dims, check_positive_int, check_probability
from ._warnings import warn_at_user_code
from .functional import power_normalize
from .layers import InputProjections, activation, dropout
from .options import Option

__all__ = ["Fusion"]

_FACTORY_KWARGS = ("device", "dtype")
_ABSENT_KWARGS = ("missing_inputs", "modality_dropout")


class Fusion(nn.Module):
    r"""Base class of the fusions: ``Fusion(input_dims, output_dim, *, <hyperparameters>)``.

    A fusion maps ``n`` inputs ``x_i`` of shape ``(*, input_dims[i])`` to ``(*, output_dim)``,
    broadcasting the leading dims by torch's rules:

    $$y = \mathrm{out}\Big(\mathrm{norm}\big(\mathrm{merge}(\mathrm{drop}(\sigma(W_1 x_1 + b_1)),
    \dots, \mathrm{drop}(\sigma(W_n x_n + b_n)))\big)\Big)$$

    A subclass fills the skeleton in:

    - declares its hyperparameters as class attributes made by `fusionlib.options` (the constructor's
      keyword-only arguments, validated and stored as attributes of the same name);
    - ``projection_width()``: the width each input is projected to; ``merged_width()``: the width of the
      merge's output, which an output layer ``linear_out`` maps to ``output_dim``. Both default to the
      option ``mm_dim`` where the fusion declares one; ``None`` (the default without it): no
      projection, no output layer;
    - ``build(device=, dtype=)``: the merge's own parameters; ``merge(projected)``: its math;
    - the slot options it declares (``shared``, ``bias``, ``activ_input``, ``dropout_input``, ``normalize``,
      ``dropout_pre_lin``, ``activ_output``, ``dropout_output``) are applied by the skeleton where they
      belong; ``normalization(fused)`` may be overridden where the merge normalises itself.

    A fusion that does not fit the skeleton overrides `fusion_forward` instead of `merge` (and builds its
    parameters in ``build`` all the same; the skeleton's stages are not built for it).

    Attributes:
        input_dims: the last dimension of each input, a tuple of ints.
        output_dim: the last dimension of the output.
        max_inputs: class attribute, the most inputs the math allows (``None``: any number >= 2).
        options: class attribute, the declared hyperparameters by name (`fusionlib.options.Option`).
        small_config: class attribute, a small valid ``create`` configuration (sizes included) that the
            test suite and the strategies build.
        benchmark_settings: class attribute, the hyperparameters of each `fusionlib.bench` preset
            (``"beef"``, ``"vqa"``), or the reason (a string) the fusion cannot run at that preset.
    """

    max_inputs: ClassVar[int | None] = None
    absent_inputs: ClassVar[str] = "a learned placeholder per input (zeros at first)"
    """What an absent input becomes under ``missing_inputs=True``; the docs' table lists it per fusion."""
    placeholder_inputs: ClassVar[tuple[int, ...] | None] = None
    """The inputs that get a learned placeholder under ``missing_inputs=True`` (``None``: all of them);
    an absent input without one is 0 in `fuse_absent`, unless the fusion overrides it."""
    options: ClassVar[dict[str, Option]] = {}
    small_config: ClassVar[dict[str, Any]] = {"input_dims": (6, 9), "output_dim": 5}
    benchmark_settings: ClassVar[dict[str, dict[str, Any] | str]] = {}

    # The skeleton's stages; a fusion without one has None there (its subclasses narrow the types).
    projections: InputProjections | None
    linear_out: nn.Linear | None

    def __init_subclass__(cls, **kwargs: Any) -> None:
        super().__init_subclass__(**kwargs)
        declared: dict[str, Option] = {}
        for base in cls.__bases__:
            declared.update(getattr(base, "options", {}))
        for name, value in list(vars(cls).items()):
            if isinstance(value, Option):
                declared[name] = value
                # The value lives on each instance; a class attribute would shadow a submodule or
                # parameter of the same name (Bilinear's ``bias``).
                delattr(cls, name)
        cls.options = declared
        for name in ("num_parameters", "flops"):
            if name in vars(cls):
                setattr(cls, name, classmethod(_absent_aware(vars(cls)[name].__func__, name)))
        if declared and "__init__" not in vars(cls):
            cls.__init__ = _declared_init(cls, declared)  # type: ignore[method-assign]
            cls.__doc__ = _with_options_section(cls.__doc__, declared, cls.max_inputs)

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
        missing_inputs: bool = False,
        modality_dropout: float = 0.0,
        device: torch.device | str | None = None,
        dtype: torch.dtype | None = None,
        **hyperparameters: Any,
    ) -> None:
        super().__init__()
        cls = type(self)
        owner = cls.__name__
        dtype = check_dtype(owner, dtype)
        self.input_dims: tuple[int, ...] = check_input_dims(owner, input_dims, self.max_inputs)
        self.output_dim: int = check_positive_int(owner, "output_dim", output_dim)
        self.missing_inputs: bool = check_bool(owner, "missing_inputs", missing_inputs)
        self.modality_dropout: float = check_probability(owner, "modality_dropout", modality_dropout)
        if self.modality_dropout and not self.missing_inputs:
            raise ValueError(
                f"{owner}: modality_dropout={self.modality_dropout} drops whole inputs, which needs "
                "missing_inputs=True"
            )
        given = _declared_values(cls, hyperparameters) if cls.options else dict(hyperparameters)
        checked = _checked(cls, self.input_dims, self.output_dim, given)
        # device and dtype are where the fusion will allocate: refuse now what cannot fit there.
        check_fits(cls, self.input_dims, self.output_dim, checked, device, dtype)
        self._hyperparameters: dict[str, Any] = dict(checked)
        for name, value in checked.items():
            setattr(self, name, value)
        if cls.fusion_forward is Fusion.fusion_forward:  # the skeleton's stages, for the skeleton's forward
            self._build_stages(device, dtype)
        self.build(device=device, dtype=dtype)
        if self.missing_inputs:
            self.placeholders = nn.ParameterDict(
                {
                    str(index): nn.Parameter(torch.zeros(self.input_dims[index], device=device, dtype=dtype))
                    for index in cls.placeholder_indices(len(self.input_dims))
                }
            )

    def _build_stages(self, device: torch.device | str | None, dtype: torch.dtype | None) -> None:
        # In this order (projections, output layer, then the merge's own parameters), a seed gives the
        # weights it gave before the skeleton existed.
        hp = self._hyperparameters
        width = self.projection_width()
        shared, bias = bool(hp.get("shared", False)), bool(hp.get("bias", True))
        self.projections = (
            None
            if width is None
            else InputProjections(
                self.input_dims, width, shared=shared, bias=bias, device=device, dtype=dtype
            )
        )
        merged = self.merged_width()
        self.linear_out = (
            None if merged is None else nn.Linear(merged, self.output_dim, device=device, dtype=dtype)
        )
        self.input_activation = activation(hp.get("activ_input"))
        self.input_dropout = dropout(hp.get("dropout_input", 0.0))
        self.pre_lin_dropout = dropout(hp.get("dropout_pre_lin", 0.0))
        self.output_activation = activation(hp.get("activ_output"))
        self.output_dropout = dropout(hp.get("dropout_output", 0.0))

    # ------------------------------------------------------------------------------------- skeleton
    def projection_width(self) -> int | None:
        """The width each input is projected to by its own ``nn.Linear``; ``None``: no projection.

        By default the option ``mm_dim`` where the fusion declares one (the field's name for the
        projected width), else ``None``."""
        return self._hyperparameters.get("mm_dim")

    def merged_width(self) -> int | None:
        """The width of `merge`'s output, mapped to ``output_dim`` by ``linear_out``; ``None``: no output
        layer, the merge's output is the fusion's. By default ``mm_dim``, as `projection_width`."""
        return self._hyperparameters.get("mm_dim")

    def build(self, *, device: torch.device | str | None, dtype: torch.dtype | None) -> None:
        """Create the merge's own parameters (the skeleton built the projections and output layer)."""

    def merge(self, projected: list[Tensor]) -> Tensor:
        """The fusion's math on the projected inputs: ``n x (*_i, width) -> (*, merged width)``."""
        raise NotImplementedError(f"{type(self).__name__} must implement merge (or fusion_forward)")

    def normalization(self, fused: Tensor) -> Tensor:
        """Between merge and output layer: power normalisation where the option ``normalize`` is on."""
        return power_normalize(fused) if self._hyperparameters.get("normalize") else fused

    # The fast path of every fusion is here, in the two stages. At batch 1 a call takes tens of
    # microseconds and each module call costs about 1.5 us, each nn.Module attribute read 0.3 us: so the
    # slots a fusion lacks are None rather than identity modules, submodules are read from _modules (fresh,
    # so a swapped or quantised layer is the one that runs), the projections' container is not called
    # (its linears are, hooks and all), and an activation runs as the torch function its module names.
    def input_stage(self, inputs: Sequence[Tensor]) -> list[Tensor]:
        """``projections -> activ_input -> dropout_input``, each where the fusion has it."""
        modules: dict[str, Any] = self._modules
        projections = modules.get("projections")
        if projections is None:
            projected = list(inputs)
        else:
            linears = list(projections._modules["linears"]._modules.values())
            if projections.shared:
                linears = linears[:1] * len(inputs)
            projected = [linear(x) for linear, x in zip(linears, inputs)]
        if (activation := modules.get("input_activation")) is not None:
            function = activation.function
            projected = [function(x) for x in projected]
        if (dropout := modules.get("input_dropout")) is not None:
            projected = [dropout(x) for x in projected]
        return projected

    def output_stage(self, fused: Tensor) -> Tensor:
        """``normalization -> dropout_pre_lin -> linear_out -> activ_output -> dropout_output``."""
        modules: dict[str, Any] = self._modules
        fused = self.normalization(fused)
        if (dropout := modules.get("pre_lin_dropout")) is not None:
            fused = dropout(fused)
        if (linear := modules.get("linear_out")) is not None:
            fused = linear(fused)
        if (activation := modules.get("output_activation")) is not None:
            fused = activation.function(fused)
        if (dropout := modules.get("output_dropout")) is not None:
            fused = dropout(fused)
        return fused

    # ----------------------------------------------------------------------------------- validation
    @classmethod
    def check_hyperparameters(
        cls, input_dims: tuple[int, ...], output_dim: int, hyperparameters: dict[str, Any]
    ) -> dict[str, Any]:
        """Checks between options and sizes (each declared option has been validated already); return
        the hyperparameters. Subclasses override this."""
        return hyperparameters

    @classmethod
    def hyperparameter_names(cls) -> tuple[str, ...]:
        """The keyword-only constructor arguments, ``device`` and ``dtype`` excepted."""
        if cls.options:
            return tuple(cls.options)
        parameters = inspect.signature(cls.__init__).parameters.values()
        return tuple(p.name for p in parameters if p.kind is p.KEYWORD_ONLY and p.name not in _FACTORY_KWARGS)

    @classmethod
    def required_output_dim(cls, input_dims: Sequence[int]) -> int | None:
        """The ``output_dim`` the math dictates for these inputs (FiLM: the first input's), else ``None``."""
        return None

    @classmethod
    def resolve_hyperparameters(
        cls, input_dims: Sequence[int], output_dim: int, **hyperparameters: Any
    ) -> tuple[tuple[int, ...], int, dict[str, Any]]:
        """Fill in defaults and validate, exactly as the constructor would, without building anything."""
        owner = cls.__name__
        if cls.options:
            check_option_names(cls, hyperparameters)
            resolved = _declared_values(cls, hyperparameters)
        else:
            names = cls.hyperparameter_names()
            unknown = sorted(set(hyperparameters) - set(names))
            if unknown:
                raise TypeError(_unknown_options_message(owner, unknown, names))
            signature = inspect.signature(cls.__init__).parameters
            resolved = {name: hyperparameters.get(name, signature[name].default) for name in names}
        dims = check_input_dims(owner, input_dims, cls.max_inputs)
        out = check_positive_int(owner, "output_dim", output_dim)
        return dims, out, _checked(cls, dims, out, resolved)

    # -------------------------------------------------------------------------------------- forward
    def check_inputs(self, inputs: Sequence[Any]) -> None:
        """Raise ``ValueError``/``TypeError`` unless ``inputs`` match ``input_dims``."""
        dims = self.input_dims
        if len(inputs) == 2 == len(dims):
            # The commonest call, two tensors with the same leading dims, in one expression: half the
            # cost of the loop in `check_each`, on every call. Anything else, valid or not, goes there.
            first, second = inputs
            if isinstance(first, Tensor) and isinstance(second, Tensor):
                a, b = first.shape, second.shape
                if a and b and a[-1] == dims[0] and b[-1] == dims[1] and a[:-1] == b[:-1]:
                    return
        self.check_each(inputs)

    def check_each(self, inputs: Sequence[Any]) -> None:
        """`check_inputs` input by input: the count, each input's type and last dimension, then whether
        the leading dims broadcast; each refusal names the input, the expected and the received value."""
        dims = self.input_dims
        if len(inputs) != len(dims):
            raise ValueError(
                f"{type(self).__name__}: expected {len(dims)} inputs (input_dims={list(dims)}), got {len(inputs)}"
            )
        # This runs on every call: one cheap pass; the messages and broadcast_shapes only when it fails.
        first = None
        same = True
        for x, dim in zip(inputs, dims):
            if not isinstance(x, Tensor):
                self._raise_input_error(inputs)
            shape = x.shape
            if not shape or shape[-1] != dim:
                self._raise_input_error(inputs)
            if first is None:
                first = shape[:-1]
            elif same and shape[:-1] != first:
                same = False
        if same:
            return
        owner = type(self).__name__
        leading = [x.shape[:-1] for x in inputs]
        try:
            torch.broadcast_shapes(*leading)
        except RuntimeError:
            raise ValueError(
                f"{owner}: the leading dims of the inputs must broadcast, got shapes "
                f"{[tuple(x.shape) for x in inputs]}"
            ) from None

    def _raise_input_error(self, inputs: Sequence[Any]) -> None:
        """The error of the first input that is not a tensor of the right last dimension."""
        owner = type(self).__name__
        for index, (x, dim) in enumerate(zip(inputs, self.input_dims)):
            if x is None:
                raise ValueError(
                    f"{owner}: input {index} is None; an absent input needs the fusion built with "
                    "missing_inputs=True (fl.create(..., missing_inputs=True))"
                )
            if not isinstance(x, Tensor):
                raise TypeError(f"{owner}: input {index} must be a Tensor, got {type(x).__name__}")
            if x.dim() == 0 or x.shape[-1] != dim:
                raise ValueError(
                    f"{owner}: input {index} must have last dimension {dim} (input_dims[{index}]), "
                    f"got shape {tuple(x.shape)}"
                )

    def forward(self, *inputs: Tensor | Sequence[Tensor] | None, present: Tensor | None = None) -> Tensor:
        """Check the inputs, then fuse them: ``(*, input_dims[i])`` for each i -> ``(*, output_dim)``.

        ``fusion(x, y)`` and ``fusion([x, y])`` are the same call: block.bootstrap.pytorch and MMF models
        pass their fusion one list of inputs. Built with ``missing_inputs=True``, an input may be
        ``None`` (absent from the whole batch) and ``present`` a bool tensor broadcastable to
        ``(*, n_inputs)`` (False: that input is absent from that sample); see `fuse_absent`.
        """
        if present is None and not self.missing_inputs:
            return self.fusion_forward(*self.checked_inputs(inputs))
        filled, mask = self.checked_presence(inputs, present, drop=self.training)
        return self.fusion_forward(*filled) if mask is None else self.fuse_absent(filled, mask)

    def checked_presence(
        self, inputs: Sequence[Any], present: Any, *, drop: bool
    ) -> tuple[tuple[Tensor, ...], Tensor | None]:
        """The call's inputs, checked, and the mask ``(*, n)`` of the present ones: ``None`` when every
        input is present (and ``drop`` draws no modality dropout), each ``None`` input then zeros. A
        fusion built without ``missing_inputs=True`` refuses absent inputs, saying how to allow them."""
        if len(inputs) == 1 and isinstance(inputs[0], (list, tuple)):
            inputs = tuple(inputs[0])
        dropping = drop and self.modality_dropout > 0
        if present is None and not dropping and all(x is not None for x in inputs):
            return self.checked_inputs(inputs), None
        owner = type(self).__name__
        if not self.missing_inputs:
            if present is None:
                self.check_inputs(inputs)  # names the None input and the option
            raise ValueError(
                f"{owner}: present= marks absent inputs, which needs the fusion built with "
                f"missing_inputs=True (fl.create(..., missing_inputs=True)); got present={present!r}"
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

    @classmethod
    def placeholder_indices(cls, count: int) -> tuple[int, ...]:
        """`placeholder_inputs` for a fusion of ``count`` inputs."""
        return tuple(range(count)) if cls.placeholder_inputs is None else cls.placeholder_inputs

    def batch_shape(self, inputs: Sequence[Tensor]) -> torch.Size:
        """The leading dims of the call (its samples), that `drop_inputs` draws one mask per."""
        return torch.broadcast_shapes(*(x.shape[:-1] for x in inputs))

    def checked_inputs(self, inputs: Sequence[Any]) -> tuple[Tensor, ...]:
        """The call's inputs (one list or tuple of them unpacked), checked by `check_inputs`."""
        if len(inputs) == 1 and isinstance(inputs[0], (list, tuple)):
            inputs = tuple(inputs[0])
        self.check_inputs(inputs)
        return tuple(inputs)

    def fusion_forward(self, *inputs: Tensor) -> Tensor:
        """The fusion on inputs that `check_inputs` accepted: the skeleton, unless a subclass overrides it."""
        return self.output_stage(self.merge(self.input_stage(inputs)))

    # ---------------------------------------------------------------------------- torch conventions
    def reset_parameters(self) -> None:
        """Re-initialise every parameter and buffer of the fusion, as at construction."""
        for module in self.modules():
            reset = getattr(module, "reset_parameters", None)
            if module is not self and callable(reset):
                reset()
        if self.missing_inputs:
            with torch.no_grad():
                for placeholder in self.placeholders.values():
                    placeholder.zero_()

    def extra_repr(self) -> str:
        items = [f"input_dims={self.input_dims}", f"output_dim={self.output_dim}"]
        items += [f"{name}={value!r}" for name, value in self._hyperparameters.items()]
        return ", ".join(items)

    def hyperparameters(self) -> dict[str, Any]:
        """The validated hyperparameters the fusion was built with, by name (sizes excepted); with
        ``missing_inputs=True``, that and ``modality_dropout`` too."""
        if not self.missing_inputs:
            return dict(self._hyperparameters)
        return {**self._hyperparameters, "missing_inputs": True, "modality_dropout": self.modality_dropout}

    def migrate_state_dict(self, state_dict: dict[str, Any], prefix: str) -> None:
        """Rewrite, in place, the keys under ``prefix`` that an earlier fusionlib saved in another layout.

        Called by ``load_state_dict`` before loading; the default has nothing to migrate.
        """

    def _load_from_state_dict(
        self, state_dict: dict[str, Any], prefix: str, *args: Any, **kwargs: Any
    ) -> None:
        self.migrate_state_dict(state_dict, prefix)
        super()._load_from_state_dict(state_dict, prefix, *args, **kwargs)

    def plain_formulation(self) -> nn.Module | None:
        """The same function written plainly (``nn.Linear`` modules, a Python loop over chunks), holding
        copies of this fusion's weights; ``fusionlib.bench --compare-naive`` times it side by side.
        ``None``: the fusion has none."""
        return None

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


def _declared_init(cls: type, declared: Mapping[str, Option]) -> Any:
    """``cls.__init__``: `Fusion.__init__` under the signature the options make, ``(self, input_dims,
    output_dim, *, <options>, device=None, dtype=None)``, which help(), IDEs and the API reference show."""

    def __init__(self: Fusion, input_dims: Sequence[int], output_dim: int, **kwargs: Any) -> None:
        Fusion.__init__(self, input_dims, output_dim, **kwargs)

    positional = inspect.Parameter.POSITIONAL_OR_KEYWORD
    keyword = inspect.Parameter.KEYWORD_ONLY
    parameters = [
        inspect.Parameter("self", positional),
        inspect.Parameter("input_dims", positional, annotation="Sequence[int]"),
        inspect.Parameter("output_dim", positional, annotation="int"),
        *(inspect.Parameter(name, keyword, default=option.default) for name, option in declared.items()),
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
        f"        input_dims: last dimension of each input ({_input_count(max_inputs)}).",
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


def _declared_values(cls: type[Fusion], given: Mapping[str, Any]) -> dict[str, Any]:
    """Every declared option of ``cls``: renamed ones moved (with a warning), defaults filled, each checked."""
    owner = cls.__name__
    values = dict(given)
    for name, option in cls.options.items():
        for old in option.renamed_from:
            if old not in values:
                continue
            if name in values:
                raise TypeError(f"{owner}: {old!r} is the former name of {name!r}; give only {name!r}")
            warn_at_user_code(
                f"{owner}: the option {old!r} is now called {name!r}; the old name will be removed",
                DeprecationWarning,
            )
            values[name] = values.pop(old)
    return {
        name: option.validate(owner, values.get(name, option.default)) for name, option in cls.options.items()
    }


def _checked(cls: type[Fusion], dims: tuple[int, ...], out: int, hp: dict[str, Any]) -> dict[str, Any]:
    """The fusion's own checks between options and sizes, then the skeleton's (``shared``)."""
    hp = cls.check_hyperparameters(dims, out, hp)
    if hp.get("shared") and len(set(dims)) != 1:
        raise ValueError(
            f"{cls.__name__}: shared=True applies one projection to every input, so input_dims must be "
            f"equal, got {list(dims)}"
        )
    return hp


def _constructor_options(cls: type[Fusion]) -> tuple[tuple[str, ...], bool]:
    """The keyword names ``cls(...)`` accepts, and whether it takes any (``**kwargs``)."""
    if cls.options and "__init__" not in vars(cls):
        return ("input_dims", "output_dim", *cls.options, *_ABSENT_KWARGS, *_FACTORY_KWARGS), False
    parameters = list(inspect.signature(cls.__init__).parameters.values())[1:]
    names = tuple(p.name for p in parameters if p.kind in (p.KEYWORD_ONLY, p.POSITIONAL_OR_KEYWORD))
    return names, any(p.kind is p.VAR_KEYWORD for p in parameters)


def _absent_aware(function: Any, name: str) -> Any:
    """A fusion's ``num_parameters`` or ``flops`` that accepts ``missing_inputs`` and
    ``modality_dropout`` too: the count adds the placeholders' parameters; the FLOPs are unchanged (a
    placeholder is a select)."""

    @functools.wraps(function)
    def counted(
        cls: type[Fusion], input_dims: Sequence[int], output_dim: int, *args: Any, **hyperparameters: Any
    ) -> int:
        missing = hyperparameters.pop("missing_inputs", False)
        hyperparameters.pop("modality_dropout", None)
        value = function(cls, input_dims, output_dim, *args, **hyperparameters)
        if name == "num_parameters" and missing:
            dims = tuple(input_dims)
            value += sum(dims[index] for index in cls.placeholder_indices(len(dims)))
        return value

    return counted


def check_option_names(cls: type[Fusion], kwargs: Mapping[str, Any]) -> None:
    """``TypeError`` naming ``cls``, the unknown keywords, the close matches and every valid option."""
    names, any_keyword = _constructor_options(cls)
    renamed = {old for option in cls.options.values() for old in option.renamed_from}
    unknown = [name for name in kwargs if name not in names and name not in renamed]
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
