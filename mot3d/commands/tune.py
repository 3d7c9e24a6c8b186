"""`mot3d tune`: cross-validated selection of the default tracker's per-class settings, and the
out-of-fold report (mot3d/tuning.py has the folds, the search space and the search).

Phase 1 (both cores): per ego source and class, the coordinate search on the training sequences of
every fold, and on the whole split (the candidates for the shipped defaults). Phase 2: every
sequence tracked with the settings its fold selected without it, next to AB3DMOT (reference mode),
the default mode with AB3DMOT's settings, and the selection with one improvement switched off at a
time; each row's pooled out-of-fold tracks are written as KITTI results and evaluated exactly as
`mot3d eval` does, in both evaluation modes.
"""

from __future__ import annotations

import json
import os
import queue as queue_module
import time
from dataclasses import asdict
from pathlib import Path

_STATE: dict = {}  # the loaded split and the progress queue, set before the worker processes fork

METRICS = ("sAMOTA", "AMOTA", "MOTA", "IDS")
PROGRESS_LINE_S = 10.0
# The workers' longest silence: each reports every candidate it evaluated and every row it
# finished (one row: every sequence tracked and evaluated twice). A worker that died (killed, out
# of memory) is replaced by the pool without a word and its job never completes: the wait ends here.
STALL_TIMEOUT_S = 600.0


def add_parser(sub) -> None:
    p = sub.add_parser(
        "tune",
        help="cross-validate the default tracker's per-class settings by sequence; report out-of-fold metrics",
        description="Folds of whole sequences: every tunable choice of the default tracker is selected per class "
        "on the training folds only (tracks, labels, scores) and scored on the left-out fold. Prints the pooled "
        "out-of-fold metrics of both evaluation modes next to AB3DMOT and one ablation row per improvement, and "
        "writes the tracks of every row and a JSON report.",
    )
    p.add_argument("--data", required=True, help="KITTI-layout dataset (label_02/, detections/, poses_<ego>/)")
    p.add_argument("--detector", default="pointrcnn")
    p.add_argument("--seqs", default=None, help="comma-separated sequences (default: all in label_02/)")
    p.add_argument("--folds", type=int, default=5, help="number of folds of whole sequences (default: 5)")
    p.add_argument("--ego", default="none,orbslam3", help="comma-separated ego sources (default: none,orbslam3)")
    p.add_argument("--grid", default="full", choices=["full", "tiny"], help="search space (default: full)")
    p.add_argument("--jobs", type=int, default=min(2, os.cpu_count() or 1), help="worker processes (default: 2)")
    p.add_argument("--out", default="out/tune", help="output folder: OUT/<ego>/<row>/data_0/ (default: out/tune)")
    p.add_argument("--json", default=None, help="report file (default: OUT/tune.json)")
    p.set_defaults(func=run)


def run(args) -> int:
    from rich.console import Console

    from mot3d import tuning
    from pipeline.errors import InputError
    from pipeline.formats.dataset import EGO_SOURCES, KittiLayout

    wall = time.perf_counter()
    console = Console(stderr=True)
    egos = [e for e in args.ego.split(",") if e]
    for e in egos:
        if e not in EGO_SOURCES:
            raise InputError(f"--ego: unknown ego source '{e}' (known: {', '.join(EGO_SOURCES)})")
    layout = KittiLayout(args.data)
    seqs = layout.resolve_sequences(args.seqs)
    if not 2 <= args.folds <= len(seqs):
        raise InputError(f"--folds must be between 2 and the number of sequences ({len(seqs)}), got {args.folds}")
    console.print(f"mot3d tune: loading {len(seqs)} sequences of {layout.root} ...")
    data = tuning.load_split(layout, seqs, egos, args.detector)
    folds = tuning.make_folds(data.frames, args.folds)
    grid = tuning.GRIDS[args.grid]
    out = Path(args.out)

    selections = _run_selections(data, folds + [tuning.whole_split(data.frames)], egos, grid, args.jobs, console)
    rows = _row_specs(egos, folds, selections)
    results = _run_rows(data, rows, folds, out, args.jobs, console)

    report = _report(args, data, folds, egos, grid, selections, rows, results, time.perf_counter() - wall)
    for ego in egos:
        _print_tables(ego, report["ego"][ego]["rows"], tuning.CLASSES)
    _print_selected(selections, egos)
    json_path = Path(args.json) if args.json else out / "tune.json"
    json_path.parent.mkdir(parents=True, exist_ok=True)
    json_path.write_text(json.dumps(report, indent=1, default=_json_default) + "\n")
    print(f"report -> {json_path}; out-of-fold tracks -> {out}/<ego>/<row>/data_0; {time.perf_counter() - wall:.0f} s")
    return 0


