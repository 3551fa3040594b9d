"""mkdocs hook: the pages' doctests read as examples, and their copy button copies only the code.

The examples on the pages are doctests (``pytest --doctest-glob='*.md'`` runs them), so they carry what
doctest needs and a reader does not: ``# doctest: +ELLIPSIS`` directives and the ``<torch._C.Generator
object at ...>`` that ``torch.manual_seed`` returns. Here, when the site is built, and only there:

- the directives and that output line are removed;
- a Python block whose lines start with ``>>>`` is highlighted as a console session (``pycon``: prompts and
  output styled apart from the code);
- its copy button copies the code without the prompts and without the output (``data-copy``, which
  Material's button copies instead of the block's text).
"""

from __future__ import annotations

import html
import re
from typing import Any

_FENCE = re.compile(r"^```python[ \t]*\n(.*?)^```[ \t]*$", re.DOTALL | re.MULTILINE)
_DIRECTIVE = re.compile(r"[ \t]+# doctest: \+[A-Z_, +]+[ \t]*$", re.MULTILINE)
_GENERATOR = re.compile(r"^<torch\._C\.Generator object at \.\.\.>\n", re.MULTILINE)
_PYCON = re.compile(r'<div class="language-pycon highlight">(<pre>.*?</pre>)</div>', re.DOTALL)
_TAG = re.compile(r"<[^>]+>")


def clean_session(block: str) -> str:
    """A doctest block without doctest's directives and the seed's generator output."""
    return _GENERATOR.sub("", _DIRECTIVE.sub("", block))


def code_of_session(text: str) -> str:
    """The code a reader pastes: the ``>>>`` and ``...`` lines without their prompts; output left out."""
    lines = []
    for line in text.splitlines():
        if line.startswith((">>> ", "... ")) or line in (">>>", "..."):
            lines.append(line[4:])
    return "\n".join(lines).strip("\n") + "\n"


def on_page_markdown(markdown: str, **_: Any) -> str:
    def rewrite(match: re.Match[str]) -> str:
        body = match.group(1)
        if not body.lstrip().startswith(">>>"):
            return match.group(0)
        return f"```pycon\n{clean_session(body)}```"

    return _FENCE.sub(rewrite, markdown)


def on_page_content(content: str, **_: Any) -> str:
    def annotate(match: re.Match[str]) -> str:
        text = html.unescape(_TAG.sub("", match.group(1)))
        copy = html.escape(code_of_session(text), quote=True)
        return f'<div class="language-pycon highlight" data-copy="{copy}">{match.group(1)}</div>'

    return _PYCON.sub(annotate, content)
