"""Build the API reference from the docstrings with pdoc (``pip install -e ".[docs]"``).

    python -m scripts.apidocs              # HTML into docs/api/ (not committed)
    python -m scripts.apidocs --out DIR    # elsewhere
    python -m scripts.apidocs --serve      # a live server on localhost (pdoc's own)

The modules documented are the packages' public ones: ``synth``, ``mpc``, ``scenarios`` (with
``scenarios.library``, ``scenarios.controllers``, ``scenarios.gym_env``,
``scenarios.testing``, ...) and ``scripts``. Docstrings are reStructuredText/numpy style;
pdoc renders them with ``docformat="restructuredtext"``.
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

PACKAGES = ["synth", "mpc", "scenarios", "scripts"]


def modules() -> list[str]:
    """The packages, and the public submodules of every package with an ``__all__`` (which
    would hide them from pdoc), at any depth."""
    import importlib
    import pkgutil

    names = []
    for pkg in PACKAGES:
        mod = importlib.import_module(pkg)
        names.append(pkg)
        for m in pkgutil.walk_packages(mod.__path__, prefix=pkg + "."):
            parent, _, leaf = m.name.rpartition(".")
            if not leaf.startswith("_") and hasattr(importlib.import_module(parent), "__all__"):
                names.append(m.name)
    return names


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m scripts.apidocs",
                                description="Build the API reference (HTML) with pdoc.")
    p.add_argument("--out", default="docs/api", help="output directory (default docs/api)")
    p.add_argument("--serve", action="store_true", help="serve the docs on localhost instead")
    args = p.parse_args(argv)
    try:
        import pdoc
        import pdoc.render
    except ImportError:
        print("scripts.apidocs: pdoc is not installed: pip install -e '.[docs]'",
              file=sys.stderr)
        return 2
    os.environ.setdefault("PYGAME_HIDE_SUPPORT_PROMPT", "1")
    pdoc.render.configure(docformat="restructuredtext", show_source=True,
                          footer_text="rhsim API reference")
    if args.serve:
        from pdoc.web import DocServer, open_browser

        with DocServer(("localhost", 8080), modules()) as httpd:
            url = f"http://localhost:{httpd.server_port}"
            print(f"pdoc serving {url} (Ctrl-C stops)")
            open_browser(url)
            httpd.serve_forever()
        return 0
    import warnings

    out = Path(args.out)
    with warnings.catch_warnings():  # a module named twice (listed and walked) is harmless
        warnings.filterwarnings("ignore", message="The module specification")
        pdoc.pdoc(*modules(), output_directory=out)
    print(f"wrote {out}/index.html")
    return 0


if __name__ == "__main__":
    sys.exit(main())
