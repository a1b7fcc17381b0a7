"""The `fw` command line."""

from __future__ import annotations

import argparse
import json
import os
import re
import subprocess
import sys
from pathlib import Path
from typing import Any

from rich.console import Console
from rich.markup import escape
from rich.table import Table

from . import contract
from .contract import KINDS
from .errors import EXIT_BAD_EPISODES, EXIT_ERROR, EXIT_INTERRUPTED, FwError, redact

err_console = Console(stderr=True)
ROWS_HELP = (
    "of a study with variants, run only these rows: a row's whole label picks that row alone, other text every row "
    "whose label contains it (any case); several texts, each its own argument (--rows LSTM GRU); a text that picks "
    "no row is refused; the study may come last (--rows LSTM GRU study.yaml)"
)


def _study(args: argparse.Namespace):
    from .studyfile import load_study

    return load_study(args.study, args.set or [])


def cmd_plugins(args: argparse.Namespace) -> int:
    from .registry import load_registry

    registry = load_registry()
    _known_names(args, registry)
    if args.check:
        return _check_plugins(args, registry)
    table = Table(title="fw components")
    for col in ("kind", "name", "description", "source", "tags", "parameters (default)"):
        # (the parameters' column keeps a field's line whole: the description wraps at word ends instead)
        table.add_column(col, overflow="fold", min_width=36 if col.startswith("parameters") else None)
    for c in registry:
        if (args.kind and c.kind != args.kind) or (args.names and c.name not in args.names):
            continue
        tags = ", ".join(f"{k}={'/'.join(v) if isinstance(v, tuple) else v}" for k, v in c.tags.items())
        params = "\n".join(f"{n}: {t} = {d!r}" for n, t, d in c.parameters()) or "-"
        table.add_row(*map(escape, (c.kind, c.name, c.doc or "-", c.source, tags, params)))  # text, not markup
    Console(width=max(150, Console().width)).print(table)
    return 0


def _known_names(args: argparse.Namespace, registry) -> None:
    """A misspelt name would list or check nothing and say nothing of why: one line with every unknown name and the
    closest name to each (or the kind it is of, when --kind names another)."""
    from .registry import did_you_mean

    kinds = [args.kind] if args.kind else list(KINDS)
    known = sorted({n for kind in kinds for n in registry.names(kind)})
    unknown = [n for n in dict.fromkeys(args.names or []) if n not in known]
    if not unknown:
        return
    anywhere = {n: kind for kind in KINDS for n in registry.names(kind)}

    def a(kind: str) -> str:
        return ("an " if kind[:1] in "aeiou" else "a ") + kind

    what = []
    for name in unknown:
        if not name.strip():
            what.append("a component name is empty")
        elif name in anywhere:  # (only with --kind: every kind is searched without it)
            what.append(
                f"'{name}' is {a(anywhere[name])}, not {a(args.kind)} (drop --kind, or --kind {anywhere[name]})"
            )
        else:
            where = f"no {args.kind} is named" if args.kind else "no installed component is named"
            what.append(f"{where} '{name}'{did_you_mean(name, known)}")
    listing = f"fw plugins --kind {args.kind}" if args.kind else "fw plugins"
    raise FwError(f"fw plugins: {'; '.join(what)} ({listing} lists them)")


def _check_plugins(args: argparse.Namespace, registry) -> int:
    """The conformance suite over the installed components: one line per check, exit 1 if any fails."""
    from .testing import check_all

    counts = {True: 0, False: 0, None: 0}
    components = set()
    for check in check_all(registry, [args.kind] if args.kind else None, args.names or None):
        print(check.line(), flush=True)
        counts[check.ok] += 1
        components.add((check.kind, check.name))
    print(
        f"{sum(counts.values())} checks of {len(components)} components: {counts[True]} hold, "
        f"{counts[False]} fail, {counts[None]} skipped"
    )
    return 1 if counts[False] or not components else 0


def cmd_validate(args: argparse.Namespace) -> int:
    from .compose import compose, resolved
    from .preflight import check_before_work

    study = _study(args)
    plan = compose(study)
    preview, notes = check_before_work(plan)
    chains = "; ".join(
        f"{n} ({p.modality}): " + (" -> ".join(s.name for s in p.fit + p.neural) or "raw") + f" => {p.output}"
        for n, p in plan.streams.items()
    )
    # with --print, stdout is the resolved study as pure YAML and everything else goes to stderr
    note = (lambda text: print(text, file=sys.stderr)) if args.print else print
    note(f"{args.study}: valid study '{study.name}'")
    note(
        f"  data: {plan.dataset.name}\n  streams: {chains}\n  fusion: {plan.fusion.name if plan.fusion else '-'}"
        f"\n  head: {plan.head.name} ({plan.head.trainer}), decision: {study.decision}"
        f"\n  protocol: {_protocol_words(study.protocol, preview)}"
    )
    from .benchmark import load_benchmark, refuse_test_draws

    bench = load_benchmark()
    for command, search in (("fw run", False), ("fw tune", True)) if study.search is not None else (("fw run", False),):
        try:  # (each said: a study whose rows and whose search read test draws has two notes)
            refuse_test_draws(study, command, bench, search=search, rows=None if search else [])
        except FwError as exc:  # (valid, but a run or its search needs --final)
            note(f"  note: {exc}")
    if preview is not None:
        note(
            f"  episodes: {len(preview.labels)} of {len(set(preview.labels))} classes in {preview.where}"
            + (  # (repeats are found in the recordings' content, which a preview does not read)
                " before repeated recordings are removed: fw run checks the splits again without them"
                if study.protocol.dedupe
                else ""
            )
        )
    for text in notes:
        note(f"  note: {text}")
    if study.search:
        from .searchspace import check_space

        note(f"  search: {len(study.search.params)} parameter(s), {check_space(study)} choices and bounds checked")
    if study.variants:
        from .errors import CompositionError, DataError, StudyError
        from .studyfile import override_notes, variant_studies

        for text in override_notes(study):
            note(f"  note: {text}")
        for label, variant in variant_studies(study):
            try:
                vplan = compose(variant)
                check_before_work(vplan)
            except (CompositionError, StudyError, DataError) as exc:
                raise CompositionError(f"row '{label}': {exc}") from None
            detector = f", detector {vplan.detect.detector.name}" if vplan.detect is not None else ""
            note(f"  row '{label}': head {vplan.head.name}, streams {', '.join(vplan.streams)}{detector}")
    if args.print:
        import yaml

        sys.stdout.write(yaml.safe_dump(resolved(study, plan), sort_keys=False))
    return 0


def _protocol_words(spec: Any, preview: Any) -> str:
    """The protocol as `fw run` will print it: group-aware where the data has groups (known from its preview; without
    one, said as a condition), repeated recordings removed when deduplicated (how many, the run says)."""
    from .protocol import described

    text = described(spec, preview.groups if preview is not None else None)
    return text + (" (group-aware where the data gives groups)" if preview is None and spec.groups == "auto" else "")


def _console(args: argparse.Namespace) -> Console:
    """-q: only the results; otherwise progress too (plain lines when the output is not a terminal)."""
    return Console(quiet=getattr(args, "quiet", False))


def _executor(args: argparse.Namespace, study: Any, console: Console) -> Any:
    """--workers / --executor: where the splits run (in this process when neither asks for more)."""
    from contextlib import nullcontext
    from .executor import make_executor

    executor = make_executor(
        args.workers,
        args.executor,
        study.train.threads,
        note=lambda text: err_console.print(f"note: {text}", highlight=False, soft_wrap=True),
        preload=("fw.framework.runner", "lightning"),
    )
    if executor is None:
        return nullcontext(None)
    console.print(f"splits run on {executor.describe()}", highlight=False)
    return executor


