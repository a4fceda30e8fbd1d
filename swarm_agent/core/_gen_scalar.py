"""Generate :mod:`._kernel_scalar`, the float specialisation of :mod:`.kernel`.

:mod:`.kernel` is written once over a back-end ``xp``. For one robot (the agent's hot path)
every ``xp.where(c, a, b)``, ``xp.maximum(a, b)`` ... is a Python function call, and those
calls cost more than the float arithmetic. This script rewrites the kernel's syntax tree for
floats, mechanically:

* ``xp.where(c, a, b)`` -> ``(a if c else b)``; ``xp.maximum(a, b)`` -> ``(a if a >= b else b)``
  (``minimum`` likewise; through a helper where an argument is not a plain name, so that
  it is evaluated once);
* ``xp.both(a, b)`` -> ``(a and b)``; ``xp.any(c)`` -> ``c``; ``xp.batched`` -> ``False``, and
  the branches it decides are dropped;
* ``xp.cos`` ... -> module-level ``math`` functions; ``xp.exp``, ``xp.invalid``, ``xp.fuzzy``
  -> the helpers below;
* the ``xp`` parameter is removed from every function and call.

The result is checked in (so that it can be read, and cached by an optional compiler) and
``tests/test_kernel.py`` fails when it differs from what this script generates now. Run
``python -m swarm_agent.core._gen_scalar`` after editing :mod:`.kernel`.
"""

from __future__ import annotations

import ast
import sys
from pathlib import Path

__all__ = ["generate", "main"]

SOURCE = Path(__file__).with_name("kernel.py")
TARGET = Path(__file__).with_name("_kernel_scalar.py")
#: Functions of kernel.py carried over (in this order).
FUNCTIONS = ("_slot", "_wrap", "_clip", "_smoothstep", "kernel")
#: ``xp.<name>`` -> a module-level name of the generated file.
RENAMED = {"cos": "_cos", "sin": "_sin", "sqrt": "_sqrt", "atan2": "_atan2", "log": "_log",
           "copysign": "_copysign", "exp": "_exp", "fuzzy": "_fuzzy"}

HEADER = '''"""GENERATED from kernel.py by ``python -m swarm_agent.core._gen_scalar``: do not edit.

The control step of :mod:`.kernel` specialised for one robot on Python floats (see
:mod:`._gen_scalar` for the rewrite rules). ``tests/test_kernel.py`` checks that this file is
up to date and that it agrees with the generic kernel.
"""

# ruff: noqa
# mypy: ignore-errors
from __future__ import annotations

import math
from typing import Any

from .fuzzy import RuleBase
from .kernel import _HALF_PI, _PI, _TWO_PI
from .params import ControllerParams, RobotParams
from .records import KernelOut
from .shapes import ShapeState

_cos = math.cos
_sin = math.sin
_sqrt = math.sqrt
_atan2 = math.atan2
_log = math.log
_copysign = math.copysign
_isfinite = math.isfinite


def _max(a: float, b: float) -> float:
    return a if a >= b else b


def _min(a: float, b: float) -> float:
    return a if a <= b else b


def _exp(x: float) -> float:
    return math.exp(x if x < 700.0 else 700.0)


def _fuzzy(rb: RuleBase, e2: Any, e3: Any, vl: float, vr: float) -> Any:
    return rb.evaluate_scalar_pair(e2, e3, vl, vr)
'''


