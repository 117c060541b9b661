"""`tubedagger report RUN_DIR`: the paper's tables and figures, from the results store alone.

Conventions (the paper's where it states them, and which reading we chose where it is ambiguous):

* A run's evaluation reward is eval/reward (the novice alone, mean over E
  episodes). The paper's tables and boxplots are of the *best* evaluation
  reward over training (its figures are `boxplot_best_eval_reward_*`): that
  is our main reward column; the *final* reward (last active iteration,
  after the stop rule) has its own table.
* The novice-acting share is the paper's *highest* share over training
  (`highest_acting_percent`); the final one has its own column.
* The best setting of an (env, algorithm, variant) is the (β−, β+) pair (or
  the algorithm's fixed parameters) with the highest median best reward
  over seeds; tables report median ± std over seeds (pandas' std, ddof = 1,
  as the paper's pandas tables).
* Context switches are novice → expert hand-overs. "Until solved" totals
  sum the collections before the first solved evaluation (the labels that
  trained the solving novice), without the initial demonstrations; they are
  given as mean and median over the runs that solved, with the count of
  solved runs ("3/5"); a cell where no run solved reads "not solved".
* The paper's "expert actions until solved" (values 0 to 3.5, next to
  hundreds of switches) cannot be env steps. It fits the 0-based index of
  the solving iteration under the paper's collect → train → evaluate order
  (`run/paper_solved_index`, see `loop.metrics`: our index minus one, 0 for
  a novice solved from the demonstrations), which faces it. Ours
  (`run/solved_iteration`, train → evaluate → collect) and our env-step
  count of expert actions have their own tables.
* The column facing the paper's switch counts sums the collections up to
  that index and counts switches by `switch_count`: "flag-diff" (the
  default: the authors' post-processing takes differences of the per-step
  "novice acting" flag, so a take-over at t = 0 never shows; it is the
  reading that can give the paper's 0.0 switches for TubeDAgger on the
  pendulums, whose sphere tube holds no reset state at slice 0, so the
  expert takes over at t = 0 and the novice never gets the flag) or
  "handovers" (every novice → expert hand-over, t = 0 included, as ours).
* Expert calls: the paper's measures leave out the demonstrations and the
  tube's rollouts; the "Expert calls" table and the summary's last column
  add them (`experiments.expert_calls` says how the tube is attributed).
* The paper's main-text tables give means; its appendix tables give
  medians ("0.00 ± 7.08" cannot be a mean of counts ≥ 0). Every
  until-solved cell gives both: "mean (median m; solved/total)".

Writes RUN_DIR/report/: report.md, tables.tex and figures/*.png (built in a
temporary folder and swapped in whole, so a failed report leaves the
previous one untouched). tables.tex is ASCII (Greek letters, minus and ±
as TeX math) and compiles under pdflatex in a document that loads the
`booktabs` package (its first line says so).

The reward curves show the median over seeds with the 25-75% quantile band
(a band of observed values, so it never leaves the reachable returns, as a
mean ± std band can) and the env's solved threshold as a dashed line.
"""

from __future__ import annotations

import json

import shutil
from pathlib import Path

import numpy as np
import pandas as pd

from tubedagger.experiments.expert_calls import cost_table, total_until_solved_cell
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
    """One row per run: its last active iteration, with the run's best/final/highest measures and an `entry` label.

    Computed from the per-iteration rows (iteration/active when present,
    else every iteration), so stores from before the stop rule read the same.
    """
    rows = rows.copy()
    active = rows["iteration/active"] > 0 if "iteration/active" in rows else pd.Series(True, index=rows.index)
    rows = rows[active]
    grouped = rows.groupby("cell_id")
    last = rows.loc[grouped["iteration"].idxmax()].copy().set_index("cell_id")
    last["best_eval_reward"] = grouped["eval/reward"].max()
    last["final_eval_reward"] = last["eval/reward"]
    last["highest_novice_pct"] = 100 * grouped["collect/novice_fraction"].max()
    last["final_novice_pct"] = 100 * last["collect/novice_fraction"]
    last["iterations_used"] = grouped["iteration"].count()
    last = last.reset_index()
    last["entry"] = [algorithm_label(a, v) for a, v in zip(last["algorithm"], last["variant"])]
    return last


