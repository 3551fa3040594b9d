"""The base class of every fusion: its constructor, its call, and the hooks a fusion fills in.

What it builds on, each in its own file: the declaration of options (`fusionlib._declaration`, with
`fusionlib.options` and their roles), the skeleton's stages and generated forward (`fusionlib._skeleton`),
the absent-input policy (`fusionlib._missing`), the closed-form counts (`fusionlib._counting`), the input
checks (`fusionlib._input_checks`), the memory check (`fusionlib._memory`) and the config
(`fusionlib._config`). The registry sits above this file.
"""

from __future__ import annotations

import inspect
from collections.abc import Callable, Mapping, Sequence
from dataclasses import InitVar
from typing import TYPE_CHECKING, Any, ClassVar

import torch
from torch import Tensor, nn

from . import _skeleton
from ._config import fusion_config
from ._counting import ClosedForms
from ._declaration import (
    FACTORY_KWARGS,
    FusionMeta,
    argument,
    check_option_names,
    declare,
    declared_values,
    unknown_options_message,
)
from ._frames import own_method
from ._input_checks import check_each, dtype_mismatch
from ._memory import check_fits
from ._missing import AbsentInputs
from ._names import call_inputs, ordered_inputs, split_input_dims
from ._validation import check_bool, check_dtype, check_input_dims, check_positive_int, check_probability
from .functional import power_normalize
from .layers import InputProjections, linear_call
from .options import Option, built

__all__ = ["Fusion"]


