"""The README's library example prints what the command line prints for the same question
(issue 27: it used seeded random weights and printed 0.455 under a text that said 0.573)."""

from __future__ import annotations

import contextlib
import io
import json
import re
from pathlib import Path

README = Path(__file__).resolve().parents[1] / "README.md"


def _library_example() -> str:
    text = README.read_text(encoding="utf-8")
    section = text[text.index("## The library") :]
    return section[section.index("```python\n") + 10 : section.index("```\n", 20)]


def test_the_readme_example_prints_the_clis_energy_ratio(tmp_path, capsys):
    from neurofeat.app.cli import main

    printed = io.StringIO()
    with contextlib.redirect_stdout(printed):
        exec(compile(_library_example(), str(README), "exec"), {})  # noqa: S102
    ratio = float(re.search(r"SNN/ANN energy (\d\.\d+)", printed.getvalue()).group(1))
    out = tmp_path / "energy.json"
    argv = ["energy", "--model", "snn", "--resolution", "160x240", "--compare", "ann"]
    assert main([*argv, "--format", "json", "--out", str(out)]) == 0
    capsys.readouterr()
    cli = json.loads(out.read_text())["compare"]["energy_ratio"]
    assert f"{cli:.3f}" == f"{ratio:.3f}"
    assert re.search(r"# 0\.\d+", _library_example()).group(0) == f"# {cli:.3f}"  # its comment
