"""Generate ``schemas/`` from the message definitions: JSON Schemas, golden vectors, the key table.

``python -m marble.messages.generate [--check] [--out schemas]``; ``marble schemas generate|check`` does the same.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from marble.messages import contract_doc
from marble.messages.golden import REPO_SCHEMAS, all_files


def stale(out: Path = REPO_SCHEMAS) -> list[str]:
    """Names of generated files that are missing or differ from what the definitions produce."""
    names = [name for name, data in all_files().items()
             if not (out / name).exists() or (out / name).read_bytes() != data]
    if (out / "README.md").exists() and contract_doc.stale(out / "README.md"):
        names.append("README.md")
    return names


def write(out: Path = REPO_SCHEMAS) -> list[str]:
    changed = stale(out)
    for name, data in all_files().items():
        path = out / name
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_bytes(data)
    if (out / "README.md").exists():
        contract_doc.update(out / "README.md")
    return changed


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--check", action="store_true", help="exit 1 if any generated file is stale")
    parser.add_argument("--out", type=Path, default=REPO_SCHEMAS)
    args = parser.parse_args(argv)
    if args.check:
        names = stale(args.out)
        if names:
            print(f"stale generated files in {args.out}: {', '.join(names)}; run `marble schemas generate`")
            return 1
        print(f"{args.out}: up to date")
        return 0
    changed = write(args.out)
    print(f"wrote {len(all_files())} files to {args.out} ({len(changed)} changed)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
