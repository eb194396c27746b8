"""Shared command-line plumbing for the ``train`` scripts."""

from __future__ import annotations

import argparse
import ast
import dataclasses
import inspect
import textwrap

__all__ = ["field_docs", "dataclass_parser"]


def field_docs(cls: type) -> dict[str, str]:
    """Each dataclass field's docstring (the string literal after it), for ``--help``."""
    body = ast.parse(textwrap.dedent(inspect.getsource(cls))).body[0].body
    docs = {}
    for node, nxt in zip(body, body[1:], strict=False):
        if (
            isinstance(node, ast.AnnAssign)
            and isinstance(node.target, ast.Name)
            and isinstance(nxt, ast.Expr)
            and isinstance(nxt.value, ast.Constant)
            and isinstance(nxt.value.value, str)
        ):
            docs[node.target.id] = " ".join(nxt.value.value.split())
    return docs


_SCALARS = {"int": int, "float": float, "str": str}


def dataclass_parser(cls: type, *, prog: str, description: str) -> argparse.ArgumentParser:
    """An ``ArgumentParser`` with one ``--flag`` per field of the ``Args`` dataclass ``cls``.

    Field docstrings become the help; ``bool`` fields get ``--x/--no-x``; ``T | None``
    fields take a ``T``; ``list[T]`` and ``tuple[T, ...]`` fields take one or more ``T``.
    Parse with ``cls(**vars(parser.parse_args(argv)))``.
    """
    docs = field_docs(cls)
    p = argparse.ArgumentParser(prog=prog, description=description)
    for f in dataclasses.fields(cls):
        flag = "--" + f.name.replace("_", "-")
        default = f.default if f.default is not dataclasses.MISSING else f.default_factory()
        doc = docs.get(f.name, "")
        kind = str(f.type).replace(" | None", "")
        if kind == "bool":
            p.add_argument(flag, default=default, action=argparse.BooleanOptionalAction, help=doc)
        elif kind.startswith(("list[", "tuple[")):
            item = _SCALARS[kind.split("[", 1)[1].split(",")[0].rstrip("]").strip()]
            p.add_argument(flag, type=item, nargs="+", default=default, help=doc)
        else:
            p.add_argument(flag, type=_SCALARS[kind], default=default, help=doc)
    return p
