"""The declaration of a fusion: roles read by the skeleton, one name per role, the kind of fusion,
the one-config swap, the static exports and the former names."""

from __future__ import annotations

import warnings

import pytest
import torch

import fusionlib as fl
from fusionlib import fusions, options
from fusionlib.options import ROLES


def _mlb_like(**declared):
    """A skeleton fusion (the elementwise product of projections) with the given options."""
    namespace = {
        "mm_dim": options.size(default=6, doc="width", role=("projection_width", "merged_width")),
        "merge": lambda self, projected: projected[0] * projected[1],
        **declared,
    }
    return type("Product", (fl.Fusion,), namespace)


def test_a_misspelt_slot_is_refused_when_the_class_is_created():
    with pytest.raises(TypeError, match=r"'dropout_ouput' is named like a dropout or activation slot but declares no role \(did you mean 'dropout_output'\?\)"):  # fmt: skip
        _mlb_like(dropout_ouput=options.probability(default=0.5, doc="dropout on the output"))


@pytest.mark.parametrize("name", ["dropout", "activation", "activ_inputs", "dropout_hiden"])
def test_every_name_that_reads_as_a_slot_needs_a_role(name):
    with pytest.raises(TypeError, match=rf"{name!r} is named like a dropout or activation slot"):
        _mlb_like(**{name: options.probability(default=0.0, doc="a slot?")})


def test_a_role_has_one_name_everywhere():
    with pytest.raises(TypeError, match=r"'drop_out' has the role 'output_dropout', which every fusion names 'dropout_output'"):  # fmt: skip
        _mlb_like(drop_out=options.probability(default=0.5, doc="dropout", role="output_dropout"))


def test_an_unknown_role_is_refused():
    with pytest.raises(
        ValueError, match=r"option roles must be among projection_width, .*; got 'normalisation'"
    ):
        options.flag(default=False, doc="n", role="normalisation")


def test_the_skeleton_applies_a_dropout_by_its_role():
    product = _mlb_like(dropout_output=options.probability(default=0.5, doc="d", role="output_dropout"))
    fusion = product((3, 4), 2, dropout_output=0.5)
    x, y = torch.randn(400, 3), torch.randn(400, 4)
    fusion.eval()
    exact = fusion.linear_out(fusion.projections.linears[0](x) * fusion.projections.linears[1](y))
    torch.testing.assert_close(fusion(x, y), exact, rtol=0, atol=0)
    fusion.train()
    torch.manual_seed(0)
    dropped = fusion(x, y)
    zeros = (dropped == 0).float().mean().item()
    assert 0.4 < zeros < 0.6, f"dropout_output=0.5 zeroed {zeros:.0%} of the outputs"
    kept = dropped != 0
    torch.testing.assert_close(dropped[kept], 2 * exact[kept])


def test_an_option_named_after_a_role_but_declared_without_one_still_fills_it_with_a_warning():
    with pytest.warns(FutureWarning, match=r"'dropout_output' declares no role; it fills 'output_dropout'") as caught:  # fmt: skip
        product = _mlb_like(dropout_output=options.probability(default=0.0, doc="d"))
    assert caught[0].filename == __file__
    assert product.slots["output_dropout"] == "dropout_output"
    assert product((3, 4), 2, dropout_output=0.3).output_dropout.p == 0.3


def test_a_free_form_fusion_cannot_declare_a_role_the_skeleton_applies():
    with pytest.raises(TypeError, match=r"free-form fusion runs none of the skeleton's stages, so the roles 'input_dropout'"):  # fmt: skip
        type(
            "Loose",
            (fl.Fusion,),
            {"dropout_input": options.probability(default=0.1, doc="d", role="input_dropout")},
            free_form=True,
        )


def test_fusion_forward_without_free_form_is_taken_as_free_form_with_a_warning():
    with pytest.warns(FutureWarning, match=r"writes fusion_forward without declaring .*free_form=True"):
        legacy = type("Legacy", (fl.Fusion,), {"fusion_forward": lambda self, x, y: x.sum(-1, keepdim=True) + y.sum(-1, keepdim=True)})  # fmt: skip
    assert legacy.free_form
    x, y = torch.randn(2, 3), torch.randn(2, 4)
    torch.testing.assert_close(legacy((3, 4), 1)(x, y), x.sum(-1, keepdim=True) + y.sum(-1, keepdim=True))
    with pytest.raises(TypeError, match=r"writes fusion_forward, which replaces the skeleton's stages"):
        type("Strict", (fl.Fusion,), {"fusion_forward": lambda self, x, y: x}, free_form=False)


