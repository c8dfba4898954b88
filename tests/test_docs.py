"""Every Python block in the README and the docs runs as printed: in a fresh process, with
nothing defined beforehand, in a folder that has what a checkout has (`policies/`) and
nothing else."""

import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PAGES = [ROOT / "README.md", *sorted((ROOT / "docs").rglob("*.md"))]
BLOCK = re.compile(r"^```python\n(.*?)^```", re.S | re.M)


def _blocks():
    for page in PAGES:
        for k, m in enumerate(BLOCK.finditer(page.read_text())):
            yield pytest.param(m.group(1), id=f"{page.relative_to(ROOT)}#{k + 1}")


def test_the_readme_has_a_python_block():
    assert list(_blocks())


@pytest.mark.slow
@pytest.mark.parametrize("code", list(_blocks()))
def test_a_python_block_runs_as_printed(code, tmp_path):
    (tmp_path / "policies").symlink_to(ROOT / "policies")
    p = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, capture_output=True, text=True,
                       timeout=600, env={"PATH": "/usr/bin:/bin", "JAX_PLATFORMS": "cpu",
                                         "MPLBACKEND": "Agg", "HOME": str(tmp_path)})
    assert p.returncode == 0, p.stderr[-3000:]
