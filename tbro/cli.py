"""The ``tbro`` command line: ``tbro list`` and ``tbro run DOMAIN [--preset] [--set k=v] ...``.

``tbro run DOMAIN --help`` lists the domain's config keys (type, default and the one-line doc
written under each field, see :func:`tbro.config.field_docs`) and its presets. A user error — an
unknown domain, key or preset, a bad value, a missing data file — prints one line
``tbro: error: ...`` and exits with status 2; ``--debug`` shows the traceback instead.
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import datetime as _dt
import json
import sys
import typing
from collections.abc import Iterator
from pathlib import Path
from typing import Any, NoReturn

from tbro.config import field_defaults, field_docs, parse_value
from tbro.registry import available_domains, get_domain

#: exit status of a user error (argparse's convention)
USAGE_EXIT = 2


class UsageError(Exception):
    """A user error, reported as one line and exit status 2."""


@contextlib.contextmanager
def _user_errors(debug: bool, *types: type[BaseException], hint: str = "") -> Iterator[None]:
    """Turn ``types`` raised inside the block into a one-line :class:`UsageError` (unless debug)."""
    try:
        yield
    except types as exc:
        if debug:
            raise
        raise UsageError(_one_line(exc) + hint) from exc


def _one_line(exc: BaseException) -> str:
    # KeyError's str() adds quotes: take its message; collapse any line breaks
    msg = exc.args[0] if isinstance(exc, KeyError) and exc.args else str(exc)
    return " ".join(str(msg).split()) or type(exc).__name__


class _Parser(argparse.ArgumentParser):
    """argparse, but its errors are one line (no usage block) and exit with status 2."""

    def error(self, message: str) -> NoReturn:
        raise UsageError(f"{message} (see `{self.prog} --help`)")


def _parse_overrides(sets: list[str], extra: list[str]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for item in sets:
        key, eq, value = item.partition("=")
        if not eq or not key:
            raise UsageError(f"--set expects KEY=VALUE, got {item!r}")
        out[key.replace("-", "_")] = parse_value(value)
    i = 0
    while i < len(extra):
        tok = extra[i]
        if not tok.startswith("--") or tok == "--":
            raise UsageError(f"unexpected argument {tok!r} (use --key value or --set key=value)")
        key = tok[2:]
        if "=" in key:
            key, value = key.split("=", 1)
            i += 1
        elif i + 1 < len(extra) and not extra[i + 1].startswith("--"):
            value, i = extra[i + 1], i + 2
        else:
            value, i = "true", i + 1
        out[key.replace("-", "_")] = parse_value(value)
    return out


def _type_name(tp: Any) -> str:
    """A config field's type as the help shows it: ``int``, ``tuple[str, ...]``, ``{a,b}``."""
    if typing.get_origin(tp) is typing.Literal:
        return "{" + ",".join(str(a) for a in typing.get_args(tp)) + "}"
    if typing.get_args(tp):
        return str(tp).replace("typing.", "")
    return getattr(tp, "__name__", str(tp))


def _cli_value(value: Any) -> str:
    """``value`` as one would type it on the command line (JSON, bare non-empty strings)."""
    if value is dataclasses.MISSING:
        return "(required)"
    if isinstance(value, str) and value:
        return value
    try:
        return json.dumps(value, separators=(",", ":"))
    except TypeError:
        return repr(value)


def config_keys(cls: Any) -> list[tuple[str, str, str, str]]:
    """``(key, type, default, doc)`` of every config key of Domain class ``cls``, in field order."""
    config = getattr(cls, "Config", None)
    if not dataclasses.is_dataclass(config):
        return []
    hints = typing.get_type_hints(config)
    docs, defaults = field_docs(config), field_defaults(config)
    return [(k, _type_name(hints.get(k, Any)), _cli_value(defaults[k]), docs[k].replace("``", ""))
            for k in defaults]


