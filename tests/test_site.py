"""The course site: built once per session by ``pmpc_edu.site.build_site`` (Sphinx with
warnings as errors, every lesson executed in fast mode) and opened in headless Chromium.

Checked in the browser (Playwright driving Debian's ``/usr/bin/chromium``): the index, a theory
page and every lesson page load without console errors, page errors or failed requests; math
is typeset by the locally served MathJax; each lesson page shows its figures (every ``img``
loaded with a natural width > 0); no displayed equation of a theory page, a lesson page or an
API page (the docstrings) is wider than the text column. Checked on the files: every internal
link and anchor of every page resolves, and nothing is loaded from the network.

``.ci/run`` installs Chromium when it is missing; the browser tests skip, with the reason,
only when it could not be installed (``PMPC_CHROMIUM_UNAVAILABLE``) or, outside CI, when it is
absent. Screenshots of three pages are written to ``PMPC_SITE_SCREENSHOTS`` (a folder) when
that variable is set. ``PMPC_SITE_CACHE`` reuses a cache folder between sessions. The build
runs in a background process from the end of collection (``tests/conftest.py``).
"""

from __future__ import annotations

import importlib
import os
import re
import shutil
from html.parser import HTMLParser
from pathlib import Path
from urllib.parse import unquote, urlsplit

import pytest

ROOT = Path(__file__).resolve().parents[1]
LESSONS = sorted(p.stem for p in (ROOT / "lessons").glob("[0-9][0-9]_*.ipynb"))
CHROMIUM = "/usr/bin/chromium"
CHROMIUM_ARGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--no-first-run",
]
THEORY_PAGE = "theory/ocp.html"


def _require(module: str):
    """Import ``module``; outside CI skip (naming the extra) when it is not installed."""
    if os.environ.get("CI"):
        return importlib.import_module(module)
    return pytest.importorskip(module, reason="the site tests need the docs extra: "
                               "pip install '.[docs]'")


@pytest.fixture(scope="session")
def site(tmp_path_factory, background_site):
    """Path of the built site (one build per session; started at collection, see conftest)."""
    _require("sphinx")
    from pmpc_edu.site import build_site

    if background_site is not None:
        out = background_site()
        assert (out / "index.html").is_file()
        return out
    out = tmp_path_factory.mktemp("site")
    cache = os.environ.get("PMPC_SITE_CACHE") or tmp_path_factory.mktemp("site_cache")
    index = build_site(out, source=ROOT, cache=cache, quiet=True)
    assert index == out / "index.html"
    return out


@pytest.fixture(scope="session")
def browser():
    reason = os.environ.get("PMPC_CHROMIUM_UNAVAILABLE")
    if reason:
        pytest.skip(f"Chromium could not be installed: {reason}")
    if not Path(CHROMIUM).is_file() or shutil.which(CHROMIUM) is None:
        if os.environ.get("CI"):
            pytest.fail(f"{CHROMIUM} is missing in CI (.ci/run installs Debian's chromium)")
        pytest.skip(f"{CHROMIUM} not found: apt-get install chromium to run the browser tests")
    sync_api = _require("playwright.sync_api")
    with sync_api.sync_playwright() as pw:
        b = pw.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS, headless=True)
        yield b
        b.close()


class _Page:
    """One page opened in the browser, with everything it reported."""

    def __init__(self, browser, path: Path):
        self.context = browser.new_context(viewport={"width": 1280, "height": 1000})
        self.page = self.context.new_page()
        self.errors: list[str] = []
        self.page.on("console", self._console)
        self.page.on("pageerror", lambda exc: self.errors.append(f"pageerror: {exc}"))
        self.page.on(
            "requestfailed",
            lambda req: self.errors.append(f"request failed: {req.url} ({req.failure})"),
        )
        self.external: list[str] = []
        self.page.on("request", self._request)
        self.page.goto(path.as_uri(), wait_until="load")

    def _console(self, msg):
        if msg.type == "error":
            self.errors.append(f"console error: {msg.text}")

    def _request(self, req):
        if not req.url.startswith(("file:", "data:", "about:", "blob:")):
            self.external.append(req.url)

    def typeset(self) -> dict:
        """Wait for MathJax; return the counts of math elements and typeset containers."""
        self.page.wait_for_function(
            "() => !document.querySelector('.math') || (window.MathJax && MathJax.startup"
            " && MathJax.startup.promise)",
            timeout=30_000,
        )
        self.page.evaluate(
            "() => window.MathJax && MathJax.startup ? MathJax.startup.promise : null"
        )
        return self.page.evaluate(
            """() => ({
                math: document.querySelectorAll('.math').length,
                typeset: document.querySelectorAll('mjx-container').length,
                raw: Array.from(document.querySelectorAll('.math'))
                          .filter(e => !e.querySelector('mjx-container')).length,
                mathjax_src: Array.from(document.scripts).map(s => s.src)
                                  .filter(s => s.includes('mathjax')),
            })"""
        )

    def images(self) -> list[dict]:
        self.page.evaluate("() => window.scrollTo(0, document.body.scrollHeight)")
        self.page.wait_for_function(
            "() => Array.from(document.images).every(i => i.complete)", timeout=30_000
        )
        return self.page.evaluate(
            """() => Array.from(document.querySelectorAll('article img')).map(i => ({
                src: i.getAttribute('src'), width: i.naturalWidth, complete: i.complete}))"""
        )

    def close(self):
        self.context.close()


