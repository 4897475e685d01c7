"""Render every command and flag of the CLI (markdown) from the argparse parser, so the docs cannot drift."""

from __future__ import annotations

import argparse

HEADER = """# Command reference

GENERATED from the argparse parser in `gen/cli.py` (`tankctl.cli_reference.render_markdown`)
-- do not edit; a test checks that this file matches the parser.
"""


def _flag(action: argparse.Action) -> str:
    if not action.option_strings:
        return f"`{action.metavar or action.dest.upper()}`"
    names = ", ".join(action.option_strings)
    if action.nargs == 0:
        return f"`{names}`"
    metavar = action.metavar or (("{" + ",".join(action.choices) + "}") if action.choices else action.dest.upper())
    return f"`{names} {metavar}`"


def _cell(text: str) -> str:
    return " ".join(str(text).split()).replace("|", "\\|")


def render_markdown(ap: argparse.ArgumentParser | None = None) -> str:
    from .cli import EPILOG, parser

    ap = ap or parser()
    sub = next(a for a in ap._actions if isinstance(a, argparse._SubParsersAction))
    out = [HEADER]
    for name, p in sub.choices.items():
        out += [f"## `tankctl {name}`", "", _cell(p.description or ""), "", "| argument | meaning |", "|---|---|"]
        for action in p._actions:
            if isinstance(action, argparse._HelpAction):
                continue
            help_text = action.help or ""
            out.append(f"| {_cell(_flag(action))} | {_cell(help_text)} |")
        out.append("")
    status = EPILOG.split("exit status:", 1)[1].strip("\n")
    out += ["## Exit status", "", "```text", status.rstrip(), "```", ""]
    return "\n".join(out)