# ----------------------------------------------------------------------------------------------
# phase 1: the searches


def _select_job(ego: str, category: str, folds, grid):
    from mot3d import tuning

    progress = _STATE["queue"]
    search = tuning.Search(_STATE["data"], category, ego, grid, on_evaluated=lambda: progress.put(("candidate", 1)))
    out = []
    for fold in folds:
        out.append(search.select(fold))
        progress.put(("selection", 1))
    return out


def _run_selections(data, folds, egos, grid, jobs, console) -> dict:
    """{(ego, category, fold index): Selection}, the fold index -1 being the whole split."""
    from mot3d import tuning

    jobs_list = [(ego, c) for c in tuning.CLASSES for ego in egos]  # cars first: the longest
    with _Workers(data, jobs) as workers, _progress(console) as progress:
        task = progress.add_task("selecting", total=len(jobs_list) * len(folds), candidates=0)
        pending = [workers.submit(_select_job, ego, c, folds, grid) for ego, c in jobs_list]
        workers.wait(pending, progress, task)
        found = {}
        for job in pending:
            for sel in job.get():
                found[sel.ego, sel.category, sel.fold] = sel
    return found


# ----------------------------------------------------------------------------------------------
# phase 2: out-of-fold tracks of every row, evaluated


def _row_specs(egos, folds, selections) -> list[dict]:
    """Per ego source, the rows of the report: name, tracker mode, and per fold the configs of
    each class for that fold's test sequences."""
    from mot3d import tuning

    rows = []
    for ego in egos:

        def per_fold(make, ego=ego):
            return {f.index: {c: make(selections[ego, c, f.index].config) for c in tuning.CLASSES} for f in folds}

        rows.append(dict(ego=ego, name="AB3DMOT (reference mode)", slug="reference", mode="reference", configs=None))
        rows.append(
            dict(
                ego=ego,
                name="default mode, AB3DMOT settings",
                slug="default_ab3dmot_settings",
                mode="default",
                configs=per_fold(lambda cfg: tuning.ab3dmot_default(cfg.category)),
            )
        )
        rows.append(
            dict(
                ego=ego,
                name="default, cross-validated",
                slug="default_cv",
                mode="default",
                configs=per_fold(lambda c: c),
            )
        )
        for name, _ in tuning.IMPROVEMENTS:
            rows.append(
                dict(
                    ego=ego,
                    name=f"  without {name}",
                    slug="without_" + name.replace(" ", "_").replace("-", "_"),
                    mode="default",
                    configs=per_fold(lambda cfg, name=name: tuning.without(cfg, name)),
                )
            )
    return rows


def _track_row(row: dict, folds, out: str):
    """Track every sequence with its fold's configs (all classes, ids unique per sequence), write
    the KITTI results and evaluate them in both modes."""
    from mot3d import tuning
    from nodes.evaluator.config import EvalConfig
    from nodes.evaluator.offline import evaluate_kitti
    from nodes.tracker.offline import results_text, track_sequence
    from pipeline.formats import kitti

    data = _STATE["data"]
    results_dir = Path(out) / row["ego"] / row["slug"] / "data_0"
    for fold in folds:
        configs = row["configs"][fold.index] if row["configs"] is not None else None
        for seq in fold.test:
            outputs, _ = track_sequence(
                data.sequence_input(seq, row["ego"]), list(tuning.CLASSES), row["mode"], configs=configs
            )
            kitti.write_text_atomic(results_dir / f"{seq}.txt", results_text(outputs))
    metrics = {}
    for mode in ("default", "reference"):
        ev = evaluate_kitti(data.root, results_dir, seqs=sorted(data.frames), config=EvalConfig.from_mode(mode))
        metrics[mode] = ev.metrics
    _STATE["queue"].put(("row", 1))
    return row["ego"], row["slug"], str(results_dir), metrics


