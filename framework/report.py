"""Result tables (terminal, JSON, CSV) and pictures (confusion matrices, learning curves) of a run; a comparison's
are in ``comparereport``."""

from __future__ import annotations

import csv
import json
import textwrap
from pathlib import Path
from typing import Any

import numpy as np
from rich.console import Console
from rich.table import Table

LEVEL_TITLE = {"case": "case level (one label per episode)", "state": "state level (every step)"}


def pm(stat: dict[str, float], scale: float = 100.0) -> str:
    return f"{stat['mean'] * scale:.2f} ± {stat['std'] * scale:.2f}"


def result_tables(summary: dict[str, Any], classes: list[str], title: str, n_splits: int) -> list[Table]:
    tables = []
    for level, res in summary.items():
        t = Table(title=f"{title}: {LEVEL_TITLE.get(level, level)}, mean ± std over {n_splits} splits (%)")
        t.add_column("class")
        for col in ("precision", "recall", "F1"):
            t.add_column(col, justify="right")
        shown = [c for c in classes if c in res["per_class"]]  # a class held out of training is not identified
        steps = any("mean_steps" in res["per_class"][c] for c in shown)
        if steps:
            t.add_column("steps (mean)", justify="right")
        for c in shown:
            pc = res["per_class"][c]
            extra = [f"{pc['mean_steps']['mean']:.1f}" if "mean_steps" in pc else "-"] if steps else []
            t.add_row(c, pm(pc["precision"]), pm(pc["recall"]), pm(pc["f1"]), *extra)
        t.add_row(
            "[b]weighted[/b]",
            pm(res["precision_weighted"]),
            pm(res["recall_weighted"]),
            pm(res["f1_weighted"]),
            end_section=True,
        )
        t.caption = f"F1 (weighted) {pm(res['f1_weighted'])} · accuracy {pm(res['accuracy'])}"
        tables.append(t)
    return tables


def print_results(console: Console, summary: dict[str, Any], classes: list[str], title: str, n_splits: int) -> None:
    for table in result_tables(summary, classes, title, n_splits):
        console.print(table)
    for level, res in summary.items():
        console.print(f"{level}: f1_weighted = {res['f1_weighted']['mean']:.4f} ± {res['f1_weighted']['std']:.4f}")


TIMING_TITLE = {
    "features_s": "features (train split)",
    "train_epoch_s": "train / epoch",
    "train_s": "train (total)",
    "test_s": "test (whole test split)",
}


def print_extras(console: Console, extras: dict[str, Any]) -> None:
    """Timings (as in Tables 6.5 and 6.7) and the scores under test-time noise (Fig. 6.17)."""
    table = extras.get("online_table")
    if table:
        t = Table(title="online (Algorithm 1 over the test episodes of every split)")
        for col in ("class", "n", "found", "early", "delay s", "p90 s", "right", "onset±s"):
            t.add_column(col, justify="left" if col == "class" else "right", no_wrap=True)
        fmt = lambda v, pct=False: "-" if v != v else (f"{v * 100:.1f} %" if pct else f"{v:.2f}")
        for name, row in table.items():
            if name == "false alarms":
                continue
            t.add_row(
                name,
                str(row["episodes"]),
                str(row["detected"]),
                str(row["early"]),
                fmt(row["delay_median_s"]),
                fmt(row["delay_p90_s"]),
                fmt(row["accuracy_at_detection"], True),
                fmt(row["onset_error_s"]),
            )
        fa = table["false alarms"]
        stat = extras.get("online", {})
        mean = lambda k: stat.get(k, {}).get("mean", float("nan"))
        t.caption = (
            f"false alarms: {fa['detected']} of {fa['episodes']} safe episodes; detector AUROC over ticks "
            f"{fmt(mean('online_auroc'))}; identification at the detection: weighted F1 "
            f"{fmt(mean('online_identification_f1'), True)}; tick latency p99 "
            f"{mean('online_latency_p99_ms'):.1f} ms. found: an alarm at or after the true onset; early: "
            f"an alarm before it; delay: true onset to detection (median, 90th percentile); right: the class named at the "
            f"detection; onset±: error of the estimated onset"
        )
        console.print(t)
        curve = {k: v for k, v in extras.get("online", {}).items() if k.startswith("online_f1_at_")}
        if curve:
            console.print(
                "earliness (weighted F1 at seconds after the onset): "
                + " · ".join(
                    f"{k[len('online_f1_at_') :]} {v['mean'] * 100:.1f} ± {v['std'] * 100:.1f}"
                    for k, v in curve.items()
                )
            )
    unknown = extras.get("unknown")
    if unknown:
        console.print(unknown_table(unknown))
    multi = extras.get("multi_label")
    if multi:
        console.print(multilabel_table(multi))
    for level, drawn in extras.get("draws", {}).items():
        console.print(
            f"{level} f1_weighted per draw (mean ± std over its splits): "
            + " · ".join(f"draw {d} {v['mean']:.4f} ± {v['std']:.4f}" for d, v in drawn["per_draw"].items())
            + f"; spread between draws (std of the draws' means) {drawn['between_draws']['std']:.4f}",
            highlight=False,
            soft_wrap=True,
        )
    timing = extras.get("timing")
    if timing:
        console.print(
            "time (s, mean ± std over splits): "
            + " · ".join(f"{TIMING_TITLE.get(k, k)} {v['mean']:.2f} ± {v['std']:.2f}" for k, v in timing.items())
        )
    for k, v in extras.get("components", {}).items():
        console.print(f"{k}: {v['mean']:.4f} ± {v['std']:.4f}")
    noise = extras.get("noise")
    if noise:
        t = Table(title="test-time pixel dropout: case-level scores, mean ± std over splits (%)")
        for col in ("p", "precision", "recall", "F1"):
            t.add_column(col, justify="right")
        for p, res in noise.items():
            t.add_row(p, pm(res["precision_weighted"]), pm(res["recall_weighted"]), pm(res["f1_weighted"]))
        console.print(t)


