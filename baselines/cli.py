"""Help text shared by the command-line tools (``mdc-eval``, ``mdc-eval reproduce``, ``mdc-train``).

Every option's help line ends with its default: written out by the option when it is resolved
later (``default: the YAML block``), else appended from the parser's default.
"""

from __future__ import annotations

import argparse

__all__ = ["HelpFormatter", "help_text"]


def help_text(action: argparse.Action) -> str:
    """An option's help as shown: its help line, then its default unless the line already gives it."""
    text = action.help or ""
    if action.help is argparse.SUPPRESS or "default" in text.lower() or not action.option_strings:
        return text
    if action.nargs == 0 and action.const is True:  # a store_true flag
        return f"{text} (default: off)"
    if action.default in (None, argparse.SUPPRESS) or action.default == []:
        return text  # the help must say what happens without the option; tests/test_cli_help.py checks
    return f"{text} (default: %(default)s)"


class HelpFormatter(argparse.RawDescriptionHelpFormatter):
    """Descriptions kept as written (examples line by line) and every default shown (:func:`help_text`)."""

    def _get_help_string(self, action: argparse.Action) -> str:
        return help_text(action)
