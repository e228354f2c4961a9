"""The README's quick-start code runs as written (like cvxpylayers' README test)."""

import re
from pathlib import Path

README = Path(__file__).resolve().parents[1] / "README.md"


def test_quick_start_block_runs():
    blocks = re.findall(r"```python\n(.*?)```", README.read_text(), flags=re.S)
    assert blocks, "README has no python block"
    ns: dict = {}
    exec(compile(blocks[0], "README quick start", "exec"), ns)  # noqa: S102
    res = ns["res"]
    assert res.solution[0].shape == (8, 24) and bool(res.ok.all())
    assert ns["center"].grad is not None and float(ns["center"].grad.abs().sum()) > 0
    assert ns["q"] > 0
