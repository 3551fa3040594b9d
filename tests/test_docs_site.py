"""The documentation site as a reader sees it offline: built with mkdocs, loaded in headless Chromium with its
scripts run, served on localhost and opened from disk; no formula left as raw TeX, links and search that
work from file://, nothing loaded from another host, examples without doctest's machinery."""

from __future__ import annotations

import functools
import html
import http.server
import json
import os
import re
import signal
import subprocess
import sys
import tempfile
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from html.parser import HTMLParser
from pathlib import Path

import pytest

from .conftest import import_extra, require_command

ROOT = Path(__file__).resolve().parents[1]
DELIMITERS = ("\\(", "\\)", "\\[", "\\]", "$$")
CHROMIUM_FLAGS = [
    "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
    "--disable-background-networking", "--disable-component-update", "--disable-sync",
    "--virtual-time-budget=3000",
]  # fmt: skip


class _Text(HTMLParser):
    """The text a reader sees (scripts and styles left out), and the number of MathML elements."""

    def __init__(self) -> None:
        super().__init__()
        self.parts: list[str] = []
        self.math = 0
        self._hidden = 0

    def handle_starttag(self, tag: str, attrs: list) -> None:
        self._hidden += tag in ("script", "style")
        self.math += tag == "math"

    def handle_endtag(self, tag: str) -> None:
        self._hidden -= tag in ("script", "style")

    def handle_data(self, data: str) -> None:
        if not self._hidden:
            self.parts.append(data)


def _render_math():
    sys.path.insert(0, str(ROOT / "docs" / "hooks"))
    try:
        import render_math
    finally:
        sys.path.pop(0)
    return render_math


@pytest.fixture(scope="module")
def site():
    import_extra("mkdocs", "docs")
    import_extra("latex2mathml", "docs")
    require_command("chromium", "needs Debian's chromium to load the built site")
    with tempfile.TemporaryDirectory() as folder:
        environment = {**os.environ, "NO_MKDOCS_2_WARNING": "1"}
        built = subprocess.run(
            [sys.executable, "-m", "mkdocs", "build", "--strict", "--site-dir", folder],
            cwd=ROOT, env=environment, capture_output=True, text=True, timeout=300,
        )  # fmt: skip
        assert built.returncode == 0, built.stderr[-3000:]
        handler = functools.partial(http.server.SimpleHTTPRequestHandler, directory=folder)
        handler.log_message = lambda *args: None  # type: ignore[attr-defined]
        server = http.server.ThreadingHTTPServer(("127.0.0.1", 0), handler)
        thread = threading.Thread(target=server.serve_forever, daemon=True)
        thread.start()
        try:
            yield Path(folder), f"http://127.0.0.1:{server.server_address[1]}"
        finally:
            server.shutdown()


def _dump(url: str) -> str:
    with tempfile.TemporaryDirectory() as profile:
        finished = subprocess.run(
            ["chromium", *CHROMIUM_FLAGS, f"--user-data-dir={profile}", "--dump-dom", url],
            capture_output=True, text=True, timeout=120,
        )  # fmt: skip
    assert finished.returncode == 0, f"{url}: {finished.stderr[-2000:]}"
    return finished.stdout


def _pages(folder: Path) -> list[str]:
    """Every page of the built site (``page.html``: the site is built for reading from disk)."""
    pages = [p.relative_to(folder).as_posix() for p in folder.rglob("*.html")]
    return sorted(page for page in pages if not page.startswith(("assets/", "404")))


def test_no_page_shows_raw_tex_after_its_scripts_run(site):
    folder, base = site
    pages = _pages(folder)
    assert len(pages) >= 20, pages
    with ThreadPoolExecutor(max_workers=4) as pool:
        dumps = dict(zip(pages, pool.map(lambda page: _dump(f"{base}/{page}"), pages)))
    raw = {}
    for page, dom in dumps.items():
        reader = _Text()
        reader.feed(dom)
        text = "".join(reader.parts)
        found = [d for d in DELIMITERS if d in text]
        if found:
            at = text.index(found[0])
            raw[page] = text[max(0, at - 60) : at + 60]
    assert raw == {}, f"raw TeX left in the rendered pages: {raw}"
    block = _Text()
    block.feed(dumps["fusions/block.html"])
    assert block.math >= 10, "the BLOCK page rendered almost no formula"


def test_every_formula_is_rendered_to_mathml_at_build_time(site):
    folder, _ = site
    formulas = 0
    for page in folder.rglob("*.html"):
        text = page.read_text()
        formulas += text.count("<math ")
        assert "\\(" not in text.replace("\\\\(", ""), f"{page}: an inline formula was left as TeX"
    assert formulas > 100


def test_the_hook_names_a_formula_it_cannot_render():
    import_extra("latex2mathml", "docs")
    render_math = _render_math()
    rendered = render_math.render_page('<span class="arithmatex">\\(x_1 &lt; y\\)</span>', "page.md")
    assert rendered.startswith('<span class="arithmatex"><math')
    assert "<msub><mi>x</mi><mn>1</mn></msub>" in rendered
    with pytest.raises(
        ValueError, match=r"page\.md: cannot render the formula '\\\\nocommand\{a\}': unknown TeX"
    ):
        render_math.render_page('<div class="arithmatex">\\[\\nocommand{a}\\]</div>', "page.md")


