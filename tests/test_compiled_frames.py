"""Each fusion and token module class compiles frames of its own: ``torch.compile`` keeps at most
``recompile_limit`` (8) variants per code object, so a method shared by every class made the ninth class
compiled in a process run eagerly."""

from __future__ import annotations

import torch._dynamo

import fusionlib as fl
from fusionlib.tokens import TokenModule

from .configs import SMALL


def test_every_fusion_class_has_a_forward_of_its_own():
    classes = [fl.get_fusion_class(name) for name in fl.list_fusions()]
    codes = {id(cls.forward.__code__) for cls in classes}  # code objects compare equal by value
    assert len(codes) == len(classes)
    assert fl.BLOCK.forward.__qualname__ == "BLOCK.forward"  # tracebacks name the class


def test_every_token_module_class_has_a_call_of_its_own():
    classes = list(TokenModule.classes.values())
    assert len({id(cls.__call__.__code__) for cls in classes}) == len(classes)


def test_more_fusion_classes_than_the_recompile_limit_all_compile():

    names = fl.list_fusions()
    limit = torch._dynamo.config.recompile_limit
    assert len(names) > limit
    torch._dynamo.reset()
    compiled_frames = []
    try:
        with torch._dynamo.config.patch(fail_on_recompile_limit_hit=True):
            for name in names:
                options = dict(SMALL[name])
                dims, out = options.pop("input_dims"), options.pop("output_dim")
                fusion = fl.create(name, dims, out, **options).eval()
                compiled = torch.compile(fusion, backend="eager")
                inputs = [torch.randn(3, d) for d in dims]
                with torch.no_grad():
                    torch.testing.assert_close(compiled(*inputs), fusion(*inputs))
                compiled_frames.append(name)
    finally:
        torch._dynamo.reset()
    assert compiled_frames == names
