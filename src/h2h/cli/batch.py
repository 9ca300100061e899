"""``h2h batch SOURCES -o OUT``: many sessions -> one LeRobot dataset, on Ray."""

from __future__ import annotations

from pathlib import Path

import typer

from h2h.batch.engine import BatchConfig, run_batch
from h2h.batch.sources import collect_sources
from h2h.cli.export import _parse_hw
from h2h.console import console, print_json, progress
from h2h.errors import ConfigError


def _parse_cpus(items: list[str]) -> dict[str, float]:
    out = {"recover": 1.0}
    for item in items:
        stage, _, n = item.partition("=")
        try:
            out[stage.strip()] = float(n)
        except ValueError:
            raise ConfigError(f"--stage-cpus takes STAGE=CPUS (e.g. recover=2), got {item!r}") from None
    return out


def register(app: typer.Typer) -> None:
    """Add ``h2h batch`` to the top-level app."""

    @app.command("batch")
    def batch(
        sources: list[str] = typer.Argument(
            ..., help="folders of session.yaml files, manifests (.csv/.jsonl), or FORMAT:PATH dataset roots"
        ),
        out_dir: Path = typer.Option(
            ..., "-o", "--out", help="output folder (sessions/, dataset/, batch_report.*)"
        ),
        workers: int | None = typer.Option(
            None, "--workers", min=1, help="CPUs of the embedded Ray (default: all)"
        ),
        address: str | None = typer.Option(
            None, "--address", help="join a running Ray cluster (auto or host:port)"
        ),
        stages: str = typer.Option(
            "recover,retarget,export,report", "--stages", help="convert stages per session, comma separated"
        ),
        stage_cpus: list[str] = typer.Option([], "--stage-cpus", help="STAGE=CPUS Ray resource of a stage"),
        detect_workers: int = typer.Option(
            1, "--detect-workers", min=1, help="detection processes in recover"
        ),
        fps: float | None = typer.Option(None, "--fps", help="output rate of video sessions [Hz]"),
        image_size: str | None = typer.Option(None, "--image-size", help="dataset videos HEIGHTxWIDTH px"),
        retries: int = typer.Option(2, "--retries", min=0, help="Ray retries of a task whose worker died"),
        robot: str = typer.Option(
            "primeu", "--robot", help="Robot NAME|PATH every session is retargeted to."
        ),
        bind_cpus: bool = typer.Option(
            True, "--bind-cpus/--no-bind-cpus",
            help="keep each task to the CPUs it declares (its process bound to that many free CPUs) "
            "where the batch can fill the machine (not with --workers below its CPUs)",
        ),
        as_json: bool = typer.Option(False, "--json", help="print the report summary as JSON"),
    ) -> None:
        """Convert many sessions on Ray into one LeRobot v3.0 dataset.

        Exit code 0: every session landed in the dataset; 4: some did; 1: none did.
        """

        specs = collect_sources(sources)
        cpus = _parse_cpus(stage_cpus)
        cpus.setdefault("recover", float(detect_workers))
        config = BatchConfig(
            stages=tuple(s.strip() for s in stages.split(",") if s.strip()),
            workers=workers,
            address=address,
            stage_cpus=cpus,
            detect_workers=detect_workers,
            max_retries=retries,
            output_fps=fps,
            image_size=_parse_hw(image_size),
            robot=robot,
            bind_cpus=bind_cpus,
        )
        bar = progress()
        task = bar.add_task(f"sessions (0 failed) -> {out_dir}", total=len(specs))

        def note(done: int, total: int, failed: int, outcome: dict) -> None:
            bar.update(task, completed=done, description=f"sessions ({failed} failed)")
            if outcome.get("status") == "failed":
                bar.console.print(f"[red]failed[/] {outcome['id']}: {outcome.get('error')}")

        with bar:
            res = run_batch(specs, out_dir, config, progress=note)
        landed = sum(bool(o.get("merged")) for o in res.outcomes)
        summary = {
            "sessions": len(res.outcomes),
            "landed": landed,
            "failed": [
                {"id": o["id"], "error": o.get("error") or o.get("merge_note")}
                for o in res.outcomes
                if not o.get("merged")
            ],
            "dataset": str(res.dataset) if res.dataset else None,
            "report": str(res.report_html),
            "report_json": str(res.report_json),
            "exit_code": res.exit_code,
        }
        if as_json:
            print_json(summary)
        else:
            console.print(
                f"[bold]{landed} of {len(res.outcomes)} sessions landed[/] in {res.dataset}; "
                f"report {res.report_html}"
            )
            for f in summary["failed"]:
                console.print(f"  not landed: {f['id']}: {f['error']}")
        raise typer.Exit(res.exit_code)
