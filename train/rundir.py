"""What every run-writing CLI of ``train`` shares about its output: one process at a time
(:class:`RunLock`), the ``--out`` / ``--resume`` / ``--overwrite`` rules
(:func:`check_out`, :func:`remove_outputs`, :func:`resumed_args`) and a results record that
says what is still missing while the run is under way (:class:`PartialRecord`).

The rules of ``train.n_agents`` and ``train.demo`` (``train.ppo``'s, which it checks itself:
there any file but the lock counts as an earlier run's):

- a fresh run refuses an ``--out`` that holds an earlier run's outputs, unless
  ``--overwrite``, which first deletes those outputs (and only those: a symlink among them
  is removed, never followed);
- ``--resume`` continues the run in ``--out`` with its own recorded settings; a flag given
  with a value that contradicts them is refused, except the few that may change;
- ``--resume`` and ``--overwrite`` exclude each other;
- while the run writes into ``--out`` it holds ``--out/.colav.lock`` (:class:`RunLock`), so a
  second process on the same ``--out`` is refused; a lock whose process is gone (a crash, a
  ``kill -9``) is taken over, with a note on stderr.

A CLI that writes results files rather than a directory (``train.compare_shields``) holds
``FILE.lock`` beside its first output instead (:meth:`RunLock.for_file`).
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import secrets
import shutil
import socket
import sys
import time
import types
import typing
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

from colav_env.atomic import atomic_write_json

__all__ = [
    "LOCK_NAME",
    "RunLock",
    "check_out",
    "earlier_outputs",
    "remove_outputs",
    "resumed_args",
    "read_record",
    "training_problem",
    "PartialRecord",
]

#: the lock file a run holds in its output directory (not an output: never deleted by
#: --overwrite, never counted as an earlier run's file)
LOCK_NAME = ".colav.lock"


def _pid_alive(pid: int) -> bool:
    """Whether a process ``pid`` exists on this machine (one of another user's counts)."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


class RunLock:
    """An exclusive lock on a run's output, held from :meth:`acquire` (or ``with``) to
    :meth:`release`.

    The lock is a file created with ``O_CREAT | O_EXCL`` holding ``pid host token prog``. A
    second process finds it and is refused (a ``ValueError`` naming the holder). A lock left
    by a process that is gone (same host, pid not running) is taken over with a note on
    stderr; one from another host is refused (its process cannot be checked from here).

    :param path: the lock file
    :param prog: the CLI taking it (written into the lock, named in the messages)
    :param what: how the messages name the guarded output (e.g. ``--out results``)
    """

    def __init__(self, path: str | Path, *, prog: str, what: str) -> None:
        self.path = Path(path)
        self.prog = prog
        self.what = what
        self._mine: str | None = None
        self._made_dir = False  # acquire() created the lock's directory

    @classmethod
    def for_dir(cls, out: str | Path, *, prog: str, flag: str = "--out") -> RunLock:
        """The lock of an output directory: ``out/.colav.lock`` (``out`` is created)."""
        return cls(Path(out) / LOCK_NAME, prog=prog, what=f"{flag} {out}")

    @classmethod
    def for_file(cls, path: str | Path, *, prog: str, flag: str) -> RunLock:
        """The lock of an output file: ``FILE.lock`` beside it."""
        path = Path(path)
        return cls(path.with_name(path.name + ".lock"), prog=prog, what=f"{flag} {path}")

    # ------------------------------------------------------------------ the lock file
    def _content(self) -> str:
        return f"{os.getpid()} {socket.gethostname()} {secrets.token_hex(8)} {self.prog}\n"

    def _read(self, path: Path) -> str | None:
        """The lock's text, waiting up to ~1 s for its holder to finish writing it (it is
        created empty, then written); ``None`` if it is gone."""
        for _ in range(20):
            try:
                text = path.read_text()
            except FileNotFoundError:
                return None
            if text.endswith("\n"):
                return text
            time.sleep(0.05)
        return text

    @staticmethod
    def _holder(text: str) -> tuple[int, str] | None:
        """``(pid, host)`` of a lock's text, ``None`` if it is not a lock of this module."""
        parts = text.split()
        if len(parts) < 3 or not parts[0].isdigit():
            return None
        return int(parts[0]), parts[1]

    def acquire(self) -> RunLock:
        """Take the lock, or raise ``ValueError`` if another live process holds it."""
        if self._mine is not None:
            raise RuntimeError(f"{self.path} is already held by this RunLock")
        parent = self.path.parent
        for d in (parent, *parent.parents):
            if d.exists():
                if not d.is_dir():
                    raise ValueError(f"{self.what}: {d} is a file, not a directory")
                break
        self._made_dir = not parent.exists()
        parent.mkdir(parents=True, exist_ok=True)
        mine = self._content()
        for _ in range(10):
            try:
                fd = os.open(self.path, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o644)
            except FileExistsError:
                text = self._read(self.path)
                if text is None:  # released meanwhile: try again
                    continue
                self._refuse_or_take_over(text)
                continue
            with os.fdopen(fd, "w") as fh:
                fh.write(mine)
            self._mine = mine
            return self
        raise ValueError(f"{self.what}: could not take the lock {self.path} (other processes "
                         "keep taking it); retry")  # fmt: skip

    def _refuse_or_take_over(self, text: str) -> None:
        holder = self._holder(text)
        host = socket.gethostname()
        if holder is not None:
            pid, their_host = holder
            if their_host != host:
                raise ValueError(
                    f"{self.what} is in use by process {pid} on {their_host} (lock "
                    f"{self.path}); wait for it to end, or delete the lock if that process "
                    "is gone"
                )
            if _pid_alive(pid):
                who = "this process" if pid == os.getpid() else f"process {pid}"
                raise ValueError(
                    f"{self.what} is in use by {who} (lock {self.path}, "
                    f"{' '.join(text.split()[3:]) or 'a colav run'}): wait for it to end or "
                    "choose another output"
                )
            why = f"its process {pid} is gone"
        else:
            why = "it is not a colav lock file"
        # take over: move the stale lock aside, and only if it is still the one judged stale
        aside = self.path.with_name(f"{self.path.name}.stale.{os.getpid()}.{secrets.token_hex(4)}")
        try:
            os.rename(self.path, aside)
        except FileNotFoundError:  # someone else took it over first
            return
        try:
            if aside.read_text() != text:  # replaced by a live lock meanwhile: put it back
                try:
                    os.link(aside, self.path)
                except FileExistsError:
                    pass  # a third lock is there now; acquire() will judge it
                return
            print(f"note: {self.prog}: took over the stale lock {self.path} ({why})",
                  file=sys.stderr)  # fmt: skip
        finally:
            aside.unlink(missing_ok=True)

    def release(self) -> None:
        """Give the lock up: remove the file if it is still this lock's, and the directory
        :meth:`acquire` created for it if nothing else went there (a refused run leaves no
        empty ``--out`` behind)."""
        if self._mine is None:
            return
        try:
            if self.path.read_text() == self._mine:
                self.path.unlink()
        except FileNotFoundError:
            pass  # removed by hand: nothing to give up
        finally:
            self._mine = None
        if self._made_dir and self.path.parent.is_dir() and not any(self.path.parent.iterdir()):
            self.path.parent.rmdir()

    def __enter__(self) -> RunLock:
        return self.acquire()

    def __exit__(self, *exc: object) -> None:
        self.release()


# ---------------------------------------------------------------------- --out rules
def earlier_outputs(out: str | Path, outputs: Iterable[str]) -> list[str]:
    """Those of ``outputs`` (names in ``out``) that exist there, symlinks included."""
    out = Path(out)
    return [name for name in outputs if os.path.lexists(out / name)]


def check_out(
    out: str | Path, *, outputs: Sequence[str], resume: bool, overwrite: bool, flag: str = "--out"
) -> None:
    """The ``--out`` rules (module docstring) before a run writes anything: a ``ValueError``
    naming the flag, the directory and what it holds.

    :param outputs: the names this CLI writes into ``out`` (what counts as an earlier run)
    """
    out = Path(out)
    if resume and overwrite:
        raise ValueError("--resume and --overwrite exclude each other")
    if os.path.lexists(out) and not out.is_dir():
        raise ValueError(f"{flag} {out} is a file, not a directory")
    held = earlier_outputs(out, outputs)
    if held and not (resume or overwrite):
        shown = ", ".join(held[:5]) + (", ..." if len(held) > 5 else "")
        raise ValueError(
            f"{flag} {out} holds an earlier run's outputs ({shown}): pass --resume to "
            f"continue that run, --overwrite to replace it, or another {flag}"
        )


def remove_outputs(out: str | Path, outputs: Iterable[str]) -> list[str]:
    """Delete those of ``outputs`` that are in ``out`` (``--overwrite``): files, directories
    (recursively) and symlinks (the link, never what it points to). Returns what went."""
    out = Path(out)
    gone = []
    for name in outputs:
        p = out / name
        if p.is_symlink() or (os.path.lexists(p) and not p.is_dir()):
            p.unlink()
        elif p.is_dir():
            shutil.rmtree(p)
        else:
            continue
        gone.append(name)
    return gone


# ---------------------------------------------------------------------- --resume
def _check_type(value: Any, kind: Any) -> bool:
    """Whether a JSON value fits a field type (``int``, ``float``, ``str``, ``bool``,
    ``T | None``, ``tuple[T, ...]``, ``list[T]``)."""
    args = typing.get_args(kind)
    origin = typing.get_origin(kind)
    if origin in (typing.Union, types.UnionType):
        return any(_check_type(value, a) for a in args)
    if kind is type(None):
        return value is None
    if origin in (list, tuple):
        return isinstance(value, list | tuple) and all(_check_type(v, args[0]) for v in value)
    if kind is bool:
        return isinstance(value, bool)
    if kind is int:
        return isinstance(value, int) and not isinstance(value, bool)
    if kind is float:
        return (isinstance(value, int | float) and not isinstance(value, bool)
                and math.isfinite(value))  # fmt: skip
    if kind is str:
        return isinstance(value, str)
    return False


#: the fields that say how a run is started, never taken from its record: a run begun with
#: --overwrite (make demo's and demo-n's default) resumes with --resume alone
HOW_STARTED = ("resume", "overwrite")


def resumed_args(
    cls: type, given: Any, flags: set[str], saved: Any, *, may_change: Sequence[str], source: Path
) -> Any:
    """The arguments of a resumed run: the recorded ones (``saved``, the ``args`` of the
    run's record ``source``), with those in ``may_change`` taken from the command line when
    given; any other flag given with a value that differs from the record is refused
    (``ValueError``), and so is a record whose values do not fit the fields' types.

    :param cls: the CLI's frozen ``Args`` dataclass
    :param given: the ``Args`` parsed from the command line
    :param flags: the fields the command line spells out (:func:`train.cli.given_fields`)
    """
    if not isinstance(saved, dict):
        raise ValueError(f"{source}: 'args' is not a JSON object: not a record of this CLI")
    hints = typing.get_type_hints(cls)
    values: dict[str, Any] = {}
    for f in dataclasses.fields(cls):
        mine = getattr(given, f.name)
        if f.name in HOW_STARTED:  # how the recorded run was started is no setting of it
            values[f.name] = mine
            continue
        if f.name in may_change:
            values[f.name] = mine if f.name in flags or f.name not in saved else saved[f.name]
            continue
        if f.name not in saved:
            raise ValueError(f"{source}: args lack {f.name!r}: written by another version; "
                             "start a new run (--overwrite)")  # fmt: skip
        theirs = saved[f.name]
        if not _check_type(theirs, hints[f.name]):
            raise ValueError(f"{source}: args.{f.name} = {theirs!r} is not a valid "
                             f"{getattr(hints[f.name], '__name__', hints[f.name])}")  # fmt: skip
        if isinstance(mine, tuple):
            theirs = tuple(theirs)
        elif isinstance(mine, list):
            theirs = list(theirs)
        if f.name in flags and mine != theirs:
            flag = "--" + f.name.replace("_", "-")
            if isinstance(mine, bool):
                shown = flag if mine else "--no-" + flag[2:]
            elif isinstance(mine, list | tuple):
                shown = f"{flag} {' '.join(map(str, mine))}"
            else:
                shown = f"{flag} {mine}"
            raise ValueError(
                f"{shown} conflicts with the resumed run ({source}: {f.name} = {theirs!r}); "
                "--resume continues a run as configured: drop the flag or start a new run"
            )
        values[f.name] = theirs
    return cls(**values)


def read_record(path: Path) -> dict[str, Any]:
    """A run's JSON record (its ``summary.json``), or a ``ValueError`` naming the file."""
    if not path.is_file():
        raise ValueError(f"--resume: no {path}: nothing to resume there (start a run without "
                         "--resume; --overwrite replaces an earlier one)")  # fmt: skip
    try:
        rec = json.loads(path.read_text())
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ValueError(f"{path}: unreadable ({type(exc).__name__}: {exc})") from None
    if not isinstance(rec, dict):
        raise ValueError(f"{path}: not a JSON object")
    return rec


def _same(saved: Any, want: Any) -> bool:
    def norm(v: Any) -> Any:
        return list(v) if isinstance(v, list | tuple) else v

    return norm(saved) == norm(want)


#: ``train.ppo`` arguments that do not tell two trainings apart (a kept training may differ)
TRAINING_SAME_DESPITE = ("out", "overwrite", "resume", "progress_bar", "sb3_zip", "threads")


def training_problem(args: Any, env_config: Any) -> str | None:
    """Why the ``train.ppo`` run in ``args.out`` is not a finished training with the
    arguments ``args`` (a :class:`train.ppo.Args`), ``None`` if it is and may be kept: its
    ``config.json`` records the run's end (written last), its settings are ``args`` (but
    :data:`TRAINING_SAME_DESPITE`) and its final policy loads for ``env_config``."""
    from train import artefacts as art
    from train import evaluate as ev

    d = Path(args.out)
    cfg_path = d / "config.json"
    if not cfg_path.is_file():
        return "it has no config.json"
    try:
        cfg = json.loads(cfg_path.read_text())
        run_info, saved = cfg["run"], cfg["args"]
        int(run_info["timesteps_trained"])
    except (UnicodeDecodeError, json.JSONDecodeError, KeyError, TypeError, ValueError):
        return f"{cfg_path} records no finished training"
    if not isinstance(saved, dict):
        return f"{cfg_path} records no arguments"
    for k, v in dataclasses.asdict(args).items():
        if k not in TRAINING_SAME_DESPITE and not _same(saved.get(k), v):
            return f"it was trained with {k} = {saved.get(k)!r}, this run needs {v!r}"
    if not (art.is_policy_dir(d) and (d / art.NORMALIZER_FILE).is_file()):
        return f"it has no final {art.POLICY_FILE} and {art.NORMALIZER_FILE}"
    try:
        ev.load_policy(str(d), env_config, 0)
    except ValueError as exc:
        return f"its policy does not load ({exc})"
    return None


# ---------------------------------------------------------------------- partial records
class PartialRecord:
    """A run's JSON record, rewritten atomically each time one of its planned parts is done:
    ``"partial": true`` with the ``"missing"`` parts until all are, then ``"partial": false``
    and an empty ``missing``. An interrupted run leaves a consistent file that says what it
    lacks, never half a file or a file that looks complete.

    :param path: the JSON file
    :param plan: the names of the parts, in order
    :param fields: the record's other fields (updated by :meth:`write`, :meth:`done`)
    """

    def __init__(self, path: str | Path, plan: Sequence[str], **fields: Any) -> None:
        self.path = Path(path)
        self.plan = list(plan)
        if len(set(self.plan)) != len(self.plan):
            raise ValueError(f"the parts of {self.path} repeat: {self.plan}")
        self.finished: list[str] = []
        self.fields = dict(fields)

    @property
    def missing(self) -> list[str]:
        return [p for p in self.plan if p not in self.finished]

    @property
    def partial(self) -> bool:
        return bool(self.missing)

    def done(self, part: str, **updates: Any) -> None:
        """Mark ``part`` finished, update the fields and write the record."""
        if part not in self.plan:
            raise ValueError(f"{part!r} is not a planned part of {self.path}")
        if part not in self.finished:
            self.finished.append(part)
        self.write(**updates)

    def forget(self, part: str) -> None:
        """Mark ``part`` not finished (it is done again); written with the next write."""
        if part in self.finished:
            self.finished.remove(part)

    def write(self, **updates: Any) -> None:
        self.fields.update(updates)
        atomic_write_json(
            self.path, {**self.fields, "partial": self.partial, "missing": self.missing}
        )

    def status(self) -> str:
        """``k of n parts done (path)``, for the one line a signal prints."""
        return f"{len(self.plan) - len(self.missing)} of {len(self.plan)} parts in {self.path}"
