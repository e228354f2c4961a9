"""The experiment runner: a supervised domain's (seed, set, method, α) grid through an executor.

Two kinds of jobs: *ETO training* of one (seed, set) predictor (written to
``models/eto_SET_seedS.pt``), and *cells* — one (seed, set, method, α) each: load that ETO model,
fine-tune it end to end unless the method is ``eto``, evaluate on the test split. A cell is
submitted once its ETO model exists. The runner writes each cell's row to ``results.csv`` when it
finishes (rows kept in grid order, so the file does not depend on completion order), its wall
time to ``timings.csv``, and failures to ``failures.json``; a rerun skips finished cells and
resumes unfinished training from its checkpoints. Every job seeds torch itself and runs with a
fixed thread count, so a cell's row is bit-identical whichever executor ran it.
"""

from __future__ import annotations

import copy
import json
import os
import sys
import time
from dataclasses import dataclass
from importlib.metadata import entry_points
from pathlib import Path
from typing import Any

import pandas as pd
import torch
from tqdm.auto import tqdm

from tbro.config import from_dict, to_dict
from tbro.domain import (
    BASELINE_DECISIONS,
    DataSplits,
    SupervisedDomain,
    method_decision,
    trained_method,
)
from tbro.errors import TbroError
from tbro.executors import Done, make_executor
from tbro.io import atomic_torch_save, atomic_write_csv, atomic_write_json, load_checkpoint
from tbro.predictors import SetPredictor
from tbro.provenance import provenance
from tbro.report import (
    format_paired,
    loss_file,
    paired_differences,
    summarize,
    write_summary,
    write_table,
)
from tbro.task import RobustTask
from tbro.training import E2ETrainer, ETOTrainer
from tbro.training.trainers import evaluate_with_losses


class IncompleteGridError(TbroError, RuntimeError):
    """Some cells failed; the others' results are written, a rerun retries only the failed ones."""

    def __init__(self, failures: dict[str, str], run_dir: Path) -> None:
        self.failures = failures
        first = next(iter(failures.items()))
        super().__init__(f"{len(failures)} job(s) failed (see {run_dir / 'failures.json'}); "
                         f"rerun to retry them. First: {first[0]}: "
                         f"{first[1].strip().splitlines()[-1]}")


@dataclass(frozen=True, order=True)
class Cell:
    """One result row of the grid."""

    seed: int
    set: str
    method: str
    alpha: float

    @property
    def name(self) -> str:
        return f"seed{self.seed}/{self.set}/{self.method}/a{self.alpha:g}"

    @property
    def model_stem(self) -> str:
        if self.method in BASELINE_DECISIONS:  # baselines use the ETO model as it is
            return f"eto_{self.set}_seed{self.seed}"
        # an online E2E variant shares the model of its E2E method
        return f"{trained_method(self.method)}_{self.set}_a{self.alpha}_seed{self.seed}"

    @property
    def trained_by(self) -> Cell | None:
        """The cell of the same grid point that trains this cell's E2E model, when another
        (``e2e`` for ``e2e_online``); None otherwise."""
        if self.method in BASELINE_DECISIONS or trained_method(self.method) == self.method:
            return None
        return Cell(self.seed, self.set, trained_method(self.method), self.alpha)


def grid(config: Any) -> list[Cell]:
    """The cells of a :class:`tbro.SupervisedConfig`, in table order (seed, set, α, method)."""
    return [Cell(int(seed), kind, method, float(alpha)) for seed in config.seeds
            for kind in config.sets for alpha in config.alphas for method in config.methods]


# ----------------------------------------------------------------------------- domain in workers
def domain_target(cls: type) -> str:
    """How a worker process finds ``cls``: its file, its entry-point name, or ``module:Class``."""
    target = cls.__dict__.get("__tbro_target__")
    if target:
        return target
    value = f"{cls.__module__}:{cls.__qualname__}"
    for ep in entry_points(group="tbro.domains"):
        if ep.value == value:
            return ep.name
    return value