def plot_noise_curve(noise: dict[str, dict[str, Any]], title: str, path: Path) -> Path:
    """F-score (mean ± std over splits) against the pixel dropout probability (Fig. 6.17)."""
    plt = _plt()
    ps = [float(p) for p in noise]
    f1 = [100 * noise[p]["f1_weighted"]["mean"] for p in noise]
    sd = [100 * noise[p]["f1_weighted"]["std"] for p in noise]
    fig, ax = plt.subplots(figsize=(6, 4))
    ax.bar(ps, f1, width=0.07, yerr=sd, capsize=3, color="#4c72b0")
    ax.plot(ps, f1, "k.-", alpha=0.6)
    ax.set_xlabel("probability that a pixel is zeroed")
    ax.set_ylabel("weighted F-score (%)")
    ax.set_ylim(0, 100)
    ax.set_xticks(ps)
    ax.grid(axis="y", alpha=0.3)
    ax.set_title(_fitted(title, fig), fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def save_results(folder: Path, results: dict[str, Any]) -> tuple[Path, Path]:
    """results.json (everything) and results.csv (level, class, metric, mean, std)."""
    folder.mkdir(parents=True, exist_ok=True)
    json_path = folder / "results.json"
    json_path.write_text(json.dumps(results, indent=1))
    csv_path = folder / "results.csv"
    with open(csv_path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["level", "class", "metric", "mean", "std"])
        for level, res in results["summary"].items():  # noqa: B007
            for metric in ("precision_weighted", "recall_weighted", "f1_weighted", "accuracy"):
                w.writerow([level, "(all)", metric, res[metric]["mean"], res[metric]["std"]])
            for c, pc in res["per_class"].items():
                for metric, stat in pc.items():
                    w.writerow([level, c, metric, stat["mean"], stat["std"]])
    return json_path, csv_path


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _fitted(title: str, fig: Any) -> str:
    """A title broken into lines that fit the figure's width (a study's row names run long)."""
    return textwrap.fill(title, max(30, int(fig.get_figwidth() * 12)), break_long_words=False, break_on_hyphens=True)


def annotate_cells(ax: Any, m: np.ndarray, fontsize: float) -> None:
    """Each cell of a normalised confusion matrix drawn by ``imshow`` gets its share, white on the dark cells."""
    for i in range(m.shape[0]):
        for j in range(m.shape[1]):
            ax.text(j, i, f"{m[i, j]:.2f}", ha="center", va="center", fontsize=fontsize,
                    color="white" if m[i, j] > 0.5 else "black")  # fmt: skip


def plot_confusion(matrix: list[list[float]], classes: list[str], title: str, path: Path) -> Path:
    plt = _plt()
    m = np.asarray(matrix, dtype=float)
    size = max(4.0, 0.7 * len(classes) + 2)
    fig, ax = plt.subplots(figsize=(size, size * 0.9))
    im = ax.imshow(m, cmap="Blues", vmin=0, vmax=1)
    ax.set_xticks(range(len(classes)), classes, rotation=45, ha="right")
    ax.set_yticks(range(len(classes)), classes)
    ax.set_xlabel("predicted")
    ax.set_ylabel("true")
    annotate_cells(ax, m, 9)
    ax.set_title(_fitted(title, fig), fontsize=10)
    fig.colorbar(im, ax=ax, fraction=0.046)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def plot_learning_curves(histories: dict[str, list[dict[str, float]]], title: str, path: Path) -> Path | None:
    histories = {k: v for k, v in histories.items() if v}
    if not histories:
        return None
    plt = _plt()
    fig, axes = plt.subplots(1, 2, figsize=(10, 4))
    for name, rows in histories.items():
        epochs = [r["epoch"] for r in rows]
        for ax, metric in zip(axes, ("loss", "acc")):
            for split, style in (("train", "-"), ("val", "--")):
                key = f"{split}_{metric}"
                values = [r.get(key, np.nan) for r in rows]
                if not np.all(np.isnan(values)):
                    ax.plot(epochs, values, style, label=f"{name} {split}", alpha=0.8)
    for ax, metric in zip(axes, ("cross-entropy loss", "accuracy")):
        ax.set_xlabel("epoch")
        ax.set_ylabel(metric)
        ax.grid(alpha=0.3)
    if len(histories) <= 4:
        axes[1].legend(fontsize=7)
    fig.suptitle(_fitted(title, fig), fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def episode_of(data: Any, episode_id: str) -> Any:
    """The episode ``episode_id`` of an EpisodeSet (one clear line when it has none of that name)."""
    from .errors import DataError

    found = [e for e in data.episodes if e.id == episode_id]
    if not found:
        raise DataError(
            f"no episode '{episode_id}' in {data.root or data.name}; it has "
            f"{', '.join(e.id for e in data.episodes[:8])}" + (" ..." if len(data.episodes) > 8 else "")
        )
    return found[0]


def contact_sheet(data: Any, episode_id: str, out: Path | None = None, n_frames: int = 8, model: Any = None) -> Path:
    """One episode at a glance (thesis Fig. 5.7): frames, audio spectrogram, gripper and laser, force/torque,
    symbols, any other numeric stream, onset. ``data``: an EpisodeSet of any dataset plugin, or a data set folder.
    With ``model`` (a trained Pipeline whose head labels every step) also its belief in every class at each step
    and the label of each step."""
    from .episodes import storage_of
    from .dataformat import open_dataset
    from .errors import DataError

    if isinstance(data, (str, Path)):
        data = open_dataset(data, check=False)
    ep = episode_of(data, episode_id)
    beliefs = None
    if model is not None:
        if not model.plan.steps:
            raise DataError(
                "the model labels whole episodes, not every step: the belief rows of Fig. 5.7 need a "
                "per-step head (decision: majority-vote), e.g. a model of saif.yaml"
            )
        beliefs = model.predict([ep])[0]
    plt = _plt()
    known = ("audio", "gripper", "wrench", "symbols")
    panels = [m for m in known if m in ep.streams] + sorted(
        n for n, s in ep.streams.items() if n not in known and n != "frames" and storage_of(s.modality) == "table"
    )
    panels += ["belief", "state"] if beliefs is not None else []
    cameras = sorted(
        (n for n, s in ep.streams.items() if storage_of(s.modality) == "images"), key=lambda n: (n != "frames", n)
    )  # a row of frames for every camera, the first one first
    top = len(cameras)
    fig = plt.figure(figsize=(16, max(4.0, 3.2 * top + 1.0 + 2.0 * len(panels))))
    grid = fig.add_gridspec(top + len(panels), n_frames, height_ratios=[1.6] * top + [1.0] * len(panels))
    t_end = ep.duration + min(s.times[0] for s in ep.streams.values())
    title = f"{episode_id}: {ep.label}" + (f", onset {ep.onset:.2f} s" if ep.onset is not None else "")
    if ep.meta.get("task"):
        title += f" — task {ep.meta['task']}" + (f" ({ep.meta['note']})" if ep.meta.get("note") else "")
    fig.suptitle(title, fontsize=12)
    for r, name in enumerate(cameras):
        frames = ep.streams[name]
        if not len(frames):
            continue
        picks = np.linspace(0, len(frames) - 1, n_frames).astype(int)
        for k, i in enumerate(picks):
            ax = fig.add_subplot(grid[r, k])
            ax.imshow(frames.data[i])
            ax.set_title(
                (f"{name}  " if k == 0 and len(cameras) > 1 else "") + f"{frames.times[i]:.2f} s",
                fontsize=8,
                color="red" if ep.onset is not None and frames.times[i] >= ep.onset else "black",
            )
            ax.axis("off")
    row = top
    for modality in panels:
        ax = fig.add_subplot(grid[row, :])
        s = ep.streams.get(modality)
        if modality == "belief":
            for c, name in enumerate(model.classes):
                ax.step(beliefs.step_times, beliefs.step_probs[:, c], where="post", label=name)
            ax.set_ylim(-0.02, 1.02)
            ax.legend(fontsize=7, loc="upper right", ncol=len(model.classes))
            ax.set_ylabel("belief (per step)")
        elif modality == "state":
            ax.step(beliefs.step_times, beliefs.step_pred, where="post", color="tab:blue", label="predicted")
            if beliefs.step_true is not None and (beliefs.step_true >= 0).all():
                ax.step(beliefs.step_times, beliefs.step_true, where="post", color="grey", ls=":", label="true")
            ax.set_yticks(range(len(model.classes)), model.classes, fontsize=7)
            ax.legend(fontsize=7, loc="upper right")
            ax.set_ylabel(f"state ({model.classes[beliefs.pred]})")
        elif modality == "audio":
            ax.specgram(
                np.asarray(s.data), NFFT=512, Fs=s.rate, noverlap=256, cmap="magma", xextent=(s.times[0], s.times[-1])
            )
            ax.set_ylabel("audio Hz")
            for ev in ep.meta.get("sound_events", []):
                if ev["class"] == "drop":
                    ax.axvspan(ev["start"], ev["end"], color="cyan", alpha=0.25)
        elif modality == "symbols":
            phases = [r.get("phase", "") for r in s.data]
            names = list(dict.fromkeys(phases))
            ax.step(s.times, [names.index(ph) for ph in phases], where="post", color="tab:purple")
            ax.set_yticks(range(len(names)), names, fontsize=7)
            objects = sorted({o for r in s.data for o in r.get("objects", {})})
            for j, obj in enumerate(objects):
                states = [r.get("objects", {}).get(obj, {}).get("exists", "no") for r in s.data]
                colours = {"yes": "tab:green", "unknown": "tab:orange", "no": "tab:red"}
                ax.scatter(
                    s.times,
                    [len(names) + 0.5 + j * 0.4] * len(s.times),
                    c=[colours[x] for x in states],
                    s=6,
                    marker="s",
                )
                ax.text(t_end, len(names) + 0.5 + j * 0.4, f" {obj}", fontsize=6, va="center")
            ax.set_ylabel("phase / exists")
        elif modality == "wrench" and (s.columns or [])[:6] == ["Fx", "Fy", "Fz", "Tx", "Ty", "Tz"]:
            values = np.asarray(s.data, dtype=np.float64)
            for c, name in enumerate(s.columns[:3]):
                ax.plot(s.times, values[:, c], marker=".", label=name)
            ax.set_ylabel("force")
            twin = ax.twinx()
            for c, name in enumerate(s.columns[3:6], start=3):
                twin.plot(s.times, values[:, c], linestyle="--", marker=".", color=f"C{c}", label=name)
            twin.set_ylabel("torque (dashed)")
            lines = ax.get_legend_handles_labels()
            more = twin.get_legend_handles_labels()
            ax.legend(lines[0] + more[0], lines[1] + more[1], fontsize=7, loc="upper right", ncol=2)
        else:
            values = np.asarray(s.data)
            for c in range(values.shape[1]):
                v = values[:, c]
                scale = np.max(np.abs(v)) or 1.0
                ax.plot(s.times, v / scale, label=f"{(s.columns or [])[c] if s.columns else c} (max {scale:.3g})")
            ax.legend(fontsize=7, loc="upper right")
            ax.set_ylabel(f"{modality} (normalised)")
        if ep.onset is not None:
            ax.axvline(ep.onset, color="red", linestyle="--", linewidth=1.5)
        ax.set_xlim(0, t_end)
        row += 1
    ax.set_xlabel("time (s)")
    fig.tight_layout()
    out = out or Path.cwd() / f"{episode_id}.png"
    fig.savefig(out, dpi=80)
    plt.close(fig)
    return out


def unknown_table(unknown: dict[str, Any]) -> Table:
    """Known versus unknown test episodes: AUROC and FPR at 95 % TPR of every score, one row per held-out class set
    (leave-one-class-out: per class, then their mean), mean ± std over splits."""
    rows = dict(unknown["per_held_out"])
    if len(rows) > 1:
        rows["mean over held-out classes"] = unknown["all"]
    scores = list(unknown["all"])
    t = Table(
        title="unknown anomalies: known vs unknown test episodes, AUROC / FPR at 95 % TPR, mean ± std over splits (%)"
    )
    t.add_column("held out")
    for score in scores:
        t.add_column(f"{score} AUROC", justify="right")
        t.add_column(f"{score} FPR95", justify="right")
    for held, res in rows.items():
        t.add_row(held, *[pm(res[s][m]) for s in scores for m in ("auroc", "fpr95")])
    chosen = unknown["chosen"]
    at = unknown["all"][chosen]
    if "tpr_at_threshold" in at:
        t.caption = (
            f"threshold of {chosen} (fitted on the training split): {pm(at['tpr_at_threshold'])} % of unknown "
            f"and {pm(at['fpr_at_threshold'])} % of known test episodes called unknown. Positive: unknown; "
            f"identification F1 above: the known classes only"
        )
    return t


def multilabel_table(multi: dict[str, Any]) -> Table:
    """Sets of classes (simultaneous anomalies): per-class F, subset accuracy, Hamming loss, mean ± std over splits."""
    t = Table(title="multi-label: per-class F1, subset accuracy, Hamming loss, mean ± std over splits (%)")
    t.add_column("class")
    for col in ("precision", "recall", "F1"):
        t.add_column(col, justify="right")
    for c, res in multi["per_class"].items():
        t.add_row(c, pm(res["precision"]), pm(res["recall"]), pm(res["f1"]))
    parts = " · ".join(
        f"{part} episodes: subset accuracy {pm(multi[part]['subset_accuracy'])}, Hamming loss "
        f"{pm(multi[part]['hamming_loss'])}"
        for part in ("single", "combined")
        if part in multi
    )
    t.caption = (
        f"subset accuracy {pm(multi['subset_accuracy'])} · Hamming loss {pm(multi['hamming_loss'])} · "
        f"macro F1 {pm(multi['f1_macro'])}" + (f" · {parts}" if parts else "")
    )
    return t


def rerun_recording(data: Any, episode: Any, out: Path | None = None) -> Path:
    """The episode as a rerun recording (.rrd; open it with the rerun viewer): frames as images, every numeric
    channel and the audio envelope as scalars, symbols and the label/onset as text, all on the episode's clock."""
    from .episodes import storage_of
    from .errors import DataError

    try:
        import rerun as rr
    except ImportError:
        raise DataError("`fw data show --rerun` needs rerun-sdk: pip install -e '.[rerun]'") from None
    out = Path(out) if out else Path.cwd() / f"{episode.id}.rrd"
    import re

    rec = rr.RecordingStream(
        "fw-" + re.sub(r"[^A-Za-z0-9_-]+", "-", str(data.name)), recording_id=f"{data.name}/{episode.id}"
    )
    rec.save(str(out))
    clock = "time"
    rec.log(
        "episode",
        rr.TextDocument(
            f"{episode.id}: {episode.label}"
            + (f", onset {episode.onset:.3f} s" if episode.onset is not None else "")
            + (f"; task {episode.meta['task']}" if episode.meta.get("task") else "")
        ),
        static=True,
    )
    for name, s in episode.streams.items():
        times = np.asarray(s.times, dtype=np.float64)
        kind = storage_of(s.modality)
        if kind == "images":
            for t, frame in zip(times, s.data):
                rec.set_time(clock, duration=float(t))
                rec.log(name, rr.Image(np.asarray(frame)))
        elif kind == "wav":
            samples = np.asarray(s.data, dtype=np.float32)
            hop = max(1, int((s.rate or 16000) / 100))  # a 10 ms RMS envelope: the recording stays small
            n = len(samples) // hop
            if n:
                rms = np.sqrt(np.mean(samples[: n * hop].reshape(n, hop) ** 2, axis=1))
                rec.send_columns(
                    f"{name}/rms",
                    indexes=[rr.TimeColumn(clock, duration=times[: n * hop : hop])],
                    columns=rr.Scalars.columns(scalars=rms),
                )
        elif kind == "records":
            for t, record in zip(times, s.data):
                rec.set_time(clock, duration=float(t))
                rec.log(name, rr.TextLog(json.dumps(record, sort_keys=True)))
        else:
            values = np.asarray(s.data, dtype=np.float64).reshape(len(times), -1)
            for c in range(values.shape[1]):
                label = (s.columns or [])[c] if s.columns and c < len(s.columns) else f"c{c}"
                rec.send_columns(
                    f"{name}/{label}",
                    indexes=[rr.TimeColumn(clock, duration=times)],
                    columns=rr.Scalars.columns(scalars=values[:, c]),
                )
    if episode.onset is not None:
        rec.set_time(clock, duration=float(episode.onset))
        rec.log("episode/onset", rr.TextLog(f"anomaly onset: {episode.label}", level="WARN"))
    rec.flush()
    rec.disconnect()
    return out