def presets_help(cls: Any) -> str:
    """Each preset of ``cls``: its one-line doc and the keys it sets (with the default it replaces)."""
    presets = getattr(cls, "presets", {}) or {}
    if not presets:
        return ""
    config = getattr(cls, "Config", None)
    defaults = field_defaults(config) if dataclasses.is_dataclass(config) else {}
    docs = getattr(cls, "preset_docs", {}) or {}
    lines = ["presets (--preset NAME, default quick; a preset sets these keys, --KEY / --set override "
             "them):"]
    for name, over in presets.items():
        lines.append(f"  {name}" + (f": {docs[name]}" if docs.get(name) else ""))
        changes = []
        for k, v in over.items():
            d = defaults.get(k, dataclasses.MISSING)
            same = d is not dataclasses.MISSING and _cli_value(d) == _cli_value(v)
            changes.append(f"{k}={_cli_value(v)}" + (" (= default)" if same else
                                                      f" (default {_cli_value(d)})"))
        row = "     "
        for item in changes or ["(the defaults)"]:  # wrap between items, never inside one
            if len(row) + len(item) > 98 and row.strip():
                lines.append(row + ",")
                row = "     "
            row += (" " if not row.strip() else ", ") + item
        lines.append(row)
    return "\n".join(lines)


def _add_run_parser(sub: Any, cls: Any | None) -> argparse.ArgumentParser:
    name = cls.name if cls is not None else "DOMAIN"
    doc = ((cls.__doc__ or "").strip().splitlines() or [""])[0] if cls is not None else ""
    epilog = (presets_help(cls) if cls is not None else
              "`tbro run DOMAIN --help` lists that domain's config keys and presets.")
    run = sub.add_parser(
        "run", help="run a domain's experiment", description=f"{name}: {doc}" if doc else None,
        usage=f"tbro run {name} [--preset NAME] [--set KEY=VALUE] [--KEY VALUE ...] [options]",
        epilog=epilog, formatter_class=argparse.RawDescriptionHelpFormatter)
    run.add_argument("domain", help="domain name (see `tbro list`), module:Class or file.py:Class")
    run.add_argument("--preset", default="quick", help="preset name (default: quick)")
    run.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                     help="override a config key (repeatable); --KEY VALUE does the same")
    run.add_argument("--out", default=None, help="run folder (default: runs/DOMAIN-PRESET-TIME)")
    run.add_argument("--no-progress", action="store_true", help="disable progress bars")
    run.add_argument("--threads", type=int, default=1,
                     help="torch intra-op threads (default 1: tbro's work is many small solves, "
                          "where extra threads only contend; 0 keeps torch's default)")
    run.add_argument("--executor", default="inline", choices=["inline", "process", "ray"],
                     help="where the grid's cells run: this process (default), a local process "
                          "pool, or Ray (pip install 'tbro[ray]')")
    run.add_argument("--workers", type=int, default=None,
                     help="parallel cells for --executor process / ray (default 2; "
                          "--workers N alone implies --executor process)")
    run.add_argument("--address", default=None,
                     help="Ray cluster address for --executor ray (default: start a local Ray)")
    run.add_argument("--debug", action="store_true",
                     help="show the traceback of an error instead of its one-line message")
    if cls is not None:
        keys = run.add_argument_group(f"{name} config keys (--KEY VALUE or --set KEY=VALUE)")
        for key, tp, default, kdoc in config_keys(cls):
            text = (kdoc + " " if kdoc else "") + f"(default: {default})"
            keys.add_argument(f"--{key}", metavar=tp, help=text.replace("%", "%%"),
                              default=argparse.SUPPRESS)
    return run


def _parser(cls: Any | None = None) -> argparse.ArgumentParser:
    parser = _Parser(prog="tbro", description="Task-based robust optimization",
                     epilog="`tbro run DOMAIN --help` lists a domain's config keys and presets.")
    sub = parser.add_subparsers(dest="cmd", required=True, parser_class=_Parser)
    sub.add_parser("list", help="list the installed domains")
    _add_run_parser(sub, cls)
    return parser


