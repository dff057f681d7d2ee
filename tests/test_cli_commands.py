"""The CLI's command table: every command is there, and one whose module does not
import is reported (exit 1, one line), never dropped from the list."""

from __future__ import annotations

import argparse

from drake_constrained import cli


def _commands(parser: argparse.ArgumentParser) -> set[str]:
    actions = [a for a in parser._actions if isinstance(a, argparse._SubParsersAction)]
    return set(actions[0].choices)


def test_every_command_of_the_table_is_in_the_parser():
    assert _commands(cli.build_parser()) == set(cli.COMMANDS)


def test_a_command_module_that_is_missing_is_an_error(monkeypatch, capsys):
    monkeypatch.setitem(cli.COMMANDS, "ghost", ("no_such_command", "a command"))
    assert cli.run(["inspect", "--json"]) == cli.EXIT_BROKEN
    line = capsys.readouterr().err.strip()
    assert "\n" not in line
    assert "'ghost'" in line and "drake_constrained.commands.no_such_command" in line
    assert "ModuleNotFoundError" in line


def test_a_command_whose_dependency_fails_to_import_is_an_error(monkeypatch, capsys):
    real = cli.importlib.import_module

    def import_module(name, *args):
        if name == "drake_constrained.commands.maps":
            raise ImportError("cannot import name 'paper_maps' from 'somewhere'")
        return real(name, *args)

    monkeypatch.setattr(cli.importlib, "import_module", import_module)
    assert cli.run(["inspect", "--json"]) == 1
    err = capsys.readouterr().err
    assert "'maps'" in err and "cannot import name 'paper_maps'" in err