@dataclass(frozen=True)
class DomainSpec:
    """A picklable recipe for a domain: its target (see :func:`domain_target`) and config dict."""

    target: str
    config: dict[str, Any]

    def build(self) -> SupervisedDomain:
        from tbro.registry import get_domain

        cls = get_domain(self.target)
        return cls(from_dict(cls.Config, self.config))


class _Context:
    """Per-process cache: the domain, each seed's splits and task (built on first use)."""

    def __init__(self, domain: SupervisedDomain) -> None:
        self.domain = domain
        self._splits: dict[int, DataSplits] = {}
        self._tasks: dict[int, RobustTask] = {}

    def splits(self, seed: int) -> DataSplits:
        if seed not in self._splits:
            self._splits[seed] = self.domain.data(seed)
        return self._splits[seed]

    def task(self, seed: int) -> RobustTask:
        if seed not in self._tasks:
            self._tasks[seed] = self.domain.task(self.splits(seed))
        return self._tasks[seed]


_CONTEXTS: dict[tuple[str, str], _Context] = {}


def _context(spec: DomainSpec | None, domain: SupervisedDomain | None) -> _Context:
    """The context of an in-process ``domain`` (kept on it), or of a worker's ``spec``."""
    if domain is not None:
        ctx = domain.__dict__.get("_tbro_context")
        if ctx is None:
            ctx = domain.__dict__["_tbro_context"] = _Context(domain)
        return ctx
    assert spec is not None
    key = (spec.target, repr(sorted(spec.config.items())))
    if key not in _CONTEXTS:
        _CONTEXTS.clear()  # a worker serves one grid at a time
        _CONTEXTS[key] = _Context(spec.build())
    return _CONTEXTS[key]


def _set_threads(threads: int) -> None:
    if threads:
        torch.set_num_threads(threads)


# ----------------------------------------------------------------------------- jobs
def _load(model: SetPredictor, path: Path) -> SetPredictor:
    model.load_state_dict(load_checkpoint(path))
    model.eval()
    return model


def train_eto_job(spec: DomainSpec | None, domain: SupervisedDomain | None, seed: int, kind: str,
                  run_dir: str, progress: bool, threads: int) -> dict[str, Any]:
    """Train (or resume) the ETO predictor of (seed, set) and save it; returns wall seconds."""
    t0 = time.perf_counter()
    _set_threads(threads)
    ctx = _context(spec, domain)
    path = Path(run_dir) / "models" / f"eto_{kind}_seed{seed}.pt"
    if not path.exists():
        splits = ctx.splits(seed)
        torch.manual_seed(seed)
        model = ctx.domain.make_predictor(kind, splits)
        cfg = ctx.domain.train_config("eto", seed, ctx.domain.config.alphas[0])
        ck = path.with_suffix(".ckpt")
        ETOTrainer(cfg, checkpoint=ck, progress=progress,
                   desc=f"ETO {kind} seed {seed}").fit(model, splits)
        atomic_torch_save(model.state_dict(), path)
        ck.unlink(missing_ok=True)
    return {"seconds": time.perf_counter() - t0, "pid": os.getpid()}


