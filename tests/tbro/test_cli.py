"""The command line explains itself: ``--help`` lists every config key of a domain (type, default,
doc) and its presets; a user error is one line and exit status 2; ``--debug`` shows the traceback."""

import dataclasses
import re
import subprocess
import sys
import typing
from dataclasses import dataclass
from pathlib import Path

import pytest
from newsvendor import Newsvendor  # noqa: F401  (registers it)

import tbro
from tbro.cli import main
from tbro.config import field_docs

ROOT = Path(__file__).resolve().parents[2]
ENTRY_POINT_DOMAINS = ("power_grid", "storage", "navigation")


@pytest.fixture(autouse=True)
def _restore_registry(monkeypatch):
    """Loading ``examples/newsvendor.py:Newsvendor`` re-registers the domain and replaces the
    ``newsvendor`` module: undo both, so other tests keep the class they imported."""
    monkeypatch.setattr(tbro.registry, "_REGISTERED", dict(tbro.registry._REGISTERED))
    monkeypatch.setitem(sys.modules, "newsvendor", sys.modules["newsvendor"])


def _squash(text: str) -> str:
    return re.sub(r"\s+", "", text)


def _help(capsys, target: str) -> str:
    with pytest.raises(SystemExit) as exc:
        main(["run", target, "--help"])
    assert exc.value.code == 0
    return capsys.readouterr().out


@pytest.mark.parametrize("name", [*ENTRY_POINT_DOMAINS, "newsvendor"])
def test_every_config_key_of_every_domain_has_a_doc(name):
    cls = tbro.get_domain(name)
    docs = field_docs(cls.Config)
    assert set(docs) == {f.name for f in dataclasses.fields(cls.Config)}
    assert not [k for k, d in docs.items() if len(d) < 10], docs


@pytest.mark.parametrize("name", [*ENTRY_POINT_DOMAINS, "examples/newsvendor.py:Newsvendor"])
def test_help_lists_every_config_key_with_type_default_and_doc(capsys, name):
    out = _help(capsys, name)
    cls = tbro.get_domain(name)
    hints = typing.get_type_hints(cls.Config)
    flat = _squash(out)
    for f in dataclasses.fields(cls.Config):
        line = next((ln for ln in out.splitlines() if ln.strip().startswith(f"--{f.name} ")), None)
        assert line is not None, f"--{f.name} missing from the help of {name}"
        tp = hints[f.name]
        shown = (",".join(typing.get_args(tp)) if typing.get_origin(tp) is typing.Literal
                 else getattr(tp, "__name__", str(tp)))
        assert shown.replace("typing.", "") in line.replace("typing.", ""), (f.name, line)
        assert _squash(field_docs(cls.Config)[f.name].replace("``", "")) in flat, f.name
    for name_, over in cls.presets.items():
        assert re.search(rf"^  {name_}\b", out, flags=re.M), name_
        for key in over:
            assert f"{key}=" in flat, (name_, key)
        if cls.preset_docs.get(name_):
            assert _squash(cls.preset_docs[name_]) in flat


def test_help_shows_defaults_as_they_are_typed(capsys):
    out = _help(capsys, "navigation")
    assert "--agent {nomap,oraclemap,oracleegomap,oracleegomap_aux,neuro}" in out
    flat = " ".join(out.split())  # argparse wraps long help lines
    assert "(default: oracleegomap)" in flat and "(default: [0])" in flat  # seeds=(0,)
    # a preset says what it changes relative to the default
    assert "env_size=11 (default 17)" in out and "total_frames=16384 (= default)" in out
    assert "--debug" in out


def test_field_docs_read_docstrings_and_comments_and_inherit():
    @dataclass(frozen=True)
    class Base:
        a: int = 1
        """Doc of a,
        on two lines.

        A second paragraph that the one-line doc leaves out."""
        b: int = 2  #: doc of b
        #: doc of c
        c: str = ""
        d: float = 0.0

    @dataclass(frozen=True)
    class Child(Base):
        a: int = 5  # redeclared without a doc: the base's stays
        d: float = 1.0
        """Child's doc of d."""

    assert field_docs(Base) == {"a": "Doc of a, on two lines.", "b": "doc of b", "c": "doc of c",
                                "d": ""}
    assert field_docs(Child)["a"] == "Doc of a, on two lines."
    assert field_docs(Child)["d"] == "Child's doc of d."
    with pytest.raises(TypeError, match="not a dataclass"):
        field_docs(int)


@pytest.mark.parametrize("argv, names", [
    (["run", "newsvendor", "--epochz", "3"], "epochz"),                   # unknown key
    (["run", "newsvendor", "--set", "epochz=3"], "epochz"),               # unknown key via --set
    (["run", "newsvendor", "--epochs", "many"], "epochs"),                # bad value
    (["run", "newsvendor", "--methods", "eto,magic"], "methods"),         # bad value (validated)
    (["run", "newsvendor", "--set", "epochs"], "--set"),                  # bad --set syntax
    (["run", "newsvendor", "--preset", "huge"], "preset"),                # unknown preset
    (["run", "no_such_domain"], "unknown domain 'no_such_domain'"),       # unknown domain
    (["run", "no_such_domain", "--help"], "unknown domain"),
    (["run", "examples/nope.py:Nope"], "nope.py"),
    (["run", "newsvendor", "--threads", "x"], "--threads"),               # argparse's own
    (["frobnicate"], "frobnicate"),
])
def test_user_errors_are_one_line_and_exit_2(capsys, argv, names):
    assert main(argv) == 2
    captured = capsys.readouterr()
    err = captured.err
    assert err.startswith("tbro: error: ") and err.endswith("\n") and err.count("\n") == 1, err
    assert names in err and "Traceback" not in err
    assert "tbro: running" not in captured.out  # refused before anything starts


def test_missing_data_file_is_one_line_exit_2_and_writes_nothing(tmp_path):
    missing, run = tmp_path / "missing.csv", tmp_path / "run"
    proc = subprocess.run([sys.executable, "-m", "tbro.cli", "run", "storage", "--data_path",
                           str(missing), "--out", str(run)], cwd=ROOT, capture_output=True,
                          text=True, timeout=300)
    assert proc.returncode == 2
    assert proc.stderr.count("\n") == 1 and proc.stderr.startswith("tbro: error: data_path:")
    assert str(missing) in proc.stderr and "not found" in proc.stderr
    assert not run.exists()


def test_debug_shows_the_traceback(tmp_path):
    with pytest.raises(FileNotFoundError, match="data_path"):
        main(["run", "storage", "--data_path", str(tmp_path / "missing.csv"), "--debug"])
    with pytest.raises(KeyError, match="epochz"):
        main(["run", "newsvendor", "--epochz", "3", "--debug"])


def test_an_error_inside_the_run_is_one_line_with_the_debug_hint(tmp_path, capsys, monkeypatch):
    def broken(self, run_dir, progress=True, **kw):
        raise ValueError("solver said no\nsecond line")

    monkeypatch.setattr(tbro.get_domain("newsvendor"), "run", broken)
    assert main(["run", "newsvendor", "--out", str(tmp_path / "r")]) == 2
    err = capsys.readouterr().err
    assert err == "tbro: error: solver said no second line (--debug shows the traceback)\n"
    with pytest.raises(ValueError, match="solver said no"):
        main(["run", "newsvendor", "--out", str(tmp_path / "r"), "--debug"])


def test_generic_help_points_at_the_domain_help(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["run", "--help"])
    assert exc.value.code == 0
    assert "tbro run DOMAIN --help" in capsys.readouterr().out