@pytest.mark.parametrize("cls", fl.registered_classes(), ids=lambda c: c.__name__)
def test_every_built_in_option_named_like_a_slot_has_the_roles_name(cls):
    role_names = {role.option for role in ROLES.values()}
    for name, option in cls.options.items():
        assert option.roles is not None, f"{cls.__name__}.{name} has no declared role"
        for role in option.roles:
            assert ROLES[role].option == name
        if name in role_names and not option.roles:
            assert name in ("mm_dim", "bias"), f"{cls.__name__}.{name} is a role's name but has no role"


def test_a_stage_set_after_construction_runs():
    fusion = fl.MLB((3, 4), 2, mm_dim=5).eval()
    x, y = torch.randn(6, 3), torch.randn(6, 4)
    before = fusion(x, y)
    fusion.output_activation = fl.layers.Activation("tanh")
    torch.testing.assert_close(fusion(x, y), torch.tanh(before))
    del fusion.output_activation
    torch.testing.assert_close(fusion(x, y), before)


# ------------------------------------------------------------------------------ one config, every fusion
SHARED = {"mm_dim": 24, "dropout_input": 0.1, "dropout_output": 0.2}


@pytest.mark.parametrize("name", fl.list_fusions())
def test_one_config_builds_every_fusion_through_options_for(name):
    cls = fl.get_fusion_class(name)
    dims = (6, 6)
    out = cls.required_output_dim(dims) or 5
    kept = fl.options_for(name, SHARED)
    assert set(kept) == {key for key in SHARED if key in cls.options}
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        fusion = fl.create(name, dims, out, **kept)
    for key, value in kept.items():
        assert fusion.hyperparameters()[key] == value


def test_options_for_refuses_what_no_fusion_takes():
    with pytest.raises(TypeError, match=r"options_for\(MLB\): no registered fusion takes 'mm_dimm' \(did you mean 'mm_dim'\?\)"):  # fmt: skip
        fl.options_for("mlb", {"mm_dimm": 8})
    # create's own "name" and the sizes pass through; another fusion's option is left out.
    assert fl.options_for("mlb", {"name": "x", "input_dims": (2, 3), "chunks": 3}) == {"input_dims": (2, 3)}


@pytest.mark.parametrize(("old", "new", "value"), [("activation", "activ_hidden", "tanh"), ("dropout", "dropout_hidden", 0.25)])  # fmt: skip
@pytest.mark.parametrize("name", ["cat_mlp", "tfn"])
def test_a_former_option_name_builds_the_same_fusion_and_warns_at_the_users_line(name, old, new, value):
    torch.manual_seed(0)
    with pytest.warns(FutureWarning, match=rf"the option {old!r} is now called {new!r}") as caught:
        former = fl.create(name, (3, 4), 5, dimensions=(6,), **{old: value})
    assert [w.filename for w in caught] == [__file__]
    # The policy: a former name works for two minor releases, and the warning says which one removes it.
    assert str(caught[0].message).endswith(
        "(deprecated in fusionlib 0.2, removed in 0.4; CHANGELOG.md has the policy)"
    )
    torch.manual_seed(0)
    current = fl.create(name, (3, 4), 5, dimensions=(6,), **{new: value})
    assert former.config() == current.config()
    x, y = torch.randn(2, 3), torch.randn(2, 4)
    torch.testing.assert_close(former.eval()(x, y), current.eval()(x, y), rtol=0, atol=0)


# -------------------------------------------------------------------------------------- static exports
def test_the_static_exports_are_exactly_the_registered_built_ins():
    built_in = {cls.__name__: cls for cls in fl.registered_classes() if cls.__module__.startswith("fusionlib.fusions.")}  # fmt: skip
    exported = set(fusions.__all__) - set(fusions.ALIASES)
    assert exported == set(built_in), "a fusion module's class is missing from fusionlib/fusions/__init__.py"
    for name in fusions.__all__:
        assert getattr(fl, name) is built_in[fusions.ALIASES.get(name, name)]
        assert name in fl.__all__


def test_the_former_class_names_are_the_same_classes():
    assert fl.Block is fl.BLOCK
    assert fl.Mutan is fl.MUTAN
    assert fl.get_fusion_class("Block") is fl.BLOCK
    assert fl.get_fusion_class("MUTAN") is fl.MUTAN


