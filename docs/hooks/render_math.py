"""mkdocs hook: render every formula to MathML when the site is built, so the math shows offline.

pymdownx.arithmatex (generic mode) leaves ``\\(...\\)`` and ``\\[...\\]`` in ``arithmatex`` spans and divs
for a script to typeset in the browser; a site that loads that script from a CDN shows raw TeX without a
network. Here latex2mathml turns each formula into MathML, which browsers render natively, and a formula
it cannot convert fails the build, naming the page and the formula.
"""

from __future__ import annotations

import html
import re
from typing import Any

_FORMULA = re.compile(
    r'<(?P<tag>span|div) class="arithmatex">\s*(?P<open>\\\(|\\\[)(?P<tex>.*?)(?:\\\)|\\\])\s*</(?P=tag)>',
    re.S,
)


def render(tex: str, *, display: bool) -> str:
    """The MathML of one TeX formula (``display``: a block of its own)."""
    from latex2mathml.converter import convert

    mathml = convert(html.unescape(tex).strip(), display="block" if display else "inline")
    unknown = re.findall(r">(\\[A-Za-z]+)<", mathml)  # latex2mathml keeps a command it does not know as text
    if unknown:
        raise ValueError(f"unknown TeX command {unknown[0]}")
    return mathml


def render_page(text: str, where: str) -> str:
    """``text`` with every arithmatex formula replaced by its MathML; ``ValueError`` naming a bad one."""

    def replace(match: re.Match[str]) -> str:
        tex = match.group("tex")
        try:
            mathml = render(tex, display=match.group("open") == "\\[")
        except Exception as error:  # latex2mathml raises its own exception types
            raise ValueError(f"{where}: cannot render the formula {html.unescape(tex)!r}: {error}") from None
        tag = match.group("tag")
        return f'<{tag} class="arithmatex">{mathml}</{tag}>'

    return _FORMULA.sub(replace, text)


def on_page_content(html_text: str, page: Any, **kwargs: Any) -> str:
    from mkdocs.exceptions import PluginError

    try:
        return render_page(html_text, page.file.src_uri)
    except ValueError as error:
        raise PluginError(str(error)) from None