def _wide_equations(page: _Page) -> list:
    """The displayed equations (their label or first characters) wider than the text."""
    return page.page.evaluate(
        """() => Array.from(document.querySelectorAll('div.math'))
            .filter(d => d.scrollWidth > d.clientWidth + 2)
            .map(d => d.id || d.textContent.slice(0, 60))"""
    )


def _open(browser, site: Path, rel: str) -> _Page:
    path = site / rel
    assert path.is_file(), f"{rel} was not built"
    return _Page(browser, path)


def test_site_has_the_pages_and_local_mathjax(site):
    assert (site / "index.html").is_file()
    assert (site / "_static" / "mathjax" / "tex-chtml.js").is_file(), "MathJax is not vendored"
    for lesson in LESSONS:
        assert (site / "lessons" / f"{lesson}.html").is_file(), lesson
    for page in ("theory/index", "theory/choices", "theory/references", "results",
                 "calibration", "montecarlo", "api/index", "api/pmpc_edu.tightening"):
        assert (site / f"{page}.html").is_file(), page
    html = (site / THEORY_PAGE).read_text()
    assert "_static/mathjax/tex-chtml.js" in html
    assert not re.search(r"<script[^>]+src=\"https?://", html), "a script comes from the network"


def test_lesson_pages_carry_outputs(site):
    """The notebooks are committed without outputs; the site shows them executed."""
    for lesson in LESSONS:
        html = (site / "lessons" / f"{lesson}.html").read_text()
        assert 'class="cell_output' in html, f"{lesson} has no output"
        assert "Traceback" not in html, f"{lesson} shows a traceback"


def test_index_loads_cleanly(site, browser):
    page = _open(browser, site, "index.html")
    try:
        assert page.page.title().startswith("pmpc_edu")
        page.typeset()
        assert page.errors == []
        assert page.external == []
        _screenshot(page, "index")
    finally:
        page.close()


def test_theory_page_typesets_math(site, browser):
    page = _open(browser, site, THEORY_PAGE)
    try:
        counts = page.typeset()
        assert counts["math"] > 10
        assert counts["typeset"] >= counts["math"]
        assert counts["raw"] == 0, "some math was left untypeset"
        assert all("_static/mathjax/" in s and s.startswith("file:") for s in counts["mathjax_src"])
        assert page.errors == []
        assert page.external == []
        _screenshot(page, "theory")
    finally:
        page.close()


THEORY_PAGES = sorted(p.stem for p in (ROOT / "docs" / "theory").glob("*.md"))


@pytest.mark.parametrize("name", THEORY_PAGES)
def test_theory_pages_fit_the_column(site, browser, name):
    """Every theory page loads cleanly and no displayed equation is wider than the text."""
    page = _open(browser, site, f"theory/{name}.html")
    try:
        counts = page.typeset()
        assert counts["raw"] == 0
        wide = _wide_equations(page)
        assert wide == [], f"equations wider than the column: {wide}"
        assert page.errors == []
    finally:
        page.close()


def test_api_pages_fit_the_column(site, browser):
    """No displayed equation of a docstring is wider than the text, on any API page."""
    from pmpc_edu.site import api_modules

    wide_pages = {}
    for name in api_modules():
        page = _open(browser, site, f"api/{name}.html")
        try:
            page.typeset()
            wide = _wide_equations(page)
            if wide:
                wide_pages[name] = wide
            assert page.errors == [], (name, page.errors)
        finally:
            page.close()
    assert wide_pages == {}, f"equations wider than the column: {wide_pages}"


