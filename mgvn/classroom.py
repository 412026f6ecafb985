"""Student and instructor editions of the chapters, and grading of submitted notebooks.

Conventions (nbgrader's, kept in the chapters' MyST markdown):

- a code cell tagged ``solution`` holds an exercise's answer: the lines between
  ``### BEGIN SOLUTION`` and ``### END SOLUTION`` (the whole cell if it has no
  such markers);
- a code cell tagged ``check`` runs the exercise's checker; it passes when it
  runs without an exception;
- the solution's prose lies between sphinx-exercise's ``{solution-start}`` and
  ``{solution-end}`` directives, or inside a ``{solution}`` directive;
- an exercise is named by the ``:label:`` of the ``{exercise}`` (or
  ``{exercise-start}``) directive before its cells.

:func:`student_notebook` replaces each answer by ``raise NotImplementedError()``,
drops the solution prose (and any untagged code inside a solution) and keeps the
checks; :func:`grade` executes submitted notebooks and reads each check's verdict.
"""

from __future__ import annotations

import copy
import csv
import dataclasses
import os
import re
from pathlib import Path
from typing import Iterable, Sequence

SOLUTION_TAG = "solution"
CHECK_TAG = "check"
BEGIN, END = "### BEGIN SOLUTION", "### END SOLUTION"
CODE_STUB = "# YOUR CODE HERE\nraise NotImplementedError()"
PROSE_STUB = "YOUR ANSWER HERE"
SCHEMA_VERSION = 3  # nbgrader's cell-metadata schema

_FENCE = re.compile(r"^\s*(`{3,}|~{3,}|:{3,})\s*(\{[\w-]+\})?(.*)$")
_EXERCISE_LABEL = re.compile(r"\{exercise(?:-start)?\}[^\n]*\n(?:[ \t]*:[^\n]*\n)*?[ \t]*:label:[ \t]*(\S+)")


def chapters_dir() -> Path:
    """``book/chapters`` of the checkout this mgvn is imported from."""
    return Path(__file__).resolve().parents[1] / "book" / "chapters"


def read_chapter(path: str | os.PathLike):
    """A chapter's MyST markdown (``.md``) or a notebook (``.ipynb``) as an nbformat v4 notebook."""
    import jupytext

    return jupytext.read(str(path))


def _tags(cell) -> list[str]:
    return list(cell.get("metadata", {}).get("tags", []))


def is_solution(cell) -> bool:
    return cell.get("cell_type") == "code" and SOLUTION_TAG in _tags(cell)


def is_check(cell) -> bool:
    if cell.get("cell_type") != "code":
        return False
    return CHECK_TAG in _tags(cell) or bool(cell.get("metadata", {}).get("nbgrader", {}).get("grade"))


def strip_solution_code(source: str) -> str:
    """``source`` with each ``BEGIN``/``END SOLUTION`` region replaced by the stub, at its indentation.

    A source without markers is replaced whole.
    """
    lines = source.splitlines()
    if not any(line.strip() == BEGIN for line in lines):
        return CODE_STUB
    out, inside = [], False
    for line in lines:
        if line.strip() == BEGIN:
            if inside:
                raise ValueError(f"nested {BEGIN!r}")
            inside = True
            indent = line[:len(line) - len(line.lstrip())]
            out += [indent + stub for stub in CODE_STUB.splitlines()]
        elif line.strip() == END:
            if not inside:
                raise ValueError(f"{END!r} without {BEGIN!r}")
            inside = False
        elif not inside:
            out.append(line)
    if inside:
        raise ValueError(f"{BEGIN!r} without {END!r}")
    return "\n".join(out)


def strip_solution_prose(text: str, in_solution: bool = False) -> tuple[str, bool]:
    """Markdown ``text`` without its solution directives and what lies between them.

    ``in_solution`` says whether ``text`` starts inside a ``{solution-start}`` ...
    ``{solution-end}`` span (spans run across cells); returns the kept text and
    that state at its end. Each removed solution leaves ``YOUR ANSWER HERE``.
    """
    out, stack = [], []  # stack of open fences: (character, length, dropped)
    for line in text.splitlines(keepends=True):
        m = _FENCE.match(line)
        if m and stack and m.group(1)[0] == stack[-1][0] and len(m.group(1)) >= stack[-1][1] \
                and not m.group(2) and not m.group(3).strip():
            _, _, dropped = stack.pop()
            if not (dropped or in_solution):
                out.append(line)
            continue
        name = m.group(2) if m else None
        if name == "{solution-start}" and not stack:
            in_solution = True
            out.append(PROSE_STUB + "\n")
        if name == "{solution}" and not in_solution and not any(d for *_, d in stack):
            out.append(PROSE_STUB + "\n")
        if m:
            dropped = name == "{solution}" or bool(stack and stack[-1][2])
            stack.append((m.group(1)[0], len(m.group(1)), dropped))
            if name == "{solution-end}" and not stack[:-1]:
                in_solution = False
                stack[-1] = (*stack[-1][:2], True)
            if not (dropped or in_solution or name == "{solution-end}"):
                out.append(line)
            continue
        if not (in_solution or (stack and stack[-1][2])):
            out.append(line)
    return "".join(out), in_solution


