"""MkDocs hook: render the Sphinx roles of the docstrings (``:class:`X```, ``:func:``, ``:meth:``,
``:attr:``, ``:data:``, ``:mod:``, ``:exc:``, ``:obj:``, ``:const:``) as code that links to the API
page where the target is documented there.

mkdocstrings-python parses the docstrings as Markdown (``docstring_style: numpy`` splits the
sections only), so a role reaches the HTML as ``:class:<code>X</code>``.  This hook, run on each
page's HTML, drops the role and wraps the code in an optional cross-reference of mkdocs-autorefs,
which links it when ``X`` (a full dotted path) is on the API page and leaves plain code otherwise
(no warning: the build stays ``--strict``-clean).  ``~a.b.C`` shows ``C``; ``Title <a.b.C>``
shows ``Title``.
"""

from __future__ import annotations

import html as _html
import re

ROLE = re.compile(r":(?:py:)?(?:attr|meth|class|func|mod|data|exc|obj|const):<code>([^<]+?)</code>")
TITLED = re.compile(r"^(?P<title>.+?)\s*&lt;(?P<target>[^&]+)&gt;$")


def _replace(match: re.Match) -> str:
    text = match.group(1).strip()
    titled = TITLED.match(text)
    if titled:
        shown, target = titled["title"], titled["target"]
    else:
        target = text.lstrip("~")
        shown = target.rsplit(".", 1)[-1] if text.startswith("~") else target
    target = target.lstrip(".")
    return f'<autoref identifier="{_html.escape(target, quote=True)}" optional><code>{shown}</code></autoref>'


def render_roles(html: str) -> str:
    """``html`` with every Sphinx role replaced (module docstring)."""
    return ROLE.sub(_replace, html)


def on_page_content(html: str, page, config, files) -> str:  # noqa: ARG001 - the MkDocs hook signature
    return render_roles(html)
