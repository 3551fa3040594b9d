"""The testing kit as users call it: factories of every shape, unregistered and incomplete fusions, the
compile check beside the user's own compiled code, and strategies for a model whose sizes are fixed."""

from __future__ import annotations

import functools
import inspect

import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

import fusionlib as fl
from fusionlib.testing import (
    assert_fusion_contract,
    broadcastable_shapes,
    fusion_configs,
    fusion_hyperparameters,
    fusion_inputs,
    fusions,
    input_dims,
)
from fusionlib.testing.contract import CHECKS, check_compile, check_input_dtypes

NO_COMPILE = ("compile",)


def test_a_zero_argument_factory_is_accepted():
    assert_fusion_contract(lambda: fl.MLB((6, 5), 3, mm_dim=8), skip=NO_COMPILE)


def test_a_zero_argument_factory_still_gets_the_dtype_and_meta_checks():
    class Float32Only(fl.MLB):
        def to(self, *args, **kwargs):  # a fusion that ignores the dtype it is asked for
            return self

    fl.register("float32_only_for_test")(Float32Only)
    try:
        with pytest.raises(
            AssertionError, match=r"'dtypes' failed: .* is torch.float32, expected torch.float64"
        ):
            assert_fusion_contract(lambda: Float32Only((6, 5), 3, mm_dim=8), skip=NO_COMPILE)
    finally:
        fl.unregister("float32_only_for_test")


class Unregistered(fl.Fusion, free_form=True):
    def __init__(self, input_dims=(3, 4), output_dim=2, *, device=None, dtype=None):
        super().__init__(input_dims, output_dim)
        self.linear = torch.nn.Linear(sum(self.input_dims), output_dim, device=device, dtype=dtype)

    def fusion_forward(self, x, y):
        shape = torch.broadcast_shapes(x.shape[:-1], y.shape[:-1])
        return self.linear(torch.cat([x.expand(*shape, -1), y.expand(*shape, -1)], dim=-1))


def test_an_unregistered_fusion_is_a_named_contract_failure():
    with pytest.raises(
        AssertionError, match=r"'serialization' failed: Unregistered is not registered; decorate"
    ):
        assert_fusion_contract(Unregistered, skip=NO_COMPILE)
    assert_fusion_contract(Unregistered, skip=(*NO_COMPILE, "serialization"))


def test_a_module_without_reset_parameters_is_a_named_contract_failure():
    class Plain(torch.nn.Module):
        def __init__(self, device=None, dtype=None):
            super().__init__()
            self.input_dims, self.output_dim = (3, 4), 2
            self.inner = fl.MLB((3, 4), 2, mm_dim=4, device=device, dtype=dtype)

        def forward(self, *inputs):
            return self.inner(*inputs)

    with pytest.raises(
        AssertionError, match=r"'determinism' failed: Plain has no reset_parameters\(\): the fusion must"
    ):
        assert_fusion_contract(Plain, skip=(*NO_COMPILE, "repr", "serialization"))


def test_an_exception_inside_a_check_names_the_check():
    class Broken(Unregistered):
        def extra_repr(self):
            raise KeyError("no repr today")

    with pytest.raises(AssertionError, match=r"fusion contract check 'repr' failed: it raised KeyError"):
        assert_fusion_contract(Broken, skip=(*NO_COMPILE, "serialization"))


def test_a_fusion_that_silently_casts_its_inputs_fails_the_dtype_check():
    class Casting(Unregistered):
        def forward(self, *inputs):
            return super().forward(*(x.to(self.linear.weight.dtype) for x in inputs))

    with pytest.raises(AssertionError, match=r"torch.float64 inputs into a float32 fusion were accepted"):
        check_input_dtypes(Casting)