def test_the_contract_checks_flops_against_flop_counter():
    from fusionlib.testing.contract import CHECKS

    class Undercounted(fl.MLB):
        @classmethod
        def closed_form_flops(cls, dims, out, hp, batch):
            return 1

    counted = 2 * (3 * 8 + 4 * 8 + 8 * 2)  # the two projections and the output layer, 2 per MAC
    with pytest.raises(
        AssertionError, match=rf"flops\(\) at batch 1 says 1 .*flop_counter counts {counted} "
    ):
        CHECKS["flops"](lambda **factory: Undercounted((3, 4), 2, mm_dim=8, **factory))
    CHECKS["flops"](lambda **factory: fl.MLB((3, 4), 2, mm_dim=8, **factory))


def test_a_num_parameters_written_whole_still_counts_with_a_warning():
    with pytest.warns(FutureWarning, match=r"defines num_parameters; define the classmethod closed_form_parameters") as caught:  # fmt: skip

        class Counted(fl.MLB):
            @classmethod
            def num_parameters(cls, input_dims, output_dim, **hyperparameters):
                dims, out, hp = cls.resolve_hyperparameters(input_dims, output_dim, **hyperparameters)
                return sum((d + 1) * hp["mm_dim"] for d in dims) + (hp["mm_dim"] + 1) * out

    assert caught[0].filename == __file__
    for missing in (False, True):
        built = Counted((3, 4), 2, mm_dim=5, missing_inputs=missing)
        assert Counted.num_parameters((3, 4), 2, mm_dim=5, missing_inputs=missing) == fl.count_parameters(
            built
        )


# ------------------------------------------------------------------------- the module-call shortcut
def _linear_and_input():
    linear = torch.nn.Linear(5, 3)
    return linear, torch.randn(4, 5)


def test_linear_call_computes_the_modules_function():
    linear, x = _linear_and_input()
    torch.testing.assert_close(
        fl.layers.linear_call(linear, x), x @ linear.weight.T + linear.bias, rtol=0, atol=0
    )
    unbiased = torch.nn.Linear(5, 3, bias=False)
    torch.testing.assert_close(fl.layers.linear_call(unbiased, x), x @ unbiased.weight.T, rtol=0, atol=0)


def test_linear_call_runs_a_layers_own_and_global_hooks():
    linear, x = _linear_and_input()
    handle = linear.register_forward_hook(lambda module, args, out: out * 0)
    assert torch.equal(fl.layers.linear_call(linear, x), torch.zeros(4, 3))
    handle.remove()
    seen = []
    handle = torch.nn.modules.module.register_module_forward_pre_hook(
        lambda module, args: seen.append(module)
    )
    try:
        fl.layers.linear_call(linear, x)
    finally:
        handle.remove()
    assert seen == [linear]


def test_linear_call_runs_pruned_parametrised_and_quantised_layers_as_modules():
    from torch.nn.utils import parametrize, prune

    linear, x = _linear_and_input()
    prune.l1_unstructured(linear, "weight", amount=0.6)  # a pre-hook recomputes weight from a mask
    torch.testing.assert_close(fl.layers.linear_call(linear, x), linear(x), rtol=0, atol=0)
    assert (linear.weight == 0).sum() >= 9

    class Doubled(torch.nn.Module):
        def forward(self, weight):
            return 2 * weight

    other, _ = _linear_and_input()
    parametrize.register_parametrization(other, "weight", Doubled())
    torch.testing.assert_close(fl.layers.linear_call(other, x), x @ (2 * other.parametrizations.weight.original).T + other.bias)  # fmt: skip
    fusion = fl.MLB((5, 4), 3, mm_dim=6).eval()
    with warnings.catch_warnings():  # torch deprecates its eager quantisation (for torchao), still shipped
        warnings.simplefilter("ignore")
        quantised = torch.ao.quantization.quantize_dynamic(fusion, {torch.nn.Linear}, dtype=torch.qint8)
    assert type(quantised.linear_out) is not torch.nn.Linear
    y = torch.randn(4, 4)
    torch.testing.assert_close(quantised(x, y), fusion(x, y), rtol=0.1, atol=0.05)


def test_the_runtime_signature_carries_each_options_annotation():
    import inspect

    import fusionlib as fl

    parameters = inspect.signature(fl.BLOCK.__init__).parameters
    assert parameters["mm_dim"].annotation == "int"
    assert parameters["pos_norm"].annotation == "str"
    assert parameters["dropout_input"].annotation == "float"
    for name in fl.list_fusions():
        cls = fl.get_fusion_class(name)
        for option, parameter in inspect.signature(cls.__init__).parameters.items():
            if option in cls.options:
                assert parameter.annotation is not inspect.Parameter.empty, (name, option)
