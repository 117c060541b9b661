"""What the three CLI modules share: warnings collected and printed, tables, expert references.

`cli` (the entry point) imports `cli_tube` and `cli_host`; all three import
this module, and it imports none of them, so the CLI modules form no
import circle.
"""

from __future__ import annotations

import contextlib
import dataclasses
import inspect
import re
import sys
import warnings
from pathlib import Path
from typing import Annotated, Callable, Iterator, Optional, Sequence

import tyro

from tubedagger.warning_filters import ignore_noise


@contextlib.contextmanager
def collected_warnings() -> Iterator[list[warnings.WarningMessage]]:
    """Record every warning of the block (each occurrence) except third-party noise, for printing afterwards.

    Deprecation warnings are recorded only when a tubedagger module raised them.
    """
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        warnings.filterwarnings("ignore", category=DeprecationWarning)
        warnings.filterwarnings("always", category=DeprecationWarning, module=r"tubedagger")
        ignore_noise()
        yield caught


def one_line_arguments(doc: str | None) -> str | None:
    """A Google-style docstring with each `Args:` entry on one line, for the help text.

    tyro prints an argument's description with its line breaks, so a description wrapped at the source's
    width broke mid-sentence in `--help`; the terminal wraps the joined line instead. Blank lines and the
    rest of the docstring stay as they are.
    """
    if not doc:
        return doc
    lines, out, in_args, indent = inspect.cleandoc(doc).splitlines(), [], False, None
    for line in lines:
        stripped = line.strip()
        if stripped in ("Args:", "Arguments:"):
            in_args, indent = True, None
        elif in_args and stripped and not line.startswith(" "):
            in_args = False  # the next section
        elif in_args and stripped:
            depth = len(line) - len(line.lstrip())
            indent = depth if indent is None else indent
            if depth > indent and out and out[-1].strip():  # a continuation of the entry above
                out[-1] = f"{out[-1]} {stripped}"
                continue
        out.append(line)
    return "\n".join(out)


def one_line_paragraphs(text: str) -> str:
    """`text` with each paragraph on one line (lines joined by a space, their indentation dropped); blank lines
    between paragraphs and lines that start a list item ("- ", "* ") or a table row ("|") stay."""
    out: list[str] = []
    for line in text.split("\n"):
        stripped = line.strip()
        joins = out and out[-1] and stripped and not stripped.startswith(("- ", "* ", "|"))
        if joins:
            out[-1] = f"{out[-1]} {stripped}"
        else:
            out.append(stripped)
    return "\n".join(out)


def one_line_field_docstrings() -> None:
    """Make tyro print each dataclass field's docstring (LoopConfig's, GoTubeConfig's, ...) one paragraph per
    line, so the terminal wraps it.

    tyro 1.0.17 joins a field docstring's lines only where the next line starts with a letter, and it does
    so before dedenting: the indented continuation lines of a docstring in a class body kept their breaks,
    and --help broke sentences where the source did. This wraps tyro's field-docstring parser
    (`tyro._docstrings.parse_docstring_from_object`, which `get_field_docstring` looks up at call time) once
    per process; a tyro without that function is left alone (the help then keeps the source's breaks).
    """
    import functools

    from tyro import _docstrings

    original = getattr(_docstrings, "parse_docstring_from_object", None)
    if original is None or getattr(original, "one_line", False):
        return

    @functools.lru_cache(maxsize=1024)
    def parse(obj: object) -> dict[str, str]:
        return {name: one_line_paragraphs(text) for name, text in original(obj).items()}

    parse.one_line = True
    _docstrings.parse_docstring_from_object = parse


def in_flags(message: str, command: Callable | None) -> str:
    """An error message in the command's own words: `sigma = -1.0; allowed: ...` -> `--sigma -1.0; allowed: ...`.

    Rewrites `name = ` where `name` is one of the command's parameters (or a field of the settings it flattens
    into its own flags) and starts the message or follows ": ", "; ", "> ", "< " or "( ", or is a field of a
    parameter class (`DistanceParams.beta_plus = nan`); after a table (`[loop] iterations = 0`, a sweep file's
    words) it stays as it is.
    """
    if command is None:
        return message
    names = set()
    for parameter in inspect.signature(command).parameters.values():
        names.add(parameter.name)
        if dataclasses.is_dataclass(parameter.default):  # settings flattened with tyro.conf.arg(name="")
            names.update(f.name for f in dataclasses.fields(parameter.default))
    for name in sorted(names, key=len, reverse=True):
        flag = f"--{name.replace('_', '-')} "
        message = re.sub(rf"(?:^|(?<=[:;<>(] )){re.escape(name)} = ", flag, message)
        message = re.sub(rf"\b[A-Z]\w*(?:Params|Config|Settings)\.{re.escape(name)} = ", flag, message)
    return message