def _check_rows(rows: list[str] | None, study) -> None:
    """Refuse --rows on a study without variants, or with a text that picks none of its rows, before any work (a
    pool of workers or a Ray cluster is not started for a misspelt row)."""
    if rows and not study.variants:
        raise FwError(f"--rows picks rows of a study with variants; {study.name} has none")
    if rows:
        from .comparison import picked_rows

        picked_rows(rows, list(study.variants), study.name)


def cmd_run(args: argparse.Namespace) -> int:
    from .runner import run
    from .comparison import run_variants

    study = _study(args)
    console, verbosity = _console(args), args.verbose
    _check_rows(args.rows, study)
    if not args.final:
        from .benchmark import refuse_test_draws

        refuse_test_draws(study, "fw run --rows" if args.rows else "fw run", rows=args.rows or [])
    with _executor(args, study, console) as executor:
        if study.variants:
            compared = run_variants(
                study,
                tracking_uri=args.tracking_uri,
                skip_bad=args.skip_bad,
                resume=args.resume,
                rows=args.rows,
                console=console,
                verbosity=verbosity,
                executor=executor,
            )
            if args.quiet:
                _print_quiet(compared.rows, compared.tests)
        else:
            result = run(
                study,
                tracking_uri=args.tracking_uri,
                skip_bad=args.skip_bad,
                resume=args.resume,
                console=console,
                verbosity=verbosity,
                executor=executor,
            )
            if args.quiet:
                _print_quiet({study.name: result}, {})
    return 0


def _print_quiet(results: dict, tests: dict) -> None:
    """-q: one line per run: its case-level weighted F-score and run id."""
    from .comparereport import versus

    for label, r in results.items():
        f1 = r.summary["case"]["f1_weighted"]
        vs = f"  vs best: {versus(tests.get(label))}" if tests else ""
        print(
            f"{label}: f1_weighted {f1['mean']:.4f} ± {f1['std']:.4f} over {len(r.per_split)} splits{vs}  "
            f"(run {r.run_id})"
        )


def cmd_ablate(args: argparse.Namespace) -> int:
    from .ablation import ablation_study
    from .comparison import run_variants

    if args.max_rows < 1:
        raise FwError(f"fw ablate --max-rows {args.max_rows}: give a number of rows, 1 or more")
    base = _study(args)
    if not args.final:
        from .benchmark import refuse_test_draws

        refuse_test_draws(base, "fw ablate")
    study = ablation_study(base, attention=not args.no_attention, max_rows=None if args.rows else args.max_rows)
    _check_rows(args.rows, study)
    console = _console(args)
    if base.variants:  # (its own rows would otherwise vanish without a word)
        console.print(
            f"fw ablate takes the study's base and leaves out its {len(base.variants)} row(s) of variants "
            f"({', '.join(map(repr, base.variants))}); to ablate a row, write it as a study of its own",
            highlight=False,
            soft_wrap=True,
        )
    with _executor(args, study, console) as executor:
        result = run_variants(
            study,
            tracking_uri=args.tracking_uri,
            skip_bad=args.skip_bad,
            rows=args.rows,
            console=console,
            verbosity=args.verbose,
            kind="comparison",
            executor=executor,
            resume=args.resume,
        )
    if args.quiet:
        _print_quiet(result.rows, result.tests)
    return 0


def cmd_tune(args: argparse.Namespace) -> int:
    from .tuning import tune

    study = _study(args)
    if not args.final:
        from .benchmark import refuse_test_draws

        refuse_test_draws(study, "fw tune", search=True)
    console = _console(args)
    if study.variants:  # (the search space's paths are the base's)
        console.print(
            f"fw tune searches the study's base; its {len(study.variants)} row(s) of variants "
            f"({', '.join(study.variants)}) are not tuned (fw run of the best study runs them, the base's best "
            "values applied beneath each row's own)",
            highlight=False,
            soft_wrap=True,
        )
    result = tune(
        study,
        trials=args.trials,
        storage=args.storage,
        study_name=args.study_name,
        tracking_uri=args.tracking_uri,
        out=Path(args.out) if args.out else None,
        heartbeat_s=args.heartbeat,
        grace_s=args.grace,
        console=console,
    )
    if args.quiet:  # (the table and the best line went to the quiet console)
        print(result.said)
    return 0


def cmd_benchmark(args: argparse.Namespace) -> int:
    from .benchmark import (
        add_rows,
        board_path,
        check_level,
        check_placed,
        check_source,
        code_commit,
        giving_way,
        leaderboard_row,
        load_benchmark,
        overrides,
        read_rows,
        write_page,
    )

    bench = load_benchmark()
    board = board_path(args.leaderboard)
    if args.render:
        ignored = [
            flag
            for flag, given in (
                ("a study", args.study),
                ("--set", args.set),
                ("--level", args.level),
                ("--rows", args.rows),
                ("--development", args.development),
                ("--workers", args.workers is not None),
                ("--executor", args.executor is not None),
            )
            if given
        ]
        if ignored:  # they would be silently ignored
            raise FwError(
                f"fw benchmark --render only rewrites the leaderboard page and runs nothing: leave "
                f"{', '.join(ignored)} out, or run the study without --render"
            )
        if not board.is_file():
            raise FwError(f"fw benchmark --render: no leaderboard at {board} (fw benchmark STUDY writes one)")
        print(f"wrote {write_page(board, bench)}")
        return 0
    args.level = bench.default_level if args.level is None else args.level
    if not args.study:
        raise FwError("fw benchmark: name a study to run over a level's test draws, or give --render")
    check_level(args.level, bench)
    kind = "development" if args.development else "test"
    draws = getattr(bench.levels[args.level], kind)
    from .studyfile import load_study

    study = load_study(args.study, [*(args.set or []), *overrides(args.level, draws, bench)])
    check_source(study, bench)
    _check_rows(args.rows, study)
    check_placed(study, args.level, draws, bench, args.rows)
    read_rows(board, list(bench.levels))  # a damaged board stops the command before its runs, not after
    given = {s.split("=", 1)[0].strip() for s in args.set or []}
    own = load_study(args.study, args.set or [])  # (what the study file and --set ask, before the level's draws)
    for said in giving_way(own, given, args.level, draws, bench):
        err_console.print(
            f"note: {said} gives way to fw benchmark's level {args.level} and its {kind} draws {draws}",
            highlight=False,
            soft_wrap=True,
        )
    console, verbosity = _console(args), args.verbose
    with _executor(args, study, console) as executor:
        if study.variants:
            from .comparison import run_variants

            results = run_variants(
                study,
                tracking_uri=args.tracking_uri,
                rows=args.rows,
                console=console,
                verbosity=verbosity,
                executor=executor,
            ).rows
        else:
            from .runner import run

            results = {
                study.name: run(
                    study, tracking_uri=args.tracking_uri, console=console, verbosity=verbosity, executor=executor
                )
            }
    commit = code_commit()
    rows = [leaderboard_row(label, r.study, args.level, r, commit) for label, r in results.items()]
    if args.development:  # kept beside the test rows, never ranked among them
        for row in rows:
            row["draws_kind"] = "development"
    add_rows(board, rows)
    page = write_page(board, bench)
    if args.development:
        print(
            f"development draws {draws}: {len(rows)} figure(s) beside the test rows of level {args.level} in {board} "
            f"(not ranked: the leaderboard's rows are on the test draws); wrote {page}"
        )
    else:
        print(f"{len(rows)} row(s) of level {args.level} in {board}; wrote {page}")
    return 0


