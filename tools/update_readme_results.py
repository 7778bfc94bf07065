"""Rewrite the README's result tables from the committed results files they name.

    python tools/update_readme_results.py          # rewrite README.md in place
    python tools/update_readme_results.py --check  # exit 1 if a table differs from its file

Each table sits between ``<!-- results: KIND PATH -->`` and ``<!-- end results -->``
(``ndp_il/studies/readme_results.py``); ``tests/test_docs.py`` runs the same check.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from ndp_il.core.atomic import replace_text
from ndp_il.core.errors import NdpError
from ndp_il.studies.readme_results import updated

ROOT = Path(__file__).resolve().parent.parent


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--readme", default=str(ROOT / "README.md"))
    parser.add_argument("--check", action="store_true", help="only check; exit 1 on a drift")
    parser.add_argument("--seed", type=int, default=0, help="unused: nothing here is random")
    args = parser.parse_args(argv)
    readme = Path(args.readme)
    try:
        text = readme.read_text()
        new = updated(text, ROOT)
    except (NdpError, OSError) as err:
        print(f"update_readme_results: error: {err}", file=sys.stderr)
        return 2
    if args.check:
        print("README tables match their results files" if new == text else
              "README tables differ from their results files: run this tool")
        return 0 if new == text else 1
    if new != text:
        replace_text(readme, new)
        print(f"rewrote the result tables of {readme}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