def best_thresholds(runs: pd.DataFrame) -> pd.DataFrame:
    """The runs of each (env, entry) at its best setting (highest median best eval reward over seeds).

    A setting is a swept (β−, β+) pair, or '' for an algorithm run with fixed parameters.
    A group whose reward is NaN for every run (a run that went NaN) is never the best.
    """
    keys = ["env", "entry", "setting"]
    medians = runs.groupby(keys)["best_eval_reward"].median().reset_index()
    medians["rank"] = medians["best_eval_reward"].fillna(-np.inf)
    best = medians.loc[medians.groupby(["env", "entry"])["rank"].idxmax(), keys]
    return runs.merge(best, on=keys)


def _median_std(values: pd.Series) -> str:
    std = values.std(ddof=1) if len(values) > 1 else float("nan")
    return f"{values.median():.1f} ± {std:.1f}" if np.isfinite(std) else f"{values.median():.1f}"


def _median_std_g(values: pd.Series) -> str:
    """median ± std in 4 significant digits: diagnostics span many scales (a novelty threshold of 0.0065)."""
    std = values.std(ddof=1) if len(values) > 1 else float("nan")
    return f"{values.median():.4g} ± {std:.2g}" if np.isfinite(std) else f"{values.median():.4g}"


def _until_solved(group: pd.DataFrame, column: str, short: bool = False) -> str:
    """"mean (median M; solved/total)" over the solved runs ("mean (M; s/t)" when `short`), or "not solved"."""
    solved = group[group["run/solved"] > 0]
    if solved.empty:
        return "not solved"
    median = f"{'' if short else 'median '}{solved[column].median():g}"
    return f"{solved[column].mean():.1f} ({median}; {len(solved)}/{len(group)})"


def _pivot(runs: pd.DataFrame, index: str, cell) -> tuple[list[str], list[list[str]]]:
    envs = sorted(runs["env"].unique())
    entries = _entry_order(runs) if index == "entry" else list(dict.fromkeys(runs.sort_values(index)[index]))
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


LATEX_NEEDS = "% tables.tex: ASCII only, for pdflatex; needs \\usepackage{booktabs} (\\toprule, \\midrule, \\bottomrule)."
"""The first line of tables.tex."""

_TEX = {
    "\\": r"\textbackslash{}", "_": r"\_", "%": r"\%", "&": r"\&", "#": r"\#", "$": r"\$", "{": r"\{", "}": r"\}",
    "~": r"\textasciitilde{}", "^": r"\textasciicircum{}",
    "[": "{[}", "]": "{]}",  # a row that starts with [ would be read as the optional argument of the \\ before it
    "±": r"\ensuremath{\pm}", "−": r"\ensuremath{-}", "–": "--", "—": "---", "…": r"\ldots{}",
    "→": r"\ensuremath{\rightarrow}", "←": r"\ensuremath{\leftarrow}", "≤": r"\ensuremath{\leq}",
    "≥": r"\ensuremath{\geq}", "×": r"\ensuremath{\times}", "·": r"\ensuremath{\cdot}",
    "°": r"\ensuremath{^\circ}", "‘": "`", "’": "'", "“": "``", "”": "''",
    "α": r"\ensuremath{\alpha}", "β": r"\ensuremath{\beta}", "γ": r"\ensuremath{\gamma}",
    "δ": r"\ensuremath{\delta}", "ε": r"\ensuremath{\varepsilon}", "μ": r"\ensuremath{\mu}",
    "σ": r"\ensuremath{\sigma}", "τ": r"\ensuremath{\tau}", "χ": r"\ensuremath{\chi}",
}
"""TeX for the characters that are special to TeX or not ASCII (pdflatex reads ASCII without inputenc trouble)."""


def tex_escape(text: str) -> str:
    """`text` as ASCII TeX: specials escaped, known symbols as TeX, other accents dropped (é -> e), and anything
    still not ASCII written as its code point ((U+2603)), so the output always compiles."""
    import unicodedata

    out = []
    for char in str(text):
        if char in _TEX:
            out.append(_TEX[char])
        elif char.isascii():
            out.append(char)
        else:
            plain = "".join(c for c in unicodedata.normalize("NFKD", char) if c.isascii())
            out.append(plain if plain else f"(U+{ord(char):04X})")
    return "".join(out)


def latex_table(header: list[str], body: list[list[str]], caption: str) -> str:
    """One booktabs table (needs \\usepackage{booktabs}), ASCII only."""
    tex = tex_escape
    lines = [r"\begin{table}[ht]", r"\centering", r"\begin{tabular}{l" + "r" * (len(header) - 1) + "}",
             r"\toprule", " & ".join(tex(h) for h in header) + r" \\", r"\midrule"]
    lines += [" & ".join(tex(c) for c in row) + r" \\" for row in body]
    lines += [r"\bottomrule", r"\end{tabular}", rf"\caption{{{tex(caption)}}}", r"\end{table}"]
    return "\n".join(lines)


