#!/usr/bin/env python3
"""Runs every ```python block of README.md in a project folder where `pipeline run
pipelines/quick.yaml` has run (so `results/quick/` exists): the README's snippets for pandas,
polars and DuckDB are tested against real results, not just written down.

    python3 tools/check_readme.py [PROJECT_DIR]     # default: the current folder

Needs the clients the snippets import (`pip install pandas polars duckdb pyarrow`). Exits
non-zero on the first snippet that fails.
"""

import os
import pathlib
import re
import sys


def main():
    project = pathlib.Path(sys.argv[1] if len(sys.argv) > 1 else ".").resolve()
    readme = pathlib.Path(__file__).resolve().parent.parent / "README.md"
    blocks = re.findall(r"```python\n(.*?)```", readme.read_text(), re.S)
    if not blocks:
        sys.exit(f"{readme}: no python block")
    if not (project / "results" / "quick").is_dir():
        sys.exit(f"{project}: no results/quick/; run `pipeline run pipelines/quick.yaml` there first")
    os.chdir(project)
    for i, block in enumerate(blocks, 1):
        print(f"-- README python block {i}")
        exec(compile(block, f"README.md python block {i}", "exec"), {})
    print(f"ok: {len(blocks)} README snippet(s) ran")


if __name__ == "__main__":
    main()
