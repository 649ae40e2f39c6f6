#!/usr/bin/env python3
"""Refresh docs/science.md's block of the results bundle's Table 3: the
output of `rlflow-cli table --from docs/results`, pasted between its markers
(tests/tests/bundle.rs checks that they agree).

    python3 bench/science_table.py [path/to/rlflow-cli]
"""

import pathlib
import subprocess
import sys

BEGIN = "<!-- table --from docs/results: begin -->\n"
END = "<!-- table --from docs/results: end -->"

repo = pathlib.Path(__file__).resolve().parent.parent
cli = sys.argv[1] if len(sys.argv) > 1 else str(repo / "target/release/rlflow-cli")
table = subprocess.run([cli, "table", "--from", str(repo / "docs/results")], check=True, capture_output=True, text=True)
doc = repo / "docs/science.md"
text = doc.read_text()
start = text.index(BEGIN) + len(BEGIN)
stop = text.index(END, start)
doc.write_text(text[:start] + table.stdout.strip() + "\n" + text[stop:])
print(f"{doc}: {len(table.stdout.splitlines())} lines of the bundle's table")
