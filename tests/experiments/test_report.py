"""Reports from a small hand-made store: the expected rows, columns and values."""

import numpy as np
import pandas as pd
import pytest

from tubedagger.experiments import ResultsStore, StoreError, write_report
from tubedagger.experiments.report import SUMMARY_LEGEND, latex_table, summary_table, tables


def cell_rows(algorithm, variant, low, high, seed, rewards, solved_at=None, switches=(1, 2, 3), at_t0=(1, 0, 0)):
    """`at_t0`: the collections' take-overs at t = 0 (counted by "handovers", not by "flag-diff")."""
    iterations = len(rewards)
    solved = solved_at is not None
    paper = max(solved_at - 1, 0) if solved else -1
    return pd.DataFrame({
        "sweep": "t", "env": "nav2d", "algorithm": algorithm, "variant": variant, "beta_minus": low,
        "beta_plus": high, "thresholds_swept": algorithm == "tube",
        "setting": f"({low:g}, {high:g})" if algorithm == "tube" else "", "seed": seed,
        "cell_id": f"{algorithm}{variant}{low}{high}{seed}", "label": "x", "iteration": np.arange(iterations),
        "eval/reward": rewards, "collect/reward": rewards, "collect/novice_fraction": np.linspace(0.5, 1, iterations),
        "collect/switches": switches[:iterations],
        "run/solved": float(solved), "run/solved_iteration": float(solved_at if solved else -1),
        "run/switches_until_solved": float(sum(switches[:solved_at]) if solved else -1),
        "run/expert_actions_until_solved": float(10 * solved_at if solved else -1),
        "run/final_novice_fraction": 1.0,
        "run/paper_solved_index": float(paper),
        "run/paper_switches_until_solved": float(sum(switches[:paper + 1]) if solved else -1),
        "run/paper_switches_until_solved_flag_diff":
            float(sum(switches[:paper + 1]) - sum(at_t0[:paper + 1]) if solved else -1),
    })


@pytest.fixture
def run_dir(tmp_path):
    store = ResultsStore(tmp_path / "run", create=True)
    parts = [
        # tube: (0.5, 0.8) is better (final rewards 190, 180) than (0.2, 0.7) (100, 120)
        cell_rows("tube", "obs", 0.5, 0.8, 0, [50.0, 150.0, 190.0], solved_at=1),
        cell_rows("tube", "obs", 0.5, 0.8, 1, [60.0, 185.0, 180.0], solved_at=2),  # best 185, final 180
        cell_rows("tube", "obs", 0.2, 0.7, 0, [50.0, 80.0, 100.0]),
        cell_rows("tube", "obs", 0.2, 0.7, 1, [50.0, 90.0, 120.0]),
        cell_rows("bc", "", np.nan, np.nan, 0, [10.0, 20.0, 30.0]),
        cell_rows("bc", "", np.nan, np.nan, 1, [10.0, 20.0, 40.0]),
    ]
    for part in parts:
        store.write(part["cell_id"][0], part)
    return tmp_path / "run"


