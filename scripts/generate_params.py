#!/usr/bin/env python3
"""
Regenerate the default parameter files and the README's parameter tables from the specs.

Run in a sourced shell (source env.sh) from anywhere: python scripts/generate_params.py
(--check: change nothing, exit 1 and name the files that differ). The test
fivebar_bringup/test/test_param_files.py makes the same comparison.
"""

import argparse
from pathlib import Path
import sys

from fivebar_bringup import param_files

ROOT = Path(__file__).resolve().parent.parent


def main():
    """Write (or with --check compare) every generated file."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[1])
    parser.add_argument('--check', action='store_true', help='compare only; exit 1 on a difference')
    args = parser.parse_args()
    stale = []
    for package, name, ref in param_files.DEFAULT_FILES:
        path = ROOT / 'src' / package / name
        text = param_files.render_default_file(path, ref)
        if not path.exists() or path.read_text(encoding='utf-8') != text:
            stale.append(str(path.relative_to(ROOT)))
            if not args.check:
                path.write_text(text, encoding='utf-8')
    readme = ROOT / 'README.md'
    old = readme.read_text(encoding='utf-8')
    new = param_files.replace_readme_tables(old)
    if new != old:
        stale.append('README.md')
        if not args.check:
            readme.write_text(new, encoding='utf-8')
    verb = 'differ from the specs' if args.check else 'rewritten'
    print(f'{verb}: {", ".join(stale)}' if stale else 'all generated files match the specs')
    return 1 if (stale and args.check) else 0


if __name__ == '__main__':
    sys.exit(main())
