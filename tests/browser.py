"""Look at an HTML page as a reader does, in headless Chromium (Debian's package).

No Playwright or Selenium: Chromium's ``--dump-dom`` runs the page, and a probe script injected
into a copy of the page records, after ``load``, whether every image decoded and whether the page
is wider than the window; the same launch takes the screenshot (the probe's record is hidden, so
the picture is the page's).  Links and anchors are checked from the HTML itself.  Pages are
checked a few at a time: a launch mostly waits, so they overlap well even on two cores.
"""

from __future__ import annotations

import html.parser
import json
import os
import re
import shutil
import subprocess
import tempfile
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from urllib.parse import unquote, urlparse

LAPTOP = (1366, 850)

_PROBE = r"""<script>
window.addEventListener('load', function () {
  var imgs = Array.prototype.map.call(document.images, function (i) {
    return [i.getAttribute('src').slice(0, 80), i.complete && i.naturalWidth > 0]; });
  // a Markdown table that did not become a table: a paragraph of "| a | b |" rows
  var raw = Array.prototype.filter.call(document.querySelectorAll('p'), function (p) {
    var t = p.textContent.trim(); return t.charAt(0) === '|' && /\|\s*-{3,}/.test(t); }).map(function (p) {
    return p.textContent.trim().slice(0, 80); });
  // ids in the first column of a table headed "id" that wrap onto a second line
  var wrapped = [];
  Array.prototype.forEach.call(document.querySelectorAll('table'), function (t) {
    var h = t.querySelector('th'); if (!h || h.textContent.trim() !== 'id') return;
    Array.prototype.forEach.call(t.querySelectorAll('tbody tr td:first-child code'), function (c) {
      if (c.getClientRects().length > 1) wrapped.push(c.textContent.slice(0, 80)); });
  });
  var d = document.createElement('pre'); d.id = 'idapbc-probe'; d.style.display = 'none';
  d.textContent = JSON.stringify({images: imgs, scroll_width: document.documentElement.scrollWidth,
                                  inner_width: window.innerWidth, tables: document.querySelectorAll('table').length,
                                  raw_tables: raw, wrapped_ids: wrapped});
  document.body.appendChild(d);
});
</script>"""


def chromium() -> str | None:
    for name in ("chromium", "chromium-browser", "google-chrome"):
        path = shutil.which(name)
        if path:
            return path
    return None


def _run(args: list[str], timeout: float = 60.0) -> str:
    exe = chromium()
    assert exe is not None
    with tempfile.TemporaryDirectory(prefix="idapbc-chromium-") as profile:  # own profile: launches may overlap
        cmd = [exe, "--headless", "--no-sandbox", "--disable-gpu", "--hide-scrollbars", f"--user-data-dir={profile}",
               f"--window-size={LAPTOP[0]},{LAPTOP[1]}", *args]
        return subprocess.run(cmd, capture_output=True, text=True, timeout=timeout).stdout


def probe(page: Path, screenshot_to: Path | None = None) -> dict:
    """Load ``page`` (with a probe injected) and return images decoded and widths; with
    ``screenshot_to``, the same launch saves a screenshot there."""
    text = page.read_text(encoding="utf-8")
    probed = page.with_name(page.stem + ".idapbc-probe.html")
    probed.write_text(text.replace("</body>", _PROBE + "</body>") if "</body>" in text else text + _PROBE,
                      encoding="utf-8")
    shot = []
    if screenshot_to is not None:
        screenshot_to.parent.mkdir(parents=True, exist_ok=True)
        shot = [f"--screenshot={screenshot_to}"]
    try:
        dom = _run(["--virtual-time-budget=8000", *shot, "--dump-dom", probed.as_uri()])
    finally:
        probed.unlink()
    m = re.search(r'<pre id="idapbc-probe"[^>]*>(.*?)</pre>', dom, re.S)
    assert m, f"the probe did not run on {page}"
    return json.loads(html.unescape(m.group(1)))


def screenshot(page: Path, target: Path) -> Path:
    target.parent.mkdir(parents=True, exist_ok=True)
    _run(["--virtual-time-budget=8000", f"--screenshot={target}", page.as_uri()])
    return target


class _Links(html.parser.HTMLParser):
    def __init__(self):
        super().__init__()
        self.ids: set[str] = set()
        self.hrefs: list[str] = []

    def handle_starttag(self, tag, attrs):
        a = dict(attrs)
        for key in ("id", "name"):
            if a.get(key):
                self.ids.add(a[key])
        if tag == "a" and a.get("href"):
            self.hrefs.append(a["href"])


def parse_links(page: Path) -> _Links:
    p = _Links()
    p.feed(page.read_text(encoding="utf-8"))
    return p


def broken_links(page: Path, root: Path) -> list[str]:
    """Internal links of ``page`` whose file or anchor does not exist (external URLs are skipped)."""
    bad = []
    own = parse_links(page)
    for href in own.hrefs:
        url = urlparse(href)
        if url.scheme in ("http", "https", "mailto", "data", "javascript"):
            continue
        target = page if not url.path else (page.parent / unquote(url.path)).resolve()
        if target.is_dir():
            target = target / "index.html"
        if not target.exists() or root.resolve() not in target.resolve().parents and target != page:
            bad.append(f"{href} (no file {target})")
            continue
        if url.fragment and target.suffix == ".html":
            ids = own.ids if target == page else parse_links(target).ids
            if unquote(url.fragment) not in ids:
                bad.append(f"{href} (no anchor #{url.fragment})")
    return bad


def check_page(page: Path, root: Path, shots: Path) -> list[str]:
    """Problems a reader would see on ``page``; a screenshot is kept under ``shots``."""
    problems = [f"{page.name}: broken link {b}" for b in broken_links(page, root)]
    result = probe(page, screenshot_to=shots / page.relative_to(root).with_suffix(".png"))
    problems += [f"{page.name}: image did not load: {src}" for src, ok in result["images"] if not ok]
    problems += [f"{page.name}: a table renders as text: {t}" for t in result.get("raw_tables", [])]
    problems += [f"{page.name}: a claim id wraps onto two lines: {t}" for t in result.get("wrapped_ids", [])]
    if result["scroll_width"] > result["inner_width"] + 1:
        problems.append(f"{page.name}: wider than a laptop window ({result['scroll_width']} px > "
                        f"{result['inner_width']} px)")
    return problems


def check_pages(pages: list[Path], root: Path, shots: Path, workers: int = 4) -> list[str]:
    """:func:`check_page` for every page, ``workers`` launches at a time; problems in page order."""
    with ThreadPoolExecutor(max_workers=workers) as pool:
        return [p for found in pool.map(lambda page: check_page(page, root, shots), pages) for p in found]


def artefact_dir(default: Path) -> Path:
    """Where screenshots are kept: ``$IDAPBC_TEST_ARTEFACTS`` or ``default``."""
    return Path(os.environ.get("IDAPBC_TEST_ARTEFACTS", default))