def cmd_compare(args: argparse.Namespace) -> int:
    from .tracking import compare, resolve_uri

    frame, notes = compare(resolve_uri(args.tracking_uri), args.experiments, args.metric)
    for line in notes:
        err_console.print(line, highlight=False, soft_wrap=True)
    if args.csv:
        sys.stdout.write(frame.to_csv(index=False))
        return 0
    title = " · ".join(args.experiments) + f": {len(frame)} row(s), best {args.metric} first"
    table = Table(title=title)
    hidden = {"std", "delta_vs_best", "p_vs_best", "effect_vs_best", "run_id"}
    several = len(args.experiments) > 1
    columns = [c for c in frame.columns if c not in hidden and (several or c != "study")]
    for col in [*columns[:4], "run", *columns[4:]]:
        table.add_column(
            col, overflow="fold", no_wrap=col in ("row", "run"), justify="right" if col == args.metric else "left"
        )
    import math

    def cell(v) -> str:
        if isinstance(v, float):
            return "-" if math.isnan(v) else f"{v:.4f}"
        return "-" if v is None else str(v)

    for rec in frame.to_dict("records"):
        values = {c: cell(rec[c]) for c in columns}
        if rec.get("std") is not None and not (isinstance(rec["std"], float) and math.isnan(rec["std"])):
            values[args.metric] += f" ± {rec['std']:.4f}"
        if rec.get("p_vs_best") is not None and not math.isnan(rec["p_vs_best"]):
            values["vs_best"] = (
                f"{rec['vs_best']} (Δ {100 * rec['delta_vs_best']:+.2f}, p={rec['p_vs_best']:.3g}, "
                f"r={rec['effect_vs_best']:+.2f})"
            )
        row = [values[c] for c in columns]
        table.add_row(*row[:4], rec["run_id"][:8], *row[4:])
    Console(width=max(160, Console().width)).print(table)
    return 0


def open_data(spec: str, params: list[str] | None = None, check: bool = True):
    """The episodes of ``spec``: a data set folder, a study file (its ``data:``), or a dataset plugin's name
    with ``--param KEY=VALUE`` (paths relative to the working folder)."""
    from .dataformat import MANIFEST, open_dataset
    from .errors import DataError

    path = Path(spec)
    if params and (path.is_dir() or path.suffix in (".yaml", ".yml")):
        raise DataError("--param is for a dataset plugin's name; a folder or study file says its own parameters")
    if path.is_dir():
        if not (path / MANIFEST).is_file() and (path / "meta" / "info.json").is_file():
            raise DataError(f"{path} is a LeRobot dataset; import it first: fw data import lerobot {path} --out DIR")
        return open_dataset(path, check=check)
    if path.suffix in (".yaml", ".yml"):
        from .compose import compose
        from .studyfile import load_study

        study = load_study(path)
        return compose(study).dataset.make().open(study.base_dir)
    from .registry import load_registry

    registry = load_registry()
    if spec not in registry.names("dataset"):
        raise DataError(
            f"{spec} is neither a data set folder, a study file nor a dataset plugin (plugins: "
            f"{', '.join(registry.names('dataset'))})"
        )
    import yaml

    values: dict = {}
    for item in params or []:
        key, eq, value = item.partition("=")
        if not eq:
            raise DataError(
                f"--param {item}: write KEY=VALUE, e.g. --param root=../shared/data/uci-robot-execution-failures"
            )
        values[key] = yaml.safe_load(value)
    from pydantic import ValidationError

    try:
        dataset = registry.build("dataset", spec, values)
    except ValidationError as exc:
        from .studyfile import first_problem

        raise DataError(f"{spec}: --param {first_problem(exc)}") from None
    return dataset.open(Path.cwd())


def cmd_data_info(args: argparse.Namespace) -> int:
    from .episodes import summarize

    data = open_data(args.path, args.param)
    info = summarize(data)
    if args.json:
        print(json.dumps(info, indent=1))
        return 0
    console = Console()
    console.print(
        f"[b]{info['name']}[/b]: {info['episodes']} episodes, safe class '{info['safe_class']}'"
        + (f", {info['groups']} recording groups" if info["groups"] else "")
    )
    d = info["duration_s"]
    console.print(f"duration: {d['min']:.2f} s to {d['max']:.2f} s (mean {d['mean']:.2f} s)")
    t = Table(title="episodes per class")
    t.add_column("class")
    t.add_column("episodes", justify="right")
    for c, n in info["classes"].items():
        t.add_row(c, str(n))
    console.print(t)
    m = Table(title="modalities")
    for col in ("modality", "rate (Hz)", "mean length"):
        m.add_column(col, justify="right" if col != "modality" else "left")
    for name, v in info["modalities"].items():
        m.add_row(name, f"{v['rate_hz']:.1f}", f"{v['mean_length']:.1f}")
    console.print(m)
    if data.problems:
        console.print(
            f"[yellow]{len(data.problems)} bad episode(s) left out of these numbers; see `fw data check {args.path}`[/yellow]"
        )
    return 0


def cmd_data_check(args: argparse.Namespace) -> int:
    from .dataformat import check_dataset, read_manifest

    manifest = read_manifest(args.path)
    problems = check_dataset(args.path, manifest)
    n = len(manifest["episodes"])
    if not problems:
        print(f"{args.path}: all {n} episodes are good")
        return 0
    print(f"{args.path}: {len(problems)} bad episode(s) of {n}:")
    for ep, why in problems:
        print(f"  {ep}: {why}")
    return EXIT_BAD_EPISODES


def cmd_data_show(args: argparse.Namespace) -> int:
    from .report import contact_sheet, episode_of, rerun_recording

    data = open_data(args.path, args.param, check=False)
    episode = episode_of(data, args.episode)
    if args.rerun:
        out = rerun_recording(data, episode, Path(args.out) if args.out else None)
        print(f"rerun recording: {out} (open it with `rerun {out}`)")
        return 0
    if args.model:
        import tempfile
        from .predict import load_model
        from .tracking import resolve_uri

        with tempfile.TemporaryDirectory() as tmp:
            model = load_model(args.model, resolve_uri(args.tracking_uri), Path(tmp))
            out = contact_sheet(data, args.episode, Path(args.out) if args.out else None, model=model)
    else:
        out = contact_sheet(data, args.episode, Path(args.out) if args.out else None)
    print(f"contact sheet: {out}")
    return 0


def cmd_data_export(args: argparse.Namespace) -> int:
    data = open_data(args.data, args.param)
    out = Path(args.out)
    if data.root is not None and out.resolve().is_relative_to(Path(data.root).resolve()):
        raise FwError(
            f"fw data export --out {out}: it is inside the data set it exports ({data.root}), which would then "
            "hold a folder that is no episode; choose a folder outside it"
        )
    notes = args.exporter.export(data, out, args)
    for line in (
        [f"{len(data.problems)} bad episode(s) left out; see `fw data check`"] if data.problems else []
    ) + notes:
        err_console.print(f"note: {line}", highlight=False, soft_wrap=True)
    print(f"exported {len(data.episodes)} episode(s) of {data.name} as {args.exporter_name} into {args.out}")
    return 0


def cmd_data_import(args: argparse.Namespace) -> int:
    from .importing import import_episodes

    importer = args.importer
    episodes = importer.episodes(args)
    from .contract import optional

    written = import_episodes(
        Path(args.out),
        episodes,
        importer.safe_class,
        f"fw data import {args.importer_name}",
        notes=lambda line: err_console.print(f"note: {line}", highlight=False, soft_wrap=True),
        classes=optional(importer, "classes"),
    )
    print(f"imported {len(written)} episode(s) into {args.out}: {', '.join(written)}")
    return 0