@pytest.mark.parametrize("lesson", LESSONS)
def test_lesson_page_shows_figures_and_math(site, browser, lesson):
    page = _open(browser, site, f"lessons/{lesson}.html")
    try:
        counts = page.typeset()
        assert counts["raw"] == 0, "some math was left untypeset"
        assert counts["math"] == 0 or counts["typeset"] >= counts["math"]
        wide = _wide_equations(page)
        assert wide == [], f"equations wider than the column: {wide}"
        images = page.images()
        assert images, f"{lesson} shows no figure"
        broken = [i["src"] for i in images if not (i["complete"] and i["width"] > 0)]
        assert broken == [], f"images not loaded: {broken}"
        assert page.errors == []
        assert page.external == []
        if lesson == LESSONS[3]:  # the view around its first figure
            page.page.locator("article img").first.scroll_into_view_if_needed()
            _screenshot(page, "lesson")
    finally:
        page.close()


def _screenshot(page: _Page, name: str) -> None:
    folder = os.environ.get("PMPC_SITE_SCREENSHOTS")
    if not folder:
        return
    Path(folder).mkdir(parents=True, exist_ok=True)
    target = Path(folder) / f"{name}.png"
    page.page.screenshot(path=str(target), full_page=False)
    assert target.stat().st_size > 10_000


# ---------------------------------------------------------------- links, on the files


class _Links(HTMLParser):
    def __init__(self):
        super().__init__()
        self.links: list[str] = []
        self.ids: set[str] = set()

    def handle_starttag(self, tag, attrs):
        a = dict(attrs)
        if "id" in a and a["id"]:
            self.ids.add(a["id"])
        if tag == "a" and a.get("name"):
            self.ids.add(a["name"])
        for key in ("href", "src"):
            if a.get(key) and tag in ("a", "img", "link", "script", "iframe"):
                self.links.append(a[key])


def _parse(path: Path) -> _Links:
    parser = _Links()
    parser.feed(path.read_text(errors="replace"))
    return parser


def test_internal_links_resolve(site):
    pages = sorted(site.rglob("*.html"))
    assert len(pages) > 20
    parsed = {p: _parse(p) for p in pages}
    bad = []
    checked = 0
    for page, info in parsed.items():
        for link in info.links:
            parts = urlsplit(link)
            if parts.scheme or link.startswith(("//", "mailto:", "javascript:", "data:")):
                continue
            target = page if not parts.path else (page.parent / unquote(parts.path)).resolve()
            if target.is_dir():
                target = target / "index.html"
            checked += 1
            if not target.is_file():
                bad.append(f"{page.relative_to(site)}: {link} (missing file)")
            elif parts.fragment and target.suffix == ".html":
                ids = parsed[target].ids if target in parsed else _parse(target).ids
                if unquote(parts.fragment) not in ids:
                    bad.append(f"{page.relative_to(site)}: {link} (missing anchor)")
    assert checked > 500
    assert bad == []


def test_every_equation_and_choice_label_is_a_target(site):
    """The labels the docstrings and lessons cite exist as anchors in the theory pages."""
    ids = set()
    for page in (site / "theory").glob("*.html"):
        ids |= _parse(page).ids
    from test_citations import defined_labels

    for label in defined_labels():
        assert label in ids or f"equation-{label}" in ids, label


# ---------------------------------------------------------------- the build command


def test_docs_command_and_bad_input(tmp_path):
    from pmpc_edu.cli import build_parser
    from pmpc_edu.site import api_modules, build_site, find_source

    args = build_parser().parse_args(["docs", "--out", str(tmp_path / "s")])
    assert args.out == str(tmp_path / "s") and args.execute == "cache"
    assert find_source(ROOT) == ROOT
    with pytest.raises(ValueError, match="source"):
        find_source(tmp_path)
    with pytest.raises(ValueError, match="execute"):
        build_site(tmp_path / "s", source=ROOT, execute="sometimes")
    modules = api_modules()
    assert "pmpc_edu.tightening" in modules and "pmpc_edu.site" in modules
    assert not any(part.startswith("_") for m in modules for part in m.split("."))
    assert not any(m.startswith("pmpc_edu.exercises.") for m in modules)