def _exercise_ids(nb) -> list[str | None]:
    """For each cell, the label of the last exercise directive at or before it (``None`` before the first)."""
    label, out = None, []
    for cell in nb.cells:
        if cell.cell_type == "markdown":
            found = _EXERCISE_LABEL.findall(cell.source)
            if found:
                label = found[-1]
        out.append(label)
    return out


def _mark(nb) -> None:
    """Give the solution and check cells nbgrader's metadata, with unique ``grade_id``s."""
    seen: dict[str, int] = {}
    for k, (cell, label) in enumerate(zip(nb.cells, _exercise_ids(nb))):
        solution, check = is_solution(cell), is_check(cell)
        if not (solution or check):
            continue
        base = (label or f"cell-{k}") + ("-solution" if solution else "")
        seen[base] = seen.get(base, 0) + 1
        grade_id = base if seen[base] == 1 else f"{base}-{seen[base]}"
        meta = {"grade": check, "solution": solution, "locked": check, "task": False,
                "grade_id": grade_id, "schema_version": SCHEMA_VERSION}
        if check:
            meta["points"] = 1
        cell.metadata["nbgrader"] = meta


def instructor_notebook(nb):
    """A copy of ``nb`` with nbgrader's metadata on its solution and check cells; the answers stay."""
    nb = copy.deepcopy(nb)
    _mark(nb)
    return nb


def student_notebook(nb):
    """A copy of ``nb`` for a student: answers stubbed, solution prose dropped, checks kept, no outputs."""
    nb = instructor_notebook(nb)
    cells, in_solution = [], False
    for cell in nb.cells:
        if cell.cell_type == "markdown":
            cell.source, in_solution = strip_solution_prose(cell.source, in_solution)
            if cell.source.strip():
                cells.append(cell)
            continue
        if cell.cell_type == "code":
            cell.outputs, cell.execution_count = [], None
            if is_solution(cell):
                cell.source = strip_solution_code(cell.source)
            elif in_solution and not is_check(cell):
                continue  # untagged code inside a solution is part of the answer
        cells.append(cell)
    nb.cells = cells
    return nb


def release(out: str | os.PathLike, chapters: Iterable[str | os.PathLike] | None = None,
            instructor: bool = False) -> list[Path]:
    """Write each chapter as ``OUT/<name>.ipynb``: the student edition, or the instructor's.

    ``chapters`` are ``.md`` or ``.ipynb`` files (default: every chapter of the book).
    """
    import nbformat

    paths = sorted(chapters_dir().glob("*.md")) if chapters is None else [Path(p) for p in chapters]
    if not paths:
        raise ValueError(f"no chapters to release (none in {chapters_dir()}); give them with --chapters")
    for p in paths:
        if not p.is_file():
            raise ValueError(f"{p}: no such chapter")
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    written = []
    for p in paths:
        nb = read_chapter(p)
        nb = instructor_notebook(nb) if instructor else student_notebook(nb)
        nb.metadata.pop("jupytext", None)  # a plain notebook, not paired with the markdown
        target = out / f"{p.stem}.ipynb"
        nbformat.write(nb, str(target))
        written.append(target)
    return written


# ------------------------------------------------------------------ grading

@dataclasses.dataclass(frozen=True)
class Verdict:
    """One check of one student's notebook: ``pass``, ``fail`` (AssertionError), ``error`` or ``not run``."""

    student: str
    notebook: str
    exercise: str
    verdict: str
    message: str = ""


def _check_id(cell, k: int) -> str:
    return cell.get("metadata", {}).get("nbgrader", {}).get("grade_id") or f"cell-{k}"


