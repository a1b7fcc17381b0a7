"""The report of a comparison of several settings over the same splits: its tables (one row per setting, and
per class), the note on its paired tests, its pandas DataFrame, CSV and JSON, and its pictures (grouped bars, the
confusion matrices side by side). A single run's report is ``report``.
"""

from __future__ import annotations

import textwrap

import csv
import json
from pathlib import Path
from typing import Any

import numpy as np
from rich.table import Table

from .report import _fitted, _plt, annotate_cells, pm


def comparison_table(rows: dict[str, dict[str, Any]], title: str, level: str = "case") -> Table:
    """One row per variant: weighted precision, recall, F-score (mean ± std) and time per epoch / test."""
    t = Table(title=title)
    t.add_column("setting")
    tested = any("test" in row for row in rows.values())
    sized = any(row.get("parameters") for row in rows.values())
    for col in ("Precision (µ±σ)", "Recall (µ±σ)", "F-score (µ±σ)", "Train s/epoch", "Test s") + (
        ("Params (M) fixed + trained",) if sized else ()
    ):
        t.add_column(col, justify="right")
    if tested:
        t.add_column("vs best (case F): Δ, p, r", justify="right")
    for label, row in rows.items():
        res = row["summary"][level]
        timing = row.get("timing", {})
        times = [
            f"{timing[k]['mean']:.2f} ± {timing[k]['std']:.2f}" if k in timing else "-"
            for k in ("train_epoch_s", "test_s")
        ]
        extra = [versus(row.get("test"))] if tested else []
        size = [parameters_cell(row.get("parameters", {}))] if sized else []
        t.add_row(
            label,
            pm(res["precision_weighted"]),
            pm(res["recall_weighted"]),
            pm(res["f1_weighted"]),
            *times,
            *size,
            *extra,
        )
    return t


def parameters_cell(size: dict[str, Any]) -> str:
    """Table 6.3's count in millions: the fixed networks (a frozen frame CNN) + the trained model (or the fitted
    classifier's numbers); a count under 100 000 with two significant digits, so that it does not read as none."""
    if not size:
        return "-"

    def millions(n: float) -> str:
        m = n / 1e6
        if m == 0 or m >= 0.1:
            return f"{m:.2f}"
        return np.format_float_positional(m, precision=2, unique=False, fractional=False)

    return f"{millions(size['fixed']['mean'])} + {millions(size['trained']['mean'])}"


def versus(test: dict[str, Any] | None) -> str:
    """A row's paired test against the best row, e.g. ``-4.10, p=0.037, r=-0.82 *`` (``*``: differs after Holm)."""
    if test is None:
        return "best"
    mark = " *" if test.get("verdict") == "differs" else ""
    return f"{100 * test['delta']:+.2f}, p={test['p']:.3g}, r={test['effect']:+.2f}{mark}"


def significance_note(n: int, tests: dict[str, dict[str, Any]]) -> str:
    p_min = min(t["p_min"] for t in tests.values())
    return (
        f"vs best: paired {next(iter(tests.values()))['test']} test (two-sided) of each row's case-level "
        f"weighted F-score against the best row's over the same {n} splits; Δ in points, p-value, r the "
        f"matched-pairs rank-biserial effect size; * = p < 0.05 after Holm's correction over "
        f"{len(tests)} comparison(s)" + (f"; with {n} splits p cannot go below {p_min:.3g}" if p_min > 0.05 else "")
    )


def episode_significance_note(best: str, tests: dict[str, dict[str, Any]]) -> str:
    """The per-episode paired tests of :func:`comparison.episode_significance`, in one paragraph."""
    n = next(iter(tests.values()))["n"]
    return (
        f"vs best, per episode: paired {next(iter(tests.values()))['test']} test (two-sided) over the {n} test episodes "
        f"(each tested once), against '{best}': "
        + "; ".join(
            f"'{label}' right where the best is wrong on {t['a_only']}, wrong where it is right on {t['b_only']} "
            f"(p = {t['p']:.3g}, {t['verdict']})"
            for label, t in tests.items()
        )
        + (" (Holm's correction over the rows)" if len(tests) > 1 else "")
    )


def comparison_frame(rows: dict[str, dict[str, Any]], level: str = "case") -> Any:
    """The comparison table as a pandas DataFrame (scores in %, the paired test against the best row)."""
    import pandas as pd

    records = []
    for label, row in rows.items():
        res, test = row["summary"][level], row.get("test")
        rec: dict[str, Any] = {"setting": label}
        for key, name in (
            ("precision_weighted", "precision"),
            ("recall_weighted", "recall"),
            ("f1_weighted", "f1"),
            ("accuracy", "accuracy"),
        ):
            rec[f"{name}_mean"], rec[f"{name}_std"] = 100 * res[key]["mean"], 100 * res[key]["std"]
        for k in ("train_epoch_s", "test_s"):
            if k in row.get("timing", {}):
                rec[k] = row["timing"][k]["mean"]
        for k, stat in row.get("parameters", {}).items():
            rec[f"params_{k}"] = stat["mean"]
        rec.update(
            {
                "vs_best": test["verdict"] if test else "best",
                "test": test["test"] if test else "",
                "delta_f1": 100 * test["delta"] if test else 0.0,
                "p": test["p"] if test else None,
                "effect_r": test["effect"] if test else None,
                "p_episodes": row["episode_test"]["p"] if "episode_test" in row else None,
                "run_id": row.get("run_id", ""),
            }
        )
        records.append(rec)
    return pd.DataFrame.from_records(records)