def test_tables_pick_the_best_thresholds_and_keep_not_solved_apart(run_dir):
    rows = ResultsStore(run_dir).read()
    by_caption = {caption.split(":")[0]: (header, body) for caption, header, body in tables(rows)}
    best = "Best evaluation reward over training of the novice alone (the paper's measure), at the best setting"
    header, body = by_caption[best]
    assert header == ["algorithm", "nav2d"]
    # best rewards (190, 185): median 187.5, std (ddof 1) 3.5; BC (30, 40): 35 ± 7.1
    assert body == [["TubeDAgger (obs)", "187.5 ± 3.5"], ["BC", "35.0 ± 7.1"]]  # registry order
    header, body = by_caption["Final evaluation reward (last active iteration) at the best setting"]
    assert dict(body)["TubeDAgger (obs)"] == "185.0 ± 7.1"  # (190, 180)
    header, body = by_caption["Context switches (novice → expert hand-overs, ours) until solved, at the best setting"]
    assert dict(body) == {"BC": "not solved", "TubeDAgger (obs)": "2.0 (median 2; 2/2)"}  # (1 + 3) / 2
    iterations = [c for c in by_caption if c.startswith("Iterations until solved")][0]
    assert dict(by_caption[iterations][1])["TubeDAgger (obs)"] == "1.5 (median 1.5; 2/2)"
    header, body = by_caption["Best evaluation reward of TubeDAgger (obs) per threshold pair (β−, β+)"]
    assert dict(body) == {"(0.2, 0.7)": "110.0 ± 14.1", "(0.5, 0.8)": "187.5 ± 3.5"}
    header, body = by_caption["Highest novice-acting percentage of TubeDAgger (obs) per threshold pair (β−, β+) (the "
                              "paper's robustness measure)"]
    assert dict(body) == {"(0.2, 0.7)": "100.0 ± 0.0", "(0.5, 0.8)": "100.0 ± 0.0"}  # linspace(0.5, 1) peaks at 1
    assert [row[0] for row in summary_table(run_dir)[1]] == ["TubeDAgger (obs)", "BC"]


def test_the_tables_facing_the_paper_use_its_order_and_its_switch_count(run_dir):
    rows = ResultsStore(run_dir).read()

    def cell(switch_count, prefix):
        found = [body for caption, _, body in tables(rows, switch_count=switch_count) if caption.startswith(prefix)]
        assert len(found) == 1, prefix
        return dict(found[0])["TubeDAgger (obs)"]

    # Solved at our iterations 1 and 2: the paper's indices 0 and 1; its sums run over collections 0 and 0..1.
    assert cell("flag-diff", "The paper's 'expert actions until solved'") == "0.5 (median 0.5; 2/2)"
    assert cell("handovers", "Context switches until solved as the paper") == "2.0 (median 2; 2/2)"  # (1 + 3) / 2
    assert cell("flag-diff", "Context switches until solved as the paper") == "1.0 (median 1; 2/2)"  # t = 0 left out
    with pytest.raises(ValueError, match="switch_count = 'both'; allowed: flag-diff, handovers"):
        tables(rows, switch_count="both")
    # A store from before these totals existed reads without those tables.
    old = rows.drop(columns=[c for c in rows if c.startswith("run/paper_")])
    assert not [c for c, _, _ in tables(old) if "paper's 'expert actions" in c or "as the paper counts" in c]


def test_report_writes_markdown_latex_and_figures(run_dir):
    path = write_report(run_dir)
    text = path.read_text()
    assert "| TubeDAgger (obs) | 187.5 ± 3.5 |" in text and "not solved" in text
    assert "## Provenance\n\n- 6 cells: `" in text  # one command, revision and machine wrote them all
    latex = (run_dir / "report" / "tables.tex").read_text()
    assert r"187.5 \ensuremath{\pm} 3.5" in latex and latex.count(r"\begin{table}") == 11
    assert latex.isascii() and latex.splitlines()[0].startswith("% ") and r"\usepackage{booktabs}" in latex
    assert r"(\ensuremath{\beta}\ensuremath{-}, \ensuremath{\beta}+)" in latex
    figures = sorted(p.name for p in (run_dir / "report" / "figures").iterdir())
    assert figures == ["nav2d-curves.png", "nav2d-evaluation-reward-boxplots.png", "nav2d-novice-fraction-boxplots.png",
                       "novice-acting-aggregated.png"]
    write_report(run_dir)  # regenerating replaces the report
    assert path.read_text() == text
    # One setting per algorithm: no boxplots (a box would be only the seeds' spread, which the tables give).
    store = ResultsStore(run_dir)
    kept = store.read().query("setting == '' or setting == '(0.5, 0.8)'")
    single = run_dir.parent / "single"
    one = ResultsStore(single, create=True)
    for cell_id, cell in kept.groupby("cell_id"):
        one.write(cell_id, cell.reset_index(drop=True))
    write_report(single)
    assert not [p.name for p in (single / "report" / "figures").iterdir() if "boxplots" in p.name]