def grade_notebook(path: str | os.PathLike, student: str = "", timeout: int = 600) -> list[Verdict]:
    """Execute the notebook at ``path`` (errors do not stop it) and read the verdict of each check cell.

    Each cell may run ``timeout`` seconds; a notebook that stops early (a timeout,
    a dead kernel) reports its remaining checks as ``not run``.
    """
    import nbformat
    from nbclient import NotebookClient

    path = Path(path)
    nb = nbformat.read(str(path), as_version=4)
    if not all(c.metadata.get("nbgrader", {}).get("grade_id") for c in nb.cells if is_check(c)):
        _mark(nb)  # a notebook converted from the chapter's markdown, without nbgrader's metadata
    for cell in nb.cells:
        if cell.cell_type == "code":
            cell.outputs, cell.execution_count = [], None
    client = NotebookClient(nb, timeout=timeout, allow_errors=True, kernel_name="python3",
                            resources={"metadata": {"path": str(path.parent)}})
    stopped = ""
    try:
        client.execute()
    except Exception as e:  # the kernel died or a cell ran out of time: keep what ran
        stopped = f"{type(e).__name__}: {' '.join(str(e).split())[:200]}"
    out = []
    for k, cell in enumerate(nb.cells):
        if not is_check(cell):
            continue
        errors = [o for o in cell.get("outputs", []) if o.get("output_type") == "error"]
        if errors:
            e = errors[0]
            first = (e.get("evalue") or "").strip().splitlines()
            verdict = "fail" if e.get("ename") == "AssertionError" else "error"
            out.append(Verdict(student, path.name, _check_id(cell, k), verdict,
                               f"{e.get('ename')}: {first[0] if first else ''}".strip()))
        elif cell.get("execution_count") is None:
            out.append(Verdict(student, path.name, _check_id(cell, k), "not run", stopped))
        else:
            out.append(Verdict(student, path.name, _check_id(cell, k), "pass"))
    return out


def submissions(root: str | os.PathLike) -> list[tuple[str, Path]]:
    """``(student, notebook)`` pairs: each subfolder of ``root`` is a student (notebooks anywhere below it);
    a notebook directly in ``root`` is a student of its own name."""
    root = Path(root)
    if not root.is_dir():
        raise ValueError(f"{root}: not a folder of submissions")
    found = []
    for p in sorted(root.iterdir()):
        if p.is_dir():
            found += [(p.name, nb) for nb in sorted(p.rglob("*.ipynb")) if ".ipynb_checkpoints" not in nb.parts]
        elif p.suffix == ".ipynb":
            found.append((p.stem, p))
    if not found:
        raise ValueError(f"{root}: no notebooks (.ipynb) in it or its subfolders")
    return found


def grade(root: str | os.PathLike, timeout: int = 600, budget: str = "smoke") -> list[Verdict]:
    """Grade every submitted notebook under ``root`` (see :func:`submissions`).

    The kernels run with ``MGVN_BUDGET=budget``: a check needs the chapter's
    cells to run, not its full-size live runs.
    """
    from .budget import get

    get(budget)  # a bad name fails before any kernel starts
    old = os.environ.get("MGVN_BUDGET")
    os.environ["MGVN_BUDGET"] = budget  # the kernels inherit it
    try:
        return [v for student, nb in submissions(root) for v in grade_notebook(nb, student, timeout)]
    finally:
        if old is None:
            os.environ.pop("MGVN_BUDGET", None)
        else:
            os.environ["MGVN_BUDGET"] = old


def write_csv(verdicts: Sequence[Verdict], path: str | os.PathLike) -> None:
    """One row per check: student, notebook, exercise, verdict, message."""
    fields = [f.name for f in dataclasses.fields(Verdict)]
    with open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(fields)
        for v in verdicts:
            w.writerow([getattr(v, name) for name in fields])


def markdown_table(verdicts: Sequence[Verdict]) -> str:
    """One row per student, one column per exercise (``notebook: exercise``), and the number passed."""
    columns = list(dict.fromkeys((v.notebook, v.exercise) for v in verdicts))
    students = list(dict.fromkeys(v.student for v in verdicts))
    cell = {(v.student, v.notebook, v.exercise): v.verdict for v in verdicts}
    head = ["student"] + [f"{Path(nb).stem}: {ex}" for nb, ex in columns] + ["passed"]
    rows = ["| " + " | ".join(head) + " |", "| " + " | ".join("---" for _ in head) + " |"]
    for s in students:
        got = [cell.get((s, nb, ex), "missing") for nb, ex in columns]
        rows.append("| " + " | ".join([s] + got + [f"{got.count('pass')}/{len(got)}"]) + " |")
    return "\n".join(rows) + "\n"