def cell_job(spec: DomainSpec | None, domain: SupervisedDomain | None, cell: Cell, run_dir: str,
             progress: bool, threads: int) -> dict[str, Any]:
    """Fine-tune (E2E methods) and evaluate one cell; returns its result row and wall seconds."""
    t0 = time.perf_counter()
    _set_threads(threads)
    ctx = _context(spec, domain)
    dom, models = ctx.domain, Path(run_dir) / "models"
    splits, task = ctx.splits(cell.seed), ctx.task(cell.seed)
    eto = _load(dom.make_predictor(cell.set, splits), models / f"eto_{cell.set}_seed{cell.seed}.pt")
    model = eto
    decision = method_decision(cell.method)
    selection: dict[str, Any] = {}
    if cell.method not in BASELINE_DECISIONS:
        candidates = dom.e2e_candidates(trained_method(cell.method), cell.seed, cell.alpha)
        best_val, model = float("inf"), None
        for i, cfg in enumerate(candidates):
            stem = cell.model_stem if len(candidates) == 1 else f"{cell.model_stem}_c{i}"
            cand, val = _train_e2e(eto, task, splits, cfg, models, stem, progress,
                                   f"{cell.method} {cell.set} a={cell.alpha} seed {cell.seed}")
            if model is None or val < best_val:  # ties keep the earlier candidate
                best_val, model, chosen = val, cand, cfg
        if len(candidates) > 1:  # the chosen one is the cell's model (plots load it)
            atomic_torch_save(model.state_dict(), models / f"{cell.model_stem}.pt")
            selection = {"extra_selected_lr": chosen.lr, "extra_selected_w_pred": chosen.w_pred,
                         "val_task_loss": best_val, "candidates": len(candidates)}
    members: dict[str, torch.Tensor] = {}
    m, losses = evaluate_with_losses(
        model, task, splits, cell.alpha, decision=decision,
        online={"gamma": dom.config.online_gamma, "window": dom.config.online_window},
        members=members)
    m.update(dom.extra_metrics(cell.set, model, splits, cell.alpha, task))
    m.update(selection)
    atomic_write_csv(loss_file(Path(run_dir), cell.method, cell.set, cell.alpha, cell.seed),
                     [{"index": i, "loss": float(v),
                       **{k: float(col[i]) for k, col in members.items()}}
                      for i, v in enumerate(losses.tolist())])
    prov = provenance({"domain": dom.name, **to_dict(dom.config)})
    row = {"seed": cell.seed, "set": cell.set, "method": cell.method, "alpha": cell.alpha, **m,
           **prov}
    return {"row": row, "seconds": time.perf_counter() - t0, "pid": os.getpid()}


def _train_e2e(eto: SetPredictor, task: RobustTask, splits: DataSplits, cfg: Any, models: Path,
               stem: str, progress: bool, desc: str) -> tuple[SetPredictor, float]:
    """Fine-tune a copy of ``eto`` (or load it if trained); returns it and its best validation
    task loss (from the saved history)."""
    model = copy.deepcopy(eto)
    path, hist_path = models / f"{stem}.pt", models / f"{stem}_history.csv"
    if path.exists() and hist_path.exists():
        _load(model, path)
        hist = pd.read_csv(hist_path)
        return model, float(hist["val"].min())
    ck = path.with_suffix(".ckpt")
    trainer = E2ETrainer(task, cfg, checkpoint=ck, progress=progress, desc=desc)
    trainer.fit(model, splits)
    atomic_torch_save(model.state_dict(), path)
    atomic_write_csv(hist_path, trainer.history)
    ck.unlink(missing_ok=True)
    vals = [h["val"] for h in trainer.history if h.get("val") is not None]
    return model, float(min(vals)) if vals else float("inf")


# ----------------------------------------------------------------------------- the runner
#: config fields that only select cells; every other field determines the models of a run folder
GRID_FIELDS = ("seeds", "sets", "methods", "alphas")


def _check_settings(run_dir: Path, name: str, config: dict[str, Any]) -> None:
    """Refuse a run folder whose models were made with other settings (anything but the grid)."""
    path = run_dir / "config.json"
    if not path.exists():
        return
    old = json.loads(path.read_text())
    new = {"domain": name, **config}
    diff = sorted(k for k in set(old) | set(new)
                  if k not in GRID_FIELDS and _plain(old.get(k)) != _plain(new.get(k)))
    if diff:
        raise ValueError(f"run_dir {run_dir} holds models made with other settings ({', '.join(diff)}"
                         f"); cached models are only reused for identical settings: use a new "
                         "run folder (--out), or change only seeds/sets/methods/alphas")


def _plain(v: Any) -> Any:
    return json.loads(json.dumps(v, default=str))