def _run_rows(data, rows, folds, out: Path, jobs, console) -> dict:
    with _Workers(data, jobs) as workers, _progress(console) as progress:
        task = progress.add_task("out-of-fold rows", total=len(rows), candidates=0)
        pending = [workers.submit(_track_row, row, folds, str(out)) for row in rows]
        workers.wait(pending, progress, task)
        return {(ego, slug): (path, metrics) for ego, slug, path, metrics in (p.get() for p in pending)}


# ----------------------------------------------------------------------------------------------
# workers and progress


class _Workers:
    """A fork-based process pool (workers inherit the loaded split and the progress queue), or
    the calling process for one job."""

    def __init__(self, data, jobs: int):
        import multiprocessing

        self.context = multiprocessing.get_context("fork")
        self.data, self.jobs = data, jobs
        self.pool = None

    def __enter__(self):
        _STATE["data"] = self.data
        _STATE["queue"] = self.context.Queue() if self.jobs > 1 else queue_module.SimpleQueue()
        if self.jobs > 1:
            self.pool = self.context.Pool(self.jobs)
        return self

    def __exit__(self, exc_type, *exc):
        if self.pool is not None:
            if exc_type is None:
                self.pool.close()
            else:  # a failed or stalled search: the other workers' jobs are not waited for
                self.pool.terminate()
            self.pool.join()
        return False

    def submit(self, fn, *args):
        if self.pool is not None:
            return self.pool.apply_async(fn, args)
        return _Done(fn(*args))

    def wait(self, pending, progress, task) -> None:
        """Follow the workers' progress messages until every job is done (a failed job raises).
        Not on a terminal: one progress line every PROGRESS_LINE_S seconds instead of the bar.
        Workers silent for STALL_TIMEOUT_S with jobs left are an error."""
        candidates, start, last_line = 0, time.monotonic(), time.monotonic()
        heard = start
        while True:
            if not progress.console.is_terminal and time.monotonic() - last_line >= PROGRESS_LINE_S:
                last_line = time.monotonic()
                t = progress.tasks[0]
                progress.console.print(
                    f"{t.description}: {int(t.completed)}/{int(t.total)} done, {candidates} candidates tracked and "
                    f"evaluated, {last_line - start:.0f} s"
                )
            try:
                kind, n = _STATE["queue"].get(timeout=0.2) if self.pool is not None else _STATE["queue"].get_nowait()
            except queue_module.Empty:
                if all(p.ready() for p in pending):
                    break
                if time.monotonic() - heard > STALL_TIMEOUT_S:
                    left = sum(not p.ready() for p in pending)
                    raise RuntimeError(
                        f"mot3d tune: the workers reported nothing for {STALL_TIMEOUT_S:.0f} s with {left} of "
                        f"{len(pending)} jobs left (a worker killed or out of memory?)"
                    ) from None
                continue
            except (EOFError, OSError):
                break
            heard = time.monotonic()
            if kind == "candidate":
                candidates += n
                progress.update(task, candidates=candidates)
            else:
                progress.advance(task, n)
        for p in pending:
            p.get()  # re-raises a worker's exception


class _Done:
    def __init__(self, value):
        self.value = value

    def ready(self) -> bool:
        return True

    def get(self):
        return self.value


