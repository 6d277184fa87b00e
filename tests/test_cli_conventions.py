"""One convention for every subcommand (issue 27): help and a stated default on every option,
the same weights placeholder, and a command line that answers ``--help`` and argument errors
without importing torch."""

from __future__ import annotations

import argparse
import subprocess
import sys

import pytest

from neurofeat.app.cli import _parser, main
from neurofeat.app.options import WEIGHTS_METAVAR


def _subparsers() -> dict[str, argparse.ArgumentParser]:
    parser = _parser()
    (sub,) = [a for a in parser._actions if isinstance(a, argparse._SubParsersAction)]
    return dict(sub.choices)


SUBCOMMANDS = sorted(_subparsers())


def test_the_command_line_has_every_subcommand():
    assert SUBCOMMANDS == ["detect", "energy", "eval", "export", "firing-rates", "info", "train"]


@pytest.mark.parametrize("command", SUBCOMMANDS)
def test_every_option_has_help_that_states_its_default(command, capsys):
    parser = _subparsers()[command]
    formatter = parser._get_formatter()
    missing = []
    for action in parser._actions:
        if isinstance(action, argparse._HelpAction) or action.help == argparse.SUPPRESS:
            continue
        flag = action.option_strings[0] if action.option_strings else action.dest
        text = formatter._get_help_string(action) or ""
        if not text.strip():
            missing.append(f"{flag}: no help")
        takes_value = action.option_strings and action.nargs != 0 and not action.required
        if takes_value and "default" not in text:
            missing.append(f"{flag}: no default stated")
        if action.choices and not (action.metavar is None or all(
            str(c) in text for c in action.choices
        )):  # fmt: skip
            missing.append(f"{flag}: its choices are hidden behind {action.metavar}")
    assert missing == []
    with pytest.raises(SystemExit) as stop:
        main([command, "--help"])
    assert stop.value.code == 0
    assert capsys.readouterr().out.startswith(f"usage: neurofeat {command}")


def test_every_weights_option_has_the_same_placeholder():
    weights = {
        (command, flag): action.metavar
        for command, parser in _subparsers().items()
        for action in parser._actions
        for flag in action.option_strings
        if flag in ("--weights", "--init") or flag.endswith("-weights")
    }
    assert len(weights) >= 5 and set(weights.values()) == {WEIGHTS_METAVAR}


def test_resolution_and_camera_calibration_are_spelt_alike_everywhere():
    for command in ("energy", "firing-rates", "info", "detect", "train", "eval", "export"):
        flags = {f for a in _subparsers()[command]._actions for f in a.option_strings}
        assert "--resolution" in flags, command
    for command in ("train", "eval"):  # the 0.1 spellings still parse, to the same field
        base = [command, "x"] + (["--out", "o"] if command == "train" else [])
        args = _parser().parse_args(base + ["--crop", "80x120", "--calibration", "c.yaml"])
        assert args.crop == (80, 120) and args.calibration == "c.yaml"
        args = _parser().parse_args(
            base + ["--resolution", "80x120", "--camera-calibration", "c.yaml"]
        )
        assert args.crop == (80, 120) and args.calibration == "c.yaml"


CHECK_NO_TORCH = """
import sys
from neurofeat.app.cli import main
for argv in ({argvs}):
    try:
        main(list(argv))
    except SystemExit:
        pass
assert "torch" not in sys.modules, sorted(m for m in sys.modules if m.startswith("torch"))[:3]
print("ok")
"""


def test_help_and_argument_errors_do_not_import_torch(tmp_path):
    argvs = [
        ("--help",), ("--version",), ("energy", "--help"), ("eval", "--help"),
        ("energy", "--resolution", "7x7"), ("energy", "--events", str(tmp_path / "missing")),
        ("eval", "--crop", "7x7", str(tmp_path)), ("detect", str(tmp_path / "nope"), "--out", "x"),
        ("train", "--lr", "fast"),
    ]  # fmt: skip
    code = CHECK_NO_TORCH.format(argvs=", ".join(repr(a) for a in argvs))
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert done.returncode == 0, done.stderr[-2000:]
    assert done.stdout.strip().endswith("ok")
    for line in ("error: argument --resolution: resolution 7x7", "missing: no such file"):
        assert line in done.stderr


def test_every_subcommand_has_no_progress_and_bars_go_to_stderr(capsys, monkeypatch):
    for command in SUBCOMMANDS:
        flags = {f for a in _subparsers()[command]._actions for f in a.option_strings}
        assert "--no-progress" in flags, command
    argv = ["info", "--model", "snn", "--resolution", "80x120", "--calibration-samples", "2"]
    assert main(argv) == 0
    assert "SNN calibration" not in capsys.readouterr().err  # not a terminal: no bar
    monkeypatch.setattr(sys.stderr, "isatty", lambda: True, raising=False)
    assert main(argv) == 0
    shown = capsys.readouterr()
    assert "SNN calibration" in shown.err and "SNN calibration" not in shown.out
    assert main([*argv, "--no-progress"]) == 0
    assert "SNN calibration" not in capsys.readouterr().err