def cmd_predict(args: argparse.Namespace) -> int:
    from .predict import predict
    from .tracking import resolve_uri

    results = predict(args.model, args.episodes, resolve_uri(args.tracking_uri))
    if args.json:
        print(json.dumps(results, indent=1, allow_nan=False))  # predict never gives NaN: valid JSON or an error
        return 0
    console = Console()
    for r in results:
        probs = "  ".join(f"{c} {p:.2f}" for c, p in sorted(r["probabilities"].items(), key=lambda kv: -kv[1]))
        truth = f" (labelled {r['true']})" if "true" in r else ""
        onset = f", from {r['onset']:.2f} s" if r.get("onset") is not None else ""
        unknown = r.get("unknown")
        if unknown:  # the unknown-anomaly score against the threshold fitted on the training split
            nearest = f"nearest known class {r['known_class']}; " if "known_class" in r else ""
            onset += (
                f" ({nearest}{unknown['score']} {unknown['value']:.3g} "
                f"{'>' if 'known_class' in r else '<='} threshold {unknown['threshold']:.3g})"
            )
        console.print(f"[b]{r['episode']}[/b]: {r['class']}{onset}{truth}   {probs}", highlight=False)
        if "steps" in r:
            console.print(
                "  steps: "
                + " | ".join(f"{s['start']:.2f}-{s['end']:.2f} s {s['label']} x{s['steps']}" for s in r["steps"]),
                highlight=False,
            )
        for note in r.get("notes", []):
            console.print(f"  note: {escape(note)}", highlight=False)
    return 0


def _source_options(sp: argparse.ArgumentParser, argv: list[str] | None) -> None:
    """The options of the source named after --source, from its config's fields (e.g. --seed for sim)."""
    import typing

    argv = sys.argv[1:] if argv is None else argv
    named = [a.split("=", 1)[1] for a in argv if a.startswith("--source=")]  # --source=sim as well as --source sim
    named += [argv[i + 1] for i, a in enumerate(argv[:-1]) if a == "--source"]
    if not named:
        return
    from .registry import load_registry

    registry = load_registry()
    name = named[-1]
    if name not in registry.names("source"):
        return  # cmd_monitor names the choices
    taken = {o for a in sp._actions for o in a.option_strings}
    group = sp.add_argument_group(f"options of source '{name}'")
    for field, info in registry.get("source", name).config.model_fields.items():
        flag = "--" + field.replace("_", "-")
        if flag in taken:
            continue
        ann = info.annotation
        args_ = [a for a in typing.get_args(ann) if a is not type(None)]
        base = (
            args_[0]
            if typing.get_origin(ann) in (typing.Union, getattr(__import__("types"), "UnionType", None)) and args_
            else ann
        )
        kwargs: dict = {"dest": f"source_{field}", "default": None, "help": info.description}
        if base is bool:
            kwargs["action"] = argparse.BooleanOptionalAction
        elif typing.get_origin(base) is list:
            kwargs.update(nargs="+")
        elif base in (int, float, str):
            kwargs["type"] = base
        elif typing.get_origin(base) is typing.Literal:
            kwargs["choices"] = typing.get_args(base)
        group.add_argument(flag, **kwargs)