SWITCH_COUNTS = {"flag-diff": "run/paper_switches_until_solved_flag_diff",
                 "handovers": "run/paper_switches_until_solved"}
"""`switch_count` -> the run total that faces the paper's switch counts (see the module docstring)."""


def check_switch_count(switch_count: str) -> str:
    if switch_count not in SWITCH_COUNTS:
        raise ValueError(f"switch_count = {switch_count!r}; allowed: {', '.join(SWITCH_COUNTS)}")
    return SWITCH_COUNTS[switch_count]


def tables(rows: pd.DataFrame, *, switch_count: str = "flag-diff") -> list[tuple[str, list[str], list[list[str]]]]:
    """(caption, header, body) of every table of the report; `switch_count` as in the module docstring."""
    paper_switches = check_switch_count(switch_count)
    runs = final_rows(rows)
    best = best_thresholds(runs)

    def until(column):
        return lambda g: _until_solved(g, column)

    def optional(column: str, caption: str) -> list:  # stores written before a total existed lack its column
        return [(caption, *_pivot(best, "entry", until(column)))] if column in best else []

    out = [
        ("Best evaluation reward over training of the novice alone (the paper's measure), at the best setting: "
         "median ± std over seeds.", *_pivot(best, "entry", lambda g: _median_std(g["best_eval_reward"]))),
        ("Final evaluation reward (last active iteration) at the best setting: median ± std over seeds.",
         *_pivot(best, "entry", lambda g: _median_std(g["final_eval_reward"]))),
        ("Context switches (novice → expert hand-overs, ours) until solved, at the best setting: mean (median) over "
         "solved runs (solved/total).", *_pivot(best, "entry", until("run/switches_until_solved"))),
        *optional(paper_switches,
                  f"Context switches until solved as the paper counts them ({switch_count}; the collections up to "
                  "the paper's solving index), at the best setting: mean (median; solved/total). The paper's main "
                  "table gives means, its appendix medians."),
        *optional("run/paper_solved_index",
                  "The paper's 'expert actions until solved', read as the 0-based index of the solving iteration "
                  "under its collect → train → evaluate order, at the best setting: mean (median; solved/total). "
                  "The paper's appendix gives medians."),
        ("Iterations until solved (ours: the first solved evaluation's index under train → evaluate → collect; 0 = "
         "solved from the demonstrations), at the best setting: mean (median) over solved runs (solved/total).",
         *_pivot(best, "entry", until("run/solved_iteration"))),
        ("Expert actions until solved, in env steps (ours; without the initial demonstrations), at the best "
         "setting: mean (median) over solved runs (solved/total).",
         *_pivot(best, "entry", until("run/expert_actions_until_solved"))),
        *optional("run/expert_queries_until_solved",
                  "Expert queries until solved, in env steps (ours: steps at which the expert had to be asked; "
                  "every step for oracle gates), at the best setting: mean (median) over solved runs."),
        *([costs] if (costs := cost_table(best, _entry_order(best))) is not None else []),
        ("Highest novice-acting percentage over training (the paper's measure) at the best setting: median ± "
         "std over seeds.", *_pivot(best, "entry", lambda g: _median_std(g["highest_novice_pct"]))),
        ("Final novice-acting percentage at the best setting: median ± std over seeds.",
         *_pivot(best, "entry", lambda g: _median_std(g["final_novice_pct"]))),
    ]
    swept = runs[runs["thresholds_swept"].astype(bool)]
    for entry in dict.fromkeys(swept["entry"]):
        part = swept[swept["entry"] == entry].assign(thresholds=lambda f: f["setting"])
        out.append((f"Best evaluation reward of {entry} per threshold pair (β−, β+): median ± std over seeds.",
                    *_pivot(part, "thresholds", lambda g: _median_std(g["best_eval_reward"]))))
        out.append((f"Highest novice-acting percentage of {entry} per threshold pair (β−, β+) (the paper's "
                    "robustness measure): median ± std over seeds.",
                    *_pivot(part, "thresholds", lambda g: _median_std(g["highest_novice_pct"]))))
    return out


