"""Student editions hold no solution; grading a release -> answer -> grade round trip gives each check's verdict."""

from __future__ import annotations

import csv
import re
from pathlib import Path

import nbformat
import pytest

from mgvn import classroom, exercises
from mgvn.__main__ import main

HEADER = """---
jupytext:
  text_representation:
    extension: .md
    format_name: myst
    format_version: 0.13
kernelspec:
  display_name: Python 3
  language: python
  name: python3
---
"""

# Two code exercises (SPL, n-step returns) and one answered in prose, in the chapters' conventions.
TINY = HEADER + '''
# A tiny chapter

```{code-cell} ipython3
import numpy as np
from mgvn.exercises import check_n_step_returns, check_spl
```

````{exercise}
:label: ex-spl

Write `my_spl(successes, shortest, taken)`.
````

````{solution-start} ex-spl
:class: dropdown
````

The prose of the SPL solution.

```{code-cell} ipython3
:tags: [solution]
def my_spl(s, l, p):
    ### BEGIN SOLUTION
    s, l, p = (np.asarray(x, dtype=float) for x in (s, l, p))
    return float(np.mean(s * l / np.maximum(np.maximum(p, l), 1e-12)))
    ### END SOLUTION
```

````{solution-end}
````

```{code-cell} ipython3
:tags: [check]
print(check_spl(my_spl))
```

```{exercise} Returns
:label: ex-returns

Write `my_returns(rewards, dones, bootstrap, gamma)`.
```

````{solution-start} ex-returns
:class: dropdown
````

```{code-cell} ipython3
:tags: [solution]
def my_returns(r, d, v, g):
    ### BEGIN SOLUTION
    out, R = np.zeros_like(r, dtype=float), np.asarray(v, dtype=float)
    for t in reversed(range(len(r))):
        R = r[t] + g * R * (1.0 - d[t])
        out[t] = R
    return out
    ### END SOLUTION
```

````{solution-end}
````

```{code-cell} ipython3
:tags: [check]
print(check_n_step_returns(my_returns))
```

```{exercise} Why
:label: ex-why

Why does it work?
```

```{solution} ex-why
:class: dropdown

Because of the prose of the why-solution.

~~~python
code_of_the_why_solution()
~~~
```

The text after the exercises stays.
'''

SECRETS = ("prose of the SPL solution", "np.maximum", "R = r[t] + g", "prose of the why-solution",
           "code_of_the_why_solution", "BEGIN SOLUTION", "END SOLUTION", "{solution")

RIGHT_SPL = "    s, l, p = (np.asarray(x, dtype=float) for x in (s, l, p))\n" \
            "    return float(np.mean(s * l / np.maximum(np.maximum(p, l), 1e-12)))"
# the common mistake: SPL without max(p, l)
WRONG_SPL = "    s, l, p = (np.asarray(x, dtype=float) for x in (s, l, p))\n" \
            "    return float(np.mean(np.where(s > 0, l / np.where(p > 0, p, 1), 0.0)))"
WRONG_RETURNS = "    out, R = np.zeros_like(r, dtype=float), np.asarray(v, dtype=float)\n" \
                "    for t in reversed(range(len(r))):\n" \
                "        R = r[t] + g * R\n" \
                "        out[t] = R\n" \
                "    return out"


def cli(argv, capsys):
    rc = main(argv)
    out, err = capsys.readouterr()
    return rc, out, err


@pytest.fixture
def chapter(tmp_path):
    path = tmp_path / "tiny.md"
    path.write_text(TINY)
    return path


def _released(tmp_path, chapter, capsys, *extra):
    out = tmp_path / "release"
    rc, stdout, err = cli(["classroom", "release", str(out), "--chapters", str(chapter), *extra], capsys)
    assert rc == 0, err
    assert "wrote 1" in stdout
    return nbformat.read(str(out / "tiny.ipynb"), as_version=4)


def _answer(nb, function: str, body: str):
    """Fill the stub of the solution cell that defines ``function`` with ``body``."""
    cell = next(c for c in nb.cells if classroom.is_solution(c) and f"def {function}(" in c.source)
    stub = "\n".join("    " + line for line in classroom.CODE_STUB.splitlines())
    assert stub in cell.source
    cell.source = cell.source.replace(stub, body)


def test_stubbing_keeps_the_code_around_the_region_at_its_indentation():
    src = "def f(x):\n    y = 1\n    ### BEGIN SOLUTION\n    return x + y\n    ### END SOLUTION\n\nprint(f)"
    assert classroom.strip_solution_code(src) == \
        "def f(x):\n    y = 1\n    # YOUR CODE HERE\n    raise NotImplementedError()\n\nprint(f)"
    assert classroom.strip_solution_code("x = 42") == classroom.CODE_STUB
    with pytest.raises(ValueError, match="without"):
        classroom.strip_solution_code("### BEGIN SOLUTION\nx = 1")


