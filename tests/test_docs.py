"""The documentation site builds with warnings as errors, and the API page shows the docstrings."""

import os
import re
import subprocess
import sys

import pytest
import yaml

pytest.importorskip("mkdocs")
pytest.importorskip("mkdocstrings_handlers.python")

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def _nav_files(nav):
    for item in nav:
        if isinstance(item, str):
            yield item
        elif isinstance(item, dict):
            for v in item.values():
                yield from ([v] if isinstance(v, str) else _nav_files(v))


@pytest.fixture(scope="module")
def site(tmp_path_factory):
    out = tmp_path_factory.mktemp("site")
    r = subprocess.run([sys.executable, "-m", "mkdocs", "build", "--strict", "-f", os.path.join(ROOT, "mkdocs.yml"),
                        "-d", str(out)], cwd=ROOT, capture_output=True, text=True, timeout=600, check=False)
    assert r.returncode == 0, r.stdout + r.stderr
    return out


def test_nav_covers_every_page():
    with open(os.path.join(ROOT, "mkdocs.yml")) as f:
        cfg = yaml.safe_load(f)
    nav = set(_nav_files(cfg["nav"]))
    pages = {n for n in os.listdir(os.path.join(ROOT, "docs")) if n.endswith(".md")}
    assert pages <= nav, f"pages missing from the nav: {sorted(pages - nav)}"


def test_strict_build_renders_every_page(site):
    with open(os.path.join(ROOT, "mkdocs.yml")) as f:
        nav = list(_nav_files(yaml.safe_load(f)["nav"]))
    for page in nav:
        html = "index.html" if page == "index.md" else os.path.join(os.path.splitext(page)[0], "index.html")
        assert os.path.getsize(site / html) > 0, page


def test_api_page_has_the_docstrings(site):
    html = (site / "api" / "index.html").read_text(encoding="utf-8")
    for name in ("relightjax.raster.rasterize", "relightjax.relight.Relighter", "relightjax.bake.bake",
                 "relightjax.pipeline.prepare", "relightjax.scene.load_scene", "relightjax.io.write_image"):
        assert f'id="{name}"' in html, name
    text = re.sub(r"<[^>]+>", "", html)
    # rasterize's and GBuffer's docstrings, not just their names
    assert "Rasterise" in text and "tri_id" in text and "-1 where no geometry is seen" in text


def test_notebooks_are_rendered_pages_with_their_outputs(site):
    # the notebooks appear in the site as pages (mkdocs-jupyter), not as raw .ipynb downloads
    import json

    with open(os.path.join(ROOT, "mkdocs.yml")) as f:
        nav = set(_nav_files(yaml.safe_load(f)["nav"]))
    folder = os.path.join(ROOT, "docs", "notebooks")
    books = sorted(n for n in os.listdir(folder) if n.endswith(".ipynb"))
    assert books and {f"notebooks/{n}" for n in books} <= nav
    for name in books:
        html = (site / "notebooks" / name[:-6] / "index.html").read_text(encoding="utf-8")
        with open(os.path.join(folder, name), encoding="utf-8") as f:
            nb = json.load(f)
        code = next("".join(c["source"]) for c in nb["cells"] if c["cell_type"] == "code" and "".join(c["source"]).strip())
        first = next(ln for ln in code.splitlines() if len(ln.strip()) > 8).strip()
        text = re.sub(r"<[^>]+>", "", html)
        import html as _html

        assert _html.unescape(first) in _html.unescape(text), (name, first)
        if any(o.get("data", {}).get("image/png") for c in nb["cells"] for o in c.get("outputs", [])):
            assert "data:image/png" in html, name  # the stored figures are on the page
