"""Render the README's demo block from a stored bench record: nothing a reader sees there is typed by hand.

Usage:  python bench/render.py [RECORD]     (default: the record `DEMO_RECORD` names)
        python bench/render.py --pages     (every record block of the README, BENCHMARKS and docs/)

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
DEMO_RECORD = ROOT / "bench" / "results" / "demo-2026-12-24.json"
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


BLOCK_BEGIN = "<!-- {kind} block: rendered by bench/render.py from {record}; tests/test_readme.py checks it -->"
BLOCK_END = "<!-- end of the {kind} block -->"
BLOCK = re.compile(r"<!-- (?P<kind>sweep|xla|auto) block: rendered by bench/render.py from (?P<record>\S+); .*? -->.*?"
                   r"<!-- end of the (?P=kind) block -->", re.S)
PAGES = ("README.md", "BENCHMARKS.md", "docs/*.md")
"""Where record blocks may stand."""


def _table(header: list[str], rows: list[list[str]]) -> list[str]:
    return ["| " + " | ".join(header) + " |", "|" + "---|" * len(header), *("| " + " | ".join(r) + " |" for r in rows)]


def _origin(data: dict) -> str:
    from tubedagger.provenance import machine_words

    origin = data["provenance"]
    return f"`{origin['command']}` at revision {origin['revision']}, on {machine_words(origin['machine'])}"


def sweep_block(record: str) -> list[str]:
    """A `bench/record_sweep.py` record: the summary table as the sweep printed it, and one line naming the
    command, revision, machine, wall seconds and the machine's load beside it."""
    data = json.loads((ROOT / record).read_text())
    load = data["load_average"]
    return [*_table(data["summary"]["header"], data["summary"]["rows"]), "",
            f"{_origin(data)}: {data['seconds']:.0f} s for the whole sweep with {data['cache']} compilation cache "
            f"(load average {load['before'][0]:.1f} before, {load['after'][0]:.1f} after)."]


def xla_block(record: str) -> list[str]:
    """A `bench/bench_xla_portable.py` record: per XLA setting, the numbers' hash and the cost ratios."""
    data = json.loads((ROOT / record).read_text())
    rows = [[r["setting"], f"`{r['xla_flags']}`" if r["xla_flags"] else "(none)", ", ".join(r["hashes"]),
             f"{r['compile_ratio']:.2f}", f"{r['run_ratio']:.2f}"] for r in data["rows"]]
    return [*_table(["setting", "XLA_FLAGS", "hash of every metric", "compile time / default's",
                     "run time / default's"], rows), "",
            f"{_origin(data)}; medians over {len(data['rows'][0]['run_s'])} rounds in alternating order "
            f"(load average {data['load_average'][0]:.1f} at the end)."]


def auto_block(record: str) -> list[str]:
    """A `bench/record_sweep.py` record of a sweep with `[tube] construction = "auto"`: the sweep's table, which
    candidate the rule chose and why, and every candidate's diagnostics (`experiments.auto_tube.table`)."""
    from tubedagger.experiments.auto_tube import choice_words

    data = json.loads((ROOT / record).read_text())
    parts = data["auto"]["expert_calls_parts"]
    cost = ", ".join(f"{name} {count:,}" for name, count in parts.items() if name != "total")
    return [*sweep_block(record), "", choice_words(data["auto"]).rstrip("\n"), "",
            f"The choice cost the expert {parts['total']:,} calls ({cost}), counted in the table's expert calls."]


RENDERERS = {"sweep": sweep_block, "xla": xla_block, "auto": auto_block}


def record_block(kind: str, record: str) -> str:
    """The block of `kind` for `record` (a path from the repository's root), its markers included."""
    return "\n".join([BLOCK_BEGIN.format(kind=kind, record=record), "", *RENDERERS[kind](record),
                       BLOCK_END.format(kind=kind)])


def render_record_blocks(text: str) -> str:
    """`text` (a page) with every record block rendered anew from the record it names."""
    return BLOCK.sub(lambda m: record_block(m.group("kind"), m.group("record")), text)


def pages() -> list[Path]:
    return sorted(path for pattern in PAGES for path in ROOT.glob(pattern))


if __name__ == "__main__":
    if len(sys.argv) > 1 and sys.argv[1] == "--pages":  # rewrite every page's record blocks in place
        for page in pages():
            text = page.read_text()
            if (new := render_record_blocks(text)) != text:
                page.write_text(new)
                print(f"rendered {page.relative_to(ROOT)}")
    else:
        print(demo_block(Path(sys.argv[1]) if len(sys.argv) > 1 else DEMO_RECORD))