def _outputs(run_dir: Path) -> list[tuple[str, list[Path]]]:
    """What a run wrote that a reader wants first: its rows, its tables and its plots."""
    rows = [p for p in (run_dir / "results.csv", run_dir / "metrics.csv") if p.exists()]
    tables = sorted(run_dir.glob("*.md"))
    plots = sorted(p for p in run_dir.rglob("*.png") if "models" not in p.relative_to(run_dir).parts)
    return [(label, paths) for label, paths in (("results", rows), ("tables", tables),
                                                 ("plots", plots)) if paths]


def _run(args: argparse.Namespace, extra: list[str]) -> int:
    debug = args.debug
    with _user_errors(debug, KeyError, ValueError, TypeError, FileNotFoundError, ImportError):
        cls = get_domain(args.domain)
        overrides = _parse_overrides(args.set, extra)
        domain = cls.from_preset(args.preset, overrides)
        domain.check_inputs()
    if args.threads < 0:
        raise UsageError(f"--threads must be >= 0, got {args.threads}")
    executor = args.executor
    if args.workers is not None and executor == "inline" and args.workers > 1:
        executor = "process"
    workers = args.workers or (1 if executor == "inline" else 2)
    if workers < 1:
        raise UsageError(f"--workers must be >= 1, got {workers}")
    run_kw: dict[str, Any] = {}
    if executor != "inline" or args.address:
        from tbro.domain import SupervisedDomain

        if not isinstance(domain, SupervisedDomain):
            raise UsageError(f"--executor/--workers/--address apply to supervised domains; "
                             f"{cls.name} runs in-process")
        run_kw = {"executor": executor, "workers": workers, "address": args.address,
                  "threads": args.threads}
    elif hasattr(domain, "task"):  # supervised: jobs pin the thread count themselves
        run_kw = {"threads": args.threads}
    if args.threads:
        import torch

        torch.set_num_threads(args.threads)
    stamp = _dt.datetime.now().strftime("%Y%m%d-%H%M%S")
    run_dir = Path(args.out or f"runs/{cls.name}-{args.preset}-{stamp}")
    print(f"tbro: running {cls.name} (preset {args.preset}) into {run_dir}", flush=True)
    from tbro.experiment import IncompleteGridError

    try:
        with _user_errors(debug, FileNotFoundError, ValueError, ImportError,
                          hint=" (--debug shows the traceback)"):
            result = domain.run(run_dir, progress=not args.no_progress, **run_kw)
    except IncompleteGridError as exc:  # the other cells are written; a rerun retries these
        if debug:
            raise
        print(f"tbro: error: {_one_line(exc)}", file=sys.stderr)
        return 1
    table = run_dir / "summary.md"
    if table.exists():
        print(table.read_text())
    elif result:
        print(json.dumps(result, indent=2, default=str))
    print(f"tbro: results written to {run_dir}/")
    for label, paths in _outputs(run_dir):
        print(f"  {label:8s} " + ", ".join(str(p) for p in paths))
    return 0


def _main(argv: list[str]) -> int:
    debug = "--debug" in argv
    if (len(argv) >= 2 and argv[0] == "run" and not argv[1].startswith("-")
            and any(a in ("-h", "--help") for a in argv[2:])):
        with _user_errors(debug, KeyError, ValueError, TypeError, ImportError):
            cls = get_domain(argv[1])
        _parser(cls).parse_args(["run", argv[1], "--help"])  # prints the help, exits 0
    parser = _parser()
    args, extra = parser.parse_known_args(argv)
    if args.cmd == "list":
        if extra:
            parser.error(f"unrecognized arguments: {' '.join(extra)}")
        for name, target in available_domains().items():
            try:
                doc = (get_domain(name).__doc__ or "").strip().splitlines()[0]
            except Exception as exc:  # noqa: BLE001 - a broken plug-in must not hide the others
                doc = f"(failed to load: {_one_line(exc)})"
            print(f"{name:14s} {doc}  [{target}]")
        return 0
    return _run(args, extra)


def main(argv: list[str] | None = None) -> int:
    """Run the command line on ``argv`` (default ``sys.argv[1:]``); returns the exit status."""
    argv = list(sys.argv[1:] if argv is None else argv)
    try:
        return _main(argv)
    except UsageError as exc:
        print(f"tbro: error: {exc}", file=sys.stderr)
        return USAGE_EXIT


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
