"""Realistic hostile input to the fusions and the registry: each case fails by name or works, never silently."""

from __future__ import annotations

import json
import typing

import numpy as np
import pytest
import torch
from torch.overrides import TorchFunctionMode

import fusionlib as fl
from fusionlib import _memory
from fusionlib import functional as F
from fusionlib.testing.tolerances import fusion_tolerance

from .configs import SMALL


# ------------------------------------------------------------------------------------------ batch of 0
@pytest.mark.parametrize("name", fl.list_fusions())
def test_a_batch_of_zero_rows_gives_zero_rows_and_gradients(name):
    fusion = fl.create(name, **SMALL[name]).train()
    inputs = [torch.randn(0, d, requires_grad=True) for d in fusion.input_dims]
    out = fusion(*inputs)
    assert out.shape == (0, fusion.output_dim)
    out.sum().backward()
    assert [tuple(x.grad.shape) for x in inputs] == [(0, d) for d in fusion.input_dims]
    # A batch of 0 beside a batch of rows: the rows' outputs are unchanged by the empty neighbour.
    fusion.eval()
    rows = [torch.randn(3, d) for d in fusion.input_dims]
    with torch.no_grad():
        both = fusion(*(torch.cat([torch.empty(0, d), x]) for d, x in zip(fusion.input_dims, rows)))
        torch.testing.assert_close(both, fusion(*rows))


# --------------------------------------------------------------------------------------------- MCB dtypes
def test_mcb_refuses_integer_inputs_instead_of_truncating():
    fusion = fl.MCB((6, 9), 5, mm_dim=32)
    with pytest.raises(
        TypeError, match=r"MCB: input 0 must be a floating-point tensor .*float32, got torch.int64"
    ):
        fusion(torch.ones(2, 6, dtype=torch.long), torch.ones(2, 9, dtype=torch.long))


def test_mcb_refuses_float64_inputs_into_a_float32_fusion():
    fusion = fl.MCB((6, 9), 5, mm_dim=32)
    with pytest.raises(
        TypeError, match=r"MCB: input 1 has dtype torch.float64 but the fusion's parameters are"
    ):
        fusion(torch.randn(2, 6), torch.randn(2, 9, dtype=torch.float64))


def test_mcb_still_runs_under_autocast_and_in_float64():
    fusion = fl.MCB((6, 9), 5, mm_dim=32)
    x, y = torch.randn(2, 6), torch.randn(2, 9)
    with torch.autocast("cpu", dtype=torch.bfloat16):
        assert fusion(x.bfloat16(), y.bfloat16()).dtype == torch.bfloat16
    double = fl.MCB((6, 9), 5, mm_dim=32, dtype=torch.float64)
    double.load_state_dict(fusion.state_dict())
    fusion_tolerance(fusion, torch.float32).assert_close(
        fusion(x, y).double(), double(x.double(), y.double()), "float32 MCB"
    )


# ----------------------------------------------------------------------------------------- numpy scalars
def test_numpy_integers_and_bools_are_accepted_and_stored_as_python_values():
    torch.manual_seed(0)
    from_numpy = fl.BLOCK(
        (np.int64(6), np.int32(6)), np.int64(3), mm_dim=np.int64(8), chunks=np.int64(2), rank=np.uint8(2),
        shared=np.bool_(True), dropout_input=np.float32(0.25),
    )  # fmt: skip
    torch.manual_seed(0)
    plain = fl.BLOCK((6, 6), 3, mm_dim=8, chunks=2, rank=2, shared=True, dropout_input=0.25)
    assert from_numpy.input_dims == (6, 6)
    assert [type(d) for d in from_numpy.input_dims] == [int, int]
    assert (type(from_numpy.mm_dim), type(from_numpy.rank), from_numpy.shared) == (int, int, True)
    assert type(from_numpy.dropout_input) is float
    config = from_numpy.config()
    assert json.loads(json.dumps(config)) == {**plain.config(), "dropout_input": config["dropout_input"]}
    x, y = torch.randn(2, 6), torch.randn(2, 6)
    torch.testing.assert_close(from_numpy.eval()(x, y), plain.eval()(x, y), rtol=0, atol=0)


