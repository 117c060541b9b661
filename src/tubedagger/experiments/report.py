"""`tubedagger report RUN_DIR`: the paper's tables and figures, from the results store alone.

Conventions (the paper's, where it states them):

* A run's evaluation reward is eval/reward of its last iteration (the
  novice alone, mean over E episodes).
* The best thresholds of an (env, algorithm, variant) are the (beta_minus,
  beta_plus) pair with the highest median of that reward over seeds; the
  main tables report median +- std over seeds at those thresholds.
* "Until solved" totals are means over the runs that solved, with the count
  of solved runs ("3/5"); a cell where no run solved reads "not solved".

Writes RUN_DIR/report/: report.md, tables.tex and figures/*.png (built in a
temporary folder and swapped in whole, so a failed report leaves the
previous one untouched).
"""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pandas as pd

from tubedagger.experiments.store import ResultsStore, StoreError
from tubedagger.io_utils import atomic_directory
from tubedagger.plotting import pyplot

def algorithm_label(algorithm: str, variant: str) -> str:
    """Display name from the registry: 'TubeDAgger (obs+action)', 'EnsembleDAgger', ...

    An algorithm no longer registered (results of a toy gate) shows its name.
    """
    from tubedagger.loop import ALGORITHMS

    entry = ALGORITHMS.get(algorithm)
    name = entry.label if entry is not None else algorithm
    return f"{name} ({variant})" if variant else name


def final_rows(rows: pd.DataFrame) -> pd.DataFrame:
    """One row per run: its last iteration (with the run/* totals), plus an `entry` label."""
    last = rows.loc[rows.groupby("cell_id")["iteration"].idxmax()].copy()
    last["entry"] = [algorithm_label(a, v) for a, v in zip(last["algorithm"], last["variant"])]
    return last.reset_index(drop=True)


def best_thresholds(runs: pd.DataFrame) -> pd.DataFrame:
    """The runs of each (env, entry) at its best setting (highest median final eval reward).

    A setting is a swept (β−, β+) pair, or '' for an algorithm run with fixed parameters.
    """
    keys = ["env", "entry", "setting"]
    medians = runs.groupby(keys)["eval/reward"].median().reset_index()
    best = medians.loc[medians.groupby(["env", "entry"])["eval/reward"].idxmax(), keys]
    return runs.merge(best, on=keys)


def _median_std(values: pd.Series) -> str:
    return f"{values.median():.1f} ± {values.std(ddof=0):.1f}"


def _until_solved(group: pd.DataFrame, column: str) -> str:
    solved = group[group["run/solved"] > 0]
    if solved.empty:
        return "not solved"
    return f"{solved[column].mean():.1f} ({len(solved)}/{len(group)})"


def _pivot(runs: pd.DataFrame, index: str, cell) -> tuple[list[str], list[list[str]]]:
    envs = sorted(runs["env"].unique())
    entries = list(dict.fromkeys(runs.sort_values(index)[index]))
    body = []
    for entry in entries:
        row = [str(entry)]
        for env in envs:
            group = runs[(runs[index] == entry) & (runs["env"] == env)]
            row.append(cell(group) if not group.empty else "–")
        body.append(row)
    return [index if index != "entry" else "algorithm", *envs], body


def markdown_table(header: list[str], body: list[list[str]]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(row) + " |" for row in body]
    return "\n".join(lines)


def latex_table(header: list[str], body: list[list[str]], caption: str) -> str:
    def tex(text: str) -> str:
        return (text.replace("\\", r"\textbackslash{}").replace("_", r"\_").replace("%", r"\%")
                .replace("&", r"\&").replace("±", r"$\pm$").replace("–", "--"))

    lines = [r"\begin{table}[ht]", r"\centering", r"\begin{tabular}{l" + "r" * (len(header) - 1) + "}",
             r"\toprule", " & ".join(tex(h) for h in header) + r" \\", r"\midrule"]
    lines += [" & ".join(tex(c) for c in row) + r" \\" for row in body]
    lines += [r"\bottomrule", r"\end{tabular}", rf"\caption{{{tex(caption)}}}", r"\end{table}"]
    return "\n".join(lines)


def tables(rows: pd.DataFrame) -> list[tuple[str, list[str], list[list[str]]]]:
    """(caption, header, body) of every table of the report."""
    runs = final_rows(rows)
    best = best_thresholds(runs)
    out = [
        ("Evaluation reward of the novice alone (last iteration) at the best thresholds: median ± std over seeds.",
         *_pivot(best, "entry", lambda g: _median_std(g["eval/reward"]))),
        ("Context switches (novice → expert hand-overs) until solved, at the best thresholds: mean over solved "
         "runs (solved/total).", *_pivot(best, "entry", lambda g: _until_solved(g, "run/switches_until_solved"))),
        ("Expert actions until solved, at the best thresholds: mean over solved runs (solved/total).",
         *_pivot(best, "entry", lambda g: _until_solved(g, "run/expert_actions_until_solved"))),
        ("Final novice-acting percentage at the best thresholds: median ± std over seeds.",
         *_pivot(best.assign(pct=100 * best["run/final_novice_fraction"]), "entry",
                 lambda g: _median_std(g["pct"]))),
    ]
    swept = runs[runs["thresholds_swept"].astype(bool)]
    for entry in dict.fromkeys(swept["entry"]):
        part = swept[swept["entry"] == entry].assign(thresholds=lambda f: f["setting"])
        out.append((f"Evaluation reward of {entry} per threshold pair (β−, β+): median ± std over seeds.",
                    *_pivot(part, "thresholds", lambda g: _median_std(g["eval/reward"]))))
    return out


