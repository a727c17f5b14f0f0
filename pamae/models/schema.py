"""The parts of the config schema that the code declares, written into the schema file from it.

`workflow/schemas/config.schema.yaml` is hand-written except between its `# BEGIN generated:
NAME` and `# END generated: NAME` lines, which this module writes from the registries:

    method   a method entry: `backbone` one of pamae.models.model_config.BACKBONES, `kind` one of
             pamae.models.methods.KINDS or a control (pamae.common.controls), and each kind's
             parameters, with the JSON Schema its Params fields declare (methods.base.param),
             all required for that kind
    tasks    the task ids of pamae.tasks.TASKS

So a method parameter is declared once, as a field of its kind's Params; a task, a backbone
and a kind by being registered. After changing one of them:

    python -m pamae.models.schema           rewrite the generated parts
    python -m pamae.models.schema --check   exit 1 if the file is not what the code declares
                                            (tests/test_schema.py runs it)
"""

from __future__ import annotations

import argparse
import json
import re
import sys
from collections.abc import Mapping
from dataclasses import fields
from pathlib import Path

import yaml

from pamae.common.config import SCHEMA_FILE
from pamae.common.controls import CONTROL_KIND
from pamae.models.methods import KINDS, MethodKind
from pamae.models.model_config import BACKBONES
from pamae.tasks import TASKS

CONTROL_PROPERTIES = {
    "of": {"type": "string", "description": "control: the trained method whose checkpoint it evaluates"},
    "action_noise": {"type": "number", "minimum": 0, "description": "control: std of the arm-action noise"},
}
BLOCK = re.compile(
    r"^(?P<indent>[ ]*)# BEGIN generated: (?P<name>\w+)[^\n]*\n.*?^[ ]*# END generated: (?P=name)[^\n]*\n",
    re.M | re.S,
)


def method_schema(kinds: Mapping[str, MethodKind] = KINDS, backbones: tuple[str, ...] = BACKBONES) -> dict:
    """The JSON Schema of one entry of `methods:` (the schema file's `$defs.method`)."""
    properties: dict = {
        "backbone": {
            "enum": list(backbones),
            "description": "pi0 / pi05; the others are diagnostic variants (model_config.VARIANTS)",
        },
        "kind": {"enum": [*kinds, CONTROL_KIND]},
        **CONTROL_PROPERTIES,
    }
    control = list(CONTROL_PROPERTIES)
    branches = [
        {
            "if": {"required": ["kind"], "properties": {"kind": {"const": CONTROL_KIND}}},
            "then": {"required": control, "propertyNames": {"enum": ["kind", *control]}},
            "else": {"required": ["backbone"], "propertyNames": {"not": {"enum": control}}},
        }
    ]
    for name, kind in kinds.items():
        own = fields(kind.Params)
        for f in own:
            if "schema" not in f.metadata:
                raise ValueError(f"{kind.Params.__name__}.{f.name}: declare its values with param(...)")
            if properties.setdefault(f.name, f.metadata["schema"]) != f.metadata["schema"]:
                raise ValueError(f"{f.name}: {name} declares other values for it than another kind")
        if own:
            required = [f.name for f in own]
            branches.append({"if": {"properties": {"kind": {"const": name}}}, "then": {"required": required}})
    return {
        "type": "object",
        "additionalProperties": False,
        "required": ["kind"],
        "properties": properties,
        "allOf": branches,
    }


def fragments(kinds: Mapping[str, MethodKind] = KINDS) -> dict[str, dict]:
    return {"method": {"method": method_schema(kinds)}, "tasks": {"items": {"enum": list(TASKS)}}}


def scalar(value) -> str:
    """A YAML scalar: plain where that reads back as the same value, else JSON-quoted."""
    if isinstance(value, bool) or value is None:
        return {True: "true", False: "false", None: "null"}[value]
    if isinstance(value, int | float):
        return repr(value)
    plain = str(value)
    if plain and not set(plain) & set(":#{}[],&*!|>'\"%@`") and yaml.safe_load(plain) == plain:
        return plain
    return json.dumps(plain)


def flow(value) -> str:
    if isinstance(value, dict):
        return "{" + ", ".join(f"{scalar(k)}: {flow(v)}" for k, v in value.items()) + "}"
    if isinstance(value, list):
        return "[" + ", ".join(flow(v) for v in value) + "]"
    return scalar(value)


def to_yaml(node: dict, indent: str, width: int = 100) -> list[str]:
    """`node` as block YAML at `indent`, each value in flow style where its line fits in `width`."""
    lines = []
    for key, value in node.items():
        head = f"{indent}{scalar(key)}:"
        if not isinstance(value, dict | list) or len(f"{head} {flow(value)}") <= width:
            lines.append(f"{head} {flow(value)}")
        elif isinstance(value, dict):
            lines += [head, *to_yaml(value, indent + "  ", width)]
        elif not any(isinstance(item, dict | list) for item in value):  # a long flow list, wrapped
            lines.append(f"{head} [")
            for item in value:
                word = f"{scalar(item)}, "
                if len(lines[-1]) + len(word) > width:
                    lines[-1] = lines[-1].rstrip()
                    lines.append(" " * len(f"{head} ["))
                lines[-1] += word
            lines[-1] = lines[-1].removesuffix(", ") + "]"
        else:
            lines.append(head)
            for item in value:
                if isinstance(item, dict):
                    block = to_yaml(item, indent + "    ", width)
                    lines.append(f"{indent}  - {block[0].lstrip()}")
                    lines += block[1:]
                else:
                    lines.append(f"{indent}  - {flow(item)}")
    return lines


def render(text: str, kinds: Mapping[str, MethodKind] = KINDS) -> str:
    """`text` (the schema file) with every generated block written anew from the code."""
    parts = fragments(kinds)
    seen = set()

    def block(match: re.Match) -> str:
        indent, name = match["indent"], match["name"]
        if name not in parts:
            raise ValueError(f"{SCHEMA_FILE}: no generated part is called {name!r}")
        seen.add(name)
        lines = [f"{indent}# BEGIN generated: {name} (python -m pamae.models.schema; do not edit)"]
        lines += to_yaml(parts[name], indent)
        lines += [f"{indent}# END generated: {name}"]
        return "\n".join(lines) + "\n"

    out = BLOCK.sub(block, text)
    missing = set(parts) - seen
    if missing:
        raise ValueError(f"{SCHEMA_FILE}: no generated block for {', '.join(sorted(missing))}")
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m pamae.models.schema", description=__doc__.splitlines()[0]
    )
    parser.add_argument("--check", action="store_true", help="only check; exit 1 if the file is stale")
    parser.add_argument("--file", type=Path, default=SCHEMA_FILE, help="the schema file")
    args = parser.parse_args(argv)
    text = args.file.read_text()
    new = render(text)
    if args.check:
        if new != text:
            print(
                f"{args.file} is not what the code declares: run python -m pamae.models.schema",
                file=sys.stderr,
            )
            return 1
        return 0
    if new != text:
        args.file.write_text(new)
        print(f"rewrote the generated parts of {args.file}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