def test_bools_are_still_not_ints_nor_ints_bools():
    with pytest.raises(TypeError, match=r"BLOCK: mm_dim must be an int, got np.True_"):
        fl.BLOCK((6, 5), 3, mm_dim=np.bool_(True))
    with pytest.raises(TypeError, match=r"BLOCK: shared must be a bool, got np.int64\(1\)"):
        fl.BLOCK((6, 6), 3, shared=np.int64(1))


def test_config_of_a_users_fusion_that_keeps_numpy_values_is_json_safe():
    class Scaled(fl.Fusion, free_form=True):
        def __init__(self, input_dims, output_dim, *, width=4, scales=(0.5,)):
            super().__init__(input_dims, output_dim, width=width, scales=scales)  # stored as given

        def fusion_forward(self, x, y):
            return x.new_zeros((*torch.broadcast_shapes(x.shape[:-1], y.shape[:-1]), self.output_dim))

    fl.register("scaled_for_test")(Scaled)
    try:
        config = Scaled((2, 3), 1, width=np.int64(7), scales=np.array([0.5, 2.0])).config()
        assert json.loads(json.dumps(config))["width"] == 7
        assert config["scales"] == [0.5, 2.0]
    finally:
        fl.unregister("scaled_for_test")


# ------------------------------------------------------------------------------------ sizes that cannot fit
def test_a_fusion_too_large_for_memory_names_the_option_and_the_size():
    with pytest.raises(
        ValueError, match=r"Tucker: 125,000,085,003 parameters need 500,000,340,012 bytes"
    ) as error:
        fl.Tucker((6, 5), 3, mm_dim=5000)
    assert "mostly from mm_dim=5000" in str(error.value)
    assert "device='meta'" in str(error.value)


def test_the_refusal_uses_the_device_memory_and_the_dtype(monkeypatch):
    monkeypatch.setattr(_memory, "available_bytes", lambda device: 300 * 2**20)
    fl.MUTAN((6, 5), 3, mm_dim=1600, rank=15)  # 77 M parameters in float32 = 296 MiB: fits
    with pytest.raises(ValueError, match=r"MUTAN: .*in torch.float64, more than the 314,572,800 bytes"):
        fl.MUTAN((6, 5), 3, mm_dim=1600, rank=15, dtype=torch.float64)
    with pytest.raises(ValueError, match=r"mostly from mm_dim=1600 \(halving it divides the size by 4.0\)"):
        fl.MUTAN((6, 5), 3, mm_dim=1600, rank=15, dtype=torch.float64)


def test_meta_construction_is_allowed_at_any_size():
    assert fl.Tucker((6, 5), 3, mm_dim=5000, device="meta").core.shape == (5000, 5000, 5000)
    with torch.device("meta"):
        assert fl.Bilinear((60_000, 50_000), 3000).weight.is_meta


# ------------------------------------------------------------------------------ normalisation at any scale
# Every fusion with an option of role "normalization", at its small config with the normalisation on (and
# no input activation, which would zero half the inputs), at the smallest input scale where a norm of the
# signed square roots overflows float32 while the fused vector is still finite: each fusion's product has
# its own degree in the inputs, so the scale is searched for (in steps of 2**(1/8)), not written down.
NORMALIZING = sorted(n for n in fl.list_fusions() if "normalization" in fl.get_fusion_class(n).slots)


class _NormOverflow(TorchFunctionMode):
    """Records whether a ``torch.linalg.vector_norm`` (l2_normalize's plain norm) overflowed, and whether
    one was given a non-finite input (then the scale is past the fused vector's own range)."""

    def __init__(self) -> None:
        super().__init__()
        self.overflowed = self.non_finite_input = False

    def __torch_function__(self, func, types, args=(), kwargs=None):
        out = func(*args, **(kwargs or {}))
        if func is torch.linalg.vector_norm:
            self.non_finite_input |= not bool(torch.isfinite(args[0]).all())
            self.overflowed |= not bool(torch.isfinite(out).all())
        return out