def cmd_monitor(args: argparse.Namespace) -> int:
    import tempfile

    from pydantic import ValidationError

    from .monitor import OnlineSettings, run_online, timeline_png, write_log
    from .predict import load_model
    from .registry import load_registry
    from .study import OnlineSpec
    from .studyfile import study_error
    from .tracking import resolve_uri

    registry = load_registry()
    name, *positional = args.source
    component = registry.get("source", name)
    params = {k[len("source_") :]: v for k, v in vars(args).items() if k.startswith("source_") and v is not None}
    if positional:
        fields = [f for f, info in component.config.model_fields.items() if info.is_required() and f not in params]
        if len(positional) > len(fields):
            raise FwError(
                f"source '{name}' takes {len(fields)} argument(s) after its name "
                f"({', '.join(fields) or 'none'}), got {len(positional)}: {' '.join(positional)}"
            )
        params.update(zip(fields, positional))
    try:
        config = component.config.model_validate(params)
    except ValidationError as exc:
        raise study_error(f"fw monitor --source {name}", exc) from None
    with tempfile.TemporaryDirectory() as tmp:
        pipe = load_model(args.model, resolve_uri(args.tracking_uri), Path(tmp))
    study = pipe.plan.study
    base = getattr(getattr(study, "evaluate", None), "online", None)
    keys = ("tick", "threshold", "persistence", "background_lag")
    chosen = {k: getattr(base, k) for k in keys} if base else {}
    chosen.update({k: getattr(args, k) for k in keys if getattr(args, k) is not None})
    try:  # the study's own bounds for the command line's values
        OnlineSpec.model_validate(chosen)
    except ValidationError as exc:
        raise study_error("fw monitor", exc) from None
    settings = OnlineSettings(**chosen, background_wait=not args.no_wait)
    if pipe.detection is not None and pipe.detection.reads == "streams":
        given = [f"--{k}" for k in ("tick", "threshold", "persistence") if getattr(args, k) is not None]
        if given:
            raise FwError(
                f"fw monitor {' '.join(given)}: the model's detector '{pipe.detection.name}' has its own tick "
                f"({pipe.detection.tick:g} s) and calibrated threshold ({pipe.detection.threshold:.4g}), saved "
                "with the model; these options are for a study without detect:"
            )
    if args.on_detect is not None and not args.on_detect.strip():
        raise FwError(
            "fw monitor --on-detect: the command is empty (an unset variable?); give the command to run at "
            "the detection, or leave the option out"
        )
    try:
        speed = None if args.speed in ("max", "0", "0.0") else float(args.speed)
    except ValueError:
        speed = -1.0
    if speed is not None and not 1e-3 <= speed <= 1e3:
        raise FwError(
            f"fw monitor --speed {args.speed}: give a factor from 0.001 to 1000 (1: the recorded pace) or max"
        )
    if args.window is not None and args.window < 1:
        raise FwError(
            f"fw monitor --window {args.window}: give a number of steps, 1 or more (or leave it out: the whole prefix)"
        )
    reads = {p.modality for p in pipe.plan.streams.values()} | set(pipe.detection.modalities if pipe.detection else ())
    hints = {"classes": pipe.classes, "modalities": sorted(reads), "data": study.data.model_dump()}
    live = component.make(config).open(hints)
    out = Path(args.out)
    if out.exists() and not out.is_dir():
        live.close()
        raise FwError(f"fw monitor --out {out}: it is a file, not a folder; give a folder for the log (made if new)")
    taken = [
        p for p in (out / f"{live.id}.jsonl", out / f"{live.id}.summary.json", out / f"{live.id}.png") if p.exists()
    ]
    try:  # claimed at once: a second monitor writing the same episode into the same folder is refused
        if not taken:
            out.mkdir(parents=True, exist_ok=True)
            (out / f"{live.id}.jsonl").open("x").close()
    except FileExistsError:
        taken = [out / f"{live.id}.jsonl"]
    except OSError as exc:
        live.close()
        raise FwError(f"fw monitor --out {out}: cannot write there ({exc.strerror})") from None
    if taken:
        live.close()
        raise FwError(
            f"fw monitor --out {out}: it already holds {taken[0].name} of episode '{live.id}'; choose another "
            "folder, or remove the old log"
        )
    console = Console()
    tty = sys.stdout.isatty()
    last_print = [-1.0]

    def show(row: dict) -> None:
        probs = row["probs"]
        if row.get("score") is not None and probs is None:  # a detector on the streams: its score
            state = f"[red]DETECTED {row['class']}[/red]" if row["detected"] else "watching"
            text = (
                f"t {row['t']:7.2f} s  score {row['score']:8.3f} / {detection_threshold:.3g}  {state}  "
                f"({row['latency_ms']:.1f} ms)"
            )
        elif probs is None:
            text = f"t {row['t']:7.2f} s  waiting for the first features"
        else:
            top = sorted(probs.items(), key=lambda kv: -kv[1])[:3]
            state = f"[red]DETECTED {row['class']}[/red]" if row["detected"] else "watching"
            text = (
                f"t {row['t']:7.2f} s  "
                + "  ".join(f"{c} {p:.2f}" for c, p in top)
                + f"  {state}  ({row['latency_ms']:.1f} ms)"
            )
        if tty:
            console.print(text + " " * 8, end="\r", highlight=False)
        elif row["detected"] or row["t"] - last_print[0] >= 1.0 - 1e-9:
            console.print(text, highlight=False)
            last_print[0] = row["t"]

    if pipe.detection is not None:
        det = pipe.detection
        detection_threshold = det.threshold
        how = (
            "its own"
            if det.calibration.get("method") == "own"
            else (
                f"calibrated for {det.calibration['false_alarms'] * 100:g} % false alarms on "
                f"{det.calibration['held_out_episodes']} held-out safe episodes"
            )
        )
        console.print(
            f"monitoring '{live.id}' with {args.model} (source {name}; detector {det.name} on "
            f"{', '.join(det.modalities) or 'the identifier'}, threshold {det.threshold:.4g} ({how}); tick "
            f"{det.tick:g} s; speed {'as fast as possible' if speed is None else f'{speed:g}x'})",
            highlight=False,
        )
    else:
        detection_threshold = settings.threshold
        console.print(
            f"monitoring '{live.id}' with {args.model} (source {name}; detector probability-rule: tick "
            f"{settings.tick:g} s, threshold {settings.threshold:g}, persistence {settings.persistence}; "
            f"speed {'as fast as possible' if speed is None else f'{speed:g}x'})",
            highlight=False,
        )
    hook = _DetectCommand(args.on_detect, console) if args.on_detect else None
    view = None
    if args.rerun:
        from .liveview import RerunView

        try:
            view = RerunView(args.rerun, live.id, pipe.classes, settings.threshold)
        except FwError:
            live.close()
            raise

    def on_tick(row: dict) -> None:
        show(row)
        if view is not None:
            view.tick(row)

    result = run_online(
        pipe,
        live,
        settings,
        stop_at_detection=not args.no_stop,
        speed=speed,
        window=args.window,
        on_tick=on_tick,
        on_message=view.message if view is not None else None,
        on_detect=hook.start if hook is not None else None,
    )
    if hook is not None:  # the command ran beside the ticks: its outcome goes into the summary
        result["summary"]["on_detect"] = hook.wait()
    if view is not None:
        view.close(result["summary"])
    if tty:
        console.print()
    summary = result["summary"]
    log, doc = write_log(result["ticks"], summary, out)
    png = timeline_png(result["ticks"], summary, pipe.classes, out / f"{summary['episode']}.png")
    if summary["lag_s"]:
        console.print(
            "lag: the model reads a moment of each stream "
            + ", ".join(f"{n} {lag:g} s" for n, lag in summary["lags_s"].items())
            + " after it (encoders' and fusion's windows"
            + (
                f"; {', '.join(summary['background'])} encoded off the tick, {settings.background_lag:g} s"
                if summary["background"]
                else ""
            )
            + ")",
            highlight=False,
        )
    if summary["detected"]:
        onset = f", anomaly started at {summary['onset']:.2f} s" if summary.get("onset") is not None else ""
        delay = f", {summary['delay_s']:.2f} s after the true onset" if "delay_s" in summary else ""
        console.print(
            f"[b]{summary['episode']}[/b]: detector {summary['detector']['detector']} detected an anomaly "
            f"at {summary['detected_at']:.2f} s{onset}{delay}; identified [b]{summary['class']}[/b]",
            highlight=False,
        )
        halted = summary.get("halted")
        if halted and halted.get("halted_at") is not None:
            console.print(
                f"  the source halted the arm at {halted['halted_at']:.2f} s (its joint speed "
                f"{halted['joint_speed_after']:.3f} rad/s {halted['held_s']:g} s later)",
                highlight=False,
            )
    else:
        console.print(
            f"[b]{summary['episode']}[/b]: end of task, no anomaly detected; decision [b]{summary['final_class']}[/b]",
            highlight=False,
        )
    unknown = summary.get("unknown")
    if unknown and unknown["unknown_anomaly"]:
        console.print(
            f"  [b]unknown anomaly[/b]: {unknown['score']} {unknown['value']:.3g} > threshold "
            f"{unknown['threshold']:.3g} (fitted on the training split); nearest known class "
            f"{summary['class']}",
            highlight=False,
        )
    if summary.get("true"):
        onset = f" (onset {summary['true_onset']:.2f} s)" if summary.get("true_onset") is not None else ""
        console.print(f"  true class {summary['true']}{onset}", highlight=False)
    if view is not None and view.path is not None:
        console.print(f"  rerun recording {view.path} (open it with `rerun {view.path}`)", highlight=False)
    lat = summary["latency_ms"]
    console.print(
        f"  {summary['ticks']} ticks, latency p50 {lat['p50']:.1f} ms, p99 {lat['p99']:.1f} ms (the first "
        f"tick, with one-time set-up: {lat['first_tick']:.0f} ms); "
        f"log {log}, summary {doc}, timeline {png}",
        highlight=False,
    )
    hook_result = summary.get("on_detect")
    return 1 if hook_result and hook_result.get("ok") is False else 0


