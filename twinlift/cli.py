"""What every TwinLift command line has: ``--version``, and help that shows defaults in plain text.

:func:`polish` gives a parser (and all its subcommands') the :class:`HelpFormatter`
and the top-level parser a ``--version``. Help texts and descriptions are often
the first line of a docstring: :func:`plain` removes their reStructuredText
markup (````code````, ``:class:`~pkg.Name```), so ``--help`` reads as text.
"""

from __future__ import annotations

import argparse
import re
from importlib import metadata

__all__ = ["HelpFormatter", "plain", "polish", "version"]

_ROLE = re.compile(r":[a-z]+(?::[a-z]+)?:`(~?)([^`<]*?)(?:\s*<[^>]*>)?`")
_LITERAL = re.compile(r"``([^`]+)``")
_TICKS = re.compile(r"`([^`]+)`")


def plain(text: str) -> str:
    """``text`` without reStructuredText markup (roles, literals, back-ticks)."""

    def role(m: re.Match[str]) -> str:
        target = m.group(2)
        return target.rsplit(".", 1)[-1] if m.group(1) else target

    return _TICKS.sub(r"\1", _LITERAL.sub(r"\1", _ROLE.sub(role, text)))


def version() -> str:
    """The installed TwinLift's version."""
    try:
        return metadata.version("twinlift")
    except metadata.PackageNotFoundError:  # pragma: no cover - running from a bare tree
        return "unknown"


#: A help text that already says its default (``(default 2)``, ``the default``...).
_SAYS_DEFAULT = re.compile(r"\bdefault", re.IGNORECASE)


class HelpFormatter(argparse.ArgumentDefaultsHelpFormatter):
    """Defaults shown (``(default: ...)``) where there is one worth saying and the text does
    not say it already; text kept plain."""

    def _get_help_string(self, action: argparse.Action) -> str | None:
        text = plain(action.help or "")
        default = action.default
        if (
            "%(default)" in text
            or _SAYS_DEFAULT.search(text)
            or default is None
            or default is False
            or default == ""
            or default == argparse.SUPPRESS
            or not action.option_strings
            or isinstance(action, argparse._VersionAction | argparse._HelpAction)
        ):
            return text
        return text + " (default: %(default)s)"

    def _format_text(self, text: str) -> str:
        return super()._format_text(plain(text))


def polish(parser: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """``--version`` on ``parser``, :class:`HelpFormatter` on it and every subcommand."""
    parser.add_argument("--version", action="version", version=f"%(prog)s {version()}")

    def walk(p: argparse.ArgumentParser) -> None:
        p.formatter_class = HelpFormatter
        if p.description:
            p.description = plain(p.description)
        for action in p._actions:
            # argparse prints nothing for an option without help: say its default.
            if (
                action.help is None
                and action.option_strings
                and action.default not in (None, False, argparse.SUPPRESS)
            ):
                action.help = "default: %(default)s"
            if isinstance(action, argparse._SubParsersAction):
                for choice in action._choices_actions:
                    choice.help = plain(choice.help or "")
                for sub in action.choices.values():
                    walk(sub)

    walk(parser)
    return parser