def test_solution_prose_is_dropped_across_cells():
    text, inside = classroom.strip_solution_prose("Before.\n\n````{solution-start} ex-a\n:class: dropdown\n````\n\n"
                                                  "The answer.\n")
    assert inside and "Before." in text and "answer" not in text and "solution-start" not in text
    text, inside = classroom.strip_solution_prose("More answer.\n\n````{solution-end}\n````\n\nAfter.\n", inside)
    assert not inside and "After." in text and "answer" not in text and "solution-end" not in text


def test_a_released_notebook_holds_no_solution_and_keeps_its_checks(tmp_path, chapter, capsys):
    nb = _released(tmp_path, chapter, capsys)
    text = "\n".join(c.source for c in nb.cells)
    for secret in SECRETS:
        assert secret not in text, secret
    assert "The text after the exercises stays." in text
    checks = [c for c in nb.cells if classroom.is_check(c)]
    assert [c.source for c in checks] == ["print(check_spl(my_spl))", "print(check_n_step_returns(my_returns))"]
    assert [c.metadata.nbgrader.grade_id for c in checks] == ["ex-spl", "ex-returns"]
    assert all(c.metadata.nbgrader.locked and c.metadata.nbgrader.points == 1 for c in checks)
    stubs = [c for c in nb.cells if classroom.is_solution(c)]
    assert len(stubs) == 2 and all("raise NotImplementedError()" in c.source for c in stubs)
    assert all(c.metadata.nbgrader.solution and not c.metadata.nbgrader.grade for c in stubs)
    assert text.count(classroom.PROSE_STUB) == 3  # one per solution, for the reader's answer


def test_the_instructor_edition_keeps_the_solutions(tmp_path, chapter, capsys):
    nb = _released(tmp_path, chapter, capsys, "--instructor")
    text = "\n".join(c.source for c in nb.cells)
    assert "BEGIN SOLUTION" in text and "prose of the SPL solution" in text
    assert sum(classroom.is_check(c) for c in nb.cells) == 2


def test_release_grade_round_trip(tmp_path, chapter, capsys):
    nb = _released(tmp_path, chapter, capsys)
    subs = tmp_path / "submitted"
    ada = nbformat.from_dict(nb)
    _answer(ada, "my_spl", RIGHT_SPL)
    _answer(ada, "my_returns", WRONG_RETURNS)
    bob = nbformat.from_dict(nb)
    _answer(bob, "my_spl", WRONG_SPL)
    for student, answered in (("ada", ada), ("bob", bob)):
        (subs / student).mkdir(parents=True)
        nbformat.write(answered, str(subs / student / "tiny.ipynb"))

    rc, out, err = cli(["classroom", "grade", str(subs), "--timeout", "120"], capsys)
    assert rc == 0, err
    with open(subs / "grades.csv") as f:
        rows = {(r["student"], r["exercise"]): r for r in csv.DictReader(f)}
    assert {k: r["verdict"] for k, r in rows.items()} == {
        ("ada", "ex-spl"): "pass", ("ada", "ex-returns"): "fail",
        ("bob", "ex-spl"): "fail", ("bob", "ex-returns"): "error"}
    assert rows["ada", "ex-returns"]["message"].startswith("AssertionError: case 0")
    assert rows["bob", "ex-returns"]["message"].startswith("NotImplementedError")
    table = (subs / "grades.md").read_text()
    assert table == out.split("wrote ")[0]
    assert re.search(r"^\| ada \| pass \| fail \| 1/2 \|$", table, re.M)
    assert re.search(r"^\| bob \| fail \| error \| 0/2 \|$", table, re.M)


def test_classroom_errors_are_one_line(tmp_path, capsys):
    rc, _, err = cli(["classroom", "grade", str(tmp_path / "nowhere")], capsys)
    assert rc == 2 and err.startswith("mgvn: error:") and "not a folder" in err and err.count("\n") == 1
    rc, _, err = cli(["classroom", "grade", str(tmp_path)], capsys)
    assert rc == 2 and "no notebooks" in err
    rc, _, err = cli(["classroom", "release", str(tmp_path / "out"), "--chapters", str(tmp_path / "x.md")], capsys)
    assert rc == 2 and "no such chapter" in err
    rc, _, err = cli(["classroom", "grade", str(tmp_path), "--budget", "huge"], capsys)
    assert rc == 2 and "invalid choice" in err


# ---------------------------------------------------------------- the book's own chapters

CHAPTERS = sorted(classroom.chapters_dir().glob("*.md"))
_CALL = re.compile(r"^print\((?:exercises\.)?(check_\w+)\((\w+)\)\)$", re.M)


@pytest.mark.parametrize("path", CHAPTERS, ids=lambda p: p.stem)
def test_every_chapter_releases_without_its_solutions(path):
    instructor = classroom.read_chapter(path)
    student = classroom.student_notebook(instructor)
    text = "\n".join(c.source for c in student.cells)
    assert "BEGIN SOLUTION" not in text and "{solution" not in text
    answers = [c for c in instructor.cells if classroom.is_solution(c)]
    stubs = [c for c in student.cells if classroom.is_solution(c)]
    assert [classroom.strip_solution_code(c.source) for c in answers] == [c.source for c in stubs]
    for c in answers:  # every solution is marked, so the stub hides the answer
        assert "BEGIN SOLUTION" in c.source, c.source[:200]
    checks = [c for c in student.cells if classroom.is_check(c)]
    ids = [c.metadata.nbgrader.grade_id for c in checks]
    assert len(set(ids)) == len(ids) and all(i.startswith("ex-") for i in ids)