EXTRA_COLORS = ((0.0, 0.0, 0.0), (0.45, 0.0, 0.0), (0.0, 0.0, 0.45), (0.45, 0.45, 0.0), (0.0, 0.4, 0.4))
"""After tab10's ten: black, dark red, navy, olive, dark teal, each far from every tab10 colour (Dark2's greens
were not: BC's was LazyDAgger-distance's; `tests/experiments/test_report.py` keeps them apart)."""


def entry_color(algorithm: str, variant: str = "") -> tuple:
    """One colour per (algorithm, tube variant) in every figure of every run: tab10 then `EXTRA_COLORS` by
    registry order (15 distinct colours); a tube variant other than the first is the same colour, lighter."""
    from matplotlib import colormaps

    from tubedagger.experiments.config import TUBE_VARIANTS
    from tubedagger.loop import ALGORITHMS

    palette = list(colormaps["tab10"].colors) + list(EXTRA_COLORS)
    names = list(ALGORITHMS)
    index = names.index(algorithm) if algorithm in names else len(names) + sum(map(ord, algorithm))
    base = palette[index % len(palette)]
    if variant and variant != TUBE_VARIANTS[0]:
        shade = 0.45 if variant == TUBE_VARIANTS[1] else 0.25
        return tuple((1 - shade) * c + shade for c in base)
    return tuple(base)


def _entry_colors(frame: pd.DataFrame) -> dict[str, object]:
    """{entry: colour} for the entries of `frame` (columns entry, algorithm, variant)."""
    pairs = frame.drop_duplicates("entry")
    return {e: entry_color(a, v or "") for e, a, v in zip(pairs["entry"], pairs["algorithm"], pairs["variant"])}


def _save(fig, path: Path) -> None:
    fig.savefig(path, dpi=110)
    pyplot().close(fig)


def _boxplot_figure(runs: pd.DataFrame, column: str, ylabel: str, title: str, scale: float = 1.0):
    """One panel per algorithm, one box per setting; an algorithm without thresholds has one unlabelled box."""
    plt = pyplot()
    entries = _entry_order(runs)
    colors = _entry_colors(runs)
    widths = [max(1.0, 0.45 * runs[runs["entry"] == e]["setting"].nunique()) for e in entries]
    fig, axes = plt.subplots(1, len(entries), figsize=(max(2.6 * sum(widths), 6.0), 4.6), squeeze=False,
                             sharey=True, gridspec_kw={"width_ratios": widths}, layout="constrained")
    for ax, entry in zip(axes[0], entries):
        part = runs[runs["entry"] == entry]
        settings = list(dict.fromkeys(part.sort_values(["beta_minus", "beta_plus"])["setting"]))
        data = [scale * part[part["setting"] == setting][column].to_numpy() for setting in settings]
        swept = any(settings)
        boxes = ax.boxplot(data, tick_labels=[setting or "-" for setting in settings] if swept else None,
                           patch_artist=True, medianprops={"color": "black"})
        for box in boxes["boxes"]:
            box.set(facecolor=colors[entry], alpha=0.7)
        if swept:
            ax.set_xlabel("(β−, β+)", fontsize=10)
            ax.tick_params(axis="x", rotation=60, labelsize=9)
        else:  # BC, DAgger, LazyDAgger, ...: no thresholds, nothing to label
            ax.set_xticks([])
        ax.tick_params(axis="y", labelsize=10)
        ax.set_title(entry, fontsize=10, wrap=True)
    axes[0][0].set_ylabel(ylabel, fontsize=11)
    fig.suptitle(title, fontsize=12)
    return fig


def _boxplots(runs: pd.DataFrame, column: str, ylabel: str, title: str, path: Path, scale: float = 1.0) -> None:
    _save(_boxplot_figure(runs, column, ylabel, title, scale), path)