def test_report_on_empty_or_missing_folders_leaves_nothing(tmp_path):
    with pytest.raises(StoreError, match="no run folder"):
        write_report(tmp_path / "missing")
    ResultsStore(tmp_path / "empty", create=True)
    with pytest.raises(StoreError, match="no results yet"):
        write_report(tmp_path / "empty")
    assert not (tmp_path / "empty" / "report").exists()


def test_latex_escapes():
    assert r"a\_b & 1 \ensuremath{\pm} 2 \\" in latex_table(["a_b", "x"], [["a_b", "1 ± 2"]], "50%")
    text = latex_table(["β−, β+", "x"], [["[0.2, 0.7]", "–"], ["é → ☃", "$5 #1 {x}"]], "novice → expert, 50%")
    assert text.isascii()
    assert r"\ensuremath{\beta}\ensuremath{-}, \ensuremath{\beta}+" in text and r"\ensuremath{\rightarrow}" in text
    assert "{[}0.2, 0.7{]} & --" in text  # a row starting with [ is not read as the optional argument of \\
    assert r"e \ensuremath{\rightarrow} (U+2603) & \$5 \#1 \{x\}" in text and r"50\%" in text


def test_tables_tex_compiles_under_pdflatex(run_dir, tmp_path):
    import shutil
    import subprocess

    write_report(run_dir)
    if shutil.which("pdflatex") is None:
        pytest.skip("no pdflatex here; test_report_writes_markdown_latex_and_figures checks the file is ASCII")
    (tmp_path / "doc.tex").write_text("\\documentclass{article}\n\\usepackage{booktabs}\n\\begin{document}\n"
                                      f"\\input{{{run_dir / 'report' / 'tables.tex'}}}\n\\end{{document}}\n")
    done = subprocess.run(["pdflatex", "-interaction=nonstopmode", "-halt-on-error", "doc.tex"], cwd=tmp_path,
                          capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stdout[-2000:]


def _rows_and_best(run_dir):
    from tubedagger.experiments.report import best_thresholds, final_rows

    rows = ResultsStore(run_dir).read()
    runs = final_rows(rows)
    return rows, runs, best_thresholds(runs)


def test_boxplots_label_thresholds_only_where_there_are_some(run_dir):
    from tubedagger.experiments.report import _boxplot_figure

    _, runs, _ = _rows_and_best(run_dir)
    fig = _boxplot_figure(runs, "best_eval_reward", "reward", "t")
    by_title = {ax.get_title(): ax for ax in fig.axes}
    tube, bc = by_title["TubeDAgger (obs)"], by_title["BC"]
    assert [t.get_text() for t in tube.get_xticklabels()] == ["(0.2, 0.7)", "(0.5, 0.8)"]
    assert tube.get_xlabel() == "(β−, β+)"
    assert [t.get_text() for t in bc.get_xticklabels()] == [] and bc.get_xlabel() == ""
    __import__("matplotlib.pyplot").pyplot.close(fig)


def test_curves_bands_stay_within_the_returns_with_the_solved_line_and_integer_ticks(tmp_path):
    from matplotlib.collections import PolyCollection
    from matplotlib.ticker import MaxNLocator

    from tubedagger.experiments.report import _curves_figure

    store = ResultsStore(tmp_path / "run", create=True)
    # Two seeds far apart at iteration 1 (20 and 200, nav2d's reachable return is about 200): mean + std would
    # pass 250; the quantile band stays between the two.
    for seed, rewards in ((0, [10.0, 20.0, 150.0]), (1, [10.0, 200.0, 190.0])):
        part = cell_rows("bc", "", np.nan, np.nan, seed, rewards)
        store.write(part["cell_id"][0], part)
    rows, _, best = _rows_and_best(tmp_path / "run")
    fig = _curves_figure(rows, best, "nav2d")
    novice, combined, share = fig.axes[:3]
    for ax, top in ((novice, 200.0), (combined, 200.0), (share, 100.0)):
        (band,) = [c for c in ax.collections if isinstance(c, PolyCollection)]
        ys = np.concatenate([path.vertices[:, 1] for path in band.get_paths()])
        assert ys.max() <= top + 1e-9 and ys.min() >= 0.0
        assert isinstance(ax.xaxis.get_major_locator(), MaxNLocator)
        assert all(float(t).is_integer() for t in ax.get_xticks())
    solved = [line for line in novice.get_lines() if line.get_label().startswith("solved")]
    assert len(solved) == 1 and solved[0].get_ydata()[0] == 150.0  # nav2d's solved reward
    assert not [line for line in share.get_lines() if line.get_label().startswith("solved")]
    __import__("matplotlib.pyplot").pyplot.close(fig)


def test_the_expert_call_table_adds_demonstrations_tube_and_loop(run_dir, tmp_path):
    rows = ResultsStore(run_dir).read()
    assert not [c for c, _, _ in tables(rows) if c.startswith("Expert calls")]  # a store without the counts
    tube = rows["algorithm"] == "tube"
    counted = rows.assign(**{"run/demo_queries": 2000.0, "run/expert_queries": 300.0,
                             "run/expert_queries_until_solved": rows["run/expert_actions_until_solved"],
                             "tube/expert_calls": np.where(tube, 1_536_000.0, np.nan)})
    found = [(header, body) for caption, header, body in tables(counted) if caption.startswith("Expert calls")]
    assert len(found) == 1
    header, body = found[0]
    assert header == ["env", "algorithm", "demos", "tube (once)", "loop until solved", "loop, whole run",
                      "total until solved", "total, whole run"]
    # TubeDAgger's best pair solved at iterations 1 and 2: 10 and 20 queries until solved, mean 15.
    assert body == [["nav2d", "TubeDAgger (obs)", "2,000", "1,536,000", "15", "300", "1,538,015", "1,538,300"],
                    ["nav2d", "BC", "2,000", "0", "not solved", "300", "not solved", "2,300"]]
    store = ResultsStore(tmp_path / "counted", create=True)
    for cell_id, part in counted.groupby("cell_id"):
        store.write(cell_id, part.reset_index(drop=True))
    header, body = summary_table(tmp_path / "counted")
    assert header[-1] == "expert calls" and [r[-1] for r in body] == ["1,538,015", "not solved"]
    assert "expert calls (demonstrations + tube + loop): until solved" in SUMMARY_LEGEND


def _lab(rgb):
    """sRGB (3,) in [0, 1] -> CIELAB (3,) (D65): distances there are what an eye tells apart (ΔE76)."""
    import numpy as np

    c = np.asarray(rgb, float)
    c = np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4)
    xyz = np.array([[0.4124, 0.3576, 0.1805], [0.2126, 0.7152, 0.0722], [0.0193, 0.1192, 0.9505]]) @ c
    f = (lambda t: np.where(t > 0.008856, np.cbrt(t), 7.787 * t + 16 / 116))(xyz / np.array([0.9505, 1.0, 1.089]))
    return np.array([116 * f[1] - 16, 500 * (f[0] - f[1]), 200 * (f[1] - f[2])])


def test_every_algorithm_has_a_colour_an_eye_tells_from_every_other():
    """Figures tell the gates apart: every two colours of the palette, and so of any two algorithms, differ by
    ΔE76 >= 20 (tab10 + Dark2 did not: Dark2's green was tab10's, at 16)."""
    import itertools

    import numpy as np
    from matplotlib import colormaps

    from tubedagger.experiments.report import EXTRA_COLORS, entry_color
    from tubedagger.loop import ALGORITHMS

    palette = list(colormaps["tab10"].colors) + list(EXTRA_COLORS)
    assert len(palette) >= len(ALGORITHMS)
    assert min(np.linalg.norm(_lab(a) - _lab(b)) for a, b in itertools.combinations(palette, 2)) >= 20
    assert {entry_color(a) for a in ALGORITHMS} <= set(map(tuple, palette))