def _progress(console):
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

    columns = (
        TextColumn("{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TextColumn("{task.fields[candidates]} candidates tracked and evaluated"),
        TimeElapsedColumn(),
    )
    return Progress(*columns, console=console, transient=True)


# ----------------------------------------------------------------------------------------------
# report


def _report(args, data, folds, egos, grid, selections, rows, results, seconds) -> dict:
    from mot3d import tuning

    report = {
        "command": "mot3d tune " + " ".join(f"--{k} {v}" for k, v in _argv(args)),
        "data": str(data.root),
        "sequences": data.frames,
        "grid": asdict(grid),
        "selection_objective": "sAMOTA, corrected evaluation (mot3d eval default mode), 3D IoU 0.25, pooled over "
        "the training sequences",
        "folds": [{"index": f.index, "test": list(f.test), "train": list(f.train)} for f in folds],
        "seconds": round(seconds, 1),
        "ego": {},
    }
    for ego in egos:
        entry = {"selections": {}, "whole_split_selection": {}, "out_of_fold": {}, "rows": {}}
        for c in tuning.CLASSES:
            entry["selections"][c] = [_selection_dict(selections[ego, c, f.index]) for f in folds]
            entry["whole_split_selection"][c] = _selection_dict(selections[ego, c, -1])
            entry["whole_split_selection"][c]["is_shipped_default"] = _is_shipped(selections[ego, c, -1])
        for f in folds:
            for seq in f.test:
                entry["out_of_fold"][seq] = {
                    "fold": f.index,
                    "selection_sequences": {c: list(selections[ego, c, f.index].train) for c in tuning.CLASSES},
                }
        for row in (r for r in rows if r["ego"] == ego):
            path, metrics = results[ego, row["slug"]]
            entry["rows"][row["slug"]] = {"name": row["name"], "tracks": path, "metrics": metrics}
        report["ego"][ego] = entry
    return report


def _argv(args):
    for k in ("data", "detector", "seqs", "folds", "ego", "grid", "jobs", "out"):
        v = getattr(args, k)
        if v is not None:
            yield k, v


def _selection_dict(sel) -> dict:
    from mot3d import tuning

    return {
        "selection_sequences": list(sel.train),
        "noise_sequences": list(sel.train),
        "config": tuning.config_dict(sel.config),
        "changes": sorted(tuning.changed_settings(sel.config)),
        "train_sAMOTA": sel.objective,
        "train_sAMOTA_ab3dmot_settings": sel.baseline,
        "candidates_evaluated": sel.evaluated,
        "trace": [{"group": g, "set": o, "train_sAMOTA": v} for g, o, v in sel.trace],
    }


def _json_default(value):
    import numpy as np

    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    raise TypeError(f"not JSON serialisable: {type(value).__name__}")


def _print_tables(ego: str, rows: dict, classes) -> None:
    for mode, title in (("default", "corrected evaluation (mot3d eval)"), ("reference", "reference evaluation")):
        print(f"\nego {ego}: pooled out-of-fold tracks, {title}, 3D IoU 0.25 (sAMOTA, AMOTA, MOTA in %)")
        head = f"{'tracker':<36}" + "".join(f"| {c:<29}" for c in classes)
        sub = f"{'':<36}" + "".join("| sAMOTA  AMOTA   MOTA    IDS " for _ in classes)
        print(head + "\n" + sub)
        for row in rows.values():
            cells = []
            for c in classes:
                m = row["metrics"][mode].get(c.lower(), {})
                cells.append("| " + " ".join(f"{_pct(m.get(k)):>6}" for k in METRICS[:3]) + f" {m.get('IDS', '-'):>6} ")
            print(f"{row['name']:<36}" + "".join(cells))
        ref, cv = rows["reference"]["metrics"][mode], rows["default_cv"]["metrics"][mode]
        deltas = []
        for c in classes:
            a, b = cv.get(c.lower(), {}).get("sAMOTA"), ref.get(c.lower(), {}).get("sAMOTA")
            deltas.append(f"{c} {100 * (a - b):+.2f}" if a is not None and b is not None else f"{c} -")
        target = "+1.00" if mode == "default" else "0.00"
        print(f"{'default, cross-validated - AB3DMOT':<36}  sAMOTA " + ", ".join(deltas) + f" (target >= {target})")


def _pct(v) -> str:
    return "-" if v is None else f"{100 * v:.2f}"


def _print_selected(selections, egos) -> None:
    from mot3d import tuning

    print("\nselected on the whole split (the shipped defaults' candidates; in-sample, not a result):")
    for ego in egos:
        for c in tuning.CLASSES:
            sel = selections[ego, c, -1]
            changes = tuning.changed_settings(sel.config)
            text = ", ".join(f"{k}={v}" for k, v in sorted(changes.items()) if not k.endswith("_diag"))
            noise = " + noise from labels" if sel.config.process_noise_diag is not None else ""
            shipped = "= the shipped default" if _is_shipped(sel) else "differs from the shipped default"
            print(f"  ego {ego:<9} {c:<11} {text or '(AB3DMOT settings)'}{noise} ({shipped})")


def _is_shipped(sel) -> bool:
    from nodes.tracker.core import TrackerConfig

    return sel.config == TrackerConfig.for_category(sel.category, compensated=sel.ego != "none")
