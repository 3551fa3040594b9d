"""What a user outside the repository meets first: the quickstart run as a script, the messages of common
mistakes (a block.bootstrap config's ``type=``, a typo'd name, float64 or integer inputs, a 0/1 mask) and
reprs that fit a screen."""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest
import torch

import fusionlib as fl

ROOT = Path(__file__).resolve().parent.parent


@pytest.mark.slow
def test_the_quickstart_runs_as_a_script_from_anywhere(tmp_path):
    # From a directory that is not the clone, with the clone off the path: what a user with the wheel runs.
    env = {key: value for key, value in os.environ.items() if key != "PYTHONPATH"}
    result = subprocess.run(
        [sys.executable, str(ROOT / "examples" / "quickstart.py")],
        cwd=tmp_path, env=env, capture_output=True, text=True, timeout=300, check=False,
    )  # fmt: skip
    assert result.returncode == 0, result.stderr
    lines = result.stdout.splitlines()
    assert any(line.startswith("deepset") for line in lines), result.stdout
    final = [line for line in lines if line.startswith("step  300")]
    assert final, result.stdout
    accuracy = float(final[0].split("test accuracy ")[1].split("%")[0])
    assert accuracy > 50.0, f"BLOCK did not learn the rank-4 rule: {final[0]}"  # chance is 14.3%


def test_list_fusions_takes_a_wildcard_pattern():
    assert fl.list_fusions("*block*") == ["block", "block_tucker"]
    assert fl.list_fusions("M?B") == ["mcb", "mfb", "mlb"]
    assert fl.list_fusions("*mlp*", include_aliases=True) == ["cat_mlp", "concat_mlp", "concatmlp"]
    assert fl.list_fusions("nothing*") == []
    with pytest.raises(TypeError, match=r"pattern must be a string such as '\*block\*', got int"):
        fl.list_fusions(3)


def test_an_unknown_fusion_lists_the_names_not_every_alias():
    with pytest.raises(ValueError, match=r"unknown fusion 'concat-mlp2'") as caught:
        fl.create("concat-mlp2", (2, 3), 4)
    message = str(caught.value)
    listed = message.split("choose one of ")[1].split(";")[0].split(", ")
    assert listed == fl.list_fusions()
    assert "concatmlp" not in listed
    assert message.endswith("did you mean 'cat_mlp'?")


def test_a_block_bootstrap_config_key_points_at_interop():
    with pytest.raises(
        TypeError, match=r"the fusion is named by name=, got type='block'.*interop.fusion_config"
    ):
        fl.create(type="block", input_dims=(2, 3), output_dim=4)
    with pytest.raises(TypeError, match=r"create: missing the fusion's name, one of attention_sum, bilinear"):
        fl.create(input_dims=(2, 3), output_dim=4)


@pytest.mark.parametrize("name", ["mlb", "block", "cat_mlp", "film", "bilinear"])
def test_inputs_of_another_dtype_are_a_type_error_naming_the_input_and_both_dtypes(name):
    fusion = fl.create(name, **fl.get_fusion_class(name).small_config)
    x, y = (torch.randn(2, d) for d in fusion.input_dims)
    with pytest.raises(
        TypeError,
        match=r"input 0 has dtype torch.float64, the fusion's parameters torch.float32; convert the inputs "
        r"\(x.to\(torch.float32\)\) or the fusion \(fusion.to\(torch.float64\)\)",
    ):
        fusion(x.double(), y.double())
    with pytest.raises(TypeError, match=r"input 0 has dtype torch.int64; fusions take floating-point inputs"):
        fusion(x.long(), y.long())
    with torch.autocast("cpu", dtype=torch.bfloat16):  # autocast casts for the fusion: accepted
        assert fusion(x.bfloat16(), y.bfloat16()).shape[-1] == fusion.output_dim


def test_a_named_input_of_another_dtype_is_named():
    fusion = fl.create("mlb", input_dims={"video": 4, "text": 5}, output_dim=3)
    with pytest.raises(TypeError, match=r"input 'text' has dtype torch.float16"):
        fusion(video=torch.randn(2, 4), text=torch.randn(2, 5).half())


def test_a_zero_one_mask_says_how_to_convert_it_and_no_mask_is_printed():
    fusion = fl.create("mlb", (4, 5), 3, missing_inputs=True)
    mask = torch.ones(300, 2, dtype=torch.long)
    with pytest.raises(TypeError) as caught:
        fusion(torch.randn(300, 4), torch.randn(300, 5), present=mask)
    assert str(caught.value).endswith(
        "got a tensor of dtype int64 and shape (300, 2); a mask of 0 and 1 converts with present.bool()"
    )
    pool = fl.AttentionPool(4, 6, missing_inputs=True)
    with pytest.raises(
        TypeError, match=r"present must be a bool tensor of shape \(\*,\), got a tensor of dtype float32"
    ):
        pool(torch.randn(2, 4), torch.randn(2, 3, 6), present=torch.ones(2))


def test_reprs_fit_a_screen_and_say_what_the_chunks_are():
    fusion = fl.create("block", (26, 256), 7, mm_dim=256, chunks=5, rank=5)
    text = repr(fusion)
    assert "Parameter containing" not in text
    assert "ChunkedLinear(chunks=[4 of size 52, 1 of size 48], weights=[4x52x260, 1x48x240])" in text
    assert max(len(line) for line in text.splitlines()) <= 100
    assert "rank=5" in text
    assert "input_dims=(26, 256)" in text


def _readme_block(heading: str, language: str) -> str:
    text = (ROOT / "README.md").read_text()
    section = text.split(f"## {heading}\n", 1)[1].split("\n## ", 1)[0]
    return section.split(f"```{language}\n", 1)[1].split("```", 1)[0]


def test_the_readme_example_runs_as_written(tmp_path):
    code = _readme_block("In ten lines", "python")
    assert len(code.strip().splitlines()) <= 12
    namespace: dict = {}
    exec(compile(code, "README.md", "exec"), namespace)
    assert namespace["logits"].shape == (2, 20, 7)
    assert isinstance(namespace["mutan"], fl.MUTAN)
    assert namespace["mutan"].input_names == ("trajectory", "layer3")


def test_the_readme_is_a_package_page():
    # On the package index a relative link leads nowhere: the README links only to full addresses.
    text = (ROOT / "README.md").read_text()
    links = re.findall(r"\]\(([^)]+)\)", text)
    assert all(link.startswith("https://") for link in links), links
    top = text.split("\n## ", 3)
    assert top[1].startswith("Install\n")
    assert "pip install torch-fusionlib" in top[1]
    summary = text.split("\n## ", 1)[0].lower()
    written = {"ConcatMLP": "Cat+MLP"}  # as the papers and block.bootstrap write it
    for cls in fl.registered_classes():  # the summary names every fusion
        assert written.get(cls.__name__, cls.__name__).lower() in summary, cls.__name__


def test_the_readme_commands_are_the_ones_ci_runs():
    commands = [
        line
        for line in _readme_block(
            "From a clone: set up, run the main job, run the tests", "bash"
        ).splitlines()
        if not line.startswith("#")
    ]
    ci = (ROOT / ".ci" / "run").read_text()
    setup, main_job, tests = commands
    for step in setup.split(" && "):
        assert f"python -m {step}" in ci, step
    assert main_job in ci
    assert "\npython -m pytest\n" in ci
    assert tests == "python -m pytest"
