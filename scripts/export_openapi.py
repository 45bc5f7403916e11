"""Write the app's OpenAPI document to openapi/openapi.json (or check it with --check).

    python scripts/export_openapi.py           # regenerate
    python scripts/export_openapi.py --check   # exit 1 when the checked-in file differs
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from service.app import create_app  # noqa: E402
from service.openapi import CHECKED_IN, dumps  # noqa: E402
from service.settings import Settings  # noqa: E402


def current() -> str:
    with tempfile.TemporaryDirectory() as tmp:  # building the app opens nothing, but give it a harmless dir
        return dumps(create_app(Settings(data_dir=Path(tmp))).openapi())


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--check", action="store_true", help="compare instead of writing")
    args = parser.parse_args()
    text = current()
    if args.check:
        if not CHECKED_IN.exists() or CHECKED_IN.read_text() != text:
            print(f"{CHECKED_IN} is out of date: run python scripts/export_openapi.py", file=sys.stderr)
            return 1
        print(f"{CHECKED_IN} is up to date")
        return 0
    CHECKED_IN.parent.mkdir(parents=True, exist_ok=True)
    CHECKED_IN.write_text(text)
    print(f"wrote {CHECKED_IN}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
