"""The HTML report and the documentation site, as a reader sees them in headless Chromium.

Every image loads, every internal link and anchor resolves, and no page is wider than a laptop
window.  A screenshot of each page is kept (``$IDAPBC_TEST_ARTEFACTS``, default a temporary
folder).  Skipped where Chromium (Debian's ``chromium``) or mkdocs is not installed.
"""

import importlib.util
import subprocess
import sys
from pathlib import Path

import pytest

from browser import artefact_dir, check_page, check_pages, chromium

ROOT = Path(__file__).resolve().parents[1]

pytestmark = pytest.mark.skipif(chromium() is None, reason="no Chromium installed (apt-get install chromium)")


@pytest.fixture(scope="module")
def shots(tmp_path_factory):
    return artefact_dir(tmp_path_factory.mktemp("screenshots"))


@pytest.fixture(scope="module")
def site(tmp_path_factory):
    if importlib.util.find_spec("mkdocs") is None or importlib.util.find_spec("mkdocstrings") is None:
        pytest.skip("mkdocs / mkdocstrings not installed (pip install '.[docs]')")
    out = tmp_path_factory.mktemp("site")
    proc = subprocess.run([sys.executable, "-m", "mkdocs", "build", "--strict", "-q", "-f", str(ROOT / "mkdocs.yml"),
                           "-d", str(out)], capture_output=True, text=True, cwd=ROOT,
                          env={**__import__("os").environ, "NO_MKDOCS_2_WARNING": "1"})
    assert proc.returncode == 0, proc.stderr[-3000:]
    return out


def test_docs_site_as_a_reader_sees_it(site, shots):
    pages = sorted(p for p in site.rglob("*.html") if p.name != "404.html")
    assert len(pages) >= 5
    problems = check_pages(pages, site, shots / "docs")
    assert not problems, "\n".join(problems)


def test_report_as_a_reader_sees_it(reproduced, shots):
    page = reproduced / "report.html"
    problems = check_page(page, reproduced, shots / "report")
    assert not problems, "\n".join(problems)

