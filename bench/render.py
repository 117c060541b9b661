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
BLOCK = re.compile(r"<!-- (?P<kind>sweep|xla|teleop) block: rendered by bench/render.py from (?P<record>\S+); .*? -->.*?"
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


def teleop_block(record: str) -> list[str]:
    """A `bench/bench_teleop.py` record: per env, each gate's cost in the simulated person's seconds until solved
    (mean over the solved runs, as measured and at the person's rate), expert actions (and those of the
    demonstrations) and switches until solved, and the runs solved; then the person, the loop, the tube's expert steps, the person alone, and the origin."""
    data = json.loads((ROOT / record).read_text())
    lines = []
    for env in data["envs"]:
        rate, person_rate = env["rate"], env["person_rate"]
        order, groups = [], {}
        for row in env["rows"]:
            if row["entry"] not in groups:
                order.append(row["entry"])
            groups.setdefault(row["entry"], []).append(row)
        rows = []
        for entry in sorted(order, key=lambda e: _ALGORITHM_ORDER.index(groups[e][0]["algorithm"])):
            runs = groups[entry]
            solved = [r for r in runs if r["solved"]]
            mean = (lambda key: sum(r[key] for r in solved) / len(solved)) if solved else None
            cells = (["not solved"] * 5 if mean is None else
                     [f"{mean('seconds_until_solved'):.1f}", f"{mean('seconds_until_solved') * rate / person_rate:.1f}",
                      f"{mean('actions_until_solved'):.0f}", f"{mean('demo_steps'):.0f}",
                      f"{mean('switches_until_solved'):.1f}"])
            rows.append([entry, *cells, f"{len(solved)}/{len(runs)}"])
        person, loop = env["person"], env["loop"]
        tube_steps = max(r["tube_steps"] for r in env["rows"])
        by_demos = [r for r in env["rows"] if r["solved"] and r["actions_until_solved"] == r["demo_steps"]]
        lines += [f"**{env['env']}**, the loop at {rate:g} Hz:", "",
                  *_table(["algorithm", f"the person's seconds until solved, at {rate:g} Hz",
                           f"the same at {person_rate:g} Hz", "expert actions until solved",
                           "of them, demonstrations", "switches until solved", "solved"], rows), "",
                  f"The person: reaction delay {person['delay']:g} s ({person['delay_ticks']} ticks at "
                  f"{person_rate:g} Hz), take-over latency {person['latency']:g} s ({person['latency_ticks']} "
                  f"ticks), action noise {person['noise']:g}; the loop: {loop['iterations']} iterations at most, "
                  f"{loop['expert_episodes']} demonstration{'s' if loop['expert_episodes'] != 1 else ''}, "
                  f"{loop['collect_episodes']} collection episode{'s' if loop['collect_episodes'] != 1 else ''} an "
                  f"iteration, episodes of {loop['episode_length']} steps, solved at an evaluation reward of "
                  f"{loop['solved_reward']:g} in {loop['stop_after_solved']} evaluations in a row. Seconds and "
                  f"actions include the demonstrations; TubeDAgger's tube adds {tube_steps} steps of the shipped "
                  f"expert ({env['tube_episodes']} recorded episodes), a program's, not counted above. "
                  f"{len(by_demos)} of the {len(env['rows'])} runs were solved by the demonstrations alone (no "
                  "expert action in the loop before solved).", ""]
    alone = "; ".join(f"{check['env']} " + ", ".join(f"{ticks}: {value:g}" for ticks, value in check["returns"].items())
                      + f" (solved at {check['solved_reward']:g})" for check in data["person_alone"])
    if alone:
        lines += [f"The person alone (the shipped expert seeing the state late, with the person's noise; mean return "
                  f"of {data['person_alone'][0]['episodes']} episodes by ticks of delay): {alone}.", ""]
    load = data["load_average"]
    lines += [f"{_origin(data)}: {data['seconds']:.0f} s for the whole bench (load average {load['before'][0]:.1f} "
              f"before, {load['after'][0]:.1f} after)."]
    return lines


_ALGORITHM_ORDER = ("tube", "lazy", "ensemble", "hg")
"""The order of `teleop_block`'s rows: TubeDAgger first, HG-DAgger (the person decides) last."""
RENDERERS = {"sweep": sweep_block, "xla": xla_block, "teleop": teleop_block}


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