class _DetectCommand:
    """``--on-detect COMMAND``: started at the detection (no shell), beside the monitor's ticks, with
    FW_DETECTED_CLASS, FW_DETECTED_AT and FW_EPISODE in its environment; its outcome is reported in one line and
    kept in the summary (a command that fails or cannot start makes fw monitor exit 1)."""

    TIMEOUT_S = 30.0

    def __init__(self, command: str, console: Any):
        import shlex

        try:
            self.argv = shlex.split(command)
        except ValueError as exc:
            raise FwError(f"fw monitor --on-detect {command!r}: {exc}") from None
        if not self.argv:
            raise FwError("fw monitor --on-detect: give a command to run at the detection")
        shell = [w for w in self.argv if w in (";", "|", "||", "&&", "&", ">", ">>", "<", "2>") or w.endswith(";")]
        if shell:
            raise FwError(
                f"fw monitor --on-detect {command!r}: {shell[0]!r} is shell syntax, and the command runs without a "
                f"shell (it would be an argument of {self.argv[0]}); wrap it: --on-detect \"sh -c '...'\""
            )
        self.console = console
        self.thread: Any = None
        self.outcome: dict[str, Any] = {"command": self.argv, "ran": False}

    def start(self, found: dict[str, Any]) -> None:
        import threading

        env = {
            **os.environ,
            "FW_DETECTED_CLASS": str(found["class"]),
            "FW_DETECTED_AT": f"{found['t']:.4f}",
            "FW_EPISODE": str(found["episode"]),
        }
        self.thread = threading.Thread(target=self._run, args=(env, found), daemon=True)
        self.thread.start()

    def _run(self, env: dict[str, str], found: dict[str, Any]) -> None:
        try:
            proc = subprocess.Popen(self.argv, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        except OSError as exc:
            self.outcome.update(ok=False, error=f"{self.argv[0]} could not start: {exc}")
            return
        self.outcome["ran"] = True
        try:
            out, err = proc.communicate(timeout=self.TIMEOUT_S)
        except subprocess.TimeoutExpired:
            proc.kill()
            self.outcome.update(ok=False, error=f"{self.argv[0]} was still running after {self.TIMEOUT_S:g} s: killed")
            return
        last = (err or out).strip().splitlines()
        self.outcome.update(
            ok=proc.returncode == 0,
            status=proc.returncode,
            error=None
            if proc.returncode == 0
            else f"{self.argv[0]} exited with status {proc.returncode}" + (f": {last[-1]}" if last else ""),
        )

    def wait(self) -> dict[str, Any]:
        if self.thread is not None:
            self.thread.join(self.TIMEOUT_S + 5)
        if self.outcome.get("ok"):
            self.console.print(f"--on-detect: ran {self.argv[0]}", highlight=False)
        elif "error" in self.outcome:
            self.console.print(f"--on-detect: {self.outcome['error']}", highlight=False)
        return dict(self.outcome)


def cmd_explain(args: argparse.Namespace) -> int:
    import tempfile

    from .explain import explain_episodes
    from .predict import episodes_at, load_model
    from .tracking import resolve_uri

    with tempfile.TemporaryDirectory() as tmp:
        pipe = load_model(args.model, resolve_uri(args.tracking_uri), Path(tmp))
    episodes = episodes_at(args.episodes)
    paths = explain_episodes(pipe, episodes, Path(args.out), frames=args.frames)
    for path in paths:
        print(path)
    return 0


def cmd_ui(args: argparse.Namespace) -> int:
    from .tracking import check_reachable, resolve_uri, ui_command

    study_uri = None
    if args.study:
        study_uri = _study(argparse.Namespace(study=args.study, set=[])).tracking.uri
    from .serve import check_port

    check_port(args.port)
    if args.optuna:
        return _optuna_dashboard(args.optuna, args.port)
    uri = resolve_uri(args.tracking_uri, study_uri)
    check_reachable(uri)  # before the server starts: it would retry for minutes, then die
    cmd = ui_command(uri, args.port)
    # MLflow's job execution (a Huey consumer and its workers) is off: the UI alone starts in seconds, in < 1 GB
    env = {**os.environ, "MLFLOW_TRACKING_URI": uri, "MLFLOW_SERVER_ENABLE_JOB_EXECUTION": "false"}
    print(f"MLflow UI for {redact(uri)} on http://127.0.0.1:{args.port} (Ctrl-C to stop)", flush=True)
    from .serve import serve_until_stopped

    return serve_until_stopped(cmd, env)


def _optuna_dashboard(storage: str, port: int) -> int:
    """Optuna's dashboard over a tune's storage (the --storage of fw tune)."""
    import shutil

    exe = shutil.which("optuna-dashboard") or str(Path(sys.executable).with_name("optuna-dashboard"))
    if not Path(exe).exists():
        raise FwError("optuna-dashboard is not installed: pip install optuna-dashboard")
    if "://" not in storage:
        storage = f"sqlite:///{Path(storage).resolve().as_posix()}"
    from .tracking import sqlite_file

    db = sqlite_file(storage)
    if db is not None:
        from .serve import check_optuna_sqlite

        check_optuna_sqlite(db)
    print(f"Optuna dashboard for {redact(storage)} on http://127.0.0.1:{port} (Ctrl-C to stop)", flush=True)
    from .serve import serve_until_stopped

    return serve_until_stopped([exe, storage, "--host", "127.0.0.1", "--port", str(port)], dict(os.environ))


def _wants(argv: list[str] | None, *words: str) -> bool:
    """Whether the command line starts with these words (plugins are loaded only where needed)."""
    argv = sys.argv[1:] if argv is None else argv
    return [a for a in argv if not a.startswith("-")][: len(words)] == list(words)


def parser(argv: list[str] | None = None) -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="fw",
        description="Identify robot manipulation anomalies: compose, run, tune and compare studies of plugins.",
        epilog="exit codes: 0 done; 1 fw data check found bad episodes, or fw monitor --on-detect's command "
        "failed; 2 usage error; 3 an error to fix (the message says what); 130 interrupted",
    )
    from .provenance import fw_version

    p.add_argument("--version", action="version", version=f"fw {fw_version()}")
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")

    def with_verbosity(sp: argparse.ArgumentParser) -> None:
        sp.add_argument("-q", "--quiet", action="store_true", help="print only the results (one line per run)")
        sp.add_argument(
            "-v",
            "--verbose",
            action="count",
            default=0,
            help="plain progress lines for every epoch, also on a terminal",
        )

    def with_executor(sp: argparse.ArgumentParser) -> None:
        sp.add_argument(
            "--workers",
            metavar="N",
            help="run the rows x splits side by side in N local worker "
            "processes, each with train.threads torch threads (default: cores / N); the figures are the "
            "same as in one process when the study fixes train.threads",
        )
        sp.add_argument(
            "--executor",
            metavar="ray[:ADDRESS]",
            help="run the rows x splits on a Ray cluster (pip "
            "install 'fw[ray]'): ray joins the cluster `ray start` began on this machine (or RAY_ADDRESS, "
            "else starts one here), ray:HOST:PORT another; each task asks for train.threads CPUs "
            "(default 1). See the how-to 'Run on several workers or a Ray cluster'",
        )

    def with_rows(sp: argparse.ArgumentParser, help: str = ROWS_HELP) -> None:
        # (extend: the texts of several --rows add up, so that none is dropped unchecked)
        sp.add_argument("--rows", nargs="+", action="extend", metavar="TEXT", help=help)
        sp.set_defaults(rows_parser=sp)  # for study_after_rows

    def with_study(sp: argparse.ArgumentParser, after_rows: bool = False) -> None:
        # after_rows: `--rows` may have taken the study's path (study_after_rows gives it back or says it is missing)
        sp.add_argument("study", nargs="?" if after_rows else None, help="study YAML file")
        sp.add_argument(
            "--set",
            action="append",
            metavar="PATH=VALUE",
            help="override any field, e.g. --set train.lr=3e-4 --set protocol.seeds=3",
        )

    sp = sub.add_parser(
        "plugins", help="list every component (or those named): kind, name, description, source package, parameters"
    )
    sp.add_argument("--kind", choices=list(KINDS), help="only the components of this kind")
    sp.add_argument(
        "--check",
        action="store_true",
        help="run the conformance suite (fw.framework.testing) over the components: one line per check",
    )
    sp.add_argument("names", nargs="*", help="only these components (listed, or with --check checked)")
    sp.set_defaults(func=cmd_plugins)

    sp = sub.add_parser("validate", help="check a study file and its composition without running it")
    with_study(sp)
    sp.add_argument(
        "--print",
        action="store_true",
        help="print the resolved study (extends, --set and every default "
        "applied) as YAML on stdout; the notes go to stderr",
    )
    sp.set_defaults(func=cmd_validate)

    sp = sub.add_parser("run", help="run a study: train and evaluate over its protocol, log to MLflow")
    with_study(sp, after_rows=True)
    sp.add_argument("--tracking-uri", help="MLflow tracking URI (default: MLFLOW_TRACKING_URI or ./mlflow.db)")
    sp.add_argument("--skip-bad", action="store_true", help="leave bad episodes out instead of stopping")
    sp.add_argument(
        "--resume",
        action="store_true",
        help="finish the newest unfinished run of this same study: only its missing splits run",
    )
    with_rows(sp)
    with_executor(sp)
    sp.add_argument(
        "--final",
        action="store_true",
        help="allow a run on the benchmark's test draws (studies/benchmark/benchmark.yaml): the one final run",
    )
    with_verbosity(sp)
    sp.set_defaults(func=cmd_run)

    sp = sub.add_parser(
        "benchmark",
        help="run a study over a difficulty level's test draws and write its leaderboard "
        "rows (docs/results/leaderboard.md); --render regenerates that page",
    )
    sp.add_argument("study", nargs="?", help="study YAML file (its data source must be the benchmark's)")
    sp.add_argument(
        "--set",
        action="append",
        metavar="PATH=VALUE",
        help="override any field, e.g. --set data.params.episodes=60 (the row records the data's size)",
    )
    sp.add_argument(
        "--level",
        help="the difficulty level (default: the benchmark's, standard; the levels are those of "
        "studies/benchmark/benchmark.yaml)",
    )
    with_rows(sp)
    sp.add_argument(
        "--development",
        action="store_true",
        help="run over the level's development draws instead: the figure goes beside the test row, not ranked",
    )
    sp.add_argument(
        "--leaderboard",
        help="the leaderboard's JSON file (default: fw's own docs/results/leaderboard.json, in the checkout fw is "
        "installed from, wherever the command runs; its page is the .md beside it)",
    )
    sp.add_argument("--render", action="store_true", help="only regenerate the leaderboard page from its JSON")
    sp.add_argument("--tracking-uri", help="MLflow tracking URI (default: MLFLOW_TRACKING_URI or ./mlflow.db)")
    with_executor(sp)
    with_verbosity(sp)
    sp.set_defaults(func=cmd_benchmark)

    sp = sub.add_parser(
        "ablate",
        help="a comparison of every subset of the study's streams (and attention on and "
        "off where the study has it), on the same splits, with paired tests",
    )
    with_study(sp, after_rows=True)
    sp.add_argument("--tracking-uri", help="MLflow tracking URI (default: MLFLOW_TRACKING_URI or ./mlflow.db)")
    sp.add_argument("--skip-bad", action="store_true", help="leave bad episodes out instead of stopping")
    sp.add_argument("--no-attention", action="store_true", help="vary only the streams")
    sp.add_argument(
        "--max-rows",
        type=int,
        default=64,
        metavar="N",
        help="refuse to plan more rows than this (default 64; --rows picks some instead)",
    )
    with_rows(sp, ROWS_HELP.removeprefix("of a study with variants, "))
    sp.add_argument(
        "--resume",
        action="store_true",
        help="finish the newest unfinished run of each row: only its missing splits run",
    )
    sp.add_argument(
        "--final",
        action="store_true",
        help="allow the ablation on the benchmark's test draws (studies/benchmark/benchmark.yaml): the final run",
    )
    with_executor(sp)
    with_verbosity(sp)
    sp.set_defaults(func=cmd_ablate)

    sp = sub.add_parser("tune", help="Optuna search over the study's search: block; writes the best study file")
    with_study(sp)
    sp.add_argument("--trials", type=int, help="trials to run in this worker (default: search.trials)")
    sp.add_argument("--storage", help="Optuna storage URL (default sqlite:///optuna.db; postgresql://... to share)")
    sp.add_argument(
        "--study-name",
        help="Optuna study name (default: the study's name); workers with the same storage and name share one search",
    )
    sp.add_argument("--tracking-uri", help="MLflow tracking URI")
    sp.add_argument("--out", help="folder for the best study file (default: the working folder)")
    sp.add_argument("--heartbeat", type=int, default=30, help="seconds between trial heartbeats")
    sp.add_argument(
        "--grace",
        type=int,
        help="seconds without heartbeat before a trial counts as failed (default: twice the heartbeat)",
    )
    sp.add_argument(
        "--final",
        action="store_true",
        help="allow tuning on the benchmark's test draws (studies/benchmark/benchmark.yaml)",
    )
    with_verbosity(sp)
    sp.set_defaults(func=cmd_tune)

    sp = sub.add_parser(
        "compare",
        help="the rows of a comparison, the trials of a tune or the runs of a study, with "
        "the parameters that differ as columns, best first (several studies: one "
        "table)",
    )
    sp.add_argument("experiments", nargs="+", metavar="NAME", help="MLflow experiment(s) (= study names)")
    sp.add_argument("--metric", default="f1_weighted")
    sp.add_argument("--tracking-uri")
    sp.add_argument("--csv", action="store_true", help="the table as CSV on stdout")
    sp.set_defaults(func=cmd_compare)

    data = sub.add_parser(
        "data", help="data sets: info, check, show, import, and the plugins' own commands"
    ).add_subparsers(dest="data_command", required=True, metavar="DATA_COMMAND")
    data_help = "a data set folder, a study file, or a dataset plugin's name (with --param KEY=VALUE)"
    sp = data.add_parser("info", help="episodes per class, durations, modalities and rates")
    sp.add_argument("path", help=data_help)
    sp.add_argument("--param", action="append", default=[], metavar="KEY=VALUE", help="a dataset plugin's parameter")
    sp.add_argument("--json", action="store_true")
    sp.set_defaults(func=cmd_data_info)
    sp = data.add_parser("check", help="list every bad episode with its reason (exit 1 if any)")
    sp.add_argument("path")
    sp.set_defaults(func=cmd_data_check)

    sp = data.add_parser("show", help="a contact-sheet PNG of one episode: frames, audio, gripper, symbols, onset")
    sp.add_argument("path", help=data_help)
    sp.add_argument("episode")
    sp.add_argument("--param", action="append", default=[], metavar="KEY=VALUE", help="a dataset plugin's parameter")
    sp.add_argument("--rerun", action="store_true", help="write a rerun recording (.rrd) of the episode instead")
    sp.add_argument("--out", help="PNG (or .rrd) path (default: ./<episode>.png or .rrd)")
    sp.add_argument(
        "--model",
        help="a model of a per-step head (folder or MLflow run id): adds its belief in every "
        "class and the label of each step (thesis Fig. 5.7)",
    )
    sp.add_argument(
        "--tracking-uri", help="the MLflow store of --model's run id (default: MLFLOW_TRACKING_URI, else ./mlflow.db)"
    )
    sp.set_defaults(func=cmd_data_show)

    sp = data.add_parser("import", help="import your own recordings (rosbag, files, ...) as episodes")
    importers = sp.add_subparsers(dest="importer_name", required=True, metavar="IMPORTER")
    sp = data.add_parser("export", help="write a data set in another format (lerobot, ...)")
    exporters = sp.add_subparsers(dest="exporter_name", required=True, metavar="EXPORTER")
    if _wants(argv, "data"):  # plugins add their own `fw data` commands and importers
        from .registry import load_registry, plugin_manager

        registry = load_registry()
        plugin_manager().hook.fw_data_commands(commands=data, registry=registry)
        for component in registry:
            if component.kind != "importer":
                continue
            isp = importers.add_parser(component.name, help=component.doc)
            isp.add_argument("--out", required=True, help="data set folder (created, or extended)")
            instance = component.make(component.config())
            instance.add_arguments(isp)
            isp.set_defaults(func=cmd_data_import, importer=instance)
        for component in registry:
            if component.kind != "exporter":
                continue
            esp = exporters.add_parser(component.name, help=component.doc)
            esp.add_argument("data", help=data_help)
            esp.add_argument("--out", required=True, help="a new folder for the exported data set")
            esp.add_argument(
                "--param", action="append", default=[], metavar="KEY=VALUE", help="a dataset plugin's parameter"
            )
            instance = component.make(component.config())
            instance.add_arguments(esp)
            esp.set_defaults(func=cmd_data_export, exporter=instance)

    sp = sub.add_parser("predict", help="label new episodes with a model saved by fw run")
    sp.add_argument("model", help="a model folder, or the MLflow run id of a run or split")
    sp.add_argument("episodes", nargs="+", help="episode folders or data sets")
    sp.add_argument("--tracking-uri")
    sp.add_argument("--json", action="store_true")
    sp.set_defaults(func=cmd_predict)

    sp = sub.add_parser(
        "monitor",
        help="watch one episode tick by tick (Algorithm 1): detect and identify an "
        "anomaly as it happens; JSONL log and timeline PNG",
    )
    sp.add_argument("model", help="a model folder, or the MLflow run id of a run or split")
    sp.add_argument(
        "--source",
        nargs="+",
        required=True,
        metavar=("NAME", "ARG"),
        help="where the messages come from: replay EPISODE_FOLDER, sim (--seed, --label), rosbag BAG "
        "(--map); `fw plugins --kind source` lists them",
    )
    sp.add_argument("--out", required=True, help="folder for the JSONL log, the summary and the timeline PNG")
    sp.add_argument("--speed", default="1", help="pace: 1 the recorded pace, 2 twice as fast, max as fast as possible")
    sp.add_argument("--tick", type=float, help="seconds between decisions (default: the study's, else 0.1)")
    sp.add_argument("--threshold", type=float, help="probability an anomaly class needs (default 0.8)")
    sp.add_argument("--persistence", type=int, help="consecutive ticks it needs it (default 3)")
    sp.add_argument("--window", type=int, help="whole-sequence parts see only the last N steps (default: the prefix)")
    sp.add_argument(
        "--background-lag",
        type=float,
        dest="background_lag",
        help="seconds a frame CNN in its worker thread may take before the decision needs its features "
        "(default: the study's, else 0.2; 0: on the tick)",
    )
    sp.add_argument("--no-stop", action="store_true", help="keep watching after a detection, to the end of the task")
    sp.add_argument(
        "--on-detect",
        metavar="COMMAND",
        help="run COMMAND at the detection (to stop a robot), with "
        "FW_DETECTED_CLASS, FW_DETECTED_AT and FW_EPISODE in its environment (no shell: for pipes, ; or "
        "redirections wrap it in sh -c '...'); the sim source also halts its arm",
    )
    sp.add_argument(
        "--no-wait",
        action="store_true",
        help="a tick never waits for the frame CNN's worker: a late "
        "worker delays the frames' features instead (a robot's loop; the trajectory then depends on the load)",
    )
    sp.add_argument(
        "--rerun",
        metavar="FILE.rrd|spawn",
        help="also a live view in rerun (pip install -e '.[rerun]'): a recording file, or spawn a viewer",
    )
    sp.add_argument("--tracking-uri")
    sp.set_defaults(func=cmd_monitor)
    if _wants(argv, "monitor"):
        _source_options(sp, argv)

    sp = sub.add_parser("explain", help="Grad-CAM overlays and attention plots of episodes, from a saved model")
    sp.add_argument("model", help="a model folder, or the MLflow run id of a run or split")
    sp.add_argument("episodes", nargs="+", help="episode folders or data sets")
    sp.add_argument("--out", default="explain", help="folder for the PNGs (default: ./explain)")
    sp.add_argument("--frames", type=int, default=4, help="frames per episode")
    sp.add_argument("--tracking-uri")
    sp.set_defaults(func=cmd_explain)

    sp = sub.add_parser("ui", help="start the MLflow UI on 127.0.0.1 over a study's store")
    sp.add_argument("study", nargs="?", help="study whose tracking.uri to use")
    sp.add_argument("--tracking-uri")
    sp.add_argument("--port", type=int, default=5000)
    sp.add_argument(
        "--optuna",
        metavar="STORAGE",
        help="open Optuna's dashboard over a tune's storage instead (e.g. optuna.db or sqlite:///optuna.db)",
    )
    sp.set_defaults(func=cmd_ui)
    return p


