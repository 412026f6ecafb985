"""Execution time of every chapter of the book at one budget, each in a fresh kernel, one after another.

Each chapter (``book/_toc.yml`` order) is converted with jupytext and executed with
nbclient in a kernel of this venv, as ``jupyter-execute`` does (the README's "One
chapter, headless"), with ``MGVN_BUDGET`` set and the progress bars off. Timed from
the kernel's start to its last cell. The rooms are built (or read from the scene
cache) before the first chapter, so no chapter is charged for a first render.

    python benchmarks/bench_chapters.py --budget smoke [--chapters 01_task_and_world ...] [--save DIR]

Writes ``benchmarks/results/chapters-<budget>.json`` with the seconds per chapter,
the total and the provenance. Run it on an otherwise idle machine.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path

import jupytext
import nbclient
import nbformat

ROOT = Path(__file__).resolve().parent.parent
BOOK = ROOT / "book"


def chapters() -> list[str]:
    """The chapters and appendices in the table of contents' order (names without ``.md``)."""
    import yaml

    toc = yaml.safe_load((BOOK / "_toc.yml").read_text())
    return [Path(c["file"]).name for part in toc["parts"] for c in part["chapters"]]


def run_chapter(name: str, budget: str, timeout: int, save_dir: Path | None = None) -> dict:
    nb = jupytext.read(BOOK / "chapters" / f"{name}.md")
    os.environ.update(MGVN_BUDGET=budget, MGVN_PROGRESS="0")  # the kernel inherits this process's environment
    client = nbclient.NotebookClient(nb, timeout=timeout, kernel_name="python3", record_timing=True,
                                     resources={"metadata": {"path": str(BOOK / "chapters")}})
    t0 = time.perf_counter()
    error = None
    try:
        client.execute()
    except Exception as e:  # noqa: BLE001 - a failing chapter is reported, the others still run
        error = f"{type(e).__name__}: {str(e)[-500:]}"
    seconds = time.perf_counter() - t0
    if save_dir is not None:  # the executed notebook, outputs included (also when a cell failed)
        save_dir.mkdir(parents=True, exist_ok=True)
        nbformat.write(nb, save_dir / f"{name}.ipynb")
    printed = [o.get("text", "") for c in nb.cells for o in c.get("outputs", []) if o.get("output_type") == "stream"]
    budget_line = next((line for text in printed for line in text.splitlines() if "MGVN_BUDGET=" in line), None)
    has_code = any(c.cell_type == "code" for c in nb.cells)  # a chapter of prose only reads no budget
    if error is None and has_code and (budget_line is None or f"MGVN_BUDGET={budget}:" not in budget_line):
        error = f"the chapter did not report running at MGVN_BUDGET={budget} (it printed {budget_line!r})"
    return {"chapter": name, "seconds": seconds, "cells": len(nb.cells), "budget_printed": budget_line,
            "slowest_cells": _slowest_cells(nb), "error": error}


def _slowest_cells(nb, n: int = 3) -> list[dict]:
    """The ``n`` code cells that ran longest (nbclient's timing metadata): seconds and first line."""
    from datetime import datetime

    timed = []
    for i, c in enumerate(nb.cells):
        t = c.get("metadata", {}).get("execution", {})
        start, end = t.get("iopub.execute_input"), t.get("shell.execute_reply")
        if c.cell_type == "code" and start and end:
            secs = (datetime.fromisoformat(end.replace("Z", "+00:00"))
                    - datetime.fromisoformat(start.replace("Z", "+00:00"))).total_seconds()
            timed.append({"cell": i, "seconds": secs, "first_line": c.source.splitlines()[0] if c.source else ""})
    return sorted(timed, key=lambda x: -x["seconds"])[:n]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--budget", required=True, choices=("smoke", "book", "full"))
    ap.add_argument("--chapters", nargs="+", help="names as in book/_toc.yml (default: all)")
    ap.add_argument("--timeout", type=int, default=1800, help="seconds per cell")
    ap.add_argument("--out", help="default: benchmarks/results/chapters-<budget>.json")
    ap.add_argument("--save", metavar="DIR", help="also write each executed notebook to DIR (outside book/)")
    a = ap.parse_args(argv)
    names = a.chapters or chapters()
    unknown = sorted(set(names) - set(chapters()))
    if unknown:
        ap.error(f"unknown chapter(s) {unknown}; choose from {chapters()}")
    from mgvn.runs import provenance
    from mgvn.scenes.graph import load_scene
    from mgvn.scenes.spec import CATEGORIES

    t0 = time.perf_counter()
    for category in CATEGORIES:  # the scene cache, filled before the clock of any chapter starts
        load_scene(category, 0)
    warm = time.perf_counter() - t0
    out = Path(a.out) if a.out else ROOT / "benchmarks" / "results" / f"chapters-{a.budget}.json"
    out.parent.mkdir(parents=True, exist_ok=True)
    rows = []
    for name in names:
        row = run_chapter(name, a.budget, a.timeout, Path(a.save) if a.save else None)
        rows.append(row)
        print(f"{name}: {row['seconds']:.0f} s" + (f"  FAILED {row['error']}" if row["error"] else ""), flush=True)
        result = {"budget": a.budget, "chapters": rows, "total_s": sum(r["seconds"] for r in rows),
                  "complete": len(rows) == len(names), "scene_cache_warm_up_s": warm,
                  "loadavg_after": list(os.getloadavg()), "provenance": provenance()}
        with tempfile.NamedTemporaryFile("w", dir=out.parent, suffix=".tmp", delete=False) as f:
            json.dump(result, f, indent=1)  # after every chapter: an interrupted run keeps what it measured
        Path(f.name).replace(out)
    print(f"total {result['total_s'] / 60:.1f} min -> {out}")
    return 1 if any(r["error"] for r in rows) else 0


if __name__ == "__main__":
    sys.exit(main())
