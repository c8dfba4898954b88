"""An mkdocs hook: the Sphinx roles of the docstrings (``:class:`x```, ``:func:`~a.b```) as
code in the rendered pages. mkdocstrings' sphinx style parses the fields (``:param:``) but
leaves inline roles as text; here ``:class:`a.b.C``` becomes ``a.b.C`` in code, and
``:class:`~a.b.C``` becomes ``C``, as Sphinx shows them."""

import re

_ROLE = re.compile(r":(?:class|func|meth|mod|data|attr|exc|obj):\s*<code>(~?)([^<]*)</code>")


def _code(m: re.Match) -> str:
    name = m.group(2).rsplit(".", 1)[-1] if m.group(1) else m.group(2)
    return f"<code>{name}</code>"


def on_page_content(html: str, **kwargs) -> str:
    return _ROLE.sub(_code, html)
