"""``encircle sweep``: many seeded runs of one scenario, as tasks on Dask distributed."""

from __future__ import annotations

from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import Any

import click

from encircle.cli._common import json_option, out_dir_option, print_json, progress, scheduler_option


def _bar(it: Iterable[Any], total: int, desc: str) -> Iterator[Any]:
    return progress(it, total=total, desc=desc)


@click.command("sweep")
@click.argument("spec_file", type=click.Path(dir_okay=False, path_type=Path))
@scheduler_option()
@click.option(
    "--workers",
    type=click.IntRange(1, 4096),
    default=None,
    help="Worker processes of the LocalCluster [default: one per core]; with --scheduler, "
    "wait until that many workers are connected.",
)
@click.option(
    "--local",
    "in_process",
    is_flag=True,
    help="Run every task in this process, without Dask (tiny sweeps).",
)
@out_dir_option(None, "Output directory [default: <spec name>-sweep]; rerunning into it resumes.")
@click.option("--retry-failed", is_flag=True, help="Run failed runs again when resuming.")
@click.option("--no-plots", is_flag=True, help="Skip the PNG plots.")
@json_option("Print the report as JSON.")
def sweep_cmd(
    spec_file: Path,
    scheduler: str | None,
    workers: int | None,
    in_process: bool,
    out_dir: Path | None,
    retry_failed: bool,
    no_plots: bool,
    as_json: bool,
) -> None:
    """Run a parameter sweep (a TOML spec: base scenario, [vary] grid, seeds, metrics).

    Writes table.parquet and table.csv (one row per run: parameters, metrics, status and
    error), summary.json / summary.csv (per cell: mean, 95 % CI, min, max) and one
    plot_<metric>.png per metric.  Runs already in the output directory are skipped.
    """
    from encircle.sweep import load_spec, sweep

    if in_process and scheduler is not None:
        raise click.UsageError("--local and --scheduler exclude each other")
    if scheduler is not None and not scheduler.startswith(("tcp://", "tls://", "inproc://")):
        raise click.BadParameter(
            f"expected tcp://HOST:PORT, got {scheduler!r}", param_hint="--scheduler"
        )
    from encircle._io import Output, check_outputs

    out = out_dir if out_dir is not None else Path(f"{spec_file.stem}-sweep")
    names = ("table.parquet", "table.csv", "summary.json", "summary.csv")
    check_outputs([Output("--out", out, "dir", names)], [("SPEC_FILE", spec_file)])
    spec = load_spec(spec_file)
    report = sweep(
        spec,
        out,
        engine="local" if in_process else "dask",
        scheduler=scheduler,
        workers=workers,
        progress=_bar,
        retry_failed=retry_failed,
        plots=not no_plots,
    )
    if as_json:
        print_json(report)
        return
    click.echo(
        f"{spec.name}: {report['runs']} runs in {report['cells']} cells "
        f"({report['ran']} run now, {report['skipped']} already done, "
        f"{report['failed']} failed) on {report['engine']} in {report['wall_s']:.1f} s"
    )
    for err in report["errors"]:
        click.echo(f"  failed: {err}")
    click.echo(f"  table {report['table']} (and {Path(report['csv']).name})")
    click.echo(f"  summary {report['summary_csv']}")
    if report["plots"]:
        click.echo(f"  plots {', '.join(Path(p).name for p in report['plots'])}")


def register(main: click.Group, reproduce: click.Group) -> None:
    """Add ``sweep``."""
    main.add_command(sweep_cmd)
