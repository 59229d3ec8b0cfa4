"""Sphinx configuration of the ltvmpc documentation.

Build:  pip install -e ".[docs]" && sphinx-build -W -b html docs docs/_build/html

* API reference: autodoc + autosummary over the docstrings, rendered by numpydoc.
* Examples gallery: sphinx-gallery runs the scripts listed in ``GALLERY`` (with short durations, so that the
  build stays quick) and shows the PNG each one writes on its page (``_png_scraper`` below).
* Benchmark pages: ``_generated/*.md`` are written at the start of every build from the JSON files in
  ``docs/_data`` (see ``_bench_pages``); the prose never copies a measured figure by hand.
* The tutorial's Python blocks are executed at the start of every build (``_tutorial``); its figure is
  the one that code draws.
"""

from __future__ import annotations

import shutil
import sys
from pathlib import Path

DOCS = Path(__file__).resolve().parent
ROOT = DOCS.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "examples"))
sys.path.insert(0, str(DOCS))

import ltvmpc  # noqa: E402

project = "ltvmpc"
author = "the ltvmpc developers"
copyright = "2026, the ltvmpc developers"
release = version = ltvmpc.__version__

extensions = [
    "sphinx.ext.autodoc",
    "sphinx.ext.autosummary",
    "sphinx.ext.mathjax",
    "numpydoc",
    "myst_parser",
    "sphinx_gallery.gen_gallery",
]
source_suffix = {".rst": "restructuredtext", ".md": "markdown"}
exclude_patterns = ["_build", "_data", "sg_execution_times.rst", "auto_examples/*.ipynb",
                    "auto_examples/*.py", "auto_examples/*.zip", "auto_examples/*.json"]
myst_enable_extensions = ["dollarmath", "colon_fence"]
myst_heading_anchors = 3

html_theme = "furo"
html_title = f"ltvmpc {release}"

autosummary_generate = True
autodoc_default_options = {"members": True, "show-inheritance": True}
autodoc_typehints = "none"  # numpydoc renders the signature; the docstrings give shapes and units
numpydoc_show_class_members = False
numpydoc_class_members_toctree = False
numpydoc_xref_param_type = False

# no intersphinx: the build runs offline (CI), and a failed inventory fetch is a warning, hence an error
suppress_warnings = ["config.cache"]

# ----------------------------------------------------------------------------------------------- gallery
#: gallery scripts -> the arguments they run with during the build (short durations keep CI quick)
GALLERY = {
    "uam_case.py": ["--case", "2", "--duration", "3"],
    "quadrotor.py": ["--duration", "3"],
    "bicycle.py": ["--duration", "4"],
    "cartpole.py": ["--duration", "4"],
    "linear_model.py": ["--duration", "6"],
    "control_loop.py": ["--duration", "2"],
}
GALLERY_PNG = DOCS / "_build" / "gallery-png"


def _reset_argv(gallery_conf: dict, script_vars: dict) -> list[str]:
    name = Path(script_vars["src_file"]).name
    GALLERY_PNG.mkdir(parents=True, exist_ok=True)
    return GALLERY.get(name, []) + ["--plot", str(GALLERY_PNG / name.replace(".py", ".png"))]


def _png_scraper(block, block_vars: dict, gallery_conf: dict, **kwargs) -> str:
    """Embed the PNGs an example wrote (with ``--plot``) during this code block, on the example's page."""
    from sphinx_gallery.scrapers import figure_rst

    pngs = sorted(GALLERY_PNG.glob("*.png")) if GALLERY_PNG.exists() else []
    images = []
    for png, target in zip(pngs, block_vars["image_path_iterator"]):
        shutil.move(str(png), target)
        images.append(target)
    return figure_rst(images, gallery_conf["src_dir"])


sphinx_gallery_conf = {
    "examples_dirs": str(ROOT / "examples"),
    "gallery_dirs": "auto_examples",
    "filename_pattern": "|".join(n.replace(".", r"\.") for n in GALLERY),
    "ignore_pattern": r"(_cli|paper_experiments|paper_table|riccati_checks|solver_table|normal_force_margin|"
                      r"sqp_convergence)\.py",
    "reset_argv": _reset_argv,
    "image_scrapers": (_png_scraper,),
    "download_all_examples": False,
    "remove_config_comments": True,
    "abort_on_example_error": True,
    "within_subsection_order": "FileNameSortKey",
}


# ------------------------------------------------------------------------------------- benchmark pages
def _generated_pages(app) -> None:
    """Benchmark pages from the JSON in ``_data``; the tutorial's code run as written, saving its figure."""
    from _bench_pages import write_pages
    from _tutorial import tutorial_figure

    write_pages(DOCS / "_data", DOCS / "_generated")
    tutorial_figure(DOCS, DOCS / "_generated")


def setup(app) -> None:
    app.connect("builder-inited", _generated_pages)