def main(argv: list[str] | None = None) -> int:
    try:
        args = parser(argv).parse_args(argv)
        study_after_rows(args)
        return args.func(args)
    except FwError as exc:
        text = str(exc).encode("utf-8", "replace").decode("utf-8")  # a message may quote undecodable input
        err_console.print(f"[red]error:[/red] {escape(text)}", highlight=False, soft_wrap=True)
        return EXIT_ERROR
    except BrokenPipeError:  # the reader of the output has gone (`fw ... | head`): nothing to say, nowhere to say it
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())  # Python's exit flushes stdout once more
        return EXIT_ERROR
    except OSError as exc:  # the machine, not fw: a full disk, a folder without write permission, ...
        if exc.errno is None:
            raise
        where = f" {exc.filename}" if exc.filename else ""
        err_console.print(
            f"[red]error:[/red] {escape(f'cannot read or write{where}: {exc.strerror}')} "
            "(free some space or choose another folder, then run again)",
            highlight=False,
            soft_wrap=True,
        )
        return EXIT_ERROR
    except (MemoryError, RuntimeError) as exc:  # torch's CPU allocator raises a RuntimeError that says so
        if isinstance(exc, RuntimeError) and "allocate memory" not in str(exc):
            raise
        asked = re.search(r"allocate (\d+) bytes", str(exc))
        size = f" ({int(asked.group(1)) / 2**30:,.1f} GiB asked for at once)" if asked else ""
        err_console.print(
            f"[red]error:[/red] out of memory{size}: make a size in the study smaller "
            f"({', '.join(_memory_params())}) and run again",
            highlight=False,
            soft_wrap=True,
        )
        return EXIT_ERROR
    except KeyboardInterrupt:
        err_console.print("interrupted")
        return EXIT_INTERRUPTED


