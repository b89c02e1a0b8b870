"""Sphinx configuration of darkhole's documentation site: the guides (Markdown, through MyST), the C++ reference
(Doxygen's XML over include/, through Breathe) and the Python module's docstrings (autodoc).

Built by ``cmake --build build --target docs`` into build/docs/html; the target passes the paths below through the
environment. Every warning fails the build (``-W``), which is what the test suite checks.
"""
import os
import pathlib
import sys

from sphinx.util import logging

docs = pathlib.Path(__file__).resolve().parent
root = docs.parent

project = "darkhole"
author = "the darkhole developers"
copyright = "2026, the darkhole developers"
version = release = os.environ.get("DARKHOLE_VERSION", "")

extensions = ["myst_parser", "breathe", "sphinx.ext.autodoc"]
source_suffix = {".md": "markdown"}
root_doc = "index"
exclude_patterns = ["_build", "Doxyfile.in", "summary.schema.json", "images/*.md"]
myst_heading_anchors = 3
myst_enable_extensions = ["colon_fence"]
suppress_warnings = []
nitpicky = False

breathe_projects = {"darkhole": os.environ.get("DARKHOLE_DOXYGEN_XML", str(root / "build" / "docs" / "xml"))}
breathe_default_project = "darkhole"
breathe_default_members = ("members",)
breathe_show_include = True

if "DARKHOLE_PYTHONPATH" in os.environ:
    sys.path.insert(0, os.environ["DARKHOLE_PYTHONPATH"])
autodoc_default_options = {"members": True, "undoc-members": True, "show-inheritance": True}
autodoc_typehints = "signature"

html_theme = "alabaster"
html_title = f"darkhole {release}"
html_static_path = []
html_theme_options = {"description": "coronagraph dark holes: pair-wise probing and EFC in C++20", "page_width": "1200px",
                      "sidebar_width": "260px"}


def _check_reference_covers_rooms(app):
    """Every room (folder) of include/darkhole has its page docs/api/<room>.md showing its group (the Doxygen filter
    groups the declarations by folder), so that a new room cannot stay out of the reference unnoticed (a warning,
    hence an error under -W)."""
    logger = logging.getLogger("darkhole")
    for folder in sorted(p for p in (root / "include" / "darkhole").iterdir() if p.is_dir()):
        page = docs / "api" / f"{folder.name}.md"
        if not page.exists() or "{doxygengroup} " + folder.name not in page.read_text():
            logger.warning(f"docs/api/{folder.name}.md: the room include/darkhole/{folder.name} has no page with its doxygengroup")


def setup(app):
    app.connect("builder-inited", _check_reference_covers_rooms)