def print_warnings(caught: Sequence[warnings.WarningMessage]) -> None:
    for warning in caught:
        print(f"warning: {warning.message}", file=sys.stderr)


def console(**kwargs):
    """A rich console; piped (no terminal) it has no width to respect, so lines are never cut or wrapped."""
    from rich.console import Console

    return Console(width=None if sys.stdout.isatty() else 100_000, **kwargs)


def print_summary(run_dir, title: str) -> None:
    """The run folder's per-algorithm summary (`experiments.report.summary_table`) and its legend."""
    import textwrap

    from tubedagger.experiments.report import SUMMARY_LEGEND, summary_table

    print_table(*summary_table(run_dir), title=title)
    print(textwrap.fill(SUMMARY_LEGEND, 100))


def print_table(header: Sequence[str], rows: Sequence[Sequence[str]], *, title: str | None = None,
                keep: Sequence[int] = (0,), justify: str = "left", out=None) -> None:
    """Print a table with every header and cell taken literally (no rich markup: `dt [s]` stays `dt [s]`).

    The columns in `keep` (names) are never shortened or wrapped: they are as wide as their longest
    entry, and on a narrow terminal the other columns give way.
    """
    from rich.markup import escape
    from rich.measure import Measurement
    from rich.table import Table

    table = Table(title=escape(title) if title else None)
    for i, column in enumerate(header):
        if i in keep:
            width = max([len(column)] + [len(str(row[i])) for row in rows])
            table.add_column(escape(column), justify=justify, no_wrap=True, min_width=width)
        else:
            table.add_column(escape(column), justify=justify)
    for row in rows:
        table.add_row(*(escape(str(cell)) for cell in row))
    out = out or console()
    # A terminal narrower than the table: print it at its own width (the terminal wraps the lines) rather than
    # let rich squeeze the columns, which cuts names and numbers.
    width = Measurement.get(out, out.options.update_width(100_000), table).maximum
    if width > out.width:
        from rich.console import Console

        out = Console(file=out.file, width=width, highlight=False, force_terminal=out.is_terminal)
    out.print(table)


EnvName = Annotated[str, tyro.conf.arg(metavar="ENV")]
OutDir = Annotated[Path, tyro.conf.arg(metavar="OUT")]
ExpertRef = Annotated[Optional[str], tyro.conf.arg(metavar="NAME|PATH|MODULE:ATTR")]


def defaulting(metavar: str, default: str, kind=float):
    """An optional option whose None means `default` (in words): --help says "(default: <default>)", not None."""
    return Annotated[Optional[kind], tyro.conf.arg(metavar=metavar, help_behavior_hint=f"(default: {default})")]

"""A shipped expert's name (an env name, see `tubedagger envs`) or a checkpoint path."""


def expert_path(value: str | Path) -> Path:
    """The checkpoint behind `value`: an existing path as it is, else the shipped expert of that name, else a
    policy expert's 'module:attr' as it is (`experts.policy_expert`; the commands that build tubes and sweeps
    resolve it).

    A bare name (no folder, no suffix) that is none of these raises a ValueError naming the shipped experts;
    any other path is left for the checkpoint loader to refuse.
    """
    path = Path(value)
    if path.exists():
        return path
    from tubedagger.experts import SHIPPED_EXPERTS, shipped_expert_path
    from tubedagger.experts.policy_expert import is_policy_name

    if is_policy_name(value):
        return path

    if str(value) in SHIPPED_EXPERTS:
        return shipped_expert_path(str(value))
    if len(path.parts) == 1 and not path.suffix:
        raise ValueError(f"expert {str(value)!r} is neither a checkpoint path, a shipped expert nor a policy "
                         f"expert's 'module:attr'; shipped: {', '.join(SHIPPED_EXPERTS)}")
    return path


def load_named_expert(value: str | Path, env_name: str | None = None):
    """The compiled loop's expert `value` names: a policy expert's 'module:attr' (`env_name` required, a
    registered env), else the checkpoint of `expert_path(value)`, checked against `env_name` when given.

    Returns an `experts.Expert` or an `experts.PolicyExpert` (the protocol both share); the warnings of
    loading a checkpoint are printed.
    """
    from tubedagger.experts import load_expert
    from tubedagger.experts.policy_expert import is_policy_name, load_policy_expert

    if is_policy_name(value) and not Path(value).exists():
        if env_name is None:
            raise ValueError(f"expert {str(value)!r} is a policy expert's 'module:attr'; give its env with --env ENV")
        return load_policy_expert(str(value), env_name)
    with collected_warnings() as caught:
        expert = load_expert(expert_path(value), env_name=env_name)
    print_warnings(caught)
    return expert