def _answer_before(cells, k):
    """The last solution cell before cell ``k``."""
    return next(c for c in reversed(cells[:k]) if classroom.is_solution(c))


def _chapter_imports(cells) -> dict:
    """A namespace holding what the chapter's import lines bring in (its code cells' ``import`` lines only)."""
    namespace: dict = {}
    lines = [line for c in cells if c.cell_type == "code" for line in c.source.splitlines()
             if line.startswith(("import ", "from ")) and "(" not in line]
    exec("\n".join(lines), namespace)
    return namespace


@pytest.mark.parametrize("path", [p for p in CHAPTERS if "check_" in p.read_text()], ids=lambda p: p.stem)
def test_no_placeholder_passes_its_checker(path):
    """Each released ``print(check_x(fn))`` fails on the student's stub of ``fn``."""
    student = classroom.student_notebook(classroom.read_chapter(path))
    called = 0
    for k, cell in enumerate(student.cells):
        m = _CALL.search(cell.source) if classroom.is_check(cell) else None
        if not m:
            continue
        checker, fn = m.groups()
        stub = next((c for c in student.cells if classroom.is_solution(c) and f"def {fn}(" in c.source), None)
        if stub is None:  # a value answer: its released cell raises before the value exists
            stub = _answer_before(student.cells, k)
            namespace = _chapter_imports(student.cells)
            with pytest.raises(NotImplementedError):
                exec(stub.source, namespace)
            assert fn not in namespace
            called += 1
            continue
        namespace: dict = {}
        try:
            exec(stub.source, namespace)
        except NotImplementedError:  # a stubbed answer at the cell's top level, after the def
            pass
        with pytest.raises((NotImplementedError, AssertionError)):
            getattr(exercises, checker)(namespace[fn])
        called += 1
    assert called >= 1


@pytest.mark.parametrize("path", [p for p in CHAPTERS if "check_" in p.read_text()], ids=lambda p: p.stem)
def test_every_function_solution_passes_its_checker(path):
    """The instructor's answer to each ``print(check_x(fn))`` passes (the book build runs them all in place)."""
    import numpy as np
    import torch

    nb = classroom.read_chapter(path)
    called = 0
    for k, cell in enumerate(nb.cells):
        m = _CALL.search(cell.source) if classroom.is_check(cell) else None
        if not m:
            continue
        checker, fn = m.groups()
        answer = next((c for c in nb.cells if classroom.is_solution(c) and f"def {fn}(" in c.source), None)
        if answer is None:  # a value answer (e.g. a list of names), computed with the chapter's imports
            answer = _answer_before(nb.cells, k)
            namespace = _chapter_imports(nb.cells)
            exec(answer.source, namespace)
            assert isinstance(getattr(exercises, checker)(namespace[fn]), str)  # a checker raises on a wrong answer
            called += 1
            continue
        namespace: dict = {"np": np, "torch": torch}
        exec(answer.source, namespace)
        assert "agree" in getattr(exercises, checker)(namespace[fn])
        called += 1
    assert called >= 1


BOOK_CONFIG = """title: tiny
execute:
  execute_notebooks: force
  allow_errors: false
parse:
  myst_enable_extensions: [dollarmath, amsmath, colon_fence]
sphinx:
  extra_extensions: [sphinx_exercise]
  config:
    nb_execution_raise_on_error: true
"""


def test_a_book_build_runs_the_solutions_inside_collapsed_dropdowns(tmp_path):
    """The conventions build with warnings as errors; solutions sit in dropdowns, and the checks' output shows."""
    import shutil
    import subprocess
    import sys

    exe = Path(sys.executable).with_name("jupyter-book")
    if not exe.exists():
        pytest.skip("no jupyter-book in this environment")
    book = tmp_path / "book"
    book.mkdir()
    (book / "tiny.md").write_text(TINY)
    (book / "_config.yml").write_text(BOOK_CONFIG)
    (book / "_toc.yml").write_text("format: jb-book\nroot: tiny\n")
    proc = subprocess.run([str(exe), "build", str(book), "-W", "--keep-going"], capture_output=True, text=True,
                          timeout=600)
    assert proc.returncode == 0, (proc.stdout + proc.stderr)[-3000:]
    page = (book / "_build" / "html" / "tiny.html").read_text()
    assert page.count('class="solution dropdown') == 3
    first_solution = page.index('class="solution dropdown')
    assert first_solution < page.index("BEGIN SOLUTION") < page.index("SPL: all")  # the answer runs, in its dropdown
    assert "n-step returns: all" in page and "Traceback" not in page
    shutil.rmtree(book / "_build")
