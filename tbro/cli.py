"""The ``tbro`` command line: ``tbro list`` and ``tbro run DOMAIN [--preset] [--set k=v] ...``."""

from __future__ import annotations

import argparse
import datetime as _dt
import json
import sys
from pathlib import Path
from typing import Any

from tbro.config import parse_value
from tbro.registry import available_domains, get_domain


def _parse_overrides(sets: list[str], extra: list[str]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for item in sets:
        key, eq, value = item.partition("=")
        if not eq or not key:
            raise SystemExit(f"error: --set expects key=value, got {item!r}")
        out[key.replace("-", "_")] = parse_value(value)
    i = 0
    while i < len(extra):
        tok = extra[i]
        if not tok.startswith("--"):
            raise SystemExit(f"error: unexpected argument {tok!r} (use --key value or --set k=v)")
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


def domain_help(cls: Any) -> str:
    """The config keys of a domain (type and default) and its presets, for ``tbro run D --help``."""
    import dataclasses
    import typing

    lines = [f"{cls.name}: {(cls.__doc__ or '').strip().splitlines()[0] if cls.__doc__ else ''}",
             "", "config keys (--key value or --set key=value):"]
    config = getattr(cls, "Config", None)
    hints = typing.get_type_hints(config) if config is not None else {}
    for f in dataclasses.fields(config) if config is not None else []:
        if f.default is not dataclasses.MISSING:
            default = f.default
        elif f.default_factory is not dataclasses.MISSING:
            default = f.default_factory()
        else:
            default = "(required)"
        tp = hints.get(f.name, f.type)
        tp_name = (str(tp) if typing.get_args(tp) else getattr(tp, "__name__", str(tp))
                   ).replace("typing.", "")
        lines.append(f"  --{f.name:24s} {tp_name:22s} default {default!r}")
    presets = getattr(cls, "presets", {}) or {}
    if presets:
        lines += ["", "presets (--preset NAME; they override the defaults above):"]
        for name, over in presets.items():
            lines.append(f"  {name}: " + ", ".join(f"{k}={v!r}" for k, v in over.items()))
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if (len(argv) >= 2 and argv[0] == "run" and not argv[1].startswith("-")
            and any(a in ("-h", "--help") for a in argv[2:] + argv[1:2])):
        try:
            cls = get_domain(argv[1])
        except (KeyError, ValueError, TypeError) as exc:
            print(f"error: {exc.args[0] if exc.args else exc}", file=sys.stderr)
            return 2
        print(domain_help(cls) + "\n")
        argv = ["run", "--help"]
    parser = argparse.ArgumentParser(prog="tbro", description="Task-based robust optimization")
    sub = parser.add_subparsers(dest="cmd", required=True)
    sub.add_parser("list", help="list the installed domains")
    run = sub.add_parser("run", help="run a domain's experiment",
                         epilog="Any further --key value pair sets that config key.")
    run.add_argument("domain", help="domain name (see `tbro list`) or module:Class")
    run.add_argument("--preset", default="quick", help="preset name (default: quick)")
    run.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                     help="override a config key (repeatable)")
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
    args, extra = parser.parse_known_args(argv)
    if args.cmd == "list":
        if extra:
            parser.error(f"unrecognized arguments: {' '.join(extra)}")
        for name, target in available_domains().items():
            try:
                doc = (get_domain(name).__doc__ or "").strip().splitlines()[0]
            except Exception as exc:  # noqa: BLE001 - a broken plug-in must not hide the others
                doc = f"(failed to load: {exc})"
            print(f"{name:14s} {doc}  [{target}]")
        return 0
    try:
        cls = get_domain(args.domain)
        overrides = _parse_overrides(args.set, extra)
        domain = cls.from_preset(args.preset, overrides)
    except (KeyError, ValueError, TypeError) as exc:
        print(f"error: {exc.args[0] if exc.args else exc}", file=sys.stderr)
        return 2
    if args.threads < 0:
        print("error: --threads must be >= 0", file=sys.stderr)
        return 2
    if args.threads:
        import torch

        torch.set_num_threads(args.threads)
    stamp = _dt.datetime.now().strftime("%Y%m%d-%H%M%S")
    run_dir = Path(args.out or f"runs/{cls.name}-{args.preset}-{stamp}")
    print(f"tbro: running {cls.name} (preset {args.preset}) into {run_dir}", flush=True)
    executor = args.executor
    if args.workers is not None and executor == "inline" and args.workers > 1:
        executor = "process"
    workers = args.workers or (1 if executor == "inline" else 2)
    if workers < 1:
        print("error: --workers must be >= 1", file=sys.stderr)
        return 2
    run_kw: dict[str, Any] = {}
    if executor != "inline" or args.address:
        from tbro.domain import SupervisedDomain

        if not isinstance(domain, SupervisedDomain):
            print(f"error: --executor/--workers/--address apply to supervised domains; "
                  f"{cls.name} runs in-process", file=sys.stderr)
            return 2
        run_kw = {"executor": executor, "workers": workers, "address": args.address,
                  "threads": args.threads}
    elif hasattr(domain, "task"):  # supervised: jobs pin the thread count themselves
        run_kw = {"threads": args.threads}
    try:
        result = domain.run(run_dir, progress=not args.no_progress, **run_kw)
    except FileNotFoundError as exc:  # e.g. a data file that is not there: no traceback
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except (ValueError, ImportError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except RuntimeError as exc:
        from tbro.experiment import IncompleteGridError

        if not isinstance(exc, IncompleteGridError):
            raise
        print(f"error: {exc}", file=sys.stderr)
        return 1
    table = run_dir / "summary.md"
    if table.exists():
        print(table.read_text())
    elif result:
        print(json.dumps(result, indent=2, default=str))
    print(f"tbro: results written to {run_dir}")
    return 0


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
