"""The registry: names, aliases, duplicates, unknown names, create and config round trips."""

from __future__ import annotations

import functools
import json

import pytest
import torch

import fusionlib as fl
from fusionlib.testing import assert_fusion_contract

from .configs import SMALL

# The fusions of the first release; later ones come with their modules, found by discovery.
FIRST_RELEASE = {
    "bilinear",
    "block",
    "block_tucker",
    "cat_mlp",
    "linear_sum",
    "mcb",
    "mfb",
    "mfh",
    "mlb",
    "mutan",
    "tucker",
}


def test_list_fusions_is_sorted_and_holds_every_module_of_the_fusions_package():
    import inspect
    import pkgutil

    names = fl.list_fusions()
    assert names == sorted(names)
    assert set(names) >= FIRST_RELEASE
    assert "concat_mlp" in fl.list_fusions(include_aliases=True)
    for module in pkgutil.iter_modules(fl.fusions.__path__):
        imported = __import__(f"fusionlib.fusions.{module.name}", fromlist=["_"])
        public = [c for _, c in inspect.getmembers(imported, inspect.isclass) if issubclass(c, fl.Fusion)]
        for cls in public:
            if cls.__module__ == imported.__name__ and not cls.__name__.startswith("_"):
                assert fl.get_fusion_class(fl.registered_name(cls)) is cls


@pytest.mark.parametrize(
    ("name", "cls"),
    [("block", fl.BLOCK), ("Block-Tucker", fl.BlockTucker), ("concat_mlp", fl.ConcatMLP), (" MLB ", fl.MLB)],
)
def test_names_and_aliases_are_normalised(name, cls):
    assert fl.get_fusion_class(name) is cls


def test_unknown_names_list_the_choices_and_close_matches():
    with pytest.raises(
        ValueError, match=r"unknown fusion 'blok'; choose one of .*bilinear, block, .*did you mean 'block'"
    ):
        fl.create("blok", (3, 4), 2)


def test_create_builds_the_same_fusion_as_the_class():
    torch.manual_seed(0)
    direct = fl.BLOCK(input_dims=(26, 256), output_dim=7, mm_dim=256, chunks=5, rank=5)
    torch.manual_seed(0)
    same = fl.create("block", input_dims=(26, 256), output_dim=7, mm_dim=256, chunks=5, rank=5)
    assert repr(same) == repr(direct)
    for key, value in direct.state_dict().items():
        assert torch.equal(value, same.state_dict()[key])


def test_create_passes_classes_and_instances_through():
    fusion = fl.create(fl.MLB, (3, 4), 2, mm_dim=5)
    assert isinstance(fusion, fl.MLB)
    assert fl.create(fusion) is fusion
    with pytest.raises(TypeError, match="instance passes through"):
        fl.create(fusion, (3, 4))


@pytest.mark.parametrize("name", sorted(SMALL))
def test_config_is_json_and_rebuilds_the_fusion(name):
    fusion = fl.create(name, **SMALL[name])
    config = json.loads(json.dumps(fusion.config()))
    assert config["name"] == name
    rebuilt = fl.create(**config)
    assert type(rebuilt) is type(fusion)
    assert rebuilt.config() == config
    assert repr(rebuilt) == repr(fusion)


class Gated(fl.Fusion, free_form=True):
    r"""A user's fusion: a sigmoid-gated sum of projections, $y = W_o(\sigma(g) \odot a + (1 - \sigma(g)) \odot b)$."""

    max_inputs = 2

    def __init__(self, input_dims, output_dim, *, hidden=8, device=None, dtype=None):
        super().__init__(input_dims, output_dim, hidden=hidden)
        factory = {"device": device, "dtype": dtype}
        self.a = torch.nn.Linear(self.input_dims[0], hidden, **factory)
        self.b = torch.nn.Linear(self.input_dims[1], hidden, **factory)
        self.gate = torch.nn.Linear(sum(self.input_dims), hidden, **factory)
        self.out = torch.nn.Linear(hidden, output_dim, **factory)

    def fusion_forward(self, x, y):
        shape = torch.broadcast_shapes(x.shape[:-1], y.shape[:-1])
        x, y = x.expand(*shape, x.shape[-1]), y.expand(*shape, y.shape[-1])
        g = torch.sigmoid(self.gate(torch.cat([x, y], dim=-1)))
        return self.out(g * self.a(x) + (1 - g) * self.b(y))

    @classmethod
    def closed_form_parameters(cls, dims, out, hp):
        (d0, d1), h = dims, hp["hidden"]
        return (d0 + 1) * h + (d1 + 1) * h + (d0 + d1 + 1) * h + (h + 1) * out


@pytest.fixture
def gated():
    fl.register("gated", aliases=("gated_sum",))(Gated)
    yield Gated
    fl.unregister("gated")


def test_a_registered_user_fusion_passes_the_contract(gated):
    assert fl.get_fusion_class("Gated-Sum") is gated
    assert "gated" in fl.list_fusions()
    assert_fusion_contract(functools.partial(fl.create, "gated", (5, 7), 3, hidden=6))


def test_duplicates_are_caught_after_normalisation(gated):
    class Other(Gated):
        pass

    with pytest.raises(ValueError, match=r"names already registered: \{'gated': 'Gated'\}"):
        fl.register("Gated")(Other)
    with pytest.raises(ValueError, match="names already registered"):
        fl.register("other", aliases=("GATED-SUM",))(Gated)
    with pytest.raises(ValueError, match="names already registered"):
        fl.register("block")(Gated)


def test_unregister_removes_the_aliases_too(gated):
    fl.unregister("gated_sum")
    assert "gated" not in fl.list_fusions(include_aliases=True)
    assert "gated_sum" not in fl.list_fusions(include_aliases=True)
    fl.register("gated")(Gated)  # so the fixture's teardown finds it


def test_register_rejects_what_is_not_a_module_class():
    with pytest.raises(TypeError, match=r"expected a fusionlib\.Fusion subclass"):
        fl.register("thing")(lambda: None)
    with pytest.raises(TypeError, match=r"expected a fusionlib\.Fusion subclass"):
        fl.register("thing")(torch.nn.Linear)


def test_config_of_an_unregistered_fusion_says_how_to_fix_it():
    with pytest.raises(ValueError, match=r"Gated is not registered; decorate it with @fusionlib.register"):
        Gated((3, 4), 2).config()