def overflowing_scale(fusion, inputs) -> float | None:
    """The smallest power of 2**(1/8) at which the normalisation's plain norm overflows (None: none does
    before the fused vector itself does)."""
    for step in range(8 * 128):
        scale = 2.0 ** (step / 8)
        recorder = _NormOverflow()
        with torch.no_grad(), recorder:
            out = fusion(*(x * scale for x in inputs))
        if recorder.non_finite_input or not torch.isfinite(out).all():
            return None
        if recorder.overflowed:
            return scale
    return None


def test_every_fusion_that_normalises_is_checked():
    assert NORMALIZING == [
        "block",
        "block_tucker",
        "linear_sum",
        "mcb",
        "mfb",
        "mfh",
        "mlb",
        "mutan",
        "tucker",
    ]


@pytest.mark.parametrize("name", NORMALIZING)
def test_normalised_fusions_are_scale_robust(name):
    cls = fl.get_fusion_class(name)
    config = {**cls.small_config, cls.slots["normalization"]: True}
    if "input_activation" in cls.slots:
        config[cls.slots["input_activation"]] = None
    torch.manual_seed(0)
    fusion = fl.create(name, **config).eval()
    inputs = [
        torch.randn(4, d, generator=torch.Generator().manual_seed(i)) for i, d in enumerate(fusion.input_dims)
    ]
    scale = overflowing_scale(fusion, inputs)
    assert scale is not None, f"{name}: no input scale overflows the norm while the fused vector is finite"
    with torch.no_grad():
        huge = fusion(*(x * scale for x in inputs))
        smaller = fusion(*(x * (scale / 30) for x in inputs))
    assert torch.isfinite(huge).all()
    # Scaled by 30, not a power of two: the same formula, rounded differently.
    fusion_tolerance(fusion, torch.float32).assert_close(
        huge, smaller, f"{name} at {scale:g} against {scale / 30:g}"
    )


def test_l2_normalize_matches_the_float64_reference_at_every_magnitude():
    z = torch.randn(3, 7, dtype=torch.float64)
    expected = z / z.norm(dim=-1, keepdim=True)
    for scale, dtype in [
        (1e-6, torch.float32),
        (1.0, torch.float32),
        (1e30, torch.float32),
        (1e300, torch.float64),
    ]:
        scaled = (z * scale).to(dtype)
        torch.testing.assert_close(F.l2_normalize(scaled).double(), expected, rtol=1e-5, atol=1e-6)
    # Below eps the old semantics hold: z / eps, not a unit vector.
    tiny = torch.tensor([[1e-20, 0.0]], dtype=torch.float64)
    torch.testing.assert_close(F.l2_normalize(tiny), tiny / 1e-12)
    assert torch.equal(F.l2_normalize(torch.zeros(2, 3)), torch.zeros(2, 3))


# ------------------------------------------------------------------------------------------ misspellings
def test_a_misspelled_option_names_the_public_fusion_and_the_close_match():
    with pytest.raises(
        TypeError, match=r"^MLB: unknown option 'mm_dims' \(did you mean 'mm_dim'\?\); MLB takes .*mm_dim"
    ):
        fl.MLB((6, 5), 3, mm_dims=8)
    with pytest.raises(
        TypeError, match=r"^BLOCK: unknown options 'rnak' \(did you mean 'rank'\?\), 'colour'"
    ):
        fl.create("block", (6, 5), 3, rnak=3, colour="red")


# ---------------------------------------------------------------------------------- class names, typing
@pytest.mark.parametrize("name", fl.list_fusions())
def test_every_class_name_reaches_its_fusion(name):
    cls = fl.get_fusion_class(name)
    assert fl.get_fusion_class(cls.__name__) is cls
    assert type(fl.create(cls.__name__, **SMALL[name])) is cls


