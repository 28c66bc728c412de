"""The documentation site builds without warnings, and the package's links into the
model page point at sections that exist.

Needs the ``docs`` extra (``pip install -e '.[docs]'``; ``scripts/test.sh`` installs it):
without Sphinx the build test fails, it is not skipped.
"""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
DOCS = ROOT / "docs"
MODEL = DOCS / "model.md"


def test_docs_build_with_warnings_as_errors(tmp_path):
    out = tmp_path / "html"
    proc = subprocess.run(
        [sys.executable, "-m", "sphinx", "-W", "--keep-going", "-q", "-b", "html",
         str(DOCS), str(out)], cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, f"sphinx exit {proc.returncode}\n{proc.stderr[-8000:]}"
    for page in ("index", "model", "api/index", "api/alliance", "tutorials/index",
                 "tutorials/env"):
        assert (out / f"{page}.html").is_file(), page
    # the API pages hold the generated reference, not just their headings
    alliance = (out / "api" / "alliance.html").read_text(encoding="utf-8")
    assert 'id="alliance_marl.policies.alliance.options.AllianceOptions.reset_while_active"' \
        in alliance


def model_labels() -> set[str]:
    return set(re.findall(r"^\((model(?:-[\d-]+)?)\)=$", MODEL.read_text(encoding="utf-8"),
                          re.M))


def github_slugs(text: str) -> set[str]:
    """Anchors of the headings of a Markdown page as the repository host (and MyST with
    ``myst_heading_anchors``) makes them: lower case, punctuation dropped, spaces to
    hyphens."""
    out = set()
    for title in re.findall(r"^#{1,6} +(.+?) *$", text, re.M):
        slug = re.sub(r"[^\w\- ]", "", title.strip().lower()).replace(" ", "-")
        out.add(slug)
    return out


def test_model_page_has_a_label_per_section():
    want = {"model", "model-1", "model-1-1", "model-1-2", "model-1-3"} | {
        f"model-{i}" for i in range(2, 9)}
    assert want <= model_labels()


def test_package_links_to_the_model_page_resolve():
    """Every ``:ref:`... <model-N>``` in a docstring, every "model page §N" in a comment
    and every ``docs/model.md#anchor`` link of the README names a section that exists,
    including those in modules the API pages do not render."""
    labels = model_labels()
    refs, plain = [], []
    for path in sorted((ROOT / "alliance_marl").rglob("*.py")):
        text = path.read_text(encoding="utf-8")
        refs += [(path.name, r) for r in re.findall(r":ref:`[^`<]*<(model[^>]*)>`", text)]
        plain += [(path.name, s) for s in re.findall(r"model page §([\d.]+)", text)]
    assert refs, "no docstring links to the model page"
    assert [r for r in refs if r[1] not in labels] == []
    assert [s for s in plain if "model-" + s[1].replace(".", "-") not in labels] == []
    slugs = github_slugs(MODEL.read_text(encoding="utf-8"))
    readme = (ROOT / "README.md").read_text(encoding="utf-8")
    anchors = re.findall(r"\]\(docs/model\.md#([^)]+)\)", readme)
    assert anchors, "the README does not link to the model page's sections"
    assert [a for a in anchors if a not in slugs] == []


def test_no_citation_of_the_internal_brief():
    """Users never see the project's internal brief: the package, the README and the
    docs cite the model page instead."""
    hits = []
    for path in [ROOT / "README.md", *sorted((ROOT / "alliance_marl").rglob("*.py")),
                 *sorted(p for p in DOCS.rglob("*") if p.suffix in (".md", ".py"))]:
        if "_build" in path.parts:
            continue
        for n, line in enumerate(path.read_text(encoding="utf-8").splitlines(), 1):
            if "SPEC" in line or "CONVENTIONS" in line:
                hits.append(f"{path.relative_to(ROOT)}:{n}: {line.strip()}")
    assert hits == []