def test_registering_the_same_class_again_is_allowed():
    class Again(Unregistered):
        pass

    fl.register("again_for_test")(Again)
    try:
        fl.register("again_for_test")(Again)  # the same class: nothing changes
        assert fl.get_fusion_class("again_for_test") is Again
        redefined = type(
            "Again", (Unregistered,), {"__module__": Again.__module__, "__qualname__": Again.__qualname__}
        )
        fl.register("again_for_test")(redefined)  # a notebook cell run twice: the new definition wins
        assert fl.get_fusion_class("again_for_test") is redefined
        with pytest.raises(ValueError, match="names already registered"):
            fl.register("again_for_test")(Unregistered)  # another class under a taken name
    finally:
        fl.unregister("again_for_test")


def test_the_compile_check_leaves_the_users_compiled_code_alone():
    compilations = []

    def counting_backend(graph, example_inputs):
        compilations.append(graph)
        return graph.forward

    @torch.compile(backend=counting_backend)
    def users_model(x):
        return torch.sin(x) * 2

    x = torch.randn(3)
    users_model(x)
    assert len(compilations) == 1
    check_compile(functools.partial(fl.MLB, (6, 5), 3, mm_dim=8))
    torch.testing.assert_close(users_model(x), torch.sin(x) * 2)
    assert len(compilations) == 1, "the user's function was compiled again: its cache was cleared"


def test_the_compile_check_still_fails_a_fusion_with_a_graph_break():
    class Breaking(Unregistered):
        def fusion_forward(self, x, y):
            print(end="")  # a graph break: fullgraph compilation must refuse it
            return super().fusion_forward(x, y)

    only_compile = [name for name in CHECKS if name != "compile"]
    with pytest.raises(AssertionError, match=r"fusion contract check 'compile' failed: it raised"):
        assert_fusion_contract(Breaking, skip=only_compile)


# ------------------------------------------------------------------------------------------ strategies
@settings(max_examples=60, deadline=None)
@given(fusion_configs(input_dims=(8, 8)))
def test_configs_for_fixed_equal_dims_build(config):
    assert config["input_dims"] == [8, 8]
    fusion = fl.create(**config)
    assert fusion.input_dims == (8, 8)


@settings(max_examples=60, deadline=None)
@given(fusion_configs(input_dims=(6, 9, 4), output_dim=5))
def test_configs_for_fixed_unequal_dims_build_and_never_share(config):
    assert config.get("shared", False) is False
    fusion = fl.create(**config)
    assert (fusion.input_dims, fusion.output_dim) == ((6, 9, 4), 5)
    assert fl.get_fusion_class(config["name"]).max_inputs is None  # binary fusions are not drawn


@settings(max_examples=40, deadline=None)
@given(st.data(), fusion_configs(named=True))
def test_named_configs_build_fusions_that_take_their_inputs_by_name(data, config):
    names = list(config["input_dims"])
    assert len(set(names)) == len(names) >= 2
    assert all(name.isidentifier() for name in names)
    fusion = fl.create(**config).eval()
    assert fusion.input_names == tuple(names)
    inputs = data.draw(fusion_inputs(fusion))
    backwards = dict(reversed(list(zip(names, inputs))))
    assert torch.equal(fusion(**backwards), fusion(*inputs))


@settings(max_examples=20, deadline=None)
@given(fusion_configs(input_dims={"video": 6, "trajectory": 9}, output_dim=5))
def test_configs_for_fixed_named_dims_keep_the_names(config):
    assert config["input_dims"] == {"video": 6, "trajectory": 9}
    assert fl.create(**config).input_names == ("video", "trajectory")


def test_the_named_inputs_check_fails_a_fusion_that_reads_a_mapping_in_sorted_order():
    class Sorted(fl.MLB):
        def ordered_inputs(self, inputs):
            if len(inputs) == 1 and isinstance(inputs[0], dict):
                return tuple(inputs[0][key] for key in sorted(inputs[0]))
            return super().ordered_inputs(inputs)

    # Equal widths, so that the wrong order runs (and computes another function) instead of failing a check.
    factory = functools.partial(Sorted, {"video": 6, "audio": 6}, 4, mm_dim=8)
    with pytest.raises(
        AssertionError, match=r"'named_inputs' failed: .*a call by mapping, in reversed order"
    ):
        assert_fusion_contract(factory, skip=NO_COMPILE)


