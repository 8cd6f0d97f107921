"""Sphinx configuration of the sknhgp documentation."""

import tempfile

import sknhgp

project = "sknhgp"
author = "The sknhgp developers"
copyright = "2026, The sknhgp developers"
release = version = sknhgp.__version__

extensions = [
    "sphinx.ext.autodoc",
    "sphinx.ext.autosummary",
    "sphinx.ext.mathjax",
    "numpydoc",
    "sphinx_gallery.gen_gallery",
]

autosummary_generate = True
# Class pages list their own methods (docs/_templates/autosummary/class.rst).
numpydoc_show_class_members = False
numpydoc_class_members_toctree = False

templates_path = ["_templates"]
# sphinx-gallery's reset_argv is a function, which Sphinx cannot pickle.
suppress_warnings = ["config.cache"]
exclude_patterns = ["_build", "auto_examples/*.ipynb", "auto_examples/*.py"]

html_theme = "pydata_sphinx_theme"
html_title = "sknhgp"
html_theme_options = {"navigation_with_keys": False, "show_toc_level": 2}


# The examples save their figures (the gallery keeps its own copies): out of the tree.
_FIGURES = tempfile.mkdtemp(prefix="sknhgp-gallery-figures-")


def _gallery_arguments(sphinx_gallery_conf, script_vars):
    """Figures out of the source tree; the rolling-disk reproduction runs 5 seeds,
    the log-to-controller and discovery examples 2."""
    arguments = ["--output-dir", _FIGURES]
    if script_vars["src_file"].endswith("plot_rolling_disk.py"):
        arguments += ["--seeds", "5"]
    if script_vars["src_file"].endswith(
        ("plot_log_to_controller.py", "plot_constraint_discovery.py")
    ):
        arguments += ["--seeds", "2"]
    return arguments


sphinx_gallery_conf = {
    "examples_dirs": "../examples",
    "gallery_dirs": "auto_examples",
    "filename_pattern": r"/plot_",
    "ignore_pattern": r"quickstart\.py",
    "reset_argv": _gallery_arguments,
    "download_all_examples": False,
    "within_subsection_order": "FileNameSortKey",
    "remove_config_comments": True,
    # the examples run side by side on Sphinx's -j processes (joblib gives each
    # worker its share of the BLAS threads)
    "parallel": True,
}