def test_create_is_typed_as_returning_a_fusion():
    assert typing.get_type_hints(fl.create)["return"] is fl.Fusion
    assert typing.get_type_hints(fl.get_fusion_class)["return"] == type[fl.Fusion]


# ------------------------------------------------------------------------------- one sequence of inputs
@pytest.mark.parametrize("name", fl.list_fusions())
def test_a_list_or_tuple_of_inputs_is_the_same_call(name):
    fusion = fl.create(name, **SMALL[name]).eval()
    inputs = [torch.randn(3, d) for d in fusion.input_dims]
    with torch.no_grad():
        unpacked = fusion(*inputs)
        assert torch.equal(fusion(list(inputs)), unpacked)
        assert torch.equal(fusion(tuple(inputs)), unpacked)
    with pytest.raises(ValueError, match="expected 2 inputs"):
        fusion([inputs[0]])


# ------------------------------------------------------------------------------- unclear errors, named
@pytest.mark.parametrize(
    ("dtype", "message"),
    [
        ("float32", r"dtype must be a torch.dtype \(torch.float32\), got 'float32' \(type str\)"),
        (np.float64, r"dtype must be a torch.dtype \(torch.float64\), got <class 'numpy.float64'>"),
        (np.dtype("float16"), r"dtype must be a torch.dtype \(torch.float16\), got dtype\('float16'\)"),
        (torch.int64, r"dtype must be a floating-point torch.dtype, got torch.int64"),
    ],
)
def test_a_dtype_that_is_not_a_torch_dtype_is_named(dtype, message):
    # A string or numpy dtype failed inside the memory check ('str' object has no attribute 'itemsize').
    with pytest.raises(TypeError, match=rf"^MLB: {message}"):
        fl.MLB((6, 9), 5, mm_dim=8, dtype=dtype)


def test_a_fusion_too_large_blames_the_size_it_grows_with_not_a_rounding_of_halving(monkeypatch):
    # MCB's count is (mm_dim + 1) * output_dim: halving output_dim=5 gives 2 (a factor 2.5), which made
    # it the culprit of mm_dim=2**31.
    monkeypatch.setattr(_memory, "available_bytes", lambda device: 2**30)
    with pytest.raises(
        ValueError, match=r"the size comes mostly from mm_dim=2147483648 \(halving it divides"
    ):
        fl.MCB((6, 9), 5, mm_dim=2**31)


def test_a_present_mask_that_does_not_broadcast_is_named():
    fusion = fl.MLB((6, 9), 5, mm_dim=8, missing_inputs=True)
    with pytest.raises(
        ValueError,
        match=r"^MLB: present of shape \(3, 2\) does not broadcast with the inputs: its leading dims \(3,\) against \(4,\)",
    ):
        fusion(torch.randn(4, 6), torch.randn(4, 9), present=torch.ones(3, 2, dtype=torch.bool))
    # Broadcasting ones still work, both ways.
    assert fusion(torch.randn(4, 6), torch.randn(4, 9), present=torch.ones(1, 2, dtype=torch.bool)).shape == (
        4,
        5,
    )


def test_an_attention_mask_that_does_not_broadcast_is_named():
    pool = fl.AttentionPool(5, 7, fusion="mlb", mm_dim=8)
    with pytest.raises(
        ValueError,
        match=r"^AttentionPool: mask of shape \(3, 6\) does not broadcast with the query and tokens: its leading dims \(3,\) against \(4,\)",
    ):
        pool(torch.randn(4, 5), torch.randn(4, 6, 7), torch.ones(3, 6, dtype=torch.bool))


def test_a_renamed_option_through_create_warns_at_the_users_line():
    # The warning pointed into _registry.py; it must point at the user's line.
    with pytest.warns(FutureWarning, match=r"'dropout_pre_lin' is now called 'dropout_pre_norm'") as caught:
        fl.create("mfh", (6, 9), 5, mm_dim=8, factor=2, dropout_pre_lin=0.1)
    assert [w.filename for w in caught] == [__file__]