def _order(rows: dict[Cell, dict[str, Any]], cells: list[Cell]) -> list[dict[str, Any]]:
    index = {c: i for i, c in enumerate(cells)}
    return [rows[c] for c in sorted(rows, key=lambda c: (index.get(c, len(index)), c))]


def _done_rows(csv_path: Path, code_hash: str) -> dict[Cell, dict[str, Any]]:
    """The rows already in ``results.csv``, refused if another code version wrote any."""
    rows: dict[Cell, dict[str, Any]] = {}
    if csv_path.exists():
        for r in pd.read_csv(csv_path).to_dict("records"):
            rows[Cell(int(r["seed"]), r["set"], r["method"], float(r["alpha"]))] = r
    mixed = sorted({str(r.get("code_hash")) for r in rows.values()} - {code_hash})
    if mixed:
        raise ValueError(f"{csv_path} holds rows from other code (code_hash {mixed}, this is "
                         f"{code_hash}); results of different code versions are never "
                         "mixed in one table: use a new run folder (--out)")
    return rows


def _write_tables(run_dir: Path, csv_path: Path,
                  ordered: list[dict[str, Any]]) -> tuple[pd.DataFrame, pd.DataFrame]:
    """Rewrite ``results.csv`` in grid order where needed, then the summary and the paired
    tables against ETO and nominal; returns (results, summary)."""
    if ordered and csv_path.exists():  # rows of earlier runs with other grids: put this grid first
        on_disk = pd.read_csv(csv_path)
        keys = [(int(r["seed"]), r["set"], r["method"], float(r["alpha"])) for r in ordered]
        if keys != list(zip(on_disk["seed"].astype(int), on_disk["set"], on_disk["method"],
                            on_disk["alpha"].astype(float), strict=True)):
            atomic_write_csv(csv_path, ordered)
    results = pd.DataFrame(ordered)
    summary = summarize(results)
    write_summary(run_dir, summary)
    for baseline in ("eto", "nominal"):
        if baseline in set(results.get("method", [])) and results["method"].nunique() > 1:
            table = paired_differences(run_dir, results, baseline)
            write_table(run_dir / f"paired_vs_{baseline}", table, format_paired(table, baseline))
    return results, summary


def _domain_report(domain: SupervisedDomain, ctx: _Context, run_dir: Path, cells: list[Cell],
                   results: pd.DataFrame, summary: pd.DataFrame) -> None:
    """The domain's own report (plots, extra tables) from the first seed's saved models."""
    first = int(domain.config.seeds[0])
    splits = ctx.splits(first)
    models = {}
    for c in cells:
        path = run_dir / "models" / f"{c.model_stem}.pt"
        if c.seed == first and path.exists():
            models[(c.seed, c.set, c.method, c.alpha)] = _load(
                domain.make_predictor(c.set, splits), path)
    domain.report(run_dir, results, summary, models, {first: splits})