def _assert_no_page_shows(folder: Path, unwanted: dict[str, str]) -> None:
    """No built page contains any key of ``unwanted``; the failure says the value (what went wrong)."""
    for page in folder.rglob("*.html"):
        text = page.read_text()
        for fragment, problem in unwanted.items():
            assert fragment not in text, f"{page}: {problem}"


def test_every_snippet_is_included(site):
    # A snippet line left as text (or reformatted by a code formatter into "--8 < --") shows as code.
    folder, _ = site
    _assert_no_page_shows(
        folder,
        {"--8&lt;--": "a snippet was not included", "--8 &lt; --": "a snippet was reformatted as Python"},
    )
    adding = (folder / "adding-a-fusion.html").read_text()
    assert "gate_logits" in adding, "the gated sum's module is not on its page"
    assert "PlainGatedSum" in adding


def test_the_site_works_opened_from_disk(site):
    # From file://, a link to a folder opens a directory listing: every navigation link must name a page.
    folder, _ = site
    home = _dump((folder / "index.html").as_uri())
    links = re.findall(r'<a href="([^"#?]+)" class="md-nav__link', home)
    assert len(links) >= 30, links
    assert all(link.endswith(".html") and (folder / link).is_file() for link in links), links
    block = _dump((folder / "fusions" / "block.html").as_uri())  # followed as a reader would
    assert "<h1" in block
    assert "BLOCK" in block
    assert "Index of" not in block


def _evaluate(url: str, expression: str, wait: float = 6.0) -> object:
    """``expression``'s value in the page at ``url`` after ``wait`` seconds of real time: Chromium driven over
    its DevTools pipe. (Under --dump-dom's virtual time the search's web worker never answers.)"""
    commands_read, commands = os.pipe()
    replies, replies_written = os.pipe()
    with tempfile.TemporaryDirectory(ignore_cleanup_errors=True) as profile:

        def pipes() -> None:  # Chromium reads the DevTools commands on fd 3 and answers on fd 4
            os.dup2(commands_read, 3)
            os.dup2(replies_written, 4)

        browser = subprocess.Popen(
            ["chromium", *CHROMIUM_FLAGS[:-1], f"--user-data-dir={profile}", "--remote-debugging-pipe", "about:blank"],
            pass_fds=(3, 4), preexec_fn=pipes, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
            start_new_session=True,  # its helper processes in one group, ended together
        )  # fmt: skip
        os.close(commands_read)
        os.close(replies_written)
        pending = b""
        counter = iter(range(1, 1000))

        def call(method: str, params: dict, session: str | None = None) -> dict:
            nonlocal pending
            number = next(counter)
            message = {
                "id": number,
                "method": method,
                "params": params,
                **({"sessionId": session} if session else {}),
            }
            os.write(commands, json.dumps(message).encode() + b"\0")
            while True:
                while b"\0" in pending:
                    raw, pending = pending.split(b"\0", 1)
                    reply = json.loads(raw)
                    if reply.get("id") == number:
                        return reply
                chunk = os.read(replies, 1 << 16)
                assert chunk, "Chromium closed its DevTools pipe"
                pending += chunk

        try:
            target = call("Target.createTarget", {"url": url})["result"]["targetId"]
            session = call("Target.attachToTarget", {"targetId": target, "flatten": True})["result"][
                "sessionId"
            ]
            time.sleep(wait)
            value = call("Runtime.evaluate", {"expression": expression, "returnByValue": True}, session)
            return value["result"]["result"].get("value")
        finally:
            os.killpg(browser.pid, signal.SIGKILL)
            browser.wait()
            os.close(commands)
            os.close(replies)


SEARCH_RESULT = "document.querySelector('.md-search-result__meta').textContent.trim()"


def test_the_search_runs_from_disk_and_over_http(site):
    folder, base = site
    for url in ((folder / "index.html").as_uri(), f"{base}/index.html"):
        shown = _evaluate(f"{url}?q=deepset", SEARCH_RESULT)
        assert re.fullmatch(r"\d+ matching documents?", str(shown)), f"{url}: the search shows {shown!r}"
    dom = _dump((folder / "index.html").as_uri() + "?q=deepset")  # from disk, the results are on the page
    assert "<mark>Deepset</mark>" in dom


def test_nothing_is_loaded_from_another_host(site):
    # Links out are fine (a reader follows them); a script, a style sheet, a font or an image is not.
    folder, _ = site
    loaded = re.compile(
        r'<(?:script|link|img|iframe|source)\b[^>]*?(?:src|href)="(https?:)?//', re.IGNORECASE
    )
    for page in folder.rglob("*.html"):
        text = page.read_text()
        assert not loaded.search(text), f"{page}: {loaded.search(text).group(0)}"
    for sheet in folder.rglob("*.css"):
        assert not re.search(r"(url\(|@import)\s*[\"']?https?://", sheet.read_text()), (
            f"{sheet} loads from the web"
        )


def test_examples_show_no_doctest_machinery_and_copy_without_prompts(site):
    folder, _ = site
    _assert_no_page_shows(
        folder,
        {
            "# doctest: +": "a doctest directive is shown",
            "Generator object at": "doctest's output of manual_seed is shown",
        },
    )
    started = (folder / "getting-started.html").read_text()
    copies = [html.unescape(value) for value in re.findall(r'data-copy="([^"]*)"', started)]
    assert len(copies) >= 5
    first = copies[0].splitlines()
    assert first[0] == "import torch, fusionlib as fl"
    assert not any(line.startswith((">>>", "...")) for copy in copies for line in copy.splitlines())
    assert "torch.Size([12, 7])" not in copies[0]  # the output is not copied
