"""mkdocs hook: replace ``<!-- funnel-jax-help: COMMAND [SUBCOMMAND] -->`` by that command's ``--help``.

The command-line reference is then the parser's own text, so it cannot drift from the CLI. An
unknown command fails the build.
"""
from __future__ import annotations

import os
import re

from mkdocs.exceptions import PluginError

MARKER = re.compile(r"^<!-- funnel-jax-help:(?P<path>[^>]*)-->$", re.M)


def _subparser(p, name):
    for action in p._actions:
        choices = getattr(action, "choices", None)
        if isinstance(choices, dict) and name in choices:
            return choices[name]
    raise KeyError(name)


def _help(path: list[str]) -> str:
    from funnel_jax.cli.main import parser

    p = parser()
    for name in path:
        p = _subparser(p, name)
    return p.format_help().rstrip()


def on_page_markdown(markdown, page, config, files):
    if "funnel-jax-help:" not in markdown:
        return markdown
    os.environ["COLUMNS"] = "110"  # argparse wraps to the terminal width; fix it for a stable page

    def replace(m):
        path = m.group("path").split()
        try:
            text = _help(path)
        except KeyError as e:
            raise PluginError(f"{page.file.src_uri}: no command 'funnel-jax {' '.join(path)}' ({e})") from None
        return "```text\n" + text + "\n```"

    return MARKER.sub(replace, markdown)
