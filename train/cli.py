"""Shared command-line plumbing for the ``train`` scripts."""

from __future__ import annotations

import argparse
import ast
import dataclasses
import inspect
import signal
import sys
import textwrap
from collections.abc import Callable
from typing import Any

__all__ = ["field_docs", "dataclass_parser", "given_fields", "Interrupts"]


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

    Field docstrings become the help, followed by the default; ``bool`` fields get
    ``--x/--no-x``; ``T | None`` fields take a ``T``; ``list[T]`` and ``tuple[T, ...]``
    fields take one or more ``T``. Parse with ``cls(**vars(parser.parse_args(argv)))``.
    """
    docs = field_docs(cls)
    p = argparse.ArgumentParser(
        prog=prog, description=description, formatter_class=argparse.ArgumentDefaultsHelpFormatter
    )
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


def given_fields(parser: argparse.ArgumentParser, argv: list[str] | None) -> set[str]:
    """The fields whose flags ``argv`` spells out (not left at their defaults).

    :param parser: a parser from :func:`dataclass_parser` (not modified)
    :param argv: the arguments (``None``: ``sys.argv[1:]``)
    """
    import copy

    bare = copy.deepcopy(parser)
    for action in bare._actions:
        action.default = argparse.SUPPRESS
    return set(vars(bare.parse_args(argv)))


class Interrupts:
    """Within ``with Interrupts() as it:``, SIGTERM is raised as ``KeyboardInterrupt`` like
    SIGINT, so a CLI that keeps the finished work on Ctrl-C does the same when a job
    scheduler or ``kill`` stops it. ``it.signum`` is the signal that arrived (``None`` if
    none); :meth:`exit_code` is the conventional 128 + signum. The old handlers are back on
    exit. Use it in CLIs only (the main thread), never in library code.
    """

    SIGNALS = (signal.SIGINT, signal.SIGTERM)

    def __init__(self) -> None:
        self.signum: int | None = None
        self._old: dict[int, object] = {}

    def _handle(self, signum, frame) -> None:
        self.signum = signum
        raise KeyboardInterrupt(f"signal {signal.Signals(signum).name}")

    def __enter__(self) -> Interrupts:
        for s in self.SIGNALS:
            self._old[s] = signal.signal(s, self._handle)
        return self

    def __exit__(self, *exc) -> None:
        for s, old in self._old.items():
            signal.signal(s, old)

    @property
    def name(self) -> str:
        return "" if self.signum is None else signal.Signals(self.signum).name

    def run(self, prog: str, work: Callable[[], Any]) -> tuple[Any, int | None]:
        """``work()`` under the CLIs' error contract: ``(result, None)``; or, after one line on
        stderr, ``(None, 2)`` for a ``ValueError``/``ConnectionError`` (bad input, no cluster)
        and ``(None, 128 + signum)`` for an interrupt before any episode finished. A
        ``RuntimeError`` without a signal is a bug and propagates."""
        try:
            return work(), None
        except (ValueError, ConnectionError) as exc:
            print(f"{prog}: {exc}", file=sys.stderr)
            return None, 2
        except (KeyboardInterrupt, RuntimeError) as exc:
            if self.signum is None and isinstance(exc, RuntimeError):
                raise
            print(f"{prog}: {self.name or 'interrupted'} before any episode finished; "
                  "nothing written", file=sys.stderr)  # fmt: skip
            return None, self.exit_code()

    def exit_code(self) -> int:
        """128 + the signal's number (130 for SIGINT, 143 for SIGTERM); 130 if none was
        recorded (a ``KeyboardInterrupt`` raised otherwise)."""
        return 128 + (self.signum if self.signum is not None else signal.SIGINT)