def _curves_figure(rows: pd.DataFrame, best: pd.DataFrame, env: str):
    """Per iteration, each algorithm at its best setting: the median over seeds and its 25-75% quantile band
    (returns of the novice and of the combined agent, with the solved threshold; the novice-acting share)."""
    from matplotlib.ticker import MaxNLocator

    from tubedagger.envs.registry import ENV_SPECS

    plt = pyplot()
    chosen = rows[rows["cell_id"].isin(best[best["env"] == env]["cell_id"])]
    chosen = chosen.assign(entry=[algorithm_label(a, v) for a, v in zip(chosen["algorithm"], chosen["variant"])])
    # A run the stop rule ended (solved in a row) keeps its last active iteration's values in the masked
    # iterations (the stored rows repeat them): every seed counts at every iteration, none drops out.
    colors = _entry_colors(chosen)
    fig, axes = plt.subplots(1, 3, figsize=(16, 4.6), layout="constrained")
    panels = (("eval/reward", axes[0], "return", "the novice alone"),
              ("collect/reward", axes[1], "return", "the combined agent (collection)"),
              ("collect/novice_fraction", axes[2], "novice acting [% of steps]", "novice acting"))
    spec = ENV_SPECS.get(env)
    for column, ax, ylabel, title in panels:
        scale = 100.0 if column == "collect/novice_fraction" else 1.0
        for entry in _entry_order(chosen):
            part = chosen[chosen["entry"] == entry]
            by_iteration = part.groupby("iteration")[column]
            median = by_iteration.median() * scale
            low, high = by_iteration.quantile(0.25) * scale, by_iteration.quantile(0.75) * scale
            (line,) = ax.plot(median.index, median.to_numpy(), label=entry, color=colors[entry])
            ax.fill_between(median.index, low.to_numpy(), high.to_numpy(), alpha=0.15, color=line.get_color())
        if spec is not None and column != "collect/novice_fraction":
            ax.axhline(spec.solved_reward, color="0.3", linestyle="--", linewidth=1,
                       label=f"solved ({spec.solved_reward:g})")
        ax.xaxis.set_major_locator(MaxNLocator(integer=True))
        ax.set_xlabel("iteration")
        ax.set_ylabel(ylabel)
        ax.set_title(title, fontsize=10)
    handles, labels = axes[0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="outside right upper", fontsize=9)
    fig.suptitle(f"{env}, best thresholds per algorithm: median and 25-75% quantiles over seeds\n(a run that "
                 "stopped, solved in a row, is carried at its last value)", fontsize=11)
    return fig


def _curves(rows: pd.DataFrame, best: pd.DataFrame, env: str, path: Path) -> None:
    _save(_curves_figure(rows, best, env), path)


def _novice_acting_figure(rows: pd.DataFrame):
    """The paper's "mean percentage of novice actions aggregated over all our runs": per algorithm, the mean
    over every run (all envs, settings and seeds) of the collection's novice-acting share, per iteration."""
    from matplotlib.ticker import MaxNLocator

    plt = pyplot()
    active = rows[rows["iteration/active"] > 0] if "iteration/active" in rows else rows
    active = active.assign(entry=[algorithm_label(a, v) for a, v in zip(active["algorithm"], active["variant"])])
    fig, ax = plt.subplots(figsize=(9, 4.2), layout="constrained")
    colors = _entry_colors(active)
    for entry in _entry_order(active.drop_duplicates("entry")):
        part = active[active["entry"] == entry]
        mean = 100 * part.groupby("iteration")["collect/novice_fraction"].mean()
        ax.plot(mean.index, mean.to_numpy(), marker="o", ms=3, color=colors[entry],
                label=f"{entry} ({part['cell_id'].nunique()} runs)")
    ax.xaxis.set_major_locator(MaxNLocator(integer=True))
    ax.set_xlabel("iteration")
    ax.set_ylabel("novice acting [% of collection steps]")
    ax.set_title("Mean novice-acting share over all runs", fontsize=10)
    fig.legend(loc="outside right upper", fontsize=9)
    return fig


def _figures(rows: pd.DataFrame, runs: pd.DataFrame, best: pd.DataFrame, folder: Path, run_dir: Path) -> list[Path]:
    path = folder / "novice-acting-aggregated.png"
    _save(_novice_acting_figure(rows), path)
    written = [path]
    for env in sorted(runs["env"].unique()):
        env_runs = runs[runs["env"] == env]
        # The paper's robustness boxplots compare threshold pairs; with one setting per algorithm a box is only
        # the seeds' spread, which the tables give already.
        swept = env_runs.groupby("entry")["setting"].nunique().max() > 1
        for column, ylabel, stem, scale in (("best_eval_reward", "best evaluation reward", "evaluation-reward", 1.0),
                                            ("highest_novice_pct", "highest novice acting [%]",
                                             "novice-fraction", 1.0)) if swept else ():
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


NONFINITE_COUNTS = ("collect/nonfinite_obs", "collect/nonfinite_scores", "collect/nonfinite_actions",
                    "eval/nonfinite_obs", "eval/nonfinite_actions")
"""Per-iteration counts of non-finite observations, doubt scores and actions (see `loop.metrics`)."""


