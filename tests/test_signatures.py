"""No function in the package takes more than 15 parameters (issue 17).

A long parameter list is state travelling by position: the same list written
again at each call, and a meaning that lives in the order. Related values go
in one small record instead (``render.decorations.Fleet``, ``sweeps.executors.Execution``).
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

import auvform_mj

#: The most parameters a function may take: positional-only, positional and keyword-only, ``self`` included.
MOST = 15
PACKAGE = Path(auvform_mj.__file__).parent


def parameters(fn: ast.FunctionDef | ast.AsyncFunctionDef | ast.Lambda) -> int:
    """The parameters a function declares (``*args`` and ``**kwargs`` not counted)."""
    a = fn.args
    return len(a.posonlyargs) + len(a.args) + len(a.kwonlyargs)


def offenders(root: Path, most: int = MOST) -> list[str]:
    """``path:line name (count)`` of each function under ``root`` taking more than ``most`` parameters."""
    out = []
    for path in sorted(root.rglob("*.py")):
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"), filename=str(path))):
            if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef | ast.Lambda):
                n = parameters(node)
                if n > most:
                    name = getattr(node, "name", "<lambda>")
                    out.append(f"{path.relative_to(root.parent)}:{node.lineno} {name} ({n})")
    return out


def test_the_count_sees_every_kind_of_parameter(tmp_path):
    """A check that cannot fail is no check: 16 parameters of each kind are caught, 15 pass."""
    src = {
        "positional.py": "def f(self, " + ", ".join(f"a{i}" for i in range(15)) + "): pass\n",
        "keyword.py": "def f(a, *, " + ", ".join(f"k{i}" for i in range(15)) + "): pass\n",
        "posonly.py": "def f("
        + ", ".join(f"p{i}" for i in range(8))
        + ", /, "
        + ", ".join(f"q{i}" for i in range(8))
        + "): pass\n",
        "method.py": "class C:\n    async def m(self, " + ", ".join(f"a{i}" for i in range(15)) + "): pass\n",
        "fifteen.py": "def f(" + ", ".join(f"a{i}" for i in range(15)) + ", *args, **kw): pass\n",
    }
    pkg = tmp_path / "pkg"
    pkg.mkdir()
    for name, text in src.items():
        (pkg / name).write_text(text)
    found = offenders(pkg)
    assert [f.split(":")[0] for f in found] == [
        f"pkg/{n}" for n in ("keyword.py", "method.py", "positional.py", "posonly.py")
    ]
    assert all(f.endswith("(16)") for f in found)


@pytest.mark.parametrize("sub", ["outputs", "sweeps"])
def test_the_subpackages_brought_under_the_limit_stay_there(sub):
    """``Decorations.__init__`` took 20 and ``sweep`` 17 (issue 17); the whole-package test below
    covers them too."""
    found = [f for f in offenders(PACKAGE) if f.startswith(f"auvform_mj/{sub}/")]
    assert not found, "\n".join(found)


def test_no_function_takes_more_than_15_parameters():
    found = offenders(PACKAGE)
    assert not found, f"{len(found)} functions take more than {MOST} parameters:\n" + "\n".join(found)
