"""mkdocs hook: the fusion pages, the table of fusions and the table of their options, from the registry.

A fusion is one module in ``fusionlib/fusions/`` and one page ``docs/fusions/<registry name>.md``; nothing
else lists it. This hook adds every registered built-in fusion's page to the "The fusions" section of
the navigation (titled by the page's first heading), and replaces two markers in any page:

- ``<!-- fusions:table -->``: name, class, what it computes (the docstring's first line), inputs;
- ``<!-- fusions:options -->``: every option, the fusions that have it with their defaults, and what it
  does;
- ``<!-- fusion:options -->`` on a fusion's own page: its constructor's signature and options table;
- ``<!-- fusions:absent -->``: what an absent input becomes in each fusion (``missing_inputs=True``) and
  the parameters that adds;
- ``<!-- fusions:api -->``: the API reference of every fusion class (and its former names).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

SECTION = "The fusions"
_TABLE = "<!-- fusions:table -->"
_OPTIONS = "<!-- fusions:options -->"
_OWN_OPTIONS = "<!-- fusion:options -->"
_ABSENT = "<!-- fusions:absent -->"
_API = "<!-- fusions:api -->"


def built_in_fusions() -> list[tuple[str, type]]:
    """``(registry name, class)`` of every fusion defined in ``fusionlib.fusions``."""
    import fusionlib as fl

    classes = [(name, fl.get_fusion_class(name)) for name in fl.list_fusions()]
    return [(name, cls) for name, cls in classes if cls.__module__.startswith("fusionlib.fusions.")]


def page_title(page: Path) -> str:
    """The text of the page's first ``# `` heading; ``ValueError`` naming the page if it has none."""
    for line in page.read_text(encoding="utf-8").splitlines():
        if line.startswith("# "):
            return line[2:].strip()
    raise ValueError(f"{page}: a fusion page must start with a '# Title' heading")


def fusion_nav(docs_dir: Path) -> list[dict[str, str]]:
    """One nav entry per built-in fusion, in registry order; ``ValueError`` for a fusion without a page."""
    entries = []
    for name, cls in built_in_fusions():
        page = docs_dir / "fusions" / f"{name}.md"
        if not page.is_file():
            raise ValueError(f"{cls.__name__} ({name!r}) has no documentation page: write {page}")
        entries.append({page_title(page): f"fusions/{name}.md"})
    return entries


def _summary(cls: type) -> str:
    doc = (cls.__doc__ or "").strip().splitlines()
    return doc[0].rstrip(".").replace("|", "\\|") if doc else ""


def fusion_table() -> str:
    """The markdown table of the built-in fusions."""
    rows = ["| name | class | what it computes | inputs |", "|---|---|---|---|"]
    for name, cls in built_in_fusions():
        inputs = "any" if cls.max_inputs is None else str(cls.max_inputs)
        rows.append(f"| [`{name}`]({name}.md) | `{cls.__name__}` | {_summary(cls)} | {inputs} |")
    return "\n".join(rows)


def options_table() -> str:
    """One row per option name: the fusions that take it, grouped by their default, and what it does."""
    fusions = built_in_fusions()
    docs: dict[str, list[str]] = {}
    defaults: dict[str, dict[str, list[str]]] = {}
    for name, cls in fusions:
        for option_name, option in cls.options.items():
            docs.setdefault(option_name, []).append(option.doc)
            by_default = defaults.setdefault(option_name, {})
            by_default.setdefault(f"`{option.default!r}`", []).append(f"[`{name}`]({name}.md)")
    rows = ["| option | default (fusions) | what it does |", "|---|---|---|"]
    for option_name, by_default in defaults.items():
        cells = "<br>".join(f"{default}: {', '.join(names)}" for default, names in by_default.items())
        doc = max(docs[option_name], key=docs[option_name].count)  # the most common wording
        rows.append(f"| `{option_name}` | {cells} | {doc} |")
    return "\n".join(rows)


def absent_table() -> str:
    """Per fusion: its ``absent_inputs`` description and which inputs get a learned placeholder."""
    rows = ["| fusion | an absent input becomes | added parameters |", "|---|---|---|"]
    for name, cls in built_in_fusions():
        two, three = cls.placeholder_indices(2), cls.placeholder_indices(3)
        if not two:
            added = "none"
        elif two == (0, 1) and (cls.max_inputs == 2 or three == (0, 1, 2)):
            added = "the sum of `input_dims`"
        else:
            added = " + ".join(f"`input_dims[{i}]`" for i in two)
        rows.append(f"| [`{name}`](fusions/{name}.md) | {cls.absent_inputs} | {added} |")
    return "\n".join(rows)


def own_options(name: str) -> str:
    """A fusion's signature and the table of its options, from its declarations."""
    import inspect

    import fusionlib as fl

    cls = fl.get_fusion_class(name)
    signature = str(inspect.signature(cls)).replace("'", "")
    rows = [f"`{cls.__name__}{signature}`", "", "| option | default | what it does |", "|---|---|---|"]
    rows += [f"| `{n}` | `{o.default!r}` | {o.doc} |" for n, o in cls.options.items()]
    renamed = [f"`{old}` (now `{n}`)" for n, o in cls.options.items() for old in o.renamed_from]
    if renamed:
        rows += ["", f"Former names, still accepted with a `FutureWarning`: {', '.join(renamed)}."]
    return "\n".join(rows)


def api_entries() -> str:
    """The API reference of every built-in fusion class, and its former names."""
    import fusionlib as fl
    from fusionlib.fusions import ALIASES

    entries = []
    for _, cls in sorted(built_in_fusions(), key=lambda item: item[1].__name__.lower()):
        entries += [f"::: fusionlib.{cls.__name__}", "    options:", "      members: false", ""]
    for alias, name in sorted(ALIASES.items()):
        assert getattr(fl, alias) is getattr(fl, name)
        entries.append(f"`fusionlib.{alias}` is `fusionlib.{name}`, under its former name.\n")
    return "\n".join(entries)


def _sections(nav: list[Any]) -> Any:
    """Every ``{title: [entries]}`` of the navigation, nested ones included."""
    for entry in nav:
        if isinstance(entry, dict):
            for title, items in entry.items():
                if isinstance(items, list):
                    yield entry, title, items
                    yield from _sections(items)


def on_config(config: Any) -> Any:
    for entry, title, items in list(_sections(config["nav"])):
        if title == SECTION:
            overview = [item for item in items if "fusions/index.md" in str(item)]
            entry[title] = overview + fusion_nav(Path(config["docs_dir"]))
            return config
    raise ValueError(f"mkdocs.yml: the navigation has no section {SECTION!r} for the fusion pages")


def on_page_markdown(markdown: str, page: Any, **_: Any) -> str:
    if _OWN_OPTIONS in markdown:
        markdown = markdown.replace(_OWN_OPTIONS, own_options(Path(page.file.src_uri).stem))
    if _TABLE in markdown:
        markdown = markdown.replace(_TABLE, fusion_table())
    if _OPTIONS in markdown:
        markdown = markdown.replace(_OPTIONS, options_table())
    if _ABSENT in markdown:
        markdown = markdown.replace(_ABSENT, absent_table())
    if _API in markdown:
        markdown = markdown.replace(_API, api_entries())
    return markdown