class Fusion(nn.Module, AbsentInputs, ClosedForms, metaclass=FusionMeta):
    r"""Base class of the fusions: ``Fusion(input_dims, output_dim, *, <options>)``.

    A fusion maps ``n`` inputs ``x_i`` of shape ``(*, input_dims[i])`` to ``(*, output_dim)``,
    broadcasting the leading dims by torch's rules:

    $$y = \mathrm{out}\Big(\mathrm{norm}\big(\mathrm{merge}(\mathrm{drop}(\sigma(W_1 x_1 + b_1)),
    \dots, \mathrm{drop}(\sigma(W_n x_n + b_n)))\big)\Big)$$

    **Two kinds of fusion.** A *skeleton* fusion (the default) writes `merge` and gets the stages
    around it: each option declared with a ``role`` (`fusionlib.options.ROLES`) fills its slot, and the
    class's forward is generated from the stages it has. A *free-form* fusion, declared
    ``class MyFusion(Fusion, free_form=True)``, writes `fusion_forward` and applies its own options.

    **Hooks**, which a fusion overrides: `build` (its own parameters), `merge` or `fusion_forward`,
    `projection_width` and `merged_width` (default: the options of role ``projection_width`` and
    ``merged_width``), `normalization`, `input_stage`, `check_hyperparameters`, `required_output_dim`,
    `check_inputs` (call ``super()``), `fuse_absent` (with the class attributes `absent_inputs` and
    `placeholder_inputs`), `closed_form_parameters` and `closed_form_flops` (the counts, given the
    resolved options), `plain_formulation`, `migrate_state_dict`, `reset_parameters` (call ``super()``).

    **Calls**, for users and tools: ``forward``, `config`, `hyperparameters`, `num_parameters`, `flops`,
    `resolve_hyperparameters`, `hyperparameter_names`, `declared_input_dims`, `slot_value`,
    `ordered_inputs`, `checked_inputs`, `check_each`,
    `checked_presence`, `batch_shape`, `placeholder_indices`, `placeholder_parameters`. Anything else
    (names with ``_``) is internal.

    **Named modalities.** Declared as a mapping, ``input_dims={"video": 256, "trajectory": 26}``, the
    inputs keep their names (`input_names`, in the mapping's order: the order of positional calls, of the
    weights and of ``present``'s columns). A call then takes them by name, ``fusion({"video": v,
    "trajectory": t})`` or ``fusion(video=v, trajectory=t)``, in any order, or by position.

    Attributes:
        input_dims: the last dimension of each input, a tuple of ints.
        input_names: the inputs' names, a tuple of strings, where ``input_dims`` was a mapping; else ``None``.
        output_dim: the last dimension of the output.
        max_inputs: class attribute, the most inputs the math allows (``None``: any number >= 2).
        options: class attribute, the declared options by name (`fusionlib.options.Option`).
        slots: class attribute, each role the options fill -> the option's name.
        free_form: class attribute, whether the fusion writes its own `fusion_forward`.
        registry_name: class attribute, the name `fusionlib.register` gave the class (``None``: unregistered).
        small_config: class attribute, a small valid ``create`` configuration (sizes included) that the
            test suite and the strategies build.
        benchmark_settings: class attribute, the options of each `fusionlib.bench` preset (``"beef"``,
            ``"vqa"``), or the reason (a string) the fusion cannot run at that preset.
        zero_gradient_parameters: class attribute, the names of parameters whose gradient is 0 in exact
            arithmetic, kept for a reference's layout (a bias added to every logit of a softmax); the
            contract checks that their gradient is rounding, where it checks the others' is not zero.
    """

    max_inputs: ClassVar[int | None] = None
    options: ClassVar[dict[str, Option]] = {}
    slots: ClassVar[dict[str, str]] = {}
    free_form: ClassVar[bool] = False
    registry_name: ClassVar[str | None] = None
    small_config: ClassVar[dict[str, Any]] = {"input_dims": (6, 9), "output_dim": 5}
    benchmark_settings: ClassVar[dict[str, dict[str, Any] | str]] = {}
    zero_gradient_parameters: ClassVar[tuple[str, ...]] = ()

    if TYPE_CHECKING:
        # The constructor's own arguments, as type checkers read them (`fusionlib._declaration.FusionMeta`):
        # each subclass adds its options after these.
        # input_dims: sizes or {name: size} when constructed, the sizes as a tuple once stored.
        declared_dims: Sequence[int] | Mapping[str, int] = argument(kw_only=False, alias="input_dims")
        output_dim: int = argument(kw_only=False)
        missing_inputs: bool = argument(default=False)
        modality_dropout: float = argument(default=0.0)
        device: InitVar[torch.device | str | None] = argument(default=None)
        dtype: InitVar[torch.dtype | None] = argument(default=None)
        # The skeleton's stages; a fusion without one has None there.
        projections: InputProjections | None = built()
        linear_out: nn.Linear | None = built()
        _forwards: tuple[Callable[[Any, tuple[Any, ...]], Tensor], ...] = built()
        input_dims: tuple[int, ...] = built()
        input_names: tuple[str, ...] | None = built()

    def __init_subclass__(cls, *, free_form: bool | None = None, **kwargs: Any) -> None:
        super().__init_subclass__(**kwargs)
        declare(cls, free_form, Fusion.__init__)
        own_method(cls, "forward")  # each fusion's compiled variants of its own (`fusionlib._frames`)

    def __new__(cls, *args: Any, **kwargs: Any) -> Fusion:
        # Python would name the private base whose __init__ it called and no valid option; this names the
        # class the user wrote, its options and the close match. (pickle and copy call __new__ bare.)
        if kwargs:
            check_option_names(cls, kwargs)
        return super().__new__(cls)

    def __init__(
        self,
        input_dims: Sequence[int] | Mapping[str, int],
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
        self.input_names, input_dims = split_input_dims(owner, input_dims)
        self.input_dims = check_input_dims(owner, input_dims, cls.max_inputs, _n_ary_fusions)
        self.output_dim = check_positive_int(owner, "output_dim", output_dim)
        self.missing_inputs = check_bool(owner, "missing_inputs", missing_inputs)
        self.modality_dropout = check_probability(owner, "modality_dropout", modality_dropout)
        if self.modality_dropout and not self.missing_inputs:
            raise ValueError(
                f"{owner}: modality_dropout={self.modality_dropout} drops whole inputs, which needs "
                "missing_inputs=True"
            )
        given = declared_values(cls, hyperparameters) if cls.options else dict(hyperparameters)
        checked = _checked(cls, self.input_dims, self.output_dim, given)
        # device and dtype are where the fusion will allocate: refuse now what cannot fit there.
        check_fits(cls, self.input_dims, self.output_dim, checked, device, dtype)
        self._hyperparameters: dict[str, Any] = dict(checked)
        for name, value in checked.items():
            setattr(self, name, value)
        if not cls.free_form:
            _skeleton.build_stages(self, device, dtype)
        self.build(device=device, dtype=dtype)
        if self.missing_inputs:
            self.build_placeholders(device, dtype)
        self._install_forward()

    def _install_forward(self) -> None:
        """The generated code of this fusion's stages, ``(checked, unchecked)``, on the instance: written
        here, in eager Python, never inside a compiled region (which cannot run ``exec``)."""
        if not type(self).free_form:
            plan = _skeleton.plan_of(self, Fusion)
            self.__dict__["_forwards"] = (
                _skeleton.forward_for(plan, checked=True),
                _skeleton.forward_for(plan, checked=False),
            )

    def __setattr__(self, name: str, value: Any) -> None:
        super().__setattr__(name, value)
        if name in _skeleton.PLANNED_STAGES and "_forwards" in self.__dict__:
            self._install_forward()  # a stage was set, replaced or removed: the forward follows

    def __delattr__(self, name: str) -> None:
        super().__delattr__(name)
        if name in _skeleton.PLANNED_STAGES and "_forwards" in self.__dict__:
            self._install_forward()

    def __getstate__(self) -> dict[str, Any]:
        state = dict(self.__dict__)
        state.pop("_forwards", None)  # generated code does not pickle; __setstate__ writes it again
        return state

    def __setstate__(self, state: dict[str, Any]) -> None:
        super().__setstate__(state)
        self._install_forward()

    # ------------------------------------------------------------------------------ skeleton hooks
    def slot_value(self, role: str, default: Any = None) -> Any:
        """The value of the option that fills ``role`` (`fusionlib.options.ROLES`), or ``default`` where
        the fusion has no option of that role."""
        name = type(self).slots.get(role)
        return default if name is None else self._hyperparameters[name]

    def projection_width(self) -> int | None:
        """The width each input is projected to by its own ``nn.Linear``; ``None``: no projection.
        By default the option of role ``projection_width`` (``mm_dim``), else ``None``."""
        return self.slot_value("projection_width")  # type: ignore[no-any-return,unused-ignore]

    def merged_width(self) -> int | None:
        """The width of `merge`'s output, mapped to ``output_dim`` by ``linear_out``; ``None``: no output
        layer, the merge's output is the fusion's. By default the option of role ``merged_width``."""
        return self.slot_value("merged_width")  # type: ignore[no-any-return,unused-ignore]

    def build(self, *, device: torch.device | str | None, dtype: torch.dtype | None) -> None:
        """Create the merge's own parameters (the skeleton built the projections and output layer)."""

    def merge(self, projected: list[Tensor]) -> Tensor:
        """The fusion's math on the projected inputs: ``n x (*_i, width) -> (*, merged width)``."""
        raise NotImplementedError(f"{type(self).__name__} must implement merge (or be free_form)")

    def normalization(self, fused: Tensor) -> Tensor:
        """Between merge and output layer: power normalisation where the option of role
        ``normalization`` is on."""
        return power_normalize(fused) if self.slot_value("normalization", False) else fused

    def input_stage(self, inputs: Sequence[Tensor]) -> list[Tensor]:
        """``projections -> activ_input -> dropout_input``, each where the fusion has it (the generated
        forward inlines this unless a fusion overrides it)."""
        modules: dict[str, Any] = self._modules
        projected = list(inputs)
        if (projections := modules.get("projections")) is not None:
            linears = list(projections._modules["linears"]._modules.values())
            if projections.shared:
                linears = linears[:1] * len(inputs)
            projected = [linear_call(linear, x) for linear, x in zip(linears, projected)]
        if (activation := modules.get("input_activation")) is not None:
            projected = [activation.function(x) for x in projected]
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
            fused = linear_call(linear, fused)
        if (activation := modules.get("output_activation")) is not None:
            fused = activation.function(fused)
        if (dropout := modules.get("output_dropout")) is not None:
            fused = dropout(fused)
        return fused

    # -------------------------------------------------------------------------------------- forward
    def forward(
        self,
        *inputs: Tensor | Sequence[Tensor] | Mapping[str, Tensor | None] | None,
        present: Tensor | Mapping[str, Tensor] | None = None,
        **named: Tensor | None,
    ) -> Tensor:
        """Check the inputs, then fuse them: ``(*, input_dims[i])`` for each i -> ``(*, output_dim)``.

        ``fusion(x, y)`` and ``fusion([x, y])`` are the same call: block.bootstrap.pytorch and MMF models
        pass their fusion one list of inputs. A fusion declared with names also takes
        ``fusion({"video": v, "trajectory": t})`` and ``fusion(video=v, trajectory=t)``, in any order.
        Built with ``missing_inputs=True``, an input may be ``None`` or, by name, left out (absent from
        the whole batch), and ``present`` a bool tensor broadcastable to ``(*, n_inputs)`` (False: that
        input is absent from that sample) or, by name, ``{name: bool (*,)}``; see `fuse_absent`.
        """
        if named:
            inputs = call_inputs(type(self).__name__, inputs, named)
        try:  # free when nothing is raised (Python 3.11); the dtype check runs only after a failure
            if present is None and not self.missing_inputs:
                if self.free_form:
                    return self.fusion_forward(*self.checked_inputs(inputs))
                return self._forwards[0](self, inputs)
            filled, mask = self.checked_presence(inputs, present, drop=self.training)
            return self.fusion_forward(*filled) if mask is None else self.fuse_absent(filled, mask)
        except RuntimeError as error:
            mismatch = dtype_mismatch(self, self.ordered_inputs(inputs))
            if mismatch is None:
                raise
            raise TypeError(mismatch) from error

    def fusion_forward(self, *inputs: Tensor) -> Tensor:
        """The fusion on inputs that `check_inputs` accepted: the skeleton's stages around `merge`, or a
        free-form fusion's own code."""
        if self.free_form:
            raise NotImplementedError(f"{type(self).__name__} is free_form and must implement fusion_forward")
        return self._forwards[1](self, inputs)

    def check_inputs(self, inputs: Sequence[Any]) -> None:
        """Raise ``ValueError``/``TypeError`` unless ``inputs`` (in the declared order) match ``input_dims``."""
        dims = self.input_dims
        if len(inputs) == 2 == len(dims):
            # The commonest call, two tensors with the same leading dims, in one expression (the
            # generated forward inlines this; free-form fusions and absent inputs come here).
            first, second = inputs
            if isinstance(first, Tensor) and isinstance(second, Tensor):
                a, b = first.shape, second.shape
                # Two 2-D inputs compare by index: slicing a torch.Size costs 0.3 us a slice.
                if len(a) == 2 == len(b) and a[1] == dims[0] and b[1] == dims[1] and a[0] == b[0]:
                    return
                if a and b and a[-1] == dims[0] and b[-1] == dims[1] and a[:-1] == b[:-1]:
                    return
        check_each(type(self).__name__, dims, inputs, self.input_names)

    def check_each(self, inputs: Sequence[Any]) -> None:
        """`check_inputs` input by input, each refusal naming the input, the expected and the received value."""
        check_each(type(self).__name__, self.input_dims, inputs, self.input_names)

    def ordered_inputs(self, inputs: Sequence[Any]) -> tuple[Any, ...]:
        """The call's inputs as a tuple in the declared order: one list or tuple of them unpacked, one
        mapping put in the order of `input_names` (a name it leaves out is ``None`` where the fusion
        takes absent inputs; an unknown or, otherwise, a missing name is an error that names it)."""
        if len(inputs) == 1:
            first = inputs[0]
            if isinstance(first, (list, tuple)):
                return tuple(first)
            if type(first) is dict or isinstance(first, Mapping):  # the ABC's check costs 0.3 us
                owner = type(self).__name__
                return ordered_inputs(owner, self.input_names, first, missing_inputs=self.missing_inputs)
        return tuple(inputs)

    def checked_inputs(self, inputs: Sequence[Any]) -> tuple[Tensor, ...]:
        """The call's inputs (one list, tuple or mapping of them unpacked: `ordered_inputs`), checked by
        `check_inputs`."""
        inputs = self.ordered_inputs(inputs)
        self.check_inputs(inputs)
        return inputs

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
        return tuple(p.name for p in parameters if p.kind is p.KEYWORD_ONLY and p.name not in FACTORY_KWARGS)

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
        input_dims = split_input_dims(owner, input_dims)[1]
        if cls.options:
            check_option_names(cls, hyperparameters)
            resolved = declared_values(cls, hyperparameters)
        else:
            names = cls.hyperparameter_names()
            unknown = sorted(set(hyperparameters) - set(names))
            if unknown:
                raise TypeError(unknown_options_message(owner, unknown, names))
            signature = inspect.signature(cls.__init__).parameters
            resolved = {name: hyperparameters.get(name, signature[name].default) for name in names}
        dims = check_input_dims(owner, input_dims, cls.max_inputs, _n_ary_fusions)
        out = check_positive_int(owner, "output_dim", output_dim)
        return dims, out, _checked(cls, dims, out, resolved)

    # ---------------------------------------------------------------------------- torch conventions
    def reset_parameters(self) -> None:
        """Re-initialise every parameter and buffer of the fusion, as at construction."""
        for module in self.modules():
            reset = getattr(module, "reset_parameters", None)
            if module is not self and callable(reset):
                reset()
        self.reset_placeholders()

    def extra_repr(self) -> str:
        items = [f"input_dims={self.declared_input_dims()}", f"output_dim={self.output_dim}"]
        items += [f"{name}={value!r}" for name, value in self.hyperparameters().items()]
        return wrapped(items)

    def hyperparameters(self) -> dict[str, Any]:
        """The validated hyperparameters the fusion was built with, by name (sizes excepted); with
        ``missing_inputs=True``, that and ``modality_dropout`` too."""
        if not self.missing_inputs:
            return dict(self._hyperparameters)
        return {**self._hyperparameters, "missing_inputs": True, "modality_dropout": self.modality_dropout}

    def declared_input_dims(self) -> tuple[int, ...] | dict[str, int]:
        """``input_dims`` as declared: ``{name: size}`` where the inputs have names, else the sizes."""
        if self.input_names is None:
            return tuple(self.input_dims)
        return dict(zip(self.input_names, self.input_dims))

    def config(self) -> dict[str, Any]:
        """A JSON-safe dict that ``fusionlib.create(**config)`` turns back into this fusion (names included)."""
        return fusion_config(type(self), self.declared_input_dims(), self.output_dim, self.hyperparameters())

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


def wrapped(items: Sequence[str], width: int = 88) -> str:
    """``items`` joined by ", " into lines of at most ``width`` characters (one item longer stands alone):
    ``nn.Module``'s repr indents each line."""
    lines: list[str] = []
    for item in items:
        if lines and len(lines[-1]) + len(item) + 2 <= width:
            lines[-1] += f", {item}"
        else:
            lines.append(item)
    return ",\n".join(lines)


def _n_ary_fusions() -> list[str]:
    """The registered fusions of any number of inputs (for the error of a fusion of two)."""
    found, pending = [], list(Fusion.__subclasses__())
    while pending:
        cls = pending.pop()
        pending += cls.__subclasses__()
        if "registry_name" in vars(cls) and cls.max_inputs is None:
            found.append(cls.__name__)
    return sorted(set(found))


def _checked(cls: type[Fusion], dims: tuple[int, ...], out: int, hp: dict[str, Any]) -> dict[str, Any]:
    """The fusion's own checks between options and sizes, then the skeleton's (a shared projection)."""
    hp = cls.check_hyperparameters(dims, out, hp)
    shared = cls.slots.get("shared_projection")
    if shared is not None and hp[shared] and len(set(dims)) != 1:
        raise ValueError(
            f"{cls.__name__}: {shared}=True applies one projection to every input, so input_dims must be "
            f"equal, got {list(dims)}"
        )
    return hp
