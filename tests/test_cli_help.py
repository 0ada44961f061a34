"""Every ``windfarm-apc`` command's help renders: argparse %-formats ``help=`` strings but not
``description=`` ones, so a ``%%`` written in a description shows up doubled."""

from __future__ import annotations

import argparse

from windfarm_apc.tools.cli import build_parser


def _commands(parser: argparse.ArgumentParser):
    for action in parser._actions:  # argparse keeps its subparsers only here
        if isinstance(action, argparse._SubParsersAction):
            for name, sub in action.choices.items():
                yield name, sub
                for inner, subsub in _commands(sub):
                    yield f"{name} {inner}", subsub


def test_every_commands_help_renders_without_a_doubled_percent_sign() -> None:
    parser = build_parser()
    texts = {"windfarm-apc": parser.format_help()}
    texts.update({name: sub.format_help() for name, sub in _commands(parser)})
    assert len(texts) > 10
    doubled = sorted(name for name, text in texts.items() if "%%" in text)
    assert not doubled, f"'%%' in the help of: {doubled}"