def _boxplots(runs: pd.DataFrame, column: str, ylabel: str, title: str, path: Path, scale: float = 1.0) -> None:
    plt = pyplot()
    entries = list(dict.fromkeys(runs["entry"]))
    fig, axes = plt.subplots(1, len(entries), figsize=(3.2 * len(entries), 3.6), squeeze=False, sharey=True)
    for ax, entry in zip(axes[0], entries):
        part = runs[runs["entry"] == entry]
        settings = list(dict.fromkeys(part.sort_values(["beta_minus", "beta_plus"])["setting"]))
        data = [scale * part[part["setting"] == setting][column].to_numpy() for setting in settings]
        ax.boxplot(data, tick_labels=[setting or "its parameters" for setting in settings])
        ax.set_title(entry, fontsize=9)
        ax.set_xlabel("(β−, β+)" if any(settings) else "")
        ax.tick_params(axis="x", rotation=45, labelsize=7)
    axes[0][0].set_ylabel(ylabel)
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _curves(rows: pd.DataFrame, best: pd.DataFrame, env: str, path: Path) -> None:
    plt = pyplot()
    chosen = rows[rows["cell_id"].isin(best[best["env"] == env]["cell_id"])]
    chosen = chosen.assign(entry=[algorithm_label(a, v) for a, v in zip(chosen["algorithm"], chosen["variant"])])
    fig, axes = plt.subplots(1, 3, figsize=(15, 4))
    panels = (("eval/reward", axes[0], "return", "the novice alone"),
              ("collect/reward", axes[1], "return", "the combined agent (collection)"),
              ("collect/novice_fraction", axes[2], "novice acting [% of steps]", "novice acting"))
    for column, ax, ylabel, title in panels:
        scale = 100.0 if column == "collect/novice_fraction" else 1.0
        for entry, part in chosen.groupby("entry", sort=False):
            stats = part.groupby("iteration")[column].agg(["mean", "std"]).fillna(0.0) * scale
            ax.plot(stats.index, stats["mean"], label=entry)
            ax.fill_between(stats.index, stats["mean"] - stats["std"], stats["mean"] + stats["std"], alpha=0.15)
        ax.set_xlabel("iteration")
        ax.set_ylabel(ylabel)
        ax.set_title(title, fontsize=10)
    axes[0].legend(fontsize=7)
    fig.suptitle(f"{env}, best thresholds per algorithm: mean ± std over seeds")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _figures(rows: pd.DataFrame, runs: pd.DataFrame, best: pd.DataFrame, folder: Path, run_dir: Path) -> list[Path]:
    written = []
    for env in sorted(runs["env"].unique()):
        env_runs = runs[runs["env"] == env]
        for column, ylabel, stem, scale in (("eval/reward", "validation reward", "validation-reward", 1.0),
                                            ("run/final_novice_fraction", "final novice acting [%]",
                                             "novice-fraction", 100.0)):
            path = folder / f"{env}-{stem}-boxplots.png"
            _boxplots(env_runs, column, ylabel, f"{env}: {ylabel} per threshold pair", path, scale)
            written.append(path)
        path = folder / f"{env}-curves.png"
        _curves(rows, best, env, path)
        written.append(path)
    for png in sorted((run_dir / "tubes").glob("*.png")):
        shutil.copy(png, folder / f"tube-{png.name}")
        written.append(folder / f"tube-{png.name}")
    return written


def write_report(run_dir: str | Path) -> Path:
    """Regenerate RUN_DIR/report from the store; return the path of report.md."""
    run_dir = Path(run_dir)
    rows = ResultsStore(run_dir).read()  # StoreError when missing or empty
    runs = final_rows(rows)
    best = best_thresholds(runs)
    all_tables = tables(rows)
    target = run_dir / "report"
    with atomic_directory(target, overwrite=True) as tmp:
        figures = tmp / "figures"
        figures.mkdir()
        written = _figures(rows, runs, best, figures, run_dir)
        seeds = sorted(int(s) for s in runs["seed"].unique())
        lines = [f"# Results of {', '.join(sorted(runs['sweep'].unique()))}", "",
                 f"{len(runs)} runs ({rows['cell_id'].nunique()} cells), seeds {seeds}, "
                 f"{int(rows['iteration'].max()) + 1} iterations; envs: {', '.join(sorted(runs['env'].unique()))}.",
                 "", "Conventions: see `tubedagger.experiments.report`.", ""]
        for caption, header, body in all_tables:
            lines += [f"**{caption}**", "", markdown_table(header, body), ""]
        lines += ["## Figures", ""] + [f"![{p.stem}](figures/{p.name})" for p in written] + [""]
        (tmp / "report.md").write_text("\n".join(lines))
        (tmp / "tables.tex").write_text("\n\n".join(latex_table(h, b, c) for c, h, b in all_tables) + "\n")
    return target / "report.md"


def summary_table(run_dir: str | Path) -> tuple[list[str], list[list[str]]]:
    """(header, body) of a short per-algorithm summary for the terminal."""
    runs = best_thresholds(final_rows(ResultsStore(run_dir).read()))
    header = ["algorithm", "eval reward", "switches until solved", "expert actions until solved", "novice acting %"]
    body = []
    for entry, group in runs.groupby("entry", sort=False):
        body.append([entry, _median_std(group["eval/reward"]), _until_solved(group, "run/switches_until_solved"),
                     _until_solved(group, "run/expert_actions_until_solved"),
                     f"{100 * group['run/final_novice_fraction'].median():.0f}"])
    return header, body


__all__ = ["StoreError", "best_thresholds", "final_rows", "latex_table", "markdown_table", "summary_table",
           "tables", "write_report"]
