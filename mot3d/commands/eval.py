"""`mot3d eval`: KITTI 3D MOT evaluation (CLEAR MOT + sAMOTA / AMOTA / AMOTP) of tracking results."""

from __future__ import annotations

import time


def add_parser(sub) -> None:
    p = sub.add_parser(
        "eval",
        help="evaluate KITTI tracking results (sAMOTA, AMOTA, AMOTP, CLEAR MOT)",
        description="Evaluate RESULTS/SSSS.txt (KITTI tracking result format) against DATA/label_02/SSSS.txt, "
        "as the AB3DMOT KITTI 3D MOT evaluation does (--mode reference: exactly, flaws included).",
    )
    p.add_argument("--data", required=True, help="dataset folder (label_02/, seqmap.txt or reference/seqmap.train.txt)")
    p.add_argument("--results", required=True, help="folder of SSSS.txt result files (all categories in one file)")
    p.add_argument(
        "--seqs", default=None, help="comma-separated sequences (default: those of the seqmap, else all in label_02/)"
    )
    p.add_argument(
        "--categories", default="Car,Pedestrian,Cyclist", help="comma-separated (default: Car,Pedestrian,Cyclist)"
    )
    p.add_argument(
        "--iou",
        default="3d",
        choices=["3d", "2d"],
        help="3D IoU of the boxes or IoU of the 2D image boxes (default: 3d)",
    )
    p.add_argument(
        "--threshold", type=float, default=None, help="minimum IoU of a match (default: 0.25 for 3d, 0.5 for 2d)"
    )
    p.add_argument(
        "--mode",
        default="default",
        choices=["default", "reference"],
        help="default (flaws fixed) or reference (AB3DMOT-exact)",
    )
    p.add_argument(
        "--json", default=None, metavar="OUT.json", help="write the metrics per class (keys car, pedestrian, cyclist)"
    )
    p.add_argument(
        "--plots",
        default=None,
        metavar="DIR",
        help="write PNG curves of MOTA, sMOTA, MOTP, precision, FP, FN against recall, and one summary figure per class",
    )
    p.set_defaults(func=run)


def run(args) -> int:
    wall = time.perf_counter()
    from rich.console import Console
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn
    from rich.table import Table

    from nodes.evaluator.config import EvalConfig
    from nodes.evaluator.offline import evaluate_kitti
    from nodes.evaluator.report import TABLE_COUNTS, TABLE_FRACTIONS, format_value, table_rows, write_json, write_plots
    from pipeline.errors import InputError
    from pipeline.formats.dataset import parse_categories
    from pipeline.formats.text import check_output_file, check_output_folder

    try:
        config = EvalConfig.from_mode(args.mode, args.iou, args.threshold)
    except ValueError as exc:
        raise InputError(str(exc)) from None
    if args.json:
        check_output_file(args.json, "--json")
    if args.plots:
        check_output_folder(args.plots, "--plots")
    categories = [c.lower() for c in parse_categories(args.categories)]
    console = Console(stderr=True)
    columns = (TextColumn("evaluating {task.fields[seq]}"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn())
    with Progress(*columns, console=console, transient=True) as progress:
        task = progress.add_task("eval", total=None, seq="")

        def advance(seq, done, total):
            progress.update(task, completed=done, total=total, seq=seq)

        evaluation = evaluate_kitti(args.data, args.results, args.seqs, categories, config, advance)

    setting = f"{args.iou.upper()} IoU >= {config.min_overlap:g}"
    table = Table(title=f"KITTI 3D MOT evaluation, {setting}, {config.mode} mode (fractions in %)")
    table.add_column("class", no_wrap=True)
    for key in TABLE_FRACTIONS + TABLE_COUNTS:
        table.add_column(key, justify="right")
    for name, values in table_rows(evaluation):
        table.add_row(name, *[format_value(k, v) for k, v in zip(TABLE_FRACTIONS + TABLE_COUNTS, values)])
    out = Console()
    out.width = max(out.width, 100)
    out.print(table)
    skipped = [c for c in categories if c not in evaluation.metrics]
    if skipped:
        print(f"no result tracks for {', '.join(skipped)}: left out (as the reference script does)")
    if args.json:
        write_json(evaluation, args.json)
        print(f"metrics -> {args.json}")
    if args.plots:
        paths = write_plots(evaluation, args.plots, f"{args.iou}_{config.min_overlap:g}")
        print(f"{len(paths)} plots -> {args.plots}")
    print(f"wall {time.perf_counter() - wall:.2f} s")
    return 0
