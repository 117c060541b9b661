"""Render the README's demo block from a stored bench record: nothing a reader sees there is typed by hand.

Usage:  python bench/render.py [RECORD]     (default: the record `DEMO_RECORD` names)
        python bench/render.py --pages     (every sweep block of the README and docs/, from its record)

The record is what `python bench/bench_demo.py ... --output --record FILE` wrote: each run's output as
the command printed it. The block is the after version's cold run: its summary table (as Markdown), its
verdict and tube diagnosis (verbatim) and its provenance line (revision, CPU, XLA flags).
tests/test_readme.py renders it again and fails on any difference from README.md.
"""

from __future__ import annotations

import json
import re
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
DEMO_RECORD = ROOT / "bench" / "results" / "demo-2026-12-23.json"
BEGIN = "<!-- demo block: rendered by bench/render.py from {record}; tests/test_readme.py checks it -->"
END = "<!-- end of the demo block -->"


def demo_block(record: Path = DEMO_RECORD) -> str:
    """The README's demo block (Markdown, between `BEGIN` and `END`) from `record`'s after-cold output."""
    runs = json.loads(record.read_text())["runs"]
    (after,) = [r for r in runs if r["version"] == "after" and r["phase"] == "cold"]
    out = after["output"]
    table = ["| algorithm | best reward | switches | iterations | expert actions | novice % | expert calls |",
             "|---|---|---|---|---|---|---|"]
    table += ["| " + " | ".join(c.strip() for c in line.strip().strip("│").split("│")) + " |"
              for line in out if line.startswith("│")]
    said = out[out.index("What this run shows:") + 1:]
    provenance = next(line for line in said if line.startswith("Computed at revision"))
    words = said[:said.index(provenance)]
    seconds = after["seconds"]
    return "\n".join([
        BEGIN.format(record=record.relative_to(ROOT)), "",
        f"What `tubedagger demo` printed ({provenance[len('Computed at '):].rstrip('.')}; "
        f"{seconds:.0f} s with an empty compilation cache):", "", *table, "",
        "```text", *words, "```", END])


def replace_block(text: str, block: str) -> str:
    """`text` (README.md) with its demo block replaced by `block`."""
    start = text.index("<!-- demo block:")
    end = text.index(END) + len(END)
    return text[:start] + block + text[end:]


SWEEP_BEGIN = "<!-- sweep block: rendered by bench/render.py from {record}; tests/test_readme.py checks it -->"
SWEEP_END = "<!-- end of the sweep block -->"
SWEEP_BLOCK = re.compile(r"<!-- sweep block: rendered by bench/render.py from (?P<record>\S+); .*? -->.*?"
                         + re.escape(SWEEP_END), re.S)


def sweep_block(record: Path) -> str:
    """A docs page's block for a `bench/record_sweep.py` record: the summary table as the sweep printed it,
    and one line naming the command, revision, machine, wall seconds and the machine's load beside it."""
    from tubedagger.provenance import machine_words

    data = json.loads((ROOT / record).read_text())
    summary, origin = data["summary"], data["provenance"]
    table = ["| " + " | ".join(summary["header"]) + " |", "|" + "---|" * len(summary["header"])]
    table += ["| " + " | ".join(row) + " |" for row in summary["rows"]]
    load = data["load_average"]
    said = (f"`{origin['command']}` at revision {origin['revision']}, on {machine_words(origin['machine'])}: "
            f"{data['seconds']:.0f} s for the whole sweep with {data['cache']} compilation cache (load average "
            f"{load['before'][0]:.1f} before, {load['after'][0]:.1f} after).")
    return "\n".join([SWEEP_BEGIN.format(record=record), "", *table, "", said, SWEEP_END])


def render_sweep_blocks(text: str) -> str:
    """`text` (a docs page) with every sweep block rendered anew from the record it names."""
    return SWEEP_BLOCK.sub(lambda m: sweep_block(Path(m.group("record"))), text)


if __name__ == "__main__":
    if len(sys.argv) > 1 and sys.argv[1] == "--pages":  # rewrite every page's sweep blocks in place
        for page in [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]:
            text = page.read_text()
            if (new := render_sweep_blocks(text)) != text:
                page.write_text(new)
                print(f"rendered {page.relative_to(ROOT)}")
    else:
        print(demo_block(Path(sys.argv[1]) if len(sys.argv) > 1 else DEMO_RECORD))