def per_class_comparison(
    rows: dict[str, dict[str, Any]], classes: list[str], title: str, level: str = "state"
) -> Table:
    """Table 5.1's shape: per metric, one row per setting with every class and the overall (weighted) score;
    a last row with the mean sequence length (steps) of each class."""
    t = Table(title=title)
    t.add_column("metric")
    t.add_column("setting")
    for c in classes:
        t.add_column(c, justify="right")
    t.add_column("overall", justify="right")
    for metric, key in (("precision", "precision_weighted"), ("recall", "recall_weighted"), ("F-score", "f1_weighted")):
        short = "f1" if metric == "F-score" else metric
        for i, (label, row) in enumerate(rows.items()):
            res = row["summary"][level]
            t.add_row(
                metric if i == 0 else "",
                label,
                *[pm(res["per_class"][c][short]) for c in classes],
                pm(res[key]),
                end_section=i == len(rows) - 1,
            )
    first = next(iter(rows.values()))["summary"][level]["per_class"]
    if any("mean_steps" in first[c] for c in classes):
        t.add_row(
            "length",
            "mean steps per sequence",
            *[f"{first[c]['mean_steps']['mean']:.1f}" if "mean_steps" in first[c] else "-" for c in classes],
            "",
        )
    return t


def plot_confusions(
    rows: dict[str, dict[str, Any]], classes: list[str], title: str, path: Path, level: str = "case"
) -> Path:
    """The mean normalised confusion matrix of every setting side by side (Figs. 5.9 and 5.10)."""
    plt = _plt()
    n = len(rows)
    fig, axes = plt.subplots(1, n, figsize=(3.4 * n + 0.6, 3.8), squeeze=False)
    for ax, (label, row) in zip(axes[0], rows.items()):
        m = np.asarray(row["summary"][level]["confusion_normalized"])
        ax.imshow(m, cmap="Blues", vmin=0, vmax=1)
        ax.set_xticks(range(len(classes)), classes, rotation=45, ha="right", fontsize=7)
        ax.set_yticks(range(len(classes)), classes, fontsize=7)
        annotate_cells(ax, m, 6)
        ax.set_title(label, fontsize=8)
        ax.set_xlabel("predicted", fontsize=7)
    axes[0][0].set_ylabel("true", fontsize=7)
    fig.suptitle(_fitted(title, fig), fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def save_comparison(folder: Path, rows: dict[str, dict[str, Any]], level: str = "case") -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / "comparison.csv"
    with open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["setting", "metric", "mean", "std", "run_id"])
        for label, row in rows.items():
            res = row["summary"][level]
            for metric in ("precision_weighted", "recall_weighted", "f1_weighted", "accuracy"):
                w.writerow([label, metric, res[metric]["mean"], res[metric]["std"], row.get("run_id", "")])
            for k, stat in row.get("timing", {}).items():
                w.writerow([label, f"time_{k}", stat["mean"], stat["std"], row.get("run_id", "")])
    (folder / "comparison.json").write_text(json.dumps(rows, indent=1))
    return path


SCORES = [("precision_weighted", "precision"), ("recall_weighted", "recall"), ("f1_weighted", "F-score")]
# what a robot user picks a detector by, from each row's online evaluation (its MLflow metrics: mean, std over splits)
ONLINE = [
    ("online_detection_rate", "anomalies found"),
    ("online_false_alarm_rate", "safe episodes\nwith a false alarm"),
    ("online_identification_f1", "identification F1\nat the detection"),
    ("online_auroc", "tick AUROC"),
]


def plot_comparison(
    rows: dict[str, dict[str, Any]],
    title: str,
    path: Path,
    level: str = "case",
    metrics: list[tuple[str, str]] = SCORES,
) -> Path:
    """Grouped bars of ``metrics`` (precision, recall and F-score) per setting with std error bars (like Fig. 6.18);
    each row's ``summary[level][metric]`` holds its mean and std over the splits (fractions, drawn as %)."""
    plt = _plt()
    labels = list(rows)
    width = 0.8 / max(len(labels), 1)
    # the legend goes below the bars, each row's name wrapped: long names beside the axes squeezed the bars to a strip
    names = [textwrap.fill(label, 70, break_long_words=False) for label in labels]
    columns = 1 if len(labels) <= 8 else 2
    legend_lines = sum(n.count("\n") + 1 for n in names) / columns
    fig, ax = plt.subplots(figsize=(max(6.5, 0.9 * len(labels) + 4), 3.6 + 0.17 * legend_lines))
    # one distinct colour per row (tab10 repeats after 10 rows; tab20 after 20, then hues of a wheel)
    cmap = plt.get_cmap("tab10" if len(labels) <= 10 else "tab20" if len(labels) <= 20 else "hsv")
    colours = [cmap(i if len(labels) <= 20 else i / len(labels)) for i in range(len(labels))]
    for i, label in enumerate(labels):
        res = rows[label]["summary"][level]
        means = [100 * res[m]["mean"] for m, _ in metrics]
        stds = [100 * res[m]["std"] for m, _ in metrics]
        ax.bar(
            np.arange(len(metrics)) + (i - (len(labels) - 1) / 2) * width,
            means,
            width,
            yerr=stds,
            capsize=3,
            label=names[i],
            color=colours[i],
        )
    ax.set_xticks(range(len(metrics)), [name for _, name in metrics])
    ax.set_ylabel("%")
    ax.set_ylim(0, 100)
    ax.grid(axis="y", alpha=0.3)
    ax.legend(fontsize=7, loc="upper center", bbox_to_anchor=(0.5, -0.1), ncol=columns, frameon=False)
    ax.set_title(_fitted(title, fig), fontsize=10)
    fig.savefig(path, dpi=110, bbox_inches="tight")  # (the legend and a wrapped title kept whole)
    plt.close(fig)
    return path