@settings(max_examples=30, deadline=None)
@given(st.data())
def test_fusion_hyperparameters_are_valid_for_the_given_dims(data):
    name = data.draw(st.sampled_from(fl.list_fusions()))
    hp = data.draw(fusion_hyperparameters(name, (5, 5)))
    output_dim = fl.get_fusion_class(name).required_output_dim((5, 5)) or 2  # FiLM's is its features'
    fusion = fl.create(name, (5, 5), output_dim, **hp)
    assert fusion.hyperparameters() == {k: tuple(v) if isinstance(v, list) else v for k, v in hp.items()}


def test_fusion_hyperparameters_refuses_too_many_inputs_for_a_binary_fusion():
    with pytest.raises(ValueError, match=r"'tucker' fuses at most 2 inputs, got input_dims=\[3, 4, 5\]"):
        fusion_hyperparameters("tucker", (3, 4, 5))


@pytest.mark.parametrize(
    "strategy",
    [input_dims, broadcastable_shapes, fusion_configs, fusion_hyperparameters, fusion_inputs, fusions],
)
def test_strategies_show_their_public_signature(strategy):
    parameters = inspect.signature(strategy).parameters
    assert "draw" not in parameters
    assert strategy.__doc__


class MasksAfterProjecting(fl.LinearSum):
    """Absent inputs projected as they are (NaN included), then masked: the forward is right and the
    inputs' gradients are zero where absent, but the projection's weight gradient is NaN * 0."""

    def fuse_absent(self, inputs, present):
        projected = self.input_stage(list(inputs))
        kept = [torch.where(present[..., index : index + 1], x, 0.0) for index, x in enumerate(projected)]
        return self.output_stage(self.merge(kept))


def test_the_absent_inputs_check_fails_a_fusion_that_puts_nan_into_its_weight_gradients():
    factory = functools.partial(
        MasksAfterProjecting, (6, 9), 5, mm_dim=8, normalize=False, activ_input=None, missing_inputs=True
    )
    fusion = factory()
    inputs = [torch.randn(4, 6), torch.randn(4, 9).fill_(float("nan"))]
    fusion(*inputs, present=torch.tensor([True, False])).sum().backward()
    assert torch.isnan(fusion.projections.linears[1].weight.grad).all()  # the defect the check must see
    with pytest.raises(AssertionError, match=r"NaN in absent inputs reached the gradient of projections"):
        CHECKS["absent_inputs"](factory)


def test_the_gradient_check_trains_placeholders_where_nothing_is_absent_by_chance():
    # MLB with missing_inputs=True and no modality dropout: its placeholders only learn from absent inputs.
    CHECKS["gradients"](functools.partial(fl.MLB, (6, 9), 5, mm_dim=8, missing_inputs=True))


def test_the_autocast_check_runs_a_training_step():
    class ForwardOnlyUnderAutocast(Unregistered):
        def fusion_forward(self, x, y):
            out = super().fusion_forward(x, y)
            if torch.is_autocast_enabled("cpu") and torch.is_grad_enabled():
                return out.detach() + 0 * x.sum(-1, keepdim=True)  # the weights get no gradient
            return out

    with pytest.raises(AssertionError, match=r"received no gradient in an autocast training step"):
        CHECKS["autocast"](ForwardOnlyUnderAutocast)


def test_a_parameter_declared_gradient_free_that_is_not_fails_the_gradient_check():
    class Mislabelled(fl.MLB):
        zero_gradient_parameters = ("linear_out.bias",)  # the output's bias moves every output

    with pytest.raises(
        AssertionError, match=r"linear_out.bias is declared gradient-free .* but received a gradient"
    ):
        assert_fusion_contract(
            functools.partial(Mislabelled, (6, 5), 3, mm_dim=8), skip=(*NO_COMPILE, "serialization")
        )
