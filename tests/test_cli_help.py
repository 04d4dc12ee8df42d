"""Every command explains itself: help for each option, an example, no reStructuredText markup."""

from __future__ import annotations

import click
import pytest
from click.testing import CliRunner

from hmbench.cli import main


def _commands(group: click.Group, prefix: tuple[str, ...] = ()) -> list[tuple[tuple[str, ...], click.Command]]:
    found: list[tuple[tuple[str, ...], click.Command]] = []
    for name, command in sorted(group.commands.items()):
        found.append(((*prefix, name), command))
        if isinstance(command, click.Group):
            found += _commands(command, (*prefix, name))
    return found


COMMANDS = _commands(main)


def test_the_walk_sees_the_commands():
    names = {" ".join(path) for path, _ in COMMANDS}
    assert {"run", "train", "predict", "report", "compare", "list", "plugins", "cache", "cache clear"} <= names


@pytest.mark.parametrize("path", [p for p, _ in COMMANDS], ids=" ".join)
def test_help_has_an_example_and_every_option_is_explained(path):
    result = CliRunner().invoke(main, [*path, "--help"], terminal_width=100)
    assert result.exit_code == 0, result.output
    command = dict(COMMANDS)[path]
    assert "Example" in result.output, f"hmbench {' '.join(path)} --help shows no example"
    assert "``" not in result.output, "help text shows literal double backticks"
    unexplained = [p.opts[0] for p in command.params if isinstance(p, click.Option) and not p.hidden
                   and not (p.help or "").strip()]
    assert not unexplained, f"options without help in hmbench {' '.join(path)}: {unexplained}"


def test_predict_help_is_its_own():
    text = CliRunner().invoke(main, ["predict", "--help"], terminal_width=100).output
    assert "per source" in text and "per split" not in text
    assert "--profile" not in text.split("Options:")[1].replace("--profile, --speed-loss", "")
    for flag in ("--speed-loss", "--natural-share", "--flownet-weights"):  # training-only: accepted, not listed
        assert f"\n  {flag}" not in text, flag
