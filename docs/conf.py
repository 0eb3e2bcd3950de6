"""Sphinx configuration of the lensmc manual (``make docs``).

The API pages are generated from the docstrings of the installed package (autodoc, numpy
style through napoleon), the catalogue columns and flags from the package's own tables
(``_ext/lensmc_tables.py``) and the command line from its argparse parsers
(sphinx-argparse), so none of them can drift from the code.
"""

import sys
from pathlib import Path

import lensmc

sys.path.insert(0, str(Path(__file__).resolve().parent / "_ext"))

project = "lensmc"
author = "the lensmc developers"
release = lensmc.__version__
version = release

extensions = [
    "sphinx.ext.autodoc",
    "sphinx.ext.napoleon",
    "sphinx.ext.mathjax",
    "sphinxarg.ext",
    "lensmc_tables",
]

exclude_patterns = ["_build"]

# Docstrings are written to read well as plain text (``help()``), where |g| and |ε| are
# moduli; in reStructuredText |...| is a substitution, so these stand for themselves.
rst_prolog = "\n".join(f".. |{name}| replace:: \\|{name}\\|" for name in ("g", "e", "ε"))
html_theme = "alabaster"
html_static_path: list = []

# numpy-style docstrings; "Attributes" sections become fields of the class rather than
# separate attribute entries, which would duplicate the dataclass fields.
napoleon_google_docstring = False
napoleon_numpy_docstring = True
napoleon_use_ivar = True
napoleon_preprocess_types = True

autodoc_default_options = {"members": True, "show-inheritance": True}
autodoc_member_order = "bysource"
# Signatures show the hints; the parameter descriptions stay in the docstrings.
autodoc_typehints = "signature"
autodoc_typehints_format = "short"