def nan_runs(rows: pd.DataFrame) -> list[str]:
    """One sentence per run that went NaN: run/nonfinite set, a non-finite count above 0, or an eval reward
    that is NaN (metrics that are NaN by design, e.g. BC's gate scores, do not count)."""
    lines = []
    for cell_id, group in rows.sort_values(["label", "iteration"]).groupby("cell_id", sort=False):
        what = []
        counts = {c: int(np.nansum(group[c])) for c in NONFINITE_COUNTS if c in group}
        what += [f"{n} {c}" for c, n in counts.items() if n > 0]
        flagged = "run/nonfinite" in group and bool(np.nan_to_num(group["run/nonfinite"], nan=1.0).max() > 0)
        if flagged and not what:
            what.append("run/nonfinite set")
        if "eval/reward" in group:
            bad = group.loc[~np.isfinite(group["eval/reward"].astype(float)), "iteration"].astype(int).tolist()
            if bad:
                what.append(f"eval reward NaN in iteration{'s' if len(bad) > 1 else ''} {', '.join(map(str, bad))}")
        if what:
            first = group.iloc[0]
            setting = f", setting {first['setting']}" if first.get("setting") else ""
            lines.append(f"{first['label']} ({first['algorithm']}{setting}, seed {int(first['seed'])}): "
                         + "; ".join(what))
    return lines


def certificate_lines(run_dir: Path) -> list[str]:
    """The report's "Safety certificate" section: each RUN_DIR/certificate/<cell>/certificate.json (written by
    `tubedagger certify-run` or a sweep with `certify = true`) in words; nothing when none was run."""
    found = sorted((run_dir / "certificate").glob("*/certificate.json"))
    if not found:
        return []
    lines = ["## Safety certificate", ""]
    for path in found:
        cert = json.loads(path.read_text())
        status = ("**certified**: every slice contained" if cert["certified"]
                  else f"**not certified**: slice {cert['first_violation']} is the first not contained")
        lines.append(f"- {cert.get('cell', path.parent.name)}: {cert['contained_slices']}/{cert['steps']} novice "
                     f"slices inside the expert's, smallest margin {cert['min_margin']:+.4g} (a fraction of the "
                     f"expert slice's radius) at slice {cert['min_margin_slice']}; {status}. {cert['statement']}")
    return lines + [""]


def unsafe_lines(runs: pd.DataFrame) -> list[str]:
    """The report's "Unsafe sets" section: collection steps in an unsafe box, and steps whose tube slice meets one,
    per algorithm (mean over runs of the run totals); nothing when the run named no unsafe boxes."""
    if "run/unsafe_states" not in runs or runs["run/unsafe_states"].isna().all():
        return []
    lines = ["## Unsafe sets", "", "Collection steps per run (mean over seeds, all settings): in an unsafe box; and, "
             "for tube gates, with the compared tube slice meeting one.", ""]
    for entry, group in runs.groupby("entry", sort=False):
        slices = group.get("run/unsafe_slices")
        shown = "–" if slices is None or slices.isna().all() else f"{slices.mean():.1f}"
        lines.append(f"- {entry}: {group['run/unsafe_states'].mean():.1f} steps in an unsafe box; {shown} steps "
                     "whose tube slice meets one")
    return lines + [""]


def diagnostics_lines(runs: pd.DataFrame) -> list[str]:
    """The report's "Gate diagnostics" section: each `diagnostics/<name>` metric a gate emits
    (`Gate.diagnostics`), at each run's last active iteration, median ± std over the runs of an algorithm
    (all settings); nothing when no gate emitted one."""
    columns = [c for c in runs.columns if c.startswith("diagnostics/") and runs[c].notna().any()]
    if not columns:
        return []
    lines = ["## Gate diagnostics", "", "What the gates report of their own state (`Gate.diagnostics`), at each "
             "run's last active iteration: median ± std over the runs of an algorithm, all settings.", ""]
    for entry, group in runs.groupby("entry", sort=False):
        shown = [f"{c.split('/', 1)[1]} {_median_std_g(group[c].dropna())}" for c in columns
                 if group[c].notna().any()]
        if shown:
            lines.append(f"- {entry}: {'; '.join(shown)}")
    return lines + [""]


TUBE_DIAGNOSIS_FILE = "tube-diagnosis.txt"
"""Sentences on how a run folder's tubes meet the loop's states (the demo writes them; the report shows them)."""


