"""Typed configs, the domain registry and the CLI."""

import dataclasses
import subprocess
import sys
from pathlib import Path

import pytest
from newsvendor import Newsvendor

import tbro
from tbro.cli import main
from tbro.config import from_dict

ROOT = Path(__file__).resolve().parents[2]


def test_config_unknown_key_is_an_error_naming_it():
    with pytest.raises(KeyError, match="epochz"):
        from_dict(Newsvendor.Config, {"epochz": 3})


def test_config_coerces_command_line_values():
    cfg = from_dict(Newsvendor.Config, {"epochs": "4", "sets": "box,picnn", "alphas": [0.05, "0.1"]})
    assert cfg.epochs == 4 and cfg.sets == ("box", "picnn") and cfg.alphas == (0.05, 0.1)
    with pytest.raises(ValueError, match="epochs"):
        from_dict(Newsvendor.Config, {"epochs": "many"})
    with pytest.raises(ValueError, match="methods"):
        from_dict(Newsvendor.Config, {"methods": "eto,magic"})
    assert dataclasses.is_dataclass(cfg)
    with pytest.raises(dataclasses.FrozenInstanceError):
        cfg.epochs = 3


def test_registry_unknown_domain_and_preset():
    with pytest.raises(ValueError, match="unknown domain 'nope'"):
        tbro.get_domain("nope")
    with pytest.raises(ValueError, match="preset"):
        Newsvendor.from_preset("huge")
    assert tbro.get_domain("newsvendor") is Newsvendor


def test_entry_points_are_listed(capsys):
    assert main(["list"]) == 0
    out = capsys.readouterr().out
    for name in ("power_grid", "storage", "navigation"):
        assert name in out


def test_cli_errors_are_clear(capsys):
    assert main(["run", "newsvendor", "--set", "epochz=3"]) == 2
    assert "epochz" in capsys.readouterr().err
    assert main(["run", "no_such_domain"]) == 2
    assert "unknown domain" in capsys.readouterr().err


def test_cli_runs_a_domain_file_end_to_end(tmp_path):
    out = tmp_path / "run"
    cmd = [sys.executable, "-m", "tbro.cli", "run", "examples/newsvendor.py:Newsvendor",
           "--preset", "quick", "--out", str(out), "--no-progress", "--n_samples", "300",
           "--epochs", "3", "--e2e_epochs", "1", "--sets", "box"]
    proc = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert "| box | e2e |" in proc.stdout
    for f in ("config.json", "results.csv", "summary.csv", "summary.json", "summary.md", "summary.png"):
        assert (out / f).exists(), f
    # the run ends by saying where its rows, tables and plots are
    tail = proc.stdout[proc.stdout.index(f"tbro: results written to {out}/"):].splitlines()
    listed = {line.split()[0]: line.split(None, 1)[1].split(", ") for line in tail[1:]}
    assert listed["results"] == [str(out / "results.csv")]
    assert str(out / "summary.md") in listed["tables"] and str(out / "summary.png") in listed["plots"]


def test_rows_carry_provenance_and_other_code_versions_are_refused(tmp_path):
    import pandas as pd

    dom = Newsvendor.from_preset("quick", {"n_samples": 300, "epochs": 2, "e2e_epochs": 1,
                                           "sets": ("box",), "methods": ("eto",)})
    dom.run(tmp_path, progress=False)
    rows = pd.read_csv(tmp_path / "results.csv")
    prov = tbro.provenance.provenance()
    assert (rows["code_hash"] == prov["code_hash"]).all()
    assert rows["config_hash"].str.len().eq(12).all() and "torch" in rows["versions"][0]
    rows.loc[0, "code_hash"] = "0123456789ab"
    rows.to_csv(tmp_path / "results.csv", index=False)
    with pytest.raises(ValueError, match="other code"):
        dom.run(tmp_path, progress=False)


def test_run_help_lists_the_domains_config_keys_and_presets(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["run", "newsvendor", "--help"])
    assert exc.value.code == 0
    out = capsys.readouterr().out
    assert "--n_samples" in out and "(default: 1200)" in out and "--e2e_epochs" in out
    assert "tuple[str, ...]" in out and "presets" in out and "quick" in out
    assert main(["run", "no_such_domain", "--help"]) == 2


def test_missing_data_file_is_a_clear_error_not_a_traceback(tmp_path, capsys):
    rc = main(["run", "storage", "--data_path", str(tmp_path / "missing.csv"), "--out",
               str(tmp_path / "run"), "--no-progress"])
    err = capsys.readouterr().err
    assert rc == 2 and "not found" in err and "Traceback" not in err