class _Specialise(ast.NodeTransformer):
    def __init__(self) -> None:
        self.aliases: dict[str, str] = {}  # local name -> xp attribute (``where = xp.where``)

    @staticmethod
    def _is_xp(node: ast.AST) -> bool:
        return isinstance(node, ast.Name) and node.id == "xp"

    def visit_FunctionDef(self, node: ast.FunctionDef) -> ast.AST:
        node.args.args = [a for a in node.args.args if a.arg != "xp"]
        self.generic_visit(node)
        return node

    def visit_If(self, node: ast.If) -> ast.AST | list[ast.stmt]:
        node.test = self.visit(node.test)
        if isinstance(node.test, ast.Constant):  # e.g. ``if xp.batched``: keep one branch only
            kept = node.body if node.test.value else node.orelse
            out: list[ast.stmt] = []
            for stmt in kept:
                r = self.visit(stmt)
                if r is not None:
                    out.extend(r if isinstance(r, list) else [r])
            return out or [ast.Pass()]
        self.generic_visit(node)
        return node

    def visit_Assign(self, node: ast.Assign) -> ast.AST | None:
        """``where, maximum = xp.where, xp.maximum``: remembered as aliases, then dropped."""
        tgt, val = node.targets[0], node.value
        if (len(node.targets) == 1 and isinstance(tgt, ast.Tuple) and isinstance(val, ast.Tuple)
                and all(isinstance(v, ast.Attribute) and self._is_xp(v.value) for v in val.elts)):
            for n, v in zip(tgt.elts, val.elts, strict=True):
                assert isinstance(n, ast.Name)
                assert isinstance(v, ast.Attribute)
                self.aliases[n.id] = v.attr
            return None
        self.generic_visit(node)
        return node

    def visit_Attribute(self, node: ast.Attribute) -> ast.AST:
        if self._is_xp(node.value):
            if node.attr == "batched":
                return ast.Constant(False)
            if node.attr in RENAMED:
                return ast.Name(RENAMED[node.attr], ast.Load())
                raise ValueError(f"xp.{node.attr} is not used as a call the generator knows")
        self.generic_visit(node)
        return node

    @staticmethod
    def _pick(a: ast.expr, b: ast.expr, op: ast.cmpop, helper: str) -> ast.expr:
        """``a if a OP b else b`` for plain names and constants, else the helper (one evaluation each)."""
        def simple(e: ast.expr) -> bool:  # evaluating it twice costs nothing and changes nothing
            if isinstance(e, ast.UnaryOp) and isinstance(e.op, ast.USub):
                e = e.operand
            return isinstance(e, ast.Name | ast.Constant) or (
                isinstance(e, ast.Subscript) and isinstance(e.value, ast.Name)
                and isinstance(e.slice, ast.Constant))
        if simple(a) and simple(b):
            return ast.IfExp(ast.Compare(a, [op], [b]), a, b)
        return ast.Call(ast.Name(helper, ast.Load()), [a, b], [])

    def visit_Call(self, node: ast.Call) -> ast.AST:
        f = node.func
        name = ""
        if isinstance(f, ast.Attribute) and self._is_xp(f.value):
            name = f.attr
        elif isinstance(f, ast.Name) and f.id in self.aliases:
            name = self.aliases[f.id]
        if name:
            args = [self.visit(a) for a in node.args]
            if name == "where":
                return ast.IfExp(args[0], args[1], args[2])
            if name == "maximum":
                return self._pick(args[0], args[1], ast.GtE(), "_max")
            if name == "minimum":
                return self._pick(args[0], args[1], ast.LtE(), "_min")
            if name == "both":
                return ast.BoolOp(ast.And(), [args[0], args[1]])
            if name == "any":
                return args[0]
            if name == "invalid":
                fin = ast.BoolOp(ast.And(), [ast.Call(ast.Name("_isfinite", ast.Load()), [a], [])
                                             for a in args[1:]])
                return ast.BoolOp(ast.Or(), [args[0], ast.UnaryOp(ast.Not(), fin)])
            if name in RENAMED:
                return ast.Call(ast.Name(RENAMED[name], ast.Load()), args, [])
            raise ValueError(f"xp.{name}(...) has no float rewrite")
        if node.args and self._is_xp(node.args[0]):
            node.args = node.args[1:]
        self.generic_visit(node)
        return node

    def visit_Name(self, node: ast.Name) -> ast.AST:
        if node.id == "xp":
            raise ValueError(f"bare 'xp' left at line {node.lineno}")
        return node


def generate(source: str | None = None, functions: tuple[str, ...] = FUNCTIONS) -> str:
    """Source text of ``_kernel_scalar.py`` for the current ``kernel.py`` (or ``source``)."""
    tree = ast.parse(SOURCE.read_text() if source is None else source)
    funcs = {n.name: n for n in tree.body if isinstance(n, ast.FunctionDef)}
    t = _Specialise()
    out = [HEADER]
    for name in functions:
        fn = t.visit(funcs[name])
        ast.fix_missing_locations(fn)
        out.append("\n\n" + ast.unparse(fn) + "\n")
    return "".join(out)


def main(argv: list[str] | None = None) -> int:
    args = sys.argv[1:] if argv is None else argv
    text = generate()
    if "--check" in args:
        if TARGET.read_text() != text:
            print(f"{TARGET.name} is out of date: run python -m swarm_agent.core._gen_scalar")
            return 1
        return 0
    TARGET.write_text(text)
    print(f"wrote {TARGET}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