def run_experiment(domain: SupervisedDomain, run_dir: str | Path, progress: bool = True,
                   executor: str = "inline", workers: int = 1, address: str | None = None,
                   threads: int = 0) -> dict[str, Any]:
    """Run every missing cell of ``domain``'s grid into ``run_dir`` and write the summary.

    ``executor``: ``inline`` (this process), ``process`` (``workers`` local processes) or ``ray``
    (``address``: an existing cluster). ``threads``: torch threads per job (0: leave as is).
    Raises :class:`IncompleteGridError` after writing everything else if some jobs failed.
    """
    run_dir = Path(run_dir)
    (run_dir / "models").mkdir(parents=True, exist_ok=True)
    (run_dir / "losses").mkdir(exist_ok=True)
    config = to_dict(domain.config)
    _check_settings(run_dir, domain.name, config)
    atomic_write_json(run_dir / "config.json", {"domain": domain.name, **config})
    csv_path = run_dir / "results.csv"
    prov = provenance({"domain": domain.name, **config})
    rows = _done_rows(csv_path, prov["code_hash"])
    cells = grid(domain.config)
    todo = [c for c in cells if c not in rows]
    inline = executor == "inline"
    spec = None if inline else DomainSpec(domain_target(type(domain)), config)
    if spec is not None and spec.target.startswith("__main__:"):
        raise ValueError(f"executor {executor!r} runs the domain in other processes, which cannot "
                         f"import {spec.target}; move the class into a module or file")
    local = domain if inline else None
    ctx = _context(None, domain)
    for seed in dict.fromkeys(c.seed for c in todo):  # data errors surface here, before any job
        ctx.splits(seed)
    timings_path = run_dir / "timings.csv"
    timings = pd.read_csv(timings_path).to_dict("records") if timings_path.exists() else []
    failures: dict[str, str] = {}
    waiting: dict[tuple[int, str], list[Cell]] = {}
    for c in todo:
        waiting.setdefault((c.seed, c.set), []).append(c)
    scheduled = set(todo)  # an online E2E cell waits for the cell training its model ...
    after: dict[Cell, list[Cell]] = {}  # ... (when that one is to run too): trainer -> waiting
    with make_executor(executor, workers, address) as ex:
        bar = tqdm(total=len(todo), desc=f"{domain.name} cells", disable=not progress or not todo)
        for seed, kind in waiting:
            ex.submit(("eto", seed, kind), train_eto_job, spec, local, seed, kind, str(run_dir),
                      progress and inline, threads)

        def record(d: Done, name: str) -> None:
            timings.append({"job": name, "seconds": d.result["seconds"], "executor": ex.name,
                            "pid": d.result["pid"]})
            atomic_write_csv(timings_path, timings)

        while ex.pending:
            for d in ex.wait():
                if d.key[0] == "eto":
                    _, seed, kind = d.key
                    deps = waiting.pop((seed, kind))
                    if not d.ok:
                        failures[f"eto seed{seed}/{kind}"] = d.error or ""
                        for c in deps:
                            failures[c.name] = f"its ETO model (seed {seed}, {kind}) failed"
                        bar.update(len(deps))
                        continue
                    record(d, f"eto seed{seed}/{kind}")
                    for c in deps:
                        if c.trained_by in scheduled:  # its model is being trained: wait
                            after.setdefault(c.trained_by, []).append(c)
                        else:
                            ex.submit(("cell", c), cell_job, spec, local, c, str(run_dir),
                                      progress and inline, threads)
                    continue
                cell = d.key[1]
                bar.update(1)
                for c in after.pop(cell, []):  # cells sharing this cell's E2E model
                    if d.ok:
                        ex.submit(("cell", c), cell_job, spec, local, c, str(run_dir),
                                  progress and inline, threads)
                    else:
                        failures[c.name] = f"the cell training its model ({cell.name}) failed"
                        bar.update(1)
                if not d.ok:
                    failures[cell.name] = d.error or ""
                elif d.result["row"].get("code_hash") != prov["code_hash"]:
                    failures[cell.name] = (f"worker ran other code (code_hash "
                                           f"{d.result['row'].get('code_hash')}, driver "
                                           f"{prov['code_hash']})")
                else:
                    rows[cell] = d.result["row"]
                    atomic_write_csv(csv_path, _order(rows, cells))
                    record(d, cell.name)
                bar.set_postfix(running=ex.running, failed=len(failures))
        bar.close()
    atomic_write_json(run_dir / "failures.json", failures)
    results, summary = _write_tables(run_dir, csv_path, _order(rows, cells))
    if not failures and not results.empty:
        _domain_report(domain, ctx, run_dir, cells, results, summary)
    if failures:
        print(f"tbro: {len(failures)} job(s) failed:", file=sys.stderr)
        for k, v in failures.items():
            print(f"  {k}: {v.strip().splitlines()[-1] if v.strip() else v}", file=sys.stderr)
        raise IncompleteGridError(failures, run_dir)
    return {"results": str(csv_path), "summary": summary.to_dict("records")}
