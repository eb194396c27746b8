"""Shared command-line plumbing for the ``train`` scripts."""

from __future__ import annotations

import argparse
import ast
import contextlib
import dataclasses
import inspect
import re
import signal
import sys
import textwrap
import threading
import types
import typing
from collections.abc import Callable, Iterator, Sequence
from typing import Any, TypeVar

__all__ = ["field_docs", "plain_text", "dataclass_parser", "parse_into", "given_fields",
           "Interrupts", "deferred_signals", "RULES", "check_rule"]  # fmt: skip

T = TypeVar("T")

#: the safety layers a shielded ``train`` CLI runs (``--rule``): ``law``, the paper's eqs.
#: (2)-(5) (:class:`shields.AvoidanceShield`), and ``crowd``, the crowd rule for any N
#: (:class:`shields.CrowdShield`, ``docs/crowds.md``); the names of ``shields.vec_env.RULES``,
#: spelled here so that parsing a command line does not import stable-baselines3
RULES = ("law", "crowd")


def check_rule(rule: Any, *, flag: str = "--rule") -> None:
    """Refuse a ``--rule`` value that is not one of :data:`RULES` (a ``ValueError`` naming the
    flag and the value)."""
    if not (isinstance(rule, str) and rule in RULES):
        raise ValueError(f"{flag} must be one of {', '.join(RULES)}, got {rule!r}")


def field_docs(cls: type) -> dict[str, str]:
    """Each dataclass field's docstring (the string literal after it), for ``--help``; a
    subclass sees its bases' fields' docstrings too."""
    docs = {}
    for klass in reversed(cls.__mro__):
        if not dataclasses.is_dataclass(klass):
            continue
        body = ast.parse(textwrap.dedent(inspect.getsource(klass))).body[0].body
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


_ROLE = re.compile(r":[a-z]+:`~?([^`]+)`")  # :func:`x`, :class:`~a.b`
_LITERAL = re.compile(r"``([^`]+)``|`([^`]+)`")


def plain_text(doc: str) -> str:
    """A docstring's first paragraph as one line of plain text, for ``--help``: reST roles
    and literals (``:func:`x```, ````x````) become their text, line breaks spaces."""
    first = textwrap.dedent(doc or "").strip().split("\n\n")[0]
    text = _LITERAL.sub(lambda m: m.group(1) or m.group(2), _ROLE.sub(r"\1", first))
    return " ".join(text.split())


class _StoreTuple(argparse.Action):
    """``nargs="+"`` into a tuple (a ``tuple[T, ...]`` field gets a tuple, not a list)."""

    def __call__(self, parser, namespace, values, option_string=None) -> None:
        setattr(namespace, self.dest, tuple(values))


