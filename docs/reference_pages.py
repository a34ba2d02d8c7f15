"""The reference pages of the configs' keys and of the command line, written from the code when the site is
built (the config classes' fields and their comments; argparse's help), so that they cannot drift."""

from __future__ import annotations

import dataclasses
import inspect
import re
from pathlib import Path

from training.cli import build_parser
from training.configs import Experiment, SweepConfig, TrainConfig, VerifyConfig

#: the config classes, by the folder of configs/ they read and the command that takes them
CONFIGS = (
    (TrainConfig, "train", "shieldgym train"),
    (VerifyConfig, "verify", "shieldgym verify"),
    (SweepConfig, "sweep", "shieldgym sweep"),
    (Experiment, "thesis", "shieldgym reproduce"),
)

_FIELD = re.compile(r"^    (\w+): [^=#]+?(?: = (?P<default>[^#]+?))?\s*(?:#\s*(?P<comment>.*))?$")


def yaml_key(name: str) -> str:
    """A field's key in the YAML file: the env section's two fields are ``env.id`` and ``env.kwargs``."""
    return {"env_id": "env.id", "env_kwargs": "env.kwargs"}.get(name, name)


def field_notes(cls: type) -> dict[str, str]:
    """Each field's comment in the class's source: the ``# ...`` after it, or the ``#: ...`` lines before it."""
    notes: dict[str, str] = {}
    above: list[str] = []
    for line in inspect.getsource(cls).splitlines():
        stripped = line.strip()
        if stripped.startswith("#:"):
            above.append(stripped[2:].strip())
            continue
        m = _FIELD.match(line)
        if m:
            notes[m.group(1)] = " ".join([*above, m.group("comment") or ""]).strip()
        above = []
    return notes


def _default(f: dataclasses.Field) -> str:  # type: ignore[type-arg]
    if f.default is not dataclasses.MISSING:
        return f"`{f.default!r}`"
    if f.default_factory is not dataclasses.MISSING:
        return f"`{f.default_factory()!r}`"
    return "required"


def config_page() -> str:
    """The Markdown page of every config class's keys, then the shield section's keys by shield type."""
    from shields.registry import SHIELDS
    from shields.wrapper import _arguments

    lines = [
        "# Config keys",
        "",
        "Every key the configs accept, from the config classes (`training.configs`). A key not listed is an "
        "error that names the closest valid one. Copy a shipped config to start from: "
        "`shieldgym configs --copy DIR NAME`.",
        "",
    ]
    for cls, folder, command in CONFIGS:
        notes = field_notes(cls)
        lines += [f"## `{folder}`: {cls.__name__}", "", f"`configs/{folder}/*.yaml`, read by `{command}`.", ""]
        lines += ["| key | default | meaning |", "|---|---|---|"]
        for f in dataclasses.fields(cls):
            note = notes.get(f.name, "").replace("|", "\\|")
            lines.append(f"| `{yaml_key(f.name)}` | {_default(f).replace('|', chr(92) + '|')} | {note} |")
        lines.append("")
    lines += ["## `shield`: the shield section", "", "`shield: {type: NAME, ...}`; the other keys are the "
              "shield class's keyword arguments (see the [API reference](../api.md)).", ""]  # fmt: skip
    lines += ["| type | class | keys |", "|---|---|---|"]
    for name, cls in SHIELDS.items():
        lines.append(f"| `{name}` | `{cls.__name__}` | {', '.join(f'`{a}`' for a in _arguments(cls))} |")
    return "\n".join(lines) + "\n"


def cli_page() -> str:
    """The Markdown page of the command line: ``shieldgym --help`` and each command's help."""
    parser = build_parser()
    lines = ["# Command line", "", "`shieldgym --help` and the help of each command, from the parser itself.", ""]
    lines += ["```text", parser.format_help().rstrip(), "```", ""]
    sub = next(a for a in parser._actions if a.__class__.__name__ == "_SubParsersAction")
    for name, p in sub.choices.items():  # type: ignore[attr-defined]
        lines += [f"## `shieldgym {name}`", "", "```text", p.format_help().rstrip(), "```", ""]
    return "\n".join(lines)


def write_pages(folder: Path) -> list[Path]:
    """The config-key and command-line pages in ``folder``; the files written."""
    folder.mkdir(parents=True, exist_ok=True)
    written = [folder / "config.md", folder / "cli.md"]
    written[0].write_text(config_page())
    written[1].write_text(cli_page())
    return written