def study_after_rows(args: argparse.Namespace) -> None:
    """`fw run --rows LSTM GRU study.yaml`: --rows takes every word after it, so argparse hands the study's path to it;
    a last text that names a YAML file is the study. Without one, say what is missing and how to place it."""
    sp = vars(args).pop("rows_parser", None)
    if sp is None:
        return
    if args.study is None and args.rows and args.rows[-1].lower().endswith((".yaml", ".yml")):
        args.study = args.rows.pop()
        if not args.rows:
            sp.error("--rows takes the texts of the rows to run (words of their names), then the study")
    studies = [t for t in args.rows or [] if t.lower().endswith((".yaml", ".yml")) and Path(t).is_file()]
    if args.study is not None and studies:
        sp.error(f"two studies given ({studies[0]} and {args.study}): {sp.prog} runs one")
    if args.study is None and (args.func is not cmd_benchmark or (args.rows and not args.render)):  # (--render: none)
        sp.error(
            "the following arguments are required: study"
            + (
                f" ({studies[0]} is among the --rows texts, which take every word after --rows: put the study "
                "before --rows, or last)"
                if studies
                else " (--rows takes every word after it: put the study and every option before --rows, or the study "
                "last: --rows LSTM GRU study.yaml)"
                if args.rows
                else ""
            )
        )


def _memory_params() -> list[str]:
    """What bounds the memory of this run: train.batch_size, and the ``memory_params`` (contract.Interface) of every
    component this process built (those registered by import path and never imported played no part)."""
    from . import registry

    names = ["train.batch_size"]
    for c in registry._REGISTRY or []:
        if not isinstance(c.target, str) or c._loaded:
            names += [
                f"{c.name}: {p}"
                for p in contract.optional(c.factory, "memory_params")
                if p in c.config.model_fields and f"{c.name}: {p}" not in names
            ]
    return names


if __name__ == "__main__":
    sys.exit(main())