def dataclass_parser(cls: type, *, prog: str, description: str) -> argparse.ArgumentParser:
    """An ``ArgumentParser`` with one ``--flag`` per field of the ``Args`` dataclass ``cls``.

    Each field needs a docstring: it becomes the help, followed by the default. The field's
    type makes the flag:

    - ``bool``: ``--x`` and ``--no-x``;
    - ``T | None``: takes a ``T`` (``None``, the usual default, when not given);
    - ``Literal[a, b, ...]``: one of those values;
    - ``list[T]``, ``tuple[T, ...]``: one or more ``T`` (a list or a tuple);
    - ``int``, ``float``, ``str``, ``Path``, any ``T(str)``: one value.

    ``description`` may be a module's docstring: its first paragraph becomes the text
    (:func:`plain_text`), and each field's help is made plain the same way.
    ``dataclasses.field(metadata=...)`` adds ``"const"`` (the value may be left out:
    ``--x`` alone gives ``const``), ``"metavar"`` (the value's name in ``--help``) and
    ``"aliases"`` (more flag names for the field, e.g. ``("progress",)``: ``--progress``
    and, for a bool, ``--no-progress``). The
    flags of fields inherited from a base (such as :class:`train.ray_cluster.RayArgs`) come
    after the class's own. Parse with :func:`parse_into`.
    """
    docs = field_docs(cls)
    hints = typing.get_type_hints(cls)
    p = argparse.ArgumentParser(
        prog=prog,
        description=plain_text(description),
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    inherited = {f.name for base in cls.__mro__[1:] if dataclasses.is_dataclass(base)
                 for f in dataclasses.fields(base)}  # fmt: skip
    for f in sorted(dataclasses.fields(cls), key=lambda f: f.name in inherited):
        if not docs.get(f.name):
            raise TypeError(f"{cls.__qualname__}.{f.name} has no docstring (its --help)")
        flag = "--" + f.name.replace("_", "-")
        default = f.default if f.default is not dataclasses.MISSING else f.default_factory()
        kind = hints[f.name]
        options = typing.get_args(kind)
        if typing.get_origin(kind) in (typing.Union, types.UnionType) and type(None) in options:
            (kind,) = (o for o in options if o is not type(None))
        origin = typing.get_origin(kind)
        kw: dict[str, Any] = {
            "default": default,
            "help": plain_text(docs[f.name]).replace("%", "%%"),
        }
        if kind is bool:
            kw["action"] = argparse.BooleanOptionalAction
        elif origin is typing.Literal:
            kw["choices"] = typing.get_args(kind)
            kw["type"] = type(kw["choices"][0])
        elif origin in (list, tuple):
            kw["type"] = typing.get_args(kind)[0]
            kw["nargs"] = "+"
            if origin is tuple:
                kw["action"] = _StoreTuple
        else:
            kw["type"] = kind
        if "const" in f.metadata:
            kw.update(nargs="?", const=f.metadata["const"])
        if "metavar" in f.metadata:
            kw["metavar"] = f.metadata["metavar"]
        aliases = ["--" + a.replace("_", "-") for a in f.metadata.get("aliases", ())]
        kw["dest"] = f.name
        p.add_argument(flag, *aliases, **kw)
    return p


def parse_into(cls: type[T], parser: argparse.ArgumentParser, argv: Sequence[str] | None) -> T:
    """``cls`` from the command line ``argv`` (``None``: ``sys.argv[1:]``), parsed by
    ``parser`` (from :func:`dataclass_parser`); a ``ValueError`` of ``cls``'s own checks
    (``__post_init__``) exits like argparse's errors: the usage, the message, status 2."""
    ns = parser.parse_args(argv)
    try:
        return cls(**vars(ns))
    except ValueError as exc:
        parser.error(str(exc))
        raise  # unreachable: parser.error exits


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

    def run_partial(
        self,
        prog: str,
        work: Callable[[], Any],
        status: Callable[[], str],
        fatal: tuple[type[BaseException], ...] = (),
    ) -> tuple[Any, int | None]:
        """``work()`` under the run-writing CLIs' contract (``train.demo``, ``train.n_agents``):
        ``(result, None)``; or, after one line on stderr, ``(None, 2)`` for a ``ValueError``,
        ``(None, 1)`` for one of ``fatal`` (a stage that failed), and ``(None, 128 + signum)``
        for an interrupt, whose line reads ``PARTIAL, status()`` (what was kept)."""
        try:
            return work(), None
        except ValueError as exc:
            print(f"{prog}: {exc}", file=sys.stderr)
            return None, 2
        except fatal as exc:
            print(f"{prog}: {exc}", file=sys.stderr)
            return None, 1
        except KeyboardInterrupt:
            print(f"{prog}: {self.name or 'interrupted'}: PARTIAL, {status()}", file=sys.stderr)
            return None, self.exit_code()

    def exit_code(self) -> int:
        """128 + the signal's number (130 for SIGINT, 143 for SIGTERM); 130 if none was
        recorded (a ``KeyboardInterrupt`` raised otherwise)."""
        return 128 + (self.signum if self.signum is not None else signal.SIGINT)


@contextlib.contextmanager
def deferred_signals(signals: Sequence[int] = Interrupts.SIGNALS) -> Iterator[None]:
    """Hold ``signals`` (SIGINT, SIGTERM) while the block runs and deliver them, to the
    handlers in place before, when it ends: for a step that must not be cut in two, such as
    starting a child process and recording it (so that a signal never leaves it unknown
    and running). Outside the main thread it does nothing (handlers belong to that thread).
    """
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    held: list[int] = []
    old = {s: signal.signal(s, lambda signum, frame: held.append(signum)) for s in signals}
    try:
        yield
    finally:
        for s, handler in old.items():
            signal.signal(s, handler)
        for signum in dict.fromkeys(held):
            signal.raise_signal(signum)