def conventions_lines() -> list[str]:
    """The conventions of this module's docstring, in words, one bullet each."""
    text = __doc__.split("reading we chose where it is ambiguous):", 1)[1].split("Writes RUN_DIR/report/", 1)[0]
    bullets = [" ".join(part.split()) for part in text.split("\n* ") if part.strip()]
    return ["## Conventions", ""] + [f"- {b.lstrip('* ')}" for b in bullets] + [""]


def _setting_words(value) -> str:
    return json.dumps(value, sort_keys=True, ensure_ascii=False) if isinstance(value, (dict, list)) else str(value)


def configuration_lines(run_dir: Path) -> list[str]:
    """## Configuration: the settings the runs were made with (a sweep's config.json or a host run's host.json)."""
    for name in ("config.json", "host.json"):
        path = run_dir / name
        if path.is_file():
            try:
                saved = json.loads(path.read_text())
            except (OSError, ValueError):
                return ["## Configuration", "", f"{path} cannot be read.", ""]
            lines = ["## Configuration", "", f"From {name} (fields left out take their defaults: "
                     "`tubedagger.experiments.config.SweepConfig`, `tubedagger.loop.LoopConfig`, "
                     "`tubedagger.experiments.config.TubeSettings`; the sweep's σ is `loop_params.sigma`, "
                     "default 0.1).", ""]
            defaults = {"initial_set": "reset", "quantile": "claim", "action_noise": "the loop's σ",
                        "horizon": "the episode length"}
            for key in sorted(saved):
                if key == "tube" and isinstance(saved[key], dict):
                    settings = {k: (v if v is not None else defaults.get(k)) for k, v in saved[key].items()}
                    lines.append(f"- tube: {_setting_words({k: v for k, v in settings.items() if v is not None})}")
                elif key == "expert" and saved[key] is None and saved.get("env"):
                    lines.append(f"- expert: the shipped expert of {saved['env']}")
                elif saved[key] not in (None, {}, []):
                    lines.append(f"- {key}: {_setting_words(saved[key])}")
            return lines + [""]
    return []


def provenance_lines(run_dir: Path) -> list[str]:
    """## Provenance: which command, revision and machine computed the cells (one line per distinct triple)."""
    from tubedagger.provenance import machine_words

    store = ResultsStore(run_dir)
    seen: dict[tuple, list[str]] = {}
    for cell_id in store.cells():
        found = store.provenance(cell_id)
        key = ("", "", "") if found is None else (
            found.get("command", ""), found.get("revision", ""), machine_words(found.get("machine", {})))
        seen.setdefault(key, []).append(found.get("date", "") if found else "")
    lines = []
    for (command, revision, machine), dates in sorted(seen.items()):
        count = f"{len(dates)} cell{'s' if len(dates) != 1 else ''}"
        if not command and not revision:
            lines.append(f"- {count}: written before the store recorded provenance.")
            continue
        when = min(dates) if min(dates) == max(dates) else f"{min(dates)} to {max(dates)}"
        lines.append(f"- {count}: `{command}` at revision {revision}, on {machine}; written {when}.")
    return ["## Provenance", ""] + lines + [""] if lines else []


def tube_lines(run_dir: Path, runs: pd.DataFrame) -> list[str]:
    """## The tube: each tube variant's claim and cost, and the demo's diagnosis where the folder holds one."""
    lines = []
    if "tube/claim" in runs:
        for variant, group in runs[runs["tube/claim"].notna()].groupby("variant", sort=True):
            row = group.iloc[0]
            calls = row.get("tube/expert_calls")
            cost = f"; it cost {float(calls):,.0f} expert calls" if pd.notna(calls) else ""
            lines.append(f"- {variant}: {row['tube/claim']}{cost}.")
            warnings = row.get("tube/warnings")
            if isinstance(warnings, str) and warnings:
                lines.append(f"  Warnings: {warnings}.")
    diagnosis = run_dir / TUBE_DIAGNOSIS_FILE
    if diagnosis.is_file():
        lines += [f"- {line}" for line in diagnosis.read_text().splitlines() if line.strip()]
    auto = run_dir / "tubes" / "auto.npz"
    if auto.is_file():  # construction "auto": which candidate the rule chose, and why
        from tubedagger.experiments.auto_tube import choice_words
        from tubedagger.tube.io import load_tube

        lines += ["", choice_words(load_tube(auto)[1])]
    return ["## The tube", ""] + lines + [""] if lines else []