def test_a_renamed_option_is_shown_by_the_default_filters_in_a_script(tmp_path):
    import subprocess
    import sys

    script = tmp_path / "user_script.py"
    script.write_text(
        "import fusionlib as fl\nfl.create('mfh', (6, 9), 5, mm_dim=8, factor=2, dropout_pre_lin=0.1)\n"
    )
    result = subprocess.run([sys.executable, str(script)], capture_output=True, text=True, check=True)
    assert f"{script}:2: FutureWarning: MFH: the option 'dropout_pre_lin'" in result.stderr


def test_a_renamed_option_in_the_users_own_package_is_shown_by_the_default_filters(tmp_path):
    # A DeprecationWarning warned at a line outside __main__ is hidden by Python's default filters.
    import subprocess
    import sys

    package = tmp_path / "usermodels"
    package.mkdir()
    (package / "__init__.py").write_text("")
    (package / "heads.py").write_text(
        "import fusionlib as fl\n\n\ndef head():\n    return fl.create('mfh', (6, 9), 5, mm_dim=8, factor=2, dropout_pre_lin=0.1)\n"
    )
    script = tmp_path / "train.py"
    script.write_text("from usermodels.heads import head\nhead()\n")
    result = subprocess.run(
        [sys.executable, str(script)], capture_output=True, text=True, check=True, cwd=tmp_path
    )
    assert f"{package / 'heads.py'}:5: FutureWarning: MFH: the option 'dropout_pre_lin'" in result.stderr


# ------------------------------------------------------------- inputs by name: mappings, reserved names
def test_a_defaultdict_of_inputs_is_read_by_membership_never_indexed():
    from collections import defaultdict

    fusion = fl.create("mlb", input_dims={"v": 3, "t": 4}, output_dim=2, mm_dim=6, missing_inputs=True)
    inputs = defaultdict(lambda: None, {"v": torch.randn(2, 3), "tt_typo": torch.randn(2, 4)})
    with pytest.raises(ValueError, match="unknown input 'tt_typo'; the declared inputs are 'v', 't'"):
        fusion(inputs)
    assert sorted(inputs) == ["tt_typo", "v"]  # the caller's mapping is left as it was
    # Every declared name given: the same call as a plain dict.
    full = defaultdict(lambda: None, {"v": torch.randn(2, 3), "t": torch.randn(2, 4)})
    torch.testing.assert_close(fusion(full), fusion(dict(full)), rtol=0, atol=0)


@pytest.mark.parametrize("reserved", ["self", "present"])
def test_a_modality_named_as_the_calls_own_argument_is_refused_when_built(reserved):
    with pytest.raises(ValueError, match=rf"'{reserved}' cannot name a modality"):
        fl.create("mlb", input_dims={reserved: 3, "t": 4}, output_dim=2)


def test_interop_names_a_repeated_input_name():
    from fusionlib.interop import InteropError, from_reference

    options = {"type": "MLB", "input_dims": [3, 4], "output_dim": 2, "mm_dim": 6}
    with pytest.raises(InteropError, match=r"input_names must be distinct, got 'a' twice in \['a', 'a'\]"):
        from_reference(options, input_names=["a", "a"])


@pytest.mark.parametrize("call", ["from_reference", "convert_state_dict", "reference_state_dict"])
def test_interop_names_a_state_dict_key_that_is_not_a_string(call):
    from fusionlib import interop

    options = {"type": "MLB", "input_dims": [3, 4], "output_dim": 2, "mm_dim": 6}
    if call == "reference_state_dict":
        fusion = interop.from_reference(options)
        convert = lambda: interop.reference_state_dict(fusion, {0: torch.zeros(1)})  # noqa: E731
    else:
        convert = lambda: getattr(interop, call)(options, {0: torch.zeros(1)})  # noqa: E731
    with pytest.raises(interop.InteropError, match=r"state_dict keys must be strings .* the int key 0"):
        convert()