def write_report(run_dir: str | Path, *, switch_count: str = "flag-diff") -> Path:
    """Regenerate RUN_DIR/report from the store; return the path of report.md."""
    run_dir = Path(run_dir)
    check_switch_count(switch_count)
    rows = ResultsStore(run_dir).read()  # StoreError when missing or empty
    runs = final_rows(rows)
    best = best_thresholds(runs)
    all_tables = tables(rows, switch_count=switch_count)
    target = run_dir / "report"
    with atomic_directory(target, overwrite=True) as tmp:
        figures = tmp / "figures"
        figures.mkdir()
        written = _figures(rows, runs, best, figures, run_dir)
        seeds = sorted(int(s) for s in runs["seed"].unique())
        lines = [f"# Results of {', '.join(sorted(runs['sweep'].unique()))}", "",
                 f"{len(runs)} run{'s' if len(runs) != 1 else ''} ({rows['cell_id'].nunique()} "
                 f"cell{'s' if rows['cell_id'].nunique() != 1 else ''}), seeds {seeds}, "
                 f"{int(rows['iteration'].max()) + 1} iterations; envs: {', '.join(sorted(runs['env'].unique()))}.",
                 "", "The conventions (what each number counts, and the reading chosen where the paper is ambiguous) "
                 "are at the end.", ""]
        from tubedagger.experiments.verdict import verdict

        lines += ["## What this run shows", ""] + [line.strip() and f"- {line.strip()}" for line in verdict(best)] + [""]
        lines += configuration_lines(run_dir) + provenance_lines(run_dir) + tube_lines(run_dir, runs)
        lines += certificate_lines(run_dir) + unsafe_lines(runs) + diagnostics_lines(runs)
        went_nan = nan_runs(rows)
        lines += ["## Runs that went NaN", ""] + (
            [f"- {line}" for line in went_nan] + ["", "Their NaN rewards rank last when the best setting is "
                                                  "chosen; a non-finite action was never executed (the "
                                                  "expert's fallback was)."]
            if went_nan else ["None: every observation, doubt score, action and eval reward was finite."]) + [""]
        for caption, header, body in all_tables:
            lines += [f"**{caption}**", "", markdown_table(header, body), ""]
        lines += ["## Figures", ""] + [f"![{p.stem}](figures/{p.name})" for p in written] + [""]
        lines += conventions_lines()
        (tmp / "report.md").write_text("\n".join(lines))
        (tmp / "tables.tex").write_text(
            LATEX_NEEDS + "\n\n" + "\n\n".join(latex_table(h, b, c) for c, h, b in all_tables) + "\n",
            encoding="ascii")
    return target / "report.md"


SUMMARY_LEGEND = ("best reward: median ± std over seeds; switches, iterations, expert actions and expert calls "
                  "(demonstrations + tube + loop): until solved, mean (median; solved/total) over the solved runs; "
                  "novice %: the highest novice-acting share, median over seeds")
"""The line printed under `summary_table` (its cells are short; the report's tables name each in full)."""


def summary_table(run_dir: str | Path) -> tuple[list[str], list[list[str]]]:
    """(header, body) of a short per-algorithm summary for the terminal, in registry order (`SUMMARY_LEGEND`)."""
    runs = best_thresholds(final_rows(ResultsStore(run_dir).read()))
    header = ["algorithm", "best reward", "switches", "iterations", "expert actions", "novice %", "expert calls"]
    body = []
    for entry in _entry_order(runs):
        group = runs[runs["entry"] == entry]
        body.append([entry, _median_std(group["best_eval_reward"]),
                     *(_until_solved(group, column, short=True) for column in (
                         "run/switches_until_solved", "run/solved_iteration", "run/expert_actions_until_solved")),
                     f"{group['highest_novice_pct'].median():.0f}", total_until_solved_cell(group)])
    return header, body


def _entry_order(runs: pd.DataFrame) -> list[str]:
    """Entries in registry order (then variant), the same on every run."""
    from tubedagger.loop import ALGORITHMS

    order = {name: i for i, name in enumerate(ALGORITHMS)}
    keyed = runs.drop_duplicates("entry")
    keyed = keyed.assign(_order=[order.get(a, len(order)) for a in keyed["algorithm"]])
    return list(keyed.sort_values(["_order", "variant", "entry"])["entry"])


__all__ = ["SUMMARY_LEGEND", "StoreError", "best_thresholds", "final_rows", "latex_table", "markdown_table", "summary_table",
           "tables", "write_report"]
